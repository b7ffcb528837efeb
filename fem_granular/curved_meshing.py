"""Curved high-order meshes of a generated container, from gmsh.

A straight-sided mesh of a disk, ellipse, annulus, stadium or sector misses the wall by
:math:`O(h^2)`, which caps the accuracy of any element order at :math:`O(h^2)`. gmsh
raises a mesh to order p (``gmsh.model.mesh.setOrder``) by placing the extra nodes of every
wall edge on the exact curve, which keeps the order of the elements on curved walls
(``tests/test_lagrange.py``: exact Neumann eigenvalues of the disk at orders 1-4). Straight
walls (rectangles, polygons) are unchanged by it.
"""

from __future__ import annotations

import gmsh

from fem_granular.lagrange import MAX_ORDER, CurvedMesh, from_gmsh
from fem_granular.mesh_sizes import MeshOptions
from fem_granular.meshing import _GMSH_OPTIONS, _gmsh_model, add_geometry
from fem_granular.shapes import ContainerSpec

__all__ = ["curved_mesh"]


def curved_mesh(spec: ContainerSpec, opts: MeshOptions, order: int) -> CurvedMesh:
    """Mesh a generated container with triangles of size ``opts.h``, raised to ``order``.

    Parameters
    ----------
    spec : ContainerSpec
        A generated container (not ``"file"``).
    opts : MeshOptions
        Element size (``h``); refinements are not applied here.
    order : int
        Geometry order, 1 to :data:`~fem_granular.lagrange.MAX_ORDER`.

    Returns
    -------
    CurvedMesh
    """
    if spec.shape == "file" or not 1 <= order <= MAX_ORDER:
        raise ValueError(f"curved meshes are made for generated containers at orders 1-"
                         f"{MAX_ORDER}, not {spec.shape!r} at order {order}")
    with _gmsh_model(spec.shape):
        add_geometry(spec)
        gmsh.model.occ.synchronize()
        for key, value in _GMSH_OPTIONS.items():
            gmsh.option.setNumber(key, value)
        gmsh.option.setNumber("Mesh.MeshSizeMax", opts.h)
        gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 0)
        gmsh.model.mesh.generate(2)
        if order > 1:
            gmsh.model.mesh.setOrder(order)
        return from_gmsh(order)
