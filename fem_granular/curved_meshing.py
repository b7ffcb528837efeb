"""The mesh of a container for an element order: P1 triangles, or curved ones of order 2-4.

A straight-sided mesh of a disk, ellipse, annulus, stadium or sector misses the wall by
:math:`O(h^2)`, which caps the accuracy of any element order at :math:`O(h^2)`. gmsh
raises a mesh to order p (``gmsh.model.mesh.setOrder``) by placing the extra nodes of every
wall edge on the exact curve, which keeps the order of the elements on curved walls
(``tests/test_lagrange.py``: exact Neumann eigenvalues of the disk at orders 1-4). Straight
walls (rectangles, polygons) are unchanged by it.

A run gets its mesh of any order from :func:`fem_granular.meshing.build_mesh`; this module
gives the curved mesh of an order by itself (:func:`curved_mesh`). It is made by the same
code path as the linear one: cached under a key that includes the order,
checked by the same mesh checks on its corner triangles and, for its other nodes, by
:func:`~fem_granular.mesh_checks.check_high_order`. A ``[container] shape = "file"`` (a
``.msh`` or ``.geo``) is meshed as at order 1 and its elements of order p are
straight-sided: exact for polygonal walls, capped at :math:`O(h^2)` where the file's wall
is curved.
"""

from __future__ import annotations

import dataclasses

from fem_granular.lagrange import MAX_ORDER, CurvedMesh, straight
from fem_granular.mesh_sizes import MeshOptions
from fem_granular.meshing import build_mesh
from fem_granular.shapes import ContainerSpec

__all__ = ["curved_mesh"]


def curved_mesh(spec: ContainerSpec, opts: MeshOptions, order: int) -> CurvedMesh:
    """The mesh of ``spec`` with the sizes of ``opts``, raised to ``order``.

    Parameters
    ----------
    spec : ContainerSpec
        A container whose walls gmsh curves (not ``"file"``).
    opts : MeshOptions
        Element sizes and refinements (``opts.order`` is not read: ``order`` is).
    order : int
        Geometry order, 1 (the straight P1 mesh) to :data:`~fem_granular.lagrange.MAX_ORDER`.

    Returns
    -------
    CurvedMesh
        Its corner triangles pass :func:`~fem_granular.triangulation.check_triangulation`.

    Raises
    ------
    MeshError
        If gmsh cannot mesh the container.
    """
    if not spec.geometry.curved_walls or not 1 <= order <= MAX_ORDER:
        raise ValueError(f"curved meshes are made for generated containers at orders 1-"
                         f"{MAX_ORDER}, not {spec.shape!r} at order {order}")
    mesh = build_mesh(spec, dataclasses.replace(opts, order=order))
    return straight(mesh.points, mesh.triangles) if order == 1 else mesh
