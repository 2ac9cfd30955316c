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

from benchmarks._timing import row
from manipgraph.objects import MeshModel, get, raycasting_scene

N_FAST = 1_000_000  # points for the grid and analytic SDFs
N_OPEN3D = 100_000
N_TRIMESH = 2_000
REPEATS = 3


def run(quick: bool = False) -> list[dict]:
    rows = []
    n_fast, n_open3d, n_trimesh = (10_000, 1_000, 100) if quick else (N_FAST, N_OPEN3D, N_TRIMESH)
    for name in ("mug", "tomato_soup_can"):
        model = get(name)
        kind = "grid" if isinstance(model, MeshModel) else "analytic"
        # Built here, never read from the disk cache (build_grid records grid_build_seconds), so that the
        # build is measured and the timed queries below measure lookups only.
        grid = model.build_grid() if kind == "grid" else None
        lo, hi = model.bounds
        p = np.random.default_rng(0).uniform(lo - 0.02, hi + 0.02, (n_fast, 3))
        rate = n_fast / _best_time(lambda model=model, p=p: model.sdf_and_gradient(p))
        scene = raycasting_scene(model.mesh)
        q = o3d.core.Tensor(p[:n_open3d].astype(np.float32))
        o3d_rate = n_open3d / _best_time(lambda scene=scene, q=q: scene.compute_signed_distance(q))
        start = time.perf_counter()
        trimesh.proximity.signed_distance(model.mesh, p[:n_trimesh])
        trimesh_rate = n_trimesh / (time.perf_counter() - start)
        label = f"sdf.{name} {kind} sdf+gradient"
        rows.append(row(label, rate, "points/s", "open3d RaycastingScene.compute_signed_distance", o3d_rate,
                        lower_is_better=False))
        rows.append(row(label, rate, "points/s", f"trimesh.proximity.signed_distance ({n_trimesh} pts)",
                        trimesh_rate, lower_is_better=False))
        if grid is not None:
            nodes = int(np.prod(grid.shape))
            rows.append(row(f"sdf.{name} grid build ({nodes} nodes, {model.resolution * 1e3:g} mm)",
                            model.grid_build_seconds, "s", "RaycastingScene query of as many points (extrapolated)",
                            nodes / o3d_rate, lower_is_better=True))
    return rows


def _best_time(fn) -> float:
    times = []
    for _ in range(REPEATS):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)
