"""Object models: geometry, signed distance and symmetry in the object frame O (metres).

``get(name)`` returns a built-in object, ``catalogue()`` lists them; primitives
(:class:`Box`, :class:`Cylinder`, :class:`Tube`, :class:`Sphere`, :class:`Capsule`)
and :class:`Union` have analytic SDFs; :func:`from_mesh` loads a mesh
with a grid SDF (cached on disk, :func:`sdf_cache_dir`), :func:`from_urdf` a single-link URDF's mesh.
"""

from manipgraph.objects.catalogue import catalogue, get, names
from manipgraph.objects.mesh import MeshModel, SdfGrid, from_mesh, from_urdf, sdf_cache_dir
from manipgraph.objects.model import ObjectModel, as_points, raycasting_scene
from manipgraph.objects.primitives import Box, Capsule, Cylinder, Primitive, Sphere, Tube, Union
from manipgraph.objects.symmetry import Symmetry, axis_angle

__all__ = ["Box", "Capsule", "Cylinder", "MeshModel", "ObjectModel", "Primitive", "SdfGrid", "Sphere",
           "Symmetry", "Tube", "Union", "as_points", "axis_angle", "catalogue", "from_mesh", "from_urdf", "get",
           "names", "raycasting_scene", "sdf_cache_dir"]
