"""The ray caster's hits on the SDF's zero set (manipgraph.objects.model.first_hits through sim.raycast)."""

import gtsam
import numpy as np

from manipgraph.objects import Cylinder
from manipgraph.sim.raycast import Raycaster


def test_a_ray_starting_inside_the_true_surface_reads_zero_not_a_negative_range():
    """The Newton steps that move a mesh hit onto the SDF's zero set must not put it behind the ray's origin: a
    beam starting between a cylinder's tessellated mesh and its true surface (10 µm inside it, pointing at the
    axis) reads 0 — before, most such beams read −10 µm, which the ToF record then refused."""
    c = Cylinder(0.02, 0.05)
    ang = np.linspace(0.0, 2.0 * np.pi, 721)[:-1]
    r = 0.02 - 1e-5
    origins = np.column_stack([r * np.cos(ang), r * np.sin(ang), np.zeros_like(ang)])
    t, hit, _ = Raycaster(c).cast(gtsam.Pose3(), origins, -origins / r)
    assert hit.all() and np.all(t >= 0.0)
    assert np.all(t[t > 0] > 0.039)  # a ray the mesh lets through still finds the far wall
    outside = origins * (0.025 / r)
    t, hit, _ = Raycaster(c).cast(gtsam.Pose3(), outside, -outside / 0.025)
    assert hit.all() and np.allclose(t, 0.005, atol=1e-9)
