"""Surface factors: a 1,000-point tactile patch linearized as one vectorised factor vs one CustomFactor per
point on the same points; the SDF query's share of that time; a 50-beam proximity reading vs one factor per beam.

The target for the patch is ≤ 150 µs per linearize; the row "SDF query" shows how much of it the object
model's own ``sdf_and_gradient`` takes for the same points (the factor cannot be faster than its query).
"""

from __future__ import annotations

import gtsam
import numpy as np
from gtsam.symbol_shorthand import G, X

import manipgraph as mg
from benchmarks._timing import median_time, row
from manipgraph import se3
from manipgraph.chain import SensorChain, SensorPoints
from manipgraph.factors.proximity import proximity_range
from manipgraph.factors.tactile_contact import tactile_contact
from manipgraph.factors.tactile_patch import tactile_patch
from manipgraph.records import ContactPoints, ProximityBeams, TactilePatch

N_POINTS, N_BEAMS, FREE_SAMPLES = 1000, 50, 4
REPEATS, LOOP_REPEATS = 31, 5


def run(quick: bool = False) -> list[dict]:
    repeats, loop_repeats = (2, 1) if quick else (REPEATS, LOOP_REPEATS)
    cube = mg.objects.get("rubiks_cube")
    rng = np.random.default_rng(0)
    W_T_G, W_T_O = se3.expmap([0.2, -0.1, 0.4, 0.3, 0.1, 0.5]), se3.expmap([0.1, 0.3, -0.2, 0.32, 0.12, 0.45])
    G_T_S = se3.expmap([0.0, 0.1, 0.0, 0.0, 0.0, 0.05])
    S_T_O = G_T_S.inverse().compose(W_T_G.inverse()).compose(W_T_O)
    values = gtsam.Values()
    values.insert(G(0), W_T_G)
    values.insert(X(0), W_T_O.compose(se3.expmap([0.01, -0.02, 0.01, 0.001, 0.0, -0.001])))  # off the truth
    rows = []

    p_O, _ = cube.surface_samples(N_POINTS, 1)
    p_S = se3.transform_points(S_T_O, p_O + rng.normal(0, 2e-4, p_O.shape))
    patch = tactile_patch(G(0), X(0), TactilePatch(p_S=p_S, sigma=2e-4), cube, mount=G_T_S).factor
    per_point = gtsam.NonlinearFactorGraph()
    for p in p_S:
        per_point.add(tactile_contact(G(0), X(0), ContactPoints(p_S=p[None], sigma=2e-4), cube, mount=G_T_S).factor)
    t_patch = median_time(lambda: patch.linearize(values), repeats, inner=50)
    t_loop = median_time(lambda: per_point.linearize(values), loop_repeats)
    rows.append(row(f"tactile patch linearize, {N_POINTS} points (Huber IRLS)", t_patch * 1e6, "µs",
                    f"{N_POINTS} one-point CustomFactors, graph linearize", t_loop * 1e6, lower_is_better=True))

    chain = SensorChain("bench", G(0), X(0), G_T_S)
    q_O = SensorPoints(p_S).in_object(chain.frames(values))
    t_sdf = median_time(lambda: cube.sdf_and_gradient(q_O), repeats, inner=50)
    rows.append(row(f"SDF query (sdf_and_gradient) of the same {N_POINTS} points", t_sdf * 1e6, "µs",
                    "tactile patch linearize (above)", t_patch * 1e6, lower_is_better=True))

    beams = _beams(cube, S_T_O, rng)
    prox = proximity_range(G(0), X(0), beams, cube, mount=G_T_S, free_samples=FREE_SAMPLES).factor
    per_beam = gtsam.NonlinearFactorGraph()
    for i in range(N_BEAMS):
        one = ProximityBeams(origin_S=beams.origin_S[i:i + 1], direction_S=beams.direction_S[i:i + 1],
                             range=beams.range[i:i + 1], returned=beams.returned[i:i + 1], sigma=beams.sigma,
                             max_range=beams.max_range)
        per_beam.add(proximity_range(G(0), X(0), one, cube, mount=G_T_S, free_samples=FREE_SAMPLES).factor)
    t_prox = median_time(lambda: prox.linearize(values), repeats, inner=50)
    t_beams = median_time(lambda: per_beam.linearize(values), repeats, inner=5)
    rows.append(row(f"proximity linearize, {N_BEAMS} beams × (hit + {FREE_SAMPLES} free-space samples)",
                    t_prox * 1e6, "µs", f"{N_BEAMS} one-beam factors, graph linearize", t_beams * 1e6,
                    lower_is_better=True))
    return rows


def _beams(model, S_T_O: gtsam.Pose3, rng) -> ProximityBeams:
    """``N_BEAMS`` beams from 3–8 cm onto the cube, one in five passing beside it (no return)."""
    p, nrm = model.surface_samples(N_BEAMS, 2)
    r = rng.uniform(0.03, 0.08, N_BEAMS)
    origin, d = p + r[:, None] * nrm, -nrm
    returned = np.arange(N_BEAMS) % 5 != 0
    origin[~returned] += 0.1 * nrm[~returned]  # shifted off the object along its normal ...
    d[~returned] = np.cross(nrm[~returned], [0.0, 0.0, 1.0]) + np.cross(nrm[~returned], [1.0, 0.0, 0.0])
    d[~returned] /= np.linalg.norm(d[~returned], axis=1, keepdims=True)  # ... and looking sideways
    return ProximityBeams(origin_S=se3.transform_points(S_T_O, origin), direction_S=se3.rotate_vectors(S_T_O, d),
                          range=np.where(returned, r, 0.15), returned=returned, sigma=1e-3, max_range=0.15)
