"""Object models from triangle meshes, with a precomputed grid SDF.

Loading (:meth:`MeshModel.load`)
    Only the geometry is kept (vertices and faces; texture coordinates and
    per-vertex normals are dropped), and coincident vertices are welded — texture
    seams otherwise make a closed surface look open.  Coordinates are converted
    to metres from the required ``units`` and multiplied by ``scale``; a result
    whose largest extent is above 2 m or below 2 mm is refused as a units mistake.
    Face winding is then made consistent and outward per body
    (``trimesh.repair.fix_normals``; orientation only, the geometry is unchanged).

Repair (``repair=True``, only for a mesh that is not watertight)
    1. ``trimesh.repair.fill_holes`` (closes triangular and quadrilateral holes);
    2. every remaining boundary loop is capped by a fan of triangles around the
       loop's centroid, each triangle reusing a boundary edge in reverse so the
       winding stays consistent (closes open tube ends such as a mug handle).
    If the mesh is still not watertight the load fails with a :class:`ModelError`.

Signed distance
    A regular grid of spacing ``resolution`` (default 1 mm), padded by the 2 cm
    band plus one cell, holds the signed distance of every node, computed once
    with open3d's ``RaycastingScene`` (``compute_distance`` for the value,
    ``compute_occupancy`` with a 3-ray majority vote for the sign; negative
    inside, as ours).  A mesh made of several closed bodies (a mug body and its
    capped handle) is treated as the union of the bodies (min of their SDFs):
    one ray-parity test over overlapping bodies would call their overlap
    "outside".  Queries use vectorised trilinear interpolation; the gradient is
    the exact gradient of that interpolant.  Outside the grid the value is the
    distance to the grid box plus the value at the clamped point.

    The grid is cached on disk (:func:`sdf_cache_dir`: ``$MANIPGRAPH_SDF_CACHE``,
    default ``~/.cache/manipgraph/sdf``; ``off`` disables it), keyed by the
    SHA-256 of the mesh's vertices and faces (metres, after loading), the
    resolution and the cache format version, so a second load of the same
    object reads the grid instead of spending 2–25 s rebuilding it; an edited
    mesh or another resolution gets another key.  A cache file that cannot be
    read is rebuilt and overwritten; writes go through a temporary file and an
    atomic rename, so concurrent processes never read half a grid.

    Accuracy: trilinear interpolation is exact on planes and loses most on the
    medial axis inside the object (a ridge of the distance field), where the
    error reaches h/2 for a sheet-like ridge and up to h/√2 at a line-like one;
    with h = 1 mm the largest error on random band points is 0.41 mm (torus),
    0.44 mm (duck) and 0.49 mm (mug).  Surface samples are area-uniform on the
    faces, with those lying inside another body rejected.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import time
import xml.etree.ElementTree as ET
from collections.abc import Callable
from functools import cached_property
from pathlib import Path

import gtsam
import numpy as np
import open3d as o3d
import trimesh
from numpy.typing import ArrayLike
from trimesh.graph import connected_components
from trimesh.grouping import group_rows

from manipgraph import kernels
from manipgraph import validate as V
from manipgraph.errors import ModelError
from manipgraph.objects.model import ObjectModel, as_points, raycasting_scene
from manipgraph.objects.symmetry import Symmetry

BAND = 0.02  # the band around the surface where the grid meets its error budget, metres
DEFAULT_RESOLUTION = 1e-3  # grid spacing: ≤ 0.5 mm interpolation error in the band (tests/core/test_objects.py)
MAX_GRID_NODES = 20_000_000
_UNITS = {"m": 1.0, "cm": 1e-2, "mm": 1e-3}
_PLAUSIBLE = (2e-3, 2.0)  # largest extent of a manipulated object, metres
_TYPICAL_EXTENT = 0.08  # metres: a hand-held object's largest extent, the size a units hint aims for
_SIGN_RAYS = 3  # rays in the majority vote of the inside test
_MIN_FILL = 1e-4  # volume / (largest extent)³ below which a closed mesh encloses nothing (a 1 mm plate of 5 cm: 0.02)
CACHE_ENV = "MANIPGRAPH_SDF_CACHE"
_CACHE_VERSION = 1  # bump when the grid construction changes: old cache files are then never read


def sdf_cache_dir() -> Path | None:
    """Where SDF grids are cached: ``$MANIPGRAPH_SDF_CACHE`` (``off`` disables), else ``~/.cache/manipgraph/sdf``."""
    value = os.environ.get(CACHE_ENV)
    if value is not None and value.strip().lower() in ("off", "0", "none", ""):
        return None
    return Path(value).expanduser() if value else Path.home() / ".cache" / "manipgraph" / "sdf"


class SdfGrid:
    """Signed distances on a regular grid, queried by trilinear interpolation.

    Node values are stored float32 (open3d's precision); the interpolation runs
    in float64, so the returned gradient matches finite differences of the
    returned value.
    """

    def __init__(self, origin: np.ndarray, spacing: float, values: np.ndarray):
        self.origin = np.asarray(origin, dtype=float)
        self.spacing = float(spacing)
        self.shape = np.array(np.shape(values))
        if self.shape.size != 3 or np.any(self.shape < 2):
            raise ModelError(f"SdfGrid needs a 3-D array with at least 2 nodes per axis, "
                             f"got shape {self.shape.tolist()}")
        self.values = np.ascontiguousarray(values, dtype=np.float32)

    @classmethod
    def build(cls, signed_distance: Callable[[np.ndarray], np.ndarray], bounds: np.ndarray, spacing: float) -> SdfGrid:
        """Grid over ``bounds`` padded by the band plus one cell; node values from ``signed_distance`` (N, 3) → (N,)."""
        lo = bounds[0] - BAND - spacing
        shape = np.ceil((bounds[1] + BAND + spacing - lo) / spacing).astype(int) + 1
        if np.prod(shape) > MAX_GRID_NODES:
            raise ModelError(f"SDF grid of {shape.tolist()} nodes at resolution {spacing} m exceeds {MAX_GRID_NODES}; "
                             f"pass a coarser resolution")
        axes = [lo[i] + spacing * np.arange(shape[i]) for i in range(3)]
        nodes = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        return cls(lo, spacing, signed_distance(nodes).reshape(shape))

    def evaluate(self, p: np.ndarray, gradient: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """Value (N,) and, if asked, gradient (N, 3) at (N, 3) points (:func:`manipgraph.kernels.grid_sdf`)."""
        d, g = np.empty(len(p)), np.empty((len(p), 3))
        kernels.grid_sdf(p, self.origin, self.spacing, self.values, d, g)
        return d, (g if gradient else None)


def exact_signed_distance(whole: o3d.t.geometry.RaycastingScene, bodies: list[o3d.t.geometry.RaycastingScene],
                          p: np.ndarray) -> np.ndarray:
    """open3d signed distance (negative inside) of the union of closed bodies, float32 (N,).

    ``whole`` holds every body, ``bodies`` one scene each.  Outside every body the
    value is the unsigned distance to the whole mesh; inside, the minimum of
    ``−distance`` to each containing body (the union's min of SDFs).  The inside
    test is ``compute_occupancy`` with a majority vote of ``_SIGN_RAYS`` rays — with
    one ray, rays through an edge or vertex flip the sign of grid nodes aligned
    with the mesh.
    """
    query = o3d.core.Tensor(np.asarray(p, dtype=np.float32))
    unsigned = whole.compute_distance(query).numpy()
    if len(bodies) == 1:
        inside = bodies[0].compute_occupancy(query, nsamples=_SIGN_RAYS).numpy() > 0.5
        return np.where(inside, -unsigned, unsigned)
    d = unsigned.copy()
    buried = np.zeros(len(d), dtype=bool)
    for scene in bodies:
        idx = np.flatnonzero(scene.compute_occupancy(query, nsamples=_SIGN_RAYS).numpy() > 0.5)
        depth = scene.compute_distance(o3d.core.Tensor(np.asarray(p, dtype=np.float32)[idx])).numpy()
        d[idx] = np.where(buried[idx], np.minimum(d[idx], -depth), -depth)
        buried[idx] = True
    return d


class MeshModel(ObjectModel):
    """An object given by a closed triangle mesh (metres, frame O); SDF from a lazily built grid."""

    _UNPICKLABLE = ObjectModel._UNPICKLABLE + ("_body_scenes",)

    def __init__(self, name: str, mesh: trimesh.Trimesh, symmetry: Symmetry | None = None,
                 resolution: float | None = None):
        if not mesh.is_watertight:
            raise ModelError(f"MeshModel {name!r} needs a watertight mesh; "
                             "load it with manipgraph.objects.from_mesh(..., repair=True)")
        with np.errstate(invalid="ignore", divide="ignore"):  # trimesh divides by the volume for the centre of mass
            volume = abs(float(mesh.volume))
        if volume < _MIN_FILL * float(np.max(mesh.extents)) ** 3:
            raise ModelError(f"mesh {name!r} is watertight but encloses a volume of {volume:.3g} m³ (≈ zero): a flat, "
                             "double-sided or self-cancelling surface has no inside, so its SDF sign is undefined; "
                             "give a solid (closed, single-sided) mesh")
        spacing = DEFAULT_RESOLUTION if resolution is None else float(resolution)
        if not (np.isfinite(spacing) and 0.0 < spacing <= BAND):
            raise ModelError(f"resolution must be a grid spacing in metres in (0, {BAND}], got {resolution!r}")
        super().__init__(name, symmetry)
        self._source_mesh = mesh
        self.resolution = spacing
        self._face_body = trimesh.graph.connected_component_labels(mesh.face_adjacency, node_count=len(mesh.faces))
        self.grid_build_seconds: float | None = None
        self.grid_source: str | None = None  # "built" or "cache" once the grid exists

    @classmethod
    def load(cls, source: str | Path | trimesh.Trimesh, *, units: str, name: str | None = None,
             repair: bool = False, symmetry: Symmetry | None = None, scale: float | ArrayLike = 1.0,
             resolution: float | None = None) -> MeshModel:
        if units not in _UNITS:
            raise ModelError(f"units must be one of {sorted(_UNITS)} (the unit of the mesh's coordinates), "
                             f"got {units!r}")
        factors = _scale_factors(scale)
        if isinstance(source, trimesh.Trimesh):
            raw, label, where = source, name or "mesh", "mesh"
        else:
            path = Path(source)
            if not path.is_file():
                raise ModelError(f"mesh file {str(path)!r} does not exist")
            label, where = name or path.stem, f"mesh file {str(path)!r}"
            try:
                raw = trimesh.load(path, force="mesh", process=False)
            except Exception as exc:  # trimesh's loaders raise whatever their parser hits (IndexError, ValueError, …)
                raise ModelError(f"{where} cannot be read as a mesh ({type(exc).__name__}: {exc}); check the file "
                                 "and its format (the extension picks the parser)") from None
        if not isinstance(raw, trimesh.Trimesh) or len(raw.faces) == 0:
            raise ModelError(f"{where} has no faces (an empty or unparsable file); check the file and its format")
        vertices = np.asarray(raw.vertices, dtype=float)
        bad = np.flatnonzero(~np.all(np.isfinite(vertices), axis=1))
        if bad.size:
            raise ModelError(f"{where}: {bad.size} vertex/vertices with NaN or "
                             f"inf coordinates (first {bad[:5].tolist()}); "
                             "fix them in the file — repair=True cannot, it would drop the faces around them")
        # Geometry only: rebuilding from vertices and faces welds vertices split by texture seams.
        mesh = trimesh.Trimesh(vertices * (_UNITS[units] * factors),
                               np.asarray(raw.faces), process=True)
        _check_extent(mesh, units, float(np.max(factors)), label)
        if not mesh.is_watertight:
            if not repair:
                open_edges = len(group_rows(mesh.edges_sorted, require_count=1))
                raise ModelError(f"mesh {label!r} is not watertight ({open_edges} open edges), "
                                 "so its inside is undefined; "
                                 f"pass repair=True (fill holes, cap open boundary loops, fix normals) or fix the file")
            mesh = _repair(mesh, label)
        with np.errstate(invalid="ignore", divide="ignore"):  # a zero-volume mesh (refused next) divides by 0
            trimesh.repair.fix_normals(mesh, multibody=True)  # orientation only: outward face normals per body
        return cls(label, mesh, symmetry=symmetry, resolution=resolution)

    @property
    def bounds(self) -> np.ndarray:
        return np.asarray(self.mesh.bounds, dtype=float)

    @property
    def n_bodies(self) -> int:
        return int(self._face_body.max()) + 1

    @cached_property
    def grid(self) -> SdfGrid:
        """The SDF grid: read from the disk cache when it holds this mesh at this resolution, else built
        (:meth:`build_grid`); kept for the lifetime of the model.  ``grid_source`` says which."""
        path = self.grid_cache_path
        if path is not None and path.is_file():
            try:
                with np.load(path) as data:
                    grid = SdfGrid(data["origin"], float(data["spacing"]), data["values"])
                self.grid_source = "cache"
                return grid
            except (OSError, ValueError, KeyError, ModelError):
                pass  # unreadable or stale: rebuilt and overwritten below
        return self.build_grid()

    @property
    def grid_cache_path(self) -> Path | None:
        """The cache file of this mesh's grid (None when the cache is off): the key hashes geometry and resolution."""
        directory = sdf_cache_dir()
        if directory is None:
            return None
        digest = hashlib.sha256()
        digest.update(f"v{_CACHE_VERSION} res={self.resolution!r} band={BAND!r}".encode())
        digest.update(np.ascontiguousarray(self.mesh.vertices, dtype=np.float64).tobytes())
        digest.update(np.ascontiguousarray(self.mesh.faces, dtype=np.int64).tobytes())
        return directory / f"{digest.hexdigest()[:32]}.npz"

    def build_grid(self) -> SdfGrid:
        """Build the grid from the exact SDF (timed in ``grid_build_seconds``), store it in the disk cache and
        on the model."""
        start = time.perf_counter()
        grid = SdfGrid.build(self.exact_sdf, self.bounds, self.resolution)
        self.grid_build_seconds = time.perf_counter() - start
        self.grid_source = "built"
        path = self.grid_cache_path
        if path is not None:
            _write_atomic(path, grid)
        self.__dict__["grid"] = grid
        return grid

    @cached_property
    def _body_scenes(self) -> list[o3d.t.geometry.RaycastingScene]:
        if self.n_bodies == 1:
            return [self._raycasting_scene]
        return [raycasting_scene(self.mesh.submesh([np.flatnonzero(self._face_body == k)], append=True))
                for k in range(self.n_bodies)]

    def exact_sdf(self, p_O: np.ndarray) -> np.ndarray:
        """Signed distance straight from open3d (union of bodies), without the grid (slow; a reference)."""
        return exact_signed_distance(self._raycasting_scene, self._body_scenes, as_points(p_O, "p_O")).astype(float)

    def _sdf(self, p_O, gradient):
        return self.grid.evaluate(p_O, gradient)

    def _sample_surface(self, n, rng):
        points, normals, total = [], [], 0
        while total < n:
            p, face = trimesh.sample.sample_surface(self.mesh, max(2 * (n - total), 64) if self.n_bodies > 1 else n,
                                                    seed=rng)
            keep = np.ones(len(p), dtype=bool)
            if self.n_bodies > 1:  # drop samples buried inside another body
                body = self._face_body[face]
                for k, scene in enumerate(self._body_scenes):
                    keep &= (body == k) | (exact_signed_distance(scene, [scene], p) >= -1e-6)
            points.append(np.asarray(p)[keep])
            normals.append(np.asarray(self.mesh.face_normals)[face[keep]])
            total += int(keep.sum())
        return np.concatenate(points)[:n], np.concatenate(normals)[:n]

    def _build_mesh(self):
        return self._source_mesh


def _repair(mesh: trimesh.Trimesh, name: str) -> trimesh.Trimesh:
    mesh = mesh.copy()
    trimesh.repair.fill_holes(mesh)
    mesh = _cap_boundary_loops(mesh)
    if not mesh.is_watertight:
        open_edges = len(group_rows(mesh.edges_sorted, require_count=1))
        raise ModelError(f"mesh {name!r} is still not watertight after repair ({open_edges} open edges: "
                         f"non-manifold or self-touching boundaries); fix the file in a mesh editor")
    return mesh


def _cap_boundary_loops(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Close every boundary loop with a triangle fan around its centroid, winding-consistent."""
    open_edges = mesh.edges[group_rows(mesh.edges_sorted, require_count=1)]  # directed as in their face
    if len(open_edges) == 0:
        return mesh
    loops = connected_components(open_edges, min_len=1)
    vertex_loop = np.full(len(mesh.vertices), -1)
    for k, loop in enumerate(loops):
        vertex_loop[loop] = k
    centroids = np.array([mesh.vertices[loop].mean(axis=0) for loop in loops])
    centre = len(mesh.vertices) + vertex_loop[open_edges[:, 0]]
    caps = np.stack([open_edges[:, 1], open_edges[:, 0], centre], axis=1)
    return trimesh.Trimesh(np.vstack([mesh.vertices, centroids]), np.vstack([mesh.faces, caps]), process=True)


def _scale_factors(scale: float | ArrayLike) -> np.ndarray:
    """(3,) per-axis factors from a scalar or a (3,) ``scale``; each must be finite and > 0 (no mirroring)."""
    shape = (3,) if np.ndim(scale) == 1 else None
    try:
        s = V.array(scale, "scale", shape, error=ModelError) if shape else V.number(scale, "scale", error=ModelError)
    except ModelError:
        raise ModelError(f"scale must be a number (a positive finite factor) or three of them (x, y, z), "
                         f"got {scale!r}") from None
    if np.any(np.asarray(s) <= 0.0):
        raise ModelError(f"scale must be a number (a positive finite factor) or three of them (x, y, z), "
                         f"got {scale!r}")
    return np.broadcast_to(np.asarray(s, dtype=float), (3,)).copy()


def _write_atomic(path: Path, grid: SdfGrid) -> None:
    """Write ``grid`` to ``path`` through a temporary file and a rename (never a half-written cache file);
    a cache directory that cannot be written is skipped — the grid is still used."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".npz.tmp")
        with os.fdopen(fd, "wb") as handle:
            np.savez(handle, origin=grid.origin, spacing=grid.spacing, values=grid.values)
        os.replace(tmp, path)
    except OSError:
        return


def _check_extent(mesh: trimesh.Trimesh, units: str, scale: float, name: str) -> None:
    largest = float(np.max(mesh.extents))
    lo, hi = _PLAUSIBLE
    if lo <= largest <= hi:
        return
    in_file_units = largest / (_UNITS[units] * scale)
    words = {"m": "metres", "cm": "centimetres", "mm": "millimetres"}
    # Of the units that make it plausible, the one that gives the most typical hand-held size (log distance)
    fits = sorted((u for u in ("mm", "cm", "m") if lo <= in_file_units * _UNITS[u] * scale <= hi and u != units),
                  key=lambda u: abs(np.log(in_file_units * _UNITS[u] * scale / _TYPICAL_EXTENT)))
    sized = {u: f"{in_file_units * _UNITS[u] * scale * 1e3:.3g} mm" for u in fits}
    hint = (f"it looks like {words[fits[0]]} ({sized[fits[0]]} across); pass units={fits[0]!r}"
            + "".join(f" (or units={u!r} if it is {sized[u]} across)" for u in fits[1:]) if fits
            else "check the file's units and pass units= and scale= accordingly")
    raise ModelError(f"mesh {name!r}: largest extent {largest:.4g} m after converting from units={units!r} "
                     f"(scale {scale:g}) is implausible for a manipulated object "
                     f"(expected {lo * 1e3:g} mm to {hi:g} m); "
                     f"{hint}")


def from_mesh(mesh: str | Path | trimesh.Trimesh, *, units: str, name: str | None = None, repair: bool = False,
              symmetry: Symmetry | None = None, scale: float | ArrayLike = 1.0,
              resolution: float | None = None) -> MeshModel:
    """An object model from a triangle mesh file or ``trimesh.Trimesh`` (:meth:`MeshModel.load`).

    ``units`` ('m', 'cm' or 'mm') is required: the coordinates are converted to
    metres and multiplied by ``scale`` (a factor or (sx, sy, sz)).  A mesh that is not watertight is refused
    unless ``repair=True``.  ``resolution`` is the SDF grid spacing in metres
    (default meets 0.5 mm error in the 2 cm band).
    """
    return MeshModel.load(mesh, units=units, name=name, repair=repair, symmetry=symmetry, scale=scale,
                          resolution=resolution)


def from_urdf(path: str | Path, *, geometry: str = "collision", name: str | None = None, repair: bool = False,
              symmetry: Symmetry | None = None, resolution: float | None = None) -> MeshModel:
    """An object model from a single-link URDF's ``<collision>`` (default) or ``<visual>`` mesh.

    URDF coordinates are metres by definition; each ``<mesh filename=… scale="sx sy sz">`` is scaled per
    axis and placed by its ``<origin xyz rpy>`` (fixed-axis roll–pitch–yaw), so the model's frame O is the
    link frame, as a simulator spawning the URDF places it.  Several meshes of the one link are merged.
    Mesh file names are resolved relative to the URDF (``package://`` names need a ROS package path:
    pass the mesh to :func:`from_mesh` instead).  Refused with a :class:`ModelError`: a missing or
    unparsable file, more than one link with geometry (an articulated object), no mesh geometry.
    """
    if geometry not in ("collision", "visual"):
        raise ModelError(f"geometry must be 'collision' or 'visual', got {geometry!r}")
    urdf = Path(path)
    if not urdf.is_file():
        raise ModelError(f"URDF file {str(urdf)!r} does not exist")
    try:
        root = ET.parse(urdf).getroot()
    except ET.ParseError as exc:
        raise ModelError(f"URDF {str(urdf)!r} is not valid XML: {exc}") from None
    links = [link for link in root.iter("link") if link.find(geometry) is not None]
    if len(links) != 1:
        raise ModelError(f"URDF {str(urdf)!r}: {len(links)} link(s) have <{geometry}> geometry; an object model "
                         "needs exactly one (a rigid object; for a robot use manipgraph.robots)")
    parts = []
    for element in links[0].findall(geometry):
        mesh_tag = element.find("geometry/mesh")
        if mesh_tag is None:
            continue
        parts.append(_urdf_mesh(urdf, element, mesh_tag))
    if not parts:
        raise ModelError(f"URDF {str(urdf)!r}: link {links[0].get('name')!r} has no <{geometry}><geometry><mesh>; "
                         "primitive shapes are built directly (manipgraph.objects.Box, Cylinder, Sphere)")
    merged = trimesh.util.concatenate(parts) if len(parts) > 1 else parts[0]
    return MeshModel.load(merged, units="m", name=name or links[0].get("name") or urdf.stem, repair=repair,
                          symmetry=symmetry, resolution=resolution)


def _urdf_mesh(urdf: Path, element: ET.Element, mesh_tag: ET.Element) -> trimesh.Trimesh:
    """One URDF mesh in the link frame: per-axis scale, then the element's origin."""
    filename = mesh_tag.get("filename", "")
    if filename.startswith("package://"):
        raise ModelError(f"URDF {str(urdf)!r}: mesh {filename!r} names a ROS package; resolve it and load the mesh "
                         "with manipgraph.objects.from_mesh")
    file = (urdf.parent / filename.removeprefix("file://")).resolve()
    if not file.is_file():
        raise ModelError(f"URDF {str(urdf)!r}: mesh file {filename!r} not found (looked at {str(file)!r})")
    scale = _floats(mesh_tag.get("scale", "1 1 1"), 3, "scale", urdf)
    origin = element.find("origin")
    xyz = _floats(origin.get("xyz", "0 0 0"), 3, "origin xyz", urdf) if origin is not None else np.zeros(3)
    rpy = _floats(origin.get("rpy", "0 0 0"), 3, "origin rpy", urdf) if origin is not None else np.zeros(3)
    _scale_factors(scale)  # refuses zero, negative (mirroring) or non-finite factors
    raw = trimesh.load(file, force="mesh", process=False)
    if not isinstance(raw, trimesh.Trimesh) or len(raw.faces) == 0:
        raise ModelError(f"URDF {str(urdf)!r}: mesh {filename!r} has no faces")
    R = gtsam.Rot3.Ypr(rpy[2], rpy[1], rpy[0]).matrix()  # URDF rpy: R = Rz(yaw) Ry(pitch) Rx(roll)
    vertices = (np.asarray(raw.vertices, dtype=float) * scale) @ R.T + xyz
    return trimesh.Trimesh(vertices, np.asarray(raw.faces), process=False)


def _floats(text: str, n: int, what: str, urdf: Path) -> np.ndarray:
    try:
        values = np.array([float(v) for v in text.split()])
    except ValueError:
        values = np.zeros(0)
    if values.shape != (n,) or not np.all(np.isfinite(values)):
        raise ModelError(f"URDF {str(urdf)!r}: {what} must be {n} finite numbers, got {text!r}")
    return values
