"""The public names of containers and their meshes, gathered from the modules that own them.

- :mod:`fem_granular.shapes`: :class:`ContainerSpec` (the ``[container]`` table) and one
  module per shape (parameters, validation, measures, gmsh geometry, eigenmodes);
- :mod:`fem_granular.mesh_sizes`: :class:`MeshOptions` (the ``[mesh]`` table), node
  estimates and the resolution check;
- :mod:`fem_granular.meshing`: gmsh and the mesh cache;
- :mod:`fem_granular.triangulation`: :class:`Mesh2D`, reading and checking ``.msh`` files;
- :mod:`fem_granular.mesh_checks`: the checks of a generated mesh against its container.

All generated containers are centred at the origin:

- disk, annulus and ellipse: centre (0, 0);
- rectangle: [-lx/2, lx/2] x [-ly/2, ly/2];
- stadium: the rectangle [-lx/2, lx/2] x [-radius, radius] with semicircular caps of
  ``radius`` on its left and right ends;
- sector: the apex at (0, 0), symmetric about the x axis;
- polygon: the vertices as given.
"""

from fem_granular.mesh_sizes import (
    MAX_NODES,
    MeshOptions,
    check_resolution,
    estimated_nodes,
    parse_mesh_options,
)
from fem_granular.meshing import (
    CACHE_ENV,
    MAX_WALL_EDGES,
    MESH_FORMAT_VERSION,
    build_mesh,
    default_cache_dir,
    generate_mesh,
)
from fem_granular.shapes import MAX_POLYGON_VERTICES, SHAPES, ContainerSpec, parse_container
from fem_granular.triangulation import Mesh2D, check_triangulation, load_mesh, refined

__all__ = [
    "CACHE_ENV",
    "MAX_NODES",
    "MAX_POLYGON_VERTICES",
    "MAX_WALL_EDGES",
    "MESH_FORMAT_VERSION",
    "SHAPES",
    "ContainerSpec",
    "Mesh2D",
    "MeshOptions",
    "build_mesh",
    "check_triangulation",
    "check_resolution",
    "default_cache_dir",
    "estimated_nodes",
    "generate_mesh",
    "load_mesh",
    "parse_container",
    "parse_mesh_options",
    "refined",
]
