"""Pre-touch scans over a table: rotated-rectangle regions, their perimeter paths and the ToF readings along them.

The pre-touch Rubik's cube thesis (§5.1) specifies a scan region as a rotated
rectangle ``[x, y, w, h, θ]`` in the image plane — centre in pixels, width and
height in pixels, rotation θ about the centre — and scans along its perimeter
with the beam normal to the supporting table (§5.4).  Here the image is a
top-down orthographic height image of the table (:class:`TopImage`, built
from the head camera's cloud), so a rectangle maps to the table plane by the
image's pixel pitch alone and its perimeter is the path the fingertip sensor
follows at a fixed height above the table.

Frames.  W is the table frame: the table is the plane z = 0, +z up.  Every
scan is expressed in W (the scanning arm's kinematics are taken as exact, as
the thesis argues for its ToF data); a beam points along −z.

A scan returns two :class:`~manipgraph.records.ProximityBeams` records: the
beams that hit the object (and those the ToF sensor sees nothing on), and the
beams that reach the table — those carry free space down to the table (minus
``table_margin``), the strongest evidence of where the object is *not*.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
from numpy.typing import ArrayLike

from manipgraph.errors import MeasurementError
from manipgraph.records import ProximityBeams
from manipgraph.sim.raycast import Raycaster
from manipgraph.sim.tof import TofSensor

DOWN = np.array([0.0, 0.0, -1.0])


@dataclass(frozen=True)
class TopImage:
    """Top-down height image of the table: pixel (row v, column u) spans x0 + [u, u+1)·pitch, y0 + [v, v+1)·pitch.

    ``height`` (H, W) is the largest z (metres above the table) of the cloud points
    falling in each pixel, 0 where there are none.
    """

    height: np.ndarray
    origin: tuple[float, float]
    pitch: float

    @classmethod
    def from_points(cls, p_W: ArrayLike, origin: tuple[float, float], pitch: float, shape: tuple[int, int]
                    ) -> TopImage:
        """Bin the points ``p_W`` (N, 3) into an image of ``shape`` (H, W) with pixel size ``pitch`` (metres)."""
        p = np.asarray(p_W, dtype=float).reshape(-1, 3)
        if not (np.isfinite(pitch) and pitch > 0):
            raise MeasurementError(f"pitch must be a positive pixel size in metres, got {pitch!r}")
        H, W = int(shape[0]), int(shape[1])
        height = np.zeros((H, W))
        uv = np.floor((p[:, :2] - np.asarray(origin, dtype=float)) / pitch).astype(int)
        inside = (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
        np.maximum.at(height, (uv[inside, 1], uv[inside, 0]), np.maximum(p[inside, 2], 0.0))
        return cls(height, (float(origin[0]), float(origin[1])), float(pitch))

    @property
    def shape(self) -> tuple[int, int]:
        return self.height.shape

    def to_table(self, uv: ArrayLike) -> np.ndarray:
        """Image points (..., 2) as (column u, row v) in pixels → table points (..., 2) in metres."""
        return np.asarray(self.origin) + np.asarray(uv, dtype=float) * self.pitch

    def to_pixels(self, xy: ArrayLike) -> np.ndarray:
        """Table points (..., 2) in metres → image points (..., 2) (u, v) in pixels."""
        return (np.asarray(xy, dtype=float) - np.asarray(self.origin)) / self.pitch

    def object_mask(self, min_height: float) -> np.ndarray:
        """Pixels whose height exceeds ``min_height`` (the object, with the table segmented away)."""
        return self.height > min_height

    def bounding_rectangle(self, min_height: float) -> np.ndarray:
        """``[u0, v0, u1, v1]`` (pixels) of the axis-aligned rectangle bounding the object's pixels."""
        v, u = np.nonzero(self.object_mask(min_height))
        if u.size == 0:
            raise MeasurementError(f"the height image shows no object (no pixel above {min_height} m)")
        return np.array([u.min(), v.min(), u.max() + 1.0, v.max() + 1.0])

    def sample(self, uv: ArrayLike) -> np.ndarray:
        """Heights at image points (N, 2) (nearest pixel; 0 outside the image)."""
        q = np.floor(np.asarray(uv, dtype=float)).astype(int)
        H, W = self.shape
        inside = (q[:, 0] >= 0) & (q[:, 0] < W) & (q[:, 1] >= 0) & (q[:, 1] < H)
        out = np.zeros(len(q))
        out[inside] = self.height[q[inside, 1], q[inside, 0]]
        return out


@dataclass(frozen=True)
class Rectangle:
    """A rotated rectangle ``[x, y, w, h, θ]`` in an image: centre (column x, row y), sides w, h (pixels), θ (rad)."""

    x: float
    y: float
    w: float
    h: float
    theta: float

    def __post_init__(self):
        values = np.array([self.x, self.y, self.w, self.h, self.theta], dtype=float)
        if not np.all(np.isfinite(values)):
            raise MeasurementError(f"rectangle [x, y, w, h, θ] must be finite, got {values.tolist()}")
        if self.w <= 0 or self.h <= 0:
            raise MeasurementError(f"rectangle has zero area: w = {self.w}, h = {self.h} pixels (both must be > 0)")

    @property
    def area(self) -> float:
        return float(self.w * self.h)

    def as_list(self) -> list[float]:
        return [float(self.x), float(self.y), float(self.w), float(self.h), float(self.theta)]

    def corners(self) -> np.ndarray:
        """(4, 2) corners (u, v), counter-clockwise in (u, v)."""
        c, s = np.cos(self.theta), np.sin(self.theta)
        half = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * [self.w / 2.0, self.h / 2.0]
        return np.array([self.x, self.y]) + half @ np.array([[c, s], [-s, c]])

    def perimeter(self, spacing: float) -> np.ndarray:
        """Points (N, 2) every ``spacing`` pixels along the perimeter, starting at the first corner."""
        if not (np.isfinite(spacing) and spacing > 0):
            raise MeasurementError(f"spacing must be a positive number of pixels, got {spacing!r}")
        c = self.corners()
        edges = np.roll(c, -1, axis=0) - c
        lengths = np.linalg.norm(edges, axis=1)
        s = np.arange(0.0, lengths.sum(), spacing)
        k = np.minimum(np.searchsorted(np.cumsum(lengths), s, side="right"), 3)
        start = np.concatenate([[0.0], np.cumsum(lengths)[:-1]])
        return c[k] + ((s - start[k]) / lengths[k])[:, None] * edges[k]

    def distance_to_perimeter(self, uv: ArrayLike) -> np.ndarray:
        """Distance (pixels) of image points (N, 2) to the nearest perimeter edge."""
        p = np.asarray(uv, dtype=float).reshape(-1, 2)
        c = self.corners()
        d = np.full(len(p), np.inf)
        for a, b in zip(c, np.roll(c, -1, axis=0)):
            ab = b - a
            t = np.clip((p - a) @ ab / (ab @ ab), 0.0, 1.0)
            d = np.minimum(d, np.linalg.norm(p - (a + t[:, None] * ab), axis=1))
        return d

    def check_inside(self, shape: tuple[int, int]) -> None:
        """A :class:`MeasurementError` when a corner lies outside an image of ``shape`` (H, W)."""
        H, W = shape
        c = self.corners()
        out = (c[:, 0] < 0) | (c[:, 0] > W) | (c[:, 1] < 0) | (c[:, 1] > H)
        if out.any():
            raise MeasurementError(f"rectangle {np.round(self.as_list(), 2).tolist()} leaves the {W}×{H} image: "
                                   f"corner {np.round(c[np.argmax(out)], 1).tolist()} (u, v) is outside")


def polygon_area(poly: np.ndarray) -> float:
    """Shoelace area of a simple polygon (N, 2)."""
    if len(poly) < 3:
        return 0.0
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * abs(float(x @ np.roll(y, -1) - y @ np.roll(x, -1)))


def clip_convex(subject: np.ndarray, clip: np.ndarray) -> np.ndarray:
    """Sutherland–Hodgman: the part of polygon ``subject`` inside convex polygon ``clip`` (counter-clockwise)."""
    out = subject
    for a, b in zip(clip, np.roll(clip, -1, axis=0)):
        if len(out) == 0:
            break
        edge = b - a
        side = edge[0] * (out[:, 1] - a[1]) - edge[1] * (out[:, 0] - a[0])  # ≥ 0: inside (left of the edge)
        nxt, side_n = np.roll(out, -1, axis=0), np.roll(side, -1)
        kept = []
        for p, q, sp, sq in zip(out, nxt, side, side_n):
            if sp >= 0:
                kept.append(p)
            if (sp >= 0) != (sq >= 0):
                kept.append(p + (q - p) * (sp / (sp - sq)))
        out = np.array(kept).reshape(-1, 2)
    return out


def iou(a: Rectangle, box: np.ndarray) -> float:
    """Intersection over union of rectangle ``a`` with the axis-aligned ``box`` ``[u0, v0, u1, v1]``."""
    u0, v0, u1, v1 = box
    square = np.array([[u0, v0], [u1, v0], [u1, v1], [u0, v1]], dtype=float)
    inter = polygon_area(clip_convex(a.corners(), square))
    return inter / (a.area + (u1 - u0) * (v1 - v0) - inter)


def random_rectangles(rng: np.random.Generator, box: np.ndarray, n: int, shape: tuple[int, int], *,
                      min_iou: float = 0.15, area_fraction: tuple[float, float] = (0.1, 0.5),
                      max_aspect: float = 4.0, max_draws: int = 200) -> list[Rectangle]:
    """``n`` random rectangles under Algorithm 1's constraints (pre-touch thesis §5.3.2).

    Each has IoU ≥ ``min_iou`` with the object's bounding ``box`` and an area of
    ``area_fraction`` of it; centre uniform over the box, aspect log-uniform in
    [1/max_aspect, max_aspect], θ uniform in [0, π), every corner inside the image.
    """
    u0, v0, u1, v1 = box
    box_area = (u1 - u0) * (v1 - v0)
    out: list[Rectangle] = []
    for _ in range(n * max_draws):
        if len(out) == n:
            break
        area = rng.uniform(*area_fraction) * box_area
        aspect = np.exp(rng.uniform(-np.log(max_aspect), np.log(max_aspect)))
        w, h = np.sqrt(area * aspect), np.sqrt(area / aspect)
        r = Rectangle(rng.uniform(u0, u1), rng.uniform(v0, v1), w, h, rng.uniform(0.0, np.pi))
        c = r.corners()
        if c[:, 0].min() < 0 or c[:, 1].min() < 0 or c[:, 0].max() > shape[1] or c[:, 1].max() > shape[0]:
            continue
        if iou(r, box) >= min_iou:
            out.append(r)
    if len(out) < n:
        raise MeasurementError(f"only {len(out)} of {n} random rectangles met IoU ≥ {min_iou} and area "
                               f"{area_fraction} of the bounding box inside the image; enlarge the image")
    return out


@dataclass(frozen=True)
class Scan:
    """One pre-touch scan in the table frame W: the sample positions and what the ToF sensor read there.

    ``beams`` holds every sample (object returns, and no-return where the sensor
    saw nothing within its range); ``table`` the beams that reached the table
    (no object within ``max_range`` = the table distance less a margin), or None.
    ``points_W`` are the object hit points (the scan's point cloud).
    """

    xy: np.ndarray
    height: float
    beams: ProximityBeams
    table: ProximityBeams | None
    points_W: np.ndarray


def scan_path(raycaster: Raycaster, W_T_O: gtsam.Pose3, xy: ArrayLike, height: float, tof: TofSensor,
              rng: np.random.Generator | None, *, table_margin: float = 0.005) -> Scan:
    """ToF readings with the beam pointing down (−z) from points ``xy`` (N, 2) at ``height`` above the table.

    ``rng`` None gives the expected (noise-free) readings — the scan a planner
    predicts from an estimate.  An empty path or one whose beams all miss the
    object is a :class:`MeasurementError`: such a scan cannot register anything.
    """
    xy = _path(xy, height)
    origins = np.column_stack([xy, np.full(len(xy), height)])
    if rng is None:
        return expected_scans(raycaster, W_T_O, [xy], height, tof, table_margin=table_margin, strict=True)[0]
    beams = tof.simulate(raycaster, W_T_O, origins, np.broadcast_to(DOWN, origins.shape).copy(), rng)
    return _assemble(xy, height, beams, table_margin)


def expected_scans(raycaster: Raycaster, W_T_O: gtsam.Pose3, paths: list[np.ndarray], height: float,
                   tof: TofSensor, *, table_margin: float = 0.005, strict: bool = False) -> list[Scan | None]:
    """The expected (noise-free) scans along several paths (each (N_i, 2)) at once: one ray cast for all.

    What a planner predicts from an estimate, for many candidate paths.  A path whose
    beams all miss the object gives None (``strict``: a :class:`MeasurementError`, as
    :func:`scan_path`).
    """
    paths = [_path(xy, height) for xy in paths]
    xy_all = np.concatenate(paths)
    origins = np.column_stack([xy_all, np.full(len(xy_all), height)])
    directions = np.broadcast_to(DOWN, origins.shape).copy()
    max_range = float(tof.detection_range["white"])
    t, hit, _ = raycaster.cast(W_T_O, origins, directions)
    returned = hit & (t <= max_range)
    out: list[Scan | None] = []
    start = 0
    for xy in paths:
        sl = slice(start, start + len(xy))
        start += len(xy)
        if not returned[sl].any() and not strict:
            out.append(None)
            continue
        beams = ProximityBeams(origin_S=origins[sl], direction_S=directions[sl],
                               range=np.where(returned[sl], t[sl], max_range), sigma=tof.sigma, max_range=max_range,
                               returned=returned[sl])
        out.append(_assemble(xy, height, beams, table_margin))
    return out


def _path(xy: ArrayLike, height: float) -> np.ndarray:
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    if len(xy) == 0:
        raise MeasurementError("scan path is empty (no sample positions)")
    if not (np.isfinite(height) and 0.0 < height):
        raise MeasurementError(f"scan height must be a positive distance above the table in metres, got {height!r}")
    return xy


def _assemble(xy: np.ndarray, height: float, beams: ProximityBeams, table_margin: float) -> Scan:
    """The scan of readings ``beams``: its table returns (free space down to the table) and hit points."""
    if not beams.returned.any():
        raise MeasurementError(f"all {len(xy)} beams of the scan missed the object: the path does not cross it "
                               "(check the rectangle against the object's bounding rectangle)")
    origins, directions = beams.origin_S, beams.direction_S
    misses = ~beams.returned
    reach = min(height - table_margin, beams.max_range)
    table = None
    if misses.any() and reach > 0:
        table = ProximityBeams(origin_S=origins[misses], direction_S=directions[misses],
                               range=np.full(int(misses.sum()), reach), sigma=beams.sigma, max_range=reach,
                               returned=np.zeros(int(misses.sum()), bool))
    points = origins[beams.returned] + beams.range[beams.returned, None] * DOWN
    return Scan(xy, float(height), beams, table, points)


def perimeter_scan(raycaster: Raycaster, W_T_O: gtsam.Pose3, image: TopImage, rect: Rectangle, height: float,
                   tof: TofSensor, rng: np.random.Generator | None, *, spacing: float) -> Scan:
    """The scan along ``rect``'s perimeter every ``spacing`` metres (§5.4); the rectangle must lie in the image."""
    rect.check_inside(image.shape)
    return scan_path(raycaster, W_T_O, image.to_table(rect.perimeter(spacing / image.pitch)), height, tof, rng)
