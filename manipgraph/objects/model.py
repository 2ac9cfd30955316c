"""The object-model contract: geometry in the object frame O, in metres.

Every model answers the same queries, whatever its geometry comes from
(analytic primitives, unions of them, or a triangle mesh with a grid SDF):

* ``sdf(p_O)`` / ``sdf_and_gradient(p_O)``: signed distance, **positive outside,
  negative inside**, and its gradient ∂d/∂p_O (the outward normal direction);
* ``surface_samples(n, seed)``: points on the surface with outward unit normals;
* ``visible(camera_p_O, points, normals)``: back-face culling plus self-occlusion;
* ``mesh``: a closed ``trimesh.Trimesh`` (metres, frame O) for rendering and ray casts.

Queries take (N, 3) arrays and refuse anything else (a single point is
``p[None]``); NaN/inf is refused with the argument's name.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from functools import cached_property

import numpy as np
import open3d as o3d
import trimesh
from numpy.typing import ArrayLike

from manipgraph import validate as V
from manipgraph.errors import MeasurementError
from manipgraph.objects.symmetry import Symmetry

CHUNK = 16384  # points per SDF evaluation chunk
DEFAULT_SAMPLES = 4096
DEFAULT_SEED = 0
# A point counts as visible when the first hit along the camera ray lies no more than
# this far in front of it (absorbs float32 ray casting and primitive tessellation).
VISIBILITY_TOL = 2e-4


class ObjectModel(ABC):
    """A rigid object: surface geometry, signed distance field and rotational symmetry."""

    def __init__(self, name: str, symmetry: Symmetry | None = None):
        self.name = name
        self.symmetry = Symmetry.none() if symmetry is None else symmetry
        self._default_samples: tuple[np.ndarray, np.ndarray] | None = None

    # --------------------------------------------------------- subclass hooks
    @abstractmethod
    def _sdf(self, p_O: np.ndarray, gradient: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """Validated (N, 3) float64 points → (d (N,), grad (N, 3) or None)."""

    @abstractmethod
    def _sample_surface(self, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """``n`` surface points and outward unit normals."""

    @abstractmethod
    def _build_mesh(self) -> trimesh.Trimesh:
        """A closed triangle mesh of the surface in frame O, metres."""

    @property
    @abstractmethod
    def bounds(self) -> np.ndarray:
        """(2, 3) axis-aligned bounding box [min; max] in frame O, metres."""

    # ---------------------------------------------------------------- geometry
    @property
    def extent(self) -> np.ndarray:
        """(3,) bounding-box size in metres."""
        b = self.bounds
        return b[1] - b[0]

    @cached_property
    def mesh(self) -> trimesh.Trimesh:
        return self._build_mesh()

    # ---------------------------------------------------------------- queries
    def sdf(self, p_O: ArrayLike) -> np.ndarray:
        """Signed distance (N,) in metres of points ``p_O`` (N, 3): positive outside."""
        return self._chunked(as_points(p_O, "p_O"), gradient=False)[0]

    def sdf_and_gradient(self, p_O: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Signed distance (N,) and its gradient ∂d/∂p_O (N, 3)."""
        return self._chunked(as_points(p_O, "p_O"), gradient=True)

    def sdf_and_gradient_unchecked(self, p_O: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`sdf_and_gradient` without validating ``p_O``: for callers that computed the (N, 3) float64
        points themselves from validated data (the surface factors, at every linearisation).  NaN in gives
        NaN out, which those callers' own residual checks report."""
        return self._chunked(p_O, gradient=True)

    def _chunked(self, p_O: np.ndarray, gradient: bool):
        # chunks keep the temporaries in cache: ~30 % faster than whole-array numpy on 1M points
        if len(p_O) <= CHUNK:
            return self._sdf(p_O, gradient)
        d = np.empty(len(p_O))
        g = np.empty((len(p_O), 3)) if gradient else None
        for s in range(0, len(p_O), CHUNK):
            d[s:s + CHUNK], g_chunk = self._sdf(p_O[s:s + CHUNK], gradient)
            if gradient:
                g[s:s + CHUNK] = g_chunk
        return d, g

    def closest_surface_point(self, p_O: ArrayLike) -> np.ndarray:
        """Projection of each point onto the surface along the SDF gradient: ``p − d·g/|g|``."""
        d, g = self.sdf_and_gradient(p_O)
        g_unit = g / np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-12)
        return np.asarray(p_O, dtype=float) - d[:, None] * g_unit

    def surface_samples(self, n: int = DEFAULT_SAMPLES, seed: int = DEFAULT_SEED) -> tuple[np.ndarray, np.ndarray]:
        """``n`` points on the surface (n, 3) and outward unit normals (n, 3), deterministic for ``seed``.

        The default set (``n=DEFAULT_SAMPLES, seed=DEFAULT_SEED``) is computed once and cached.
        """
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise MeasurementError(f"surface_samples: n must be a positive int, got {n!r}")
        if (n, seed) != (DEFAULT_SAMPLES, DEFAULT_SEED):
            return self._sample_surface(int(n), np.random.default_rng(seed))
        if self._default_samples is None:
            self._default_samples = self._sample_surface(DEFAULT_SAMPLES, np.random.default_rng(DEFAULT_SEED))
        points, normals = self._default_samples
        return points.copy(), normals.copy()

    def visible(self, camera_p_O: ArrayLike, points: ArrayLike, normals: ArrayLike) -> np.ndarray:
        """Boolean mask (N,): the surface point faces the camera and no part of the object hides it.

        ``camera_p_O`` is the camera centre in frame O.  A point is visible when
        ``normal · (camera − p) > 0`` and the first mesh hit of the ray from the camera
        towards it lies within ``VISIBILITY_TOL`` of the point.
        """
        c = V.array(camera_p_O, "camera_p_O", (3,))
        p = as_points(points, "points")
        nrm = as_points(normals, "normals")
        if nrm.shape != p.shape:
            raise MeasurementError(f"normals must match points: got {nrm.shape} for points {p.shape}")
        to_cam = c - p
        dist = np.linalg.norm(to_cam, axis=1)
        facing = np.einsum("ij,ij->i", nrm, to_cam) > 0.0
        rays = np.zeros((len(p), 6), dtype=np.float32)
        rays[:, :3] = c
        rays[:, 3:] = -to_cam / np.maximum(dist, 1e-12)[:, None]
        t_hit = self._raycasting_scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
        return facing & (t_hit >= dist - VISIBILITY_TOL)

    @cached_property
    def _raycasting_scene(self) -> o3d.t.geometry.RaycastingScene:
        return raycasting_scene(self.mesh)

    # ------------------------------------------------------------------- misc
    _UNPICKLABLE: tuple[str, ...] = ("_raycasting_scene",)

    def __getstate__(self) -> dict:
        # open3d scenes cannot be pickled (process pools); they are rebuilt on demand.
        return {k: v for k, v in self.__dict__.items() if k not in self._UNPICKLABLE}

    def __repr__(self) -> str:
        e = np.round(self.extent * 1e3, 1)
        return f"{type(self).__name__}({self.name!r}, extent_mm={e.tolist()}, symmetry={self.symmetry.description})"


def as_points(p: ArrayLike, name: str) -> np.ndarray:
    """Validate an (N, 3) array of finite real points (metres) and return it as float64 — never reshaped
    (:func:`manipgraph.validate.points`)."""
    return V.points(p, name)


def raycasting_scene(mesh: trimesh.Trimesh) -> o3d.t.geometry.RaycastingScene:
    """An open3d ray-casting scene of a trimesh (float32 vertices, as open3d requires)."""
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, dtype=np.float32)),
                        o3d.core.Tensor(np.asarray(mesh.faces, dtype=np.uint32)))
    return scene


# Newton refinement of a mesh hit along its ray, applied only where the ray is not grazing the surface.
RAY_NEWTON_STEPS = 3
RAY_MIN_INCIDENCE_COS = 0.05


def first_hits(model: ObjectModel, scene: o3d.t.geometry.RaycastingScene, o_O: np.ndarray, d_O: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """First hit of each ray (origins ``o_O``, unit directions ``d_O``, (N, 3) in frame O) on ``model``:
    ``(t (N,), hit (N,), ∇d (N, 3))`` — t ``inf`` and ∇d zero where the ray misses.

    open3d casts against ``scene`` (the model's mesh, :func:`raycasting_scene`); each hit is then moved along its
    ray by ``RAY_NEWTON_STEPS`` Newton steps ``t ← t − d(p)/(∇d·r)`` on the model's SDF, so it lands on the SDF's
    zero set that every residual uses (exact for a primitive, whose mesh is only a tessellation; on a mesh model's
    grid SDF), and no nearer than the origin (a ray starting on the surface reads 0).  Several steps, since one
    can cross an edge of a box or a can's rim.  Grazing rays
    (|∇d·r| < ``RAY_MIN_INCIDENCE_COS``) keep the mesh hit.  ∇d is the gradient at the last Newton step's point.
    """
    rays = np.hstack([o_O, d_O]).astype(np.float32)
    t = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().astype(float)
    hit = np.isfinite(t)
    grad_all = np.zeros_like(o_O)
    if hit.any():
        t_hit, grad = t[hit], None
        for _ in range(RAY_NEWTON_STEPS):
            dist, grad = model.sdf_and_gradient(o_O[hit] + t_hit[:, None] * d_O[hit])
            slope = np.einsum("ij,ij->i", grad, d_O[hit])
            steep = np.abs(slope) > RAY_MIN_INCIDENCE_COS
            t_hit = t_hit - np.where(steep, dist / np.where(steep, slope, 1.0), 0.0)
        t[hit] = np.maximum(t_hit, 0.0)  # a surface the Newton steps put behind the origin: the ray starts on it
        grad_all[hit] = grad
    return t, hit, grad_all
