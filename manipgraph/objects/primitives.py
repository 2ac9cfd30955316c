"""Primitives with analytic signed distance and gradient, and unions of them.

All primitives are centred at the origin of O; cylinders, tubes and capsules
have their axis along z.  A single primitive's distance is exact everywhere and
its surface samples lie exactly on the surface.  A :class:`Union` takes the
minimum over its parts: the exact distance outside, a conservative
(smaller-magnitude) depth inside.  Its mesh is the concatenation of the parts'
closed meshes (no boolean engine), which is what rendering and ray casting need.
"""

from __future__ import annotations

from abc import abstractmethod
from collections.abc import Sequence

import gtsam
import numpy as np
import trimesh
from numpy.typing import ArrayLike

from manipgraph import kernels, se3
from manipgraph import validate as V
from manipgraph.errors import ModelError
from manipgraph.objects.model import ObjectModel
from manipgraph.objects.symmetry import Symmetry

_SECTIONS = 64  # tessellation of round meshes: chord error r·(1 − cos(π/64)) ≈ 1.2e-3·r
_HIDDEN_TOL = 1e-9  # a union sample deeper than this inside another part is not on the surface
#: A primitive dimension in metres: 0.1 mm (a thin wall) to 2 m.  57 µm is a 57 mm cube converted to metres twice.
DIMENSION = V.Quantity("a dimension of a manipulated object", "m", 2.0, V.MM_HINT, 1e-4,
                       "this looks like a value already in metres converted again with manipgraph.units.mm() — "
                       "pass metres, converted once")


class Primitive(ObjectModel):
    """An analytic shape: exact SDF and gradient, exact area-uniform surface samples."""

    @property
    @abstractmethod
    def area(self) -> float:
        """Surface area in m²."""


class Box(Primitive):
    """Axis-aligned box of edge lengths ``size`` (scalar for a cube, or (3,)), metres."""

    def __init__(self, size: float | ArrayLike, name: str = "box", symmetry: Symmetry | None = None):
        s = np.array(_dimensions(size=size) * 3 if np.ndim(size) == 0 else _dimensions(
            **dict(zip(("size[0]", "size[1]", "size[2]"), V.array(size, "size", (3,), error=ModelError)))))
        super().__init__(name, symmetry)
        self.size = s
        self._half = s / 2.0

    @property
    def bounds(self) -> np.ndarray:
        return np.stack([-self._half, self._half])

    @property
    def area(self) -> float:
        a, b, c = self.size
        return float(2.0 * (a * b + b * c + a * c))

    def _sdf(self, p_O, gradient):
        d, g = np.empty(len(p_O)), np.empty((len(p_O), 3))
        kernels.box_sdf(p_O, self._half, d, g)
        return d, (g if gradient else None)

    def _sample_surface(self, n, rng):
        face_area = np.array([self.size[1] * self.size[2], self.size[0] * self.size[2], self.size[0] * self.size[1]])
        counts = rng.multinomial(n, np.repeat(face_area, 2) / (2.0 * face_area.sum()))
        points, normals = [], []
        for k, m in enumerate(counts):
            axis, s = k // 2, (1.0 if k % 2 == 0 else -1.0)
            p = rng.uniform(-self._half, self._half, (m, 3))
            p[:, axis] = s * self._half[axis]
            nrm = np.zeros((m, 3))
            nrm[:, axis] = s
            points.append(p)
            normals.append(nrm)
        return _shuffled(rng, points, normals)

    def _build_mesh(self):
        return trimesh.creation.box(extents=self.size)


class Cylinder(Primitive):
    """Solid cylinder of ``radius`` and ``height`` (metres), axis z, centred."""

    def __init__(self, radius: float, height: float, name: str = "cylinder", symmetry: Symmetry | None = None):
        radius, height = _dimensions(radius=radius, height=height)
        super().__init__(name, symmetry)
        self.radius, self.height = float(radius), float(height)

    @property
    def bounds(self) -> np.ndarray:
        h = np.array([self.radius, self.radius, self.height / 2.0])
        return np.stack([-h, h])

    @property
    def area(self) -> float:
        return float(2.0 * np.pi * self.radius * (self.radius + self.height))

    def _sdf(self, p_O, gradient):
        d, g = np.empty(len(p_O)), np.empty((len(p_O), 3))
        kernels.cylinder_sdf(p_O, self.radius, self.height / 2.0, d, g)
        return d, (g if gradient else None)

    def _sample_surface(self, n, rng):
        r, hh = self.radius, self.height / 2.0
        n_side, n_top, n_bottom = rng.multinomial(n, np.array([2.0 * hh, r / 2.0, r / 2.0]) / (2.0 * hh + r))
        parts = [_lateral(rng, n_side, r, -hh, hh, outward=True),
                 _disc(rng, n_top, 0.0, r, hh, +1.0), _disc(rng, n_bottom, 0.0, r, -hh, -1.0)]
        return _shuffled(rng, *zip(*parts))

    def _build_mesh(self):
        return trimesh.creation.cylinder(radius=self.radius, height=self.height, sections=_SECTIONS)


class Tube(Primitive):
    """Hollow cylinder (open both ends): radii ``inner_radius`` < ``outer_radius``, ``height``; axis z, centred."""

    def __init__(self, inner_radius: float, outer_radius: float, height: float, name: str = "tube",
                 symmetry: Symmetry | None = None):
        inner_radius, outer_radius, height = _dimensions(inner_radius=inner_radius, outer_radius=outer_radius,
                                                         height=height)
        if inner_radius >= outer_radius:
            raise ModelError(f"Tube: inner_radius ({inner_radius}) must be smaller than outer_radius ({outer_radius})")
        super().__init__(name, symmetry)
        self.inner_radius, self.outer_radius, self.height = float(inner_radius), float(outer_radius), float(height)

    @property
    def bounds(self) -> np.ndarray:
        h = np.array([self.outer_radius, self.outer_radius, self.height / 2.0])
        return np.stack([-h, h])

    @property
    def area(self) -> float:
        ri, ro = self.inner_radius, self.outer_radius
        return float(2.0 * np.pi * ((ri + ro) * self.height + ro**2 - ri**2))

    def _sdf(self, p_O, gradient):
        ri, ro = self.inner_radius, self.outer_radius
        rho, radial = _radial(p_O)
        mid = (ri + ro) / 2.0
        q = np.stack([np.abs(rho - mid) - (ro - ri) / 2.0, np.abs(p_O[:, 2]) - self.height / 2.0], axis=1)
        d, g_q = _box_sdf(q)
        if not gradient:
            return d, None
        return d, _revolved_gradient(g_q * np.stack([_sign(rho - mid), np.ones_like(rho)], axis=1),
                                     radial, _sign(p_O[:, 2]))

    def _sample_surface(self, n, rng):
        ri, ro, hh = self.inner_radius, self.outer_radius, self.height / 2.0
        w = np.array([2.0 * ro * self.height, 2.0 * ri * self.height, ro**2 - ri**2, ro**2 - ri**2])
        n_out, n_in, n_top, n_bottom = rng.multinomial(n, w / w.sum())
        parts = [_lateral(rng, n_out, ro, -hh, hh, outward=True), _lateral(rng, n_in, ri, -hh, hh, outward=False),
                 _disc(rng, n_top, ri, ro, hh, +1.0), _disc(rng, n_bottom, ri, ro, -hh, -1.0)]
        return _shuffled(rng, *zip(*parts))

    def _build_mesh(self):
        return trimesh.creation.annulus(r_min=self.inner_radius, r_max=self.outer_radius, height=self.height,
                                        sections=_SECTIONS)


class Sphere(Primitive):
    """Sphere of ``radius`` (metres) centred at the origin."""

    def __init__(self, radius: float, name: str = "sphere", symmetry: Symmetry | None = None):
        (radius,) = _dimensions(radius=radius)
        super().__init__(name, symmetry)
        self.radius = float(radius)

    @property
    def bounds(self) -> np.ndarray:
        return np.stack([np.full(3, -self.radius), np.full(3, self.radius)])

    @property
    def area(self) -> float:
        return float(4.0 * np.pi * self.radius**2)

    def _sdf(self, p_O, gradient):
        norm, unit = _norm_unit(p_O)
        return norm - self.radius, (unit if gradient else None)

    def _sample_surface(self, n, rng):
        _, nrm = _norm_unit(rng.normal(size=(n, 3)))
        return self.radius * nrm, nrm

    def _build_mesh(self):
        return trimesh.creation.icosphere(subdivisions=4, radius=self.radius)


class Capsule(Primitive):
    """Capsule: the points within ``radius`` of the z segment of ``length`` (hemisphere centre to centre), centred.

    Its total height is ``length + 2·radius``.
    """

    def __init__(self, radius: float, length: float, name: str = "capsule", symmetry: Symmetry | None = None):
        radius, length = _dimensions(radius=radius, length=length)
        super().__init__(name, symmetry)
        self.radius, self.length = float(radius), float(length)

    @property
    def bounds(self) -> np.ndarray:
        h = np.array([self.radius, self.radius, self.length / 2.0 + self.radius])
        return np.stack([-h, h])

    @property
    def area(self) -> float:
        return float(2.0 * np.pi * self.radius * (self.length + 2.0 * self.radius))

    def _sdf(self, p_O, gradient):
        v = p_O.copy()
        v[:, 2] -= np.clip(p_O[:, 2], -self.length / 2.0, self.length / 2.0)
        norm, unit = _norm_unit(v)
        return norm - self.radius, (unit if gradient else None)

    def _sample_surface(self, n, rng):
        r, hl = self.radius, self.length / 2.0
        n_side, n_caps = rng.multinomial(n, np.array([self.length, 2.0 * r]) / (self.length + 2.0 * r))
        p_side, n_side_nrm = _lateral(rng, n_side, r, -hl, hl, outward=True)
        _, n_cap_nrm = _norm_unit(rng.normal(size=(n_caps, 3)))
        p_cap = r * n_cap_nrm
        p_cap[:, 2] += np.where(n_cap_nrm[:, 2] >= 0.0, hl, -hl)
        return _shuffled(rng, (p_side, p_cap), (n_side_nrm, n_cap_nrm))

    def _build_mesh(self):
        return trimesh.creation.capsule(height=self.length, radius=self.radius, count=[_SECTIONS, _SECTIONS // 2])


class Union(ObjectModel):
    """Union of primitives placed by ``O_T_part`` poses: SDF = min over the parts.

    ``parts`` is a sequence of ``(primitive, O_T_part)``; a nested :class:`Union` is
    flattened into its primitives.  Surface samples are area-uniform over the exposed
    surface (samples of one part lying inside another are rejected).
    """

    def __init__(self, parts: Sequence[tuple[ObjectModel, gtsam.Pose3]], name: str = "union",
                 symmetry: Symmetry | None = None):
        flat: list[tuple[Primitive, gtsam.Pose3]] = []
        for i, item in enumerate(parts):
            if not (isinstance(item, tuple) and len(item) == 2 and isinstance(item[1], gtsam.Pose3)):
                raise ModelError(f"Union parts[{i}] must be a (primitive, gtsam.Pose3 O_T_part) pair, got {item!r}")
            shape, O_T_part = item
            if isinstance(shape, Union):
                flat.extend((sub, O_T_part.compose(T)) for sub, T in shape.parts)
            elif isinstance(shape, Primitive):
                flat.append((shape, O_T_part))
            else:
                raise ModelError(f"Union parts[{i}] must be an analytic Primitive or Union, "
                                 f"got {type(shape).__name__}; "
                                 f"mesh models cannot be combined analytically")
        if not flat:
            raise ModelError("Union needs at least one part")
        super().__init__(name, symmetry)
        self.parts = flat

    @property
    def bounds(self) -> np.ndarray:
        corners = []
        for shape, T in self.parts:
            b = shape.bounds
            box = np.array([[b[i, 0], b[j, 1], b[k, 2]] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
            corners.append(se3.transform_points(T, box))
        c = np.concatenate(corners)
        return np.stack([c.min(axis=0), c.max(axis=0)])

    def _part_sdfs(self, p_O: np.ndarray, gradient: bool):
        ds, gs = [], []
        for shape, T in self.parts:
            d, g = shape._sdf(se3.inverse_transform_points(T, p_O), gradient)
            ds.append(d)
            gs.append(se3.rotate_vectors(T, g) if gradient else None)
        return np.stack(ds), gs

    def _sdf(self, p_O, gradient):
        D, gs = self._part_sdfs(p_O, gradient)
        k = np.argmin(D, axis=0)
        d = D[k, np.arange(len(k))]
        if not gradient:
            return d, None
        return d, np.stack(gs)[k, np.arange(len(k))]

    def _sample_surface(self, n, rng):
        areas = np.array([shape.area for shape, _ in self.parts])
        points, normals, total = [], [], 0
        while total < n:
            batch = max(2 * (n - total), 64)
            for i, m in enumerate(rng.multinomial(batch, areas / areas.sum())):
                shape, T = self.parts[i]
                p_part, n_part = shape._sample_surface(int(m), rng)
                p_O, n_O = se3.transform_points(T, p_part), se3.rotate_vectors(T, n_part)
                D, _ = self._part_sdfs(p_O, gradient=False)
                D[i] = np.inf
                exposed = D.min(axis=0) >= -_HIDDEN_TOL
                points.append(p_O[exposed])
                normals.append(n_O[exposed])
            kept = sum(len(p) for p in points)
            if kept == total:
                raise ModelError(f"Union {self.name!r}: no exposed surface found; every part lies inside another")
            total = kept
        p, nrm = _shuffled(rng, points, normals)
        return p[:n], nrm[:n]

    def _build_mesh(self):
        meshes = []
        for shape, T in self.parts:
            m = shape.mesh.copy()
            m.apply_transform(np.asarray(T.matrix()))
            meshes.append(m)
        return trimesh.util.concatenate(meshes)


# ------------------------------------------------------------------ helpers
def _box_sdf(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """SDF of an origin-centred box in folded coordinates ``q = |x| − half`` (N, k) and ∂d/∂q (N, k)."""
    q_pos = np.maximum(q, 0.0)
    outside = np.sqrt(np.einsum("ij,ij->i", q_pos, q_pos))
    k = np.argmax(q, axis=1)[:, None]
    d = outside + np.minimum(np.take_along_axis(q, k, axis=1)[:, 0], 0.0)
    g_inside = np.zeros_like(q)
    np.put_along_axis(g_inside, k, 1.0, axis=1)
    g = np.where((outside > 0.0)[:, None], q_pos / np.maximum(outside, 1e-300)[:, None], g_inside)
    return d, g


def _revolved_gradient(g_q: np.ndarray, radial: np.ndarray, sign_z: np.ndarray) -> np.ndarray:
    """Chain ∂d/∂(ρ, |z|) of a revolved profile to ∂d/∂p."""
    g = g_q[:, :1] * radial
    g[:, 2] = g_q[:, 1] * sign_z
    return g


def _radial(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance from the z axis and the unit radial direction (N, 3), (1, 0, 0) on the axis."""
    rho = np.hypot(p[:, 0], p[:, 1])
    on_axis = rho < 1e-15
    inv = 1.0 / np.where(on_axis, 1.0, rho)
    radial = np.zeros_like(p)
    radial[:, 0] = np.where(on_axis, 1.0, p[:, 0] * inv)
    radial[:, 1] = np.where(on_axis, 0.0, p[:, 1] * inv)
    return rho, radial


def _norm_unit(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Row norms and unit rows, (1, 0, 0) for a zero row."""
    norm = np.sqrt(np.einsum("ij,ij->i", v, v))
    zero = (norm < 1e-15)[:, None]
    unit = np.where(zero, np.array([1.0, 0.0, 0.0]), v / np.where(zero, 1.0, norm[:, None]))
    return norm, unit


def _sign(x: np.ndarray) -> np.ndarray:
    return np.where(x >= 0.0, 1.0, -1.0)


def _lateral(rng, m: int, radius: float, z0: float, z1: float, outward: bool):
    th = rng.uniform(0.0, 2.0 * np.pi, m)
    radial = np.stack([np.cos(th), np.sin(th), np.zeros(m)], axis=1)
    p = radius * radial
    p[:, 2] = rng.uniform(z0, z1, m)
    return p, (radial if outward else -radial)


def _disc(rng, m: int, r_in: float, r_out: float, z: float, normal_z: float):
    rho = np.sqrt(rng.uniform(r_in**2, r_out**2, m))
    th = rng.uniform(0.0, 2.0 * np.pi, m)
    p = np.stack([rho * np.cos(th), rho * np.sin(th), np.full(m, z)], axis=1)
    nrm = np.zeros((m, 3))
    nrm[:, 2] = normal_z
    return p, nrm


def _shuffled(rng, points, normals):
    p, nrm = np.concatenate(points), np.concatenate(normals)
    order = rng.permutation(len(p))
    return p[order], nrm[order]


def _dimensions(**named) -> list[float]:
    """The named dimensions as floats: real, finite, > 0 and plausible for a manipulated object
    (:data:`DIMENSION`), else a :class:`ModelError` naming the dimension and the unit mistake."""
    return [V.number(value, name, error=ModelError, positive=True, quantity=DIMENSION) for name, value in named.items()]
