"""SDF + gradient query throughput of object models against open3d and trimesh on the same points.

* grid SDF of a mesh model (``mug``: pybullet_data mesh, repaired, 1 mm grid) — trilinear
  value and gradient — against ``RaycastingScene.compute_signed_distance`` (value only)
  and ``trimesh.proximity.signed_distance`` (value only, fewer points: ~100× slower);
* analytic SDF of a primitive (``tomato_soup_can``) against the same two on its mesh;
* the grid build time, against a RaycastingScene query of as many points as the grid has
  nodes (extrapolated from the measured rate).
"""

from __future__ import annotations

import time

import numpy as np
import open3d as o3d
import trimesh

from manipgraph.objects import MeshModel, get, raycasting_scene

N_FAST = 1_000_000  # points for the grid and analytic SDFs
N_OPEN3D = 100_000
N_TRIMESH = 2_000
REPEATS = 3


def run() -> list[dict]:
    rows = []
    for name in ("mug", "tomato_soup_can"):
        model = get(name)
        kind = "grid" if isinstance(model, MeshModel) else "analytic"
        if kind == "grid":
            model.grid  # built once per model; timed on first use
        lo, hi = model.bounds
        p = np.random.default_rng(0).uniform(lo - 0.02, hi + 0.02, (N_FAST, 3))
        rate = N_FAST / _best_time(lambda: model.sdf_and_gradient(p))
        scene = raycasting_scene(model.mesh)
        q = o3d.core.Tensor(p[:N_OPEN3D].astype(np.float32))
        o3d_rate = N_OPEN3D / _best_time(lambda: scene.compute_signed_distance(q))
        start = time.perf_counter()
        trimesh.proximity.signed_distance(model.mesh, p[:N_TRIMESH])
        trimesh_rate = N_TRIMESH / (time.perf_counter() - start)
        label = f"sdf.{name} {kind} sdf+gradient"
        rows.append(_row(label, rate, "points/s", "open3d RaycastingScene.compute_signed_distance", o3d_rate))
        rows.append(_row(label, rate, "points/s", f"trimesh.proximity.signed_distance ({N_TRIMESH} pts)",
                         trimesh_rate))
        if kind == "grid":
            nodes = int(np.prod(model.grid.shape))
            extrapolated = nodes / o3d_rate
            rows.append({"name": f"sdf.{name} grid build ({nodes} nodes, {model.resolution * 1e3:g} mm)",
                         "value": model.grid_build_seconds, "unit": "s",
                         "baseline": "RaycastingScene query of as many points (extrapolated)",
                         "baseline_value": extrapolated, "ratio": extrapolated / model.grid_build_seconds})
    return rows


def _row(name: str, value: float, unit: str, baseline: str, baseline_value: float) -> dict:
    return {"name": name, "value": value, "unit": unit, "baseline": baseline, "baseline_value": baseline_value,
            "ratio": value / baseline_value}


def _best_time(fn) -> float:
    times = []
    for _ in range(REPEATS):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)
