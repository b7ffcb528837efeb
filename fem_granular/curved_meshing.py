"""The mesh of a container for an element order: P1 triangles, or curved ones of order 2-4.

A straight-sided mesh of a disk, ellipse, annulus, stadium or sector misses the wall by
:math:`O(h^2)`, which caps the accuracy of any element order at :math:`O(h^2)`. gmsh
raises a mesh to order p (``gmsh.model.mesh.setOrder``) by placing the extra nodes of every
wall edge on the exact curve, which keeps the order of the elements on curved walls
(``tests/test_lagrange.py``: exact Neumann eigenvalues of the disk at orders 1-4). Straight
walls (rectangles, polygons) are unchanged by it.

A ``[container] shape = "file"`` (a ``.msh`` or ``.geo``) is meshed as at order 1 and its
elements of order p are straight-sided: exact for polygonal walls, capped at
:math:`O(h^2)` where the file's wall is curved. The curved meshes of generated containers
are made anew by each run (about 0.1-2 s at 1e3-5e4 nodes); unlike P1 meshes they are not
cached yet.
"""

from __future__ import annotations

import gmsh

from fem_granular.errors import MeshError
from fem_granular.lagrange import MAX_ORDER, CurvedMesh, from_gmsh, straight
from fem_granular.mesh_sizes import MeshOptions, check_resolution
from fem_granular.meshing import (
    _GMSH_OPTIONS,
    _add_size_fields,
    _gmsh_model,
    add_geometry,
    build_mesh,
)
from fem_granular.shapes import ContainerSpec
from fem_granular.shapes.base import fmt
from fem_granular.triangulation import Mesh2D, corner_mesh

__all__ = ["curved_mesh", "mesh_for_order"]


def curved_mesh(spec: ContainerSpec, opts: MeshOptions, order: int) -> CurvedMesh:
    """Mesh a generated container with the sizes of ``opts``, raised to ``order``.

    Parameters
    ----------
    spec : ContainerSpec
        A generated container (not ``"file"``).
    opts : MeshOptions
        Element sizes and refinements (``opts.order`` is not read: ``order`` is).
    order : int
        Geometry order, 1 to :data:`~fem_granular.lagrange.MAX_ORDER`.

    Returns
    -------
    CurvedMesh
        Its corner triangles pass :func:`~fem_granular.triangulation.check_triangulation`.

    Raises
    ------
    MeshError
        If gmsh cannot mesh the container.
    """
    if spec.shape == "file" or not 1 <= order <= MAX_ORDER:
        raise ValueError(f"curved meshes are made for generated containers at orders 1-"
                         f"{MAX_ORDER}, not {spec.shape!r} at order {order}")
    with _gmsh_model(spec.shape):
        try:
            add_geometry(spec)
            gmsh.model.occ.synchronize()
            surfaces = gmsh.model.getEntities(2)
            wall = sorted({abs(tag) for _, tag in gmsh.model.getBoundary(
                surfaces, combined=True, oriented=False)})
            for key, value in _GMSH_OPTIONS.items():
                gmsh.option.setNumber(key, value)
            gmsh.option.setNumber("Mesh.MeshSizeMax", opts.h)
            gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 0)
            _add_size_fields(opts, wall)
            gmsh.model.mesh.generate(2)
            if order > 1:
                gmsh.model.mesh.setOrder(order)
            mesh = from_gmsh(order)
        except Exception as exc:  # gmsh reports every failure as a bare Exception
            raise MeshError(f"gmsh could not mesh {spec.describe()} with h = {fmt(opts.h)} "
                            f"at order {order}: {exc}") from exc
    corner_mesh(mesh, spec.describe())
    return mesh


def mesh_for_order(spec: ContainerSpec, opts: MeshOptions) -> Mesh2D | CurvedMesh:
    """The mesh a run at ``opts.order`` needs: at order 1 the checked, cached P1
    :class:`~fem_granular.triangulation.Mesh2D` of :func:`~fem_granular.meshing.build_mesh`,
    else a :class:`~fem_granular.lagrange.CurvedMesh` of that order (module docstring)."""
    if opts.order == 1:
        return build_mesh(spec, opts)
    if spec.shape == "file":
        p1 = build_mesh(spec, opts)
        return straight(p1.points, p1.triangles, opts.order)
    check_resolution(spec, opts)
    return curved_mesh(spec, opts, opts.order)
