"""Built-in objects of the source experiments, built lazily and cached per process.

=====================  ===========================================================
name                   geometry (frame O)
=====================  ===========================================================
``rubiks_cube``        57 mm cube, centred (the pre-touch Rubik's cube thesis)
``calibration_cube``   25 mm cube, centred (the RGB-D/proximity thesis)
``tomato_soup_can``    cylinder r 30 mm, h 100 mm, axis z, centred (the Tiago GelSight thesis)
``cup``                wall r 36–40 mm, h 100 mm, 6 mm floor, open top, C handle of three bars on +x
``test_tube``          r 8 mm: cylinder 90 mm long + hemispherical bottom (−z), solid, axis z
                       (in-hand RGB+GelSight paper, SilRef)
``vial``               cylinder r 11 mm, h 50 mm, solid, axis z (a SilRef transparent proxy)
``beaker``             wall r 28–30 mm, h 80 mm, 3 mm floor, open top, axis z (SilRef)
``glass``              handle-less cup: wall r 24–26 mm, h 90 mm, 5 mm floor, open top, axis z (SilRef)
``flask``              bottle: body r 30 mm × 70 mm, neck r 10 mm × 40 mm on top (overlapping 5 mm), axis z (SilRef)
``two_cubes_handle``   two 40 mm cubes at x = ±60 mm joined by a 15 × 15 mm square bar (the in-hand RGB+GelSight paper)
``crystal_tube``       r 7.5 mm: cylinder 100 mm + hemispherical bottom (−z), a rim r 9 mm × 3 mm at the top, axis z
``plastic_bolt``       M10 proxy: shank r 5 mm, z −25…25 mm, round head r 8.5 mm × 7 mm on top (z 24…31 mm), axis z
``bearing_shaft``      shaft r 6 mm, z −40…40 mm, with a journal r 4 mm × 12 mm at the bottom (z −51…−39 mm), axis z
``metal_fixture``      plate 60 × 30 × 6 mm (thickness along z), a 12 × 10 × 6 mm tab on its +x end at y 5…15 mm
``mug``                pybullet_data ``objects/mug.obj`` (metres), handle capped by repair
``duck``               pybullet_data ``duck.obj`` × 0.05 (≈ 83 × 77 × 58 mm)
``bunny``              pybullet_data ``bunny.obj`` × 0.1 (file ≈ 2 units tall → ≈ 0.20 m)
household objects      the pre-touch thesis's chapters 4–5 (``air_freshener`` … ``soda_bottle``): see
                       :mod:`manipgraph.objects.household` for their sizes
=====================  ===========================================================

The last four, with ``test_tube``, are the proxies of the in-hand RGB+GelSight
paper's Table 1 objects (translucent and crystal test tubes, plastic bolt,
stainless bearing shaft, nickel-plated fixture), which it shows but does not
measure: sizes of common lab ware and hardware that fit the 2F-85's pads, each
with one feature that tells its ends apart (hemispherical bottom, rim, head,
journal, tab), so that a flipped estimate is an error, as in the paper.

Seed 000 gives no dimensions for its 3D-printed two-cube object; the ones above
are chosen to fit the Robotiq 2F-85 (85 mm stroke) with the bar in the grasp.
Its symmetry group is the 8 rotations mapping a square bar with identical cubes
at both ends onto itself (90° turns about x, 180° turns about y and z), which is
exactly the "flipped estimate" ambiguity the seed reports.  The mug's visual
mesh is a closed body plus an open handle tube whose two ends stop inside the
body; ``repair=True`` caps those ends and the SDF treats body and handle as a
union (see :mod:`manipgraph.objects.mesh`).  The duck file is closed once its
texture seams are welded.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import cache
from pathlib import Path

import numpy as np

from manipgraph import se3
from manipgraph.errors import ModelError
from manipgraph.objects.household import BUILDERS as HOUSEHOLD
from manipgraph.objects.mesh import from_mesh
from manipgraph.objects.model import ObjectModel
from manipgraph.objects.primitives import Box, Cylinder, Sphere, Tube, Union
from manipgraph.objects.symmetry import Symmetry, axis_angle
from manipgraph.units import mm


def _at(x: float = 0.0, y: float = 0.0, z: float = 0.0):
    return se3.pose(t=[x, y, z])


def _cup() -> ObjectModel:
    wall = Tube(mm(36.0), mm(40.0), mm(100.0))
    floor = Cylinder(mm(37.0), mm(6.0))  # 1 mm into the wall: no coincident faces
    arm = Box(mm([24.0, 12.0, 8.0]))  # x 38–62 mm: starts inside the wall, ends inside the grip
    grip = Box(mm([8.0, 14.0, 68.0]))  # x 56–64 mm, slightly wider and taller than the arms
    return Union([(wall, _at()), (floor, _at(z=mm(-47.0))),
                  (arm, _at(x=mm(50.0), z=mm(28.0))), (arm, _at(x=mm(50.0), z=mm(-28.0))),
                  (grip, _at(x=mm(60.0)))], name="cup")


def _test_tube() -> ObjectModel:
    r, length = mm(8.0), mm(90.0)
    return Union([(Cylinder(r, length), _at()), (Sphere(r), _at(z=-length / 2.0))], name="test_tube",
                 symmetry=Symmetry.cylinder((0.0, 0.0, 1.0), flip=False))


def _open_vessel(name: str, r_in: float, r_out: float, height: float, floor: float) -> ObjectModel:
    """A wall ``Tube(r_in, r_out, height)`` closed at −z by a floor disc reaching 1 mm into the wall."""
    return Union([(Tube(r_in, r_out, height), _at()),
                  (Cylinder(r_in + mm(1.0), floor), _at(z=(floor - height) / 2.0))], name=name,
                 symmetry=Symmetry.cylinder((0.0, 0.0, 1.0), flip=False))


def _flask() -> ObjectModel:
    body, neck = Cylinder(mm(30.0), mm(70.0)), Cylinder(mm(10.0), mm(40.0))
    return Union([(body, _at(z=mm(-20.0))), (neck, _at(z=mm(30.0)))], name="flask",
                 symmetry=Symmetry.cylinder((0.0, 0.0, 1.0), flip=False))


def _two_cubes_handle() -> ObjectModel:
    cube, bar = Box(mm(40.0)), Box(mm([90.0, 15.0, 15.0]))  # bar reaches 5 mm into each cube
    symmetry = Symmetry.from_generators([axis_angle([1, 0, 0], np.pi / 2), axis_angle([0, 0, 1], np.pi)],
                                        description="square bar with identical ends (8 rotations)")
    return Union([(cube, _at(x=mm(-60.0))), (cube, _at(x=mm(60.0))), (bar, _at())], name="two_cubes_handle",
                 symmetry=symmetry)


def _crystal_tube() -> ObjectModel:
    r, length = mm(7.5), mm(100.0)
    return Union([(Cylinder(r, length), _at()), (Sphere(r), _at(z=-length / 2.0)),
                  (Cylinder(mm(9.0), mm(3.0)), _at(z=mm(48.5)))], name="crystal_tube",
                 symmetry=Symmetry.cylinder((0.0, 0.0, 1.0), flip=False))


def _plastic_bolt() -> ObjectModel:
    return Union([(Cylinder(mm(5.0), mm(50.0)), _at()), (Cylinder(mm(8.5), mm(7.0)), _at(z=mm(27.5)))],
                 name="plastic_bolt", symmetry=Symmetry.cylinder((0.0, 0.0, 1.0), flip=False))


def _bearing_shaft() -> ObjectModel:
    return Union([(Cylinder(mm(6.0), mm(80.0)), _at()), (Cylinder(mm(4.0), mm(12.0)), _at(z=mm(-45.0)))],
                 name="bearing_shaft", symmetry=Symmetry.cylinder((0.0, 0.0, 1.0), flip=False))


def _metal_fixture() -> ObjectModel:
    return Union([(Box(mm([60.0, 30.0, 6.0])), _at()), (Box(mm([12.0, 10.0, 6.0])), _at(x=mm(35.0), y=mm(10.0)))],
                 name="metal_fixture", symmetry=Symmetry.none())


def _pybullet_mesh(relative: str, name: str, scale: float, repair: bool) -> ObjectModel:
    import pybullet_data

    return from_mesh(Path(pybullet_data.getDataPath()) / relative, units="m", scale=scale,
                                 name=name, repair=repair)


_BUILDERS: dict[str, Callable[[], ObjectModel]] = {
    "rubiks_cube": lambda: Box(mm(57.0), name="rubiks_cube", symmetry=Symmetry.cube()),
    "calibration_cube": lambda: Box(mm(25.0), name="calibration_cube", symmetry=Symmetry.cube()),
    "tomato_soup_can": lambda: Cylinder(mm(30.0), mm(100.0), name="tomato_soup_can", symmetry=Symmetry.cylinder()),
    "cup": _cup,
    "test_tube": _test_tube,
    "vial": lambda: Cylinder(mm(11.0), mm(50.0), name="vial", symmetry=Symmetry.cylinder()),
    "beaker": lambda: _open_vessel("beaker", mm(28.0), mm(30.0), mm(80.0), mm(3.0)),
    "glass": lambda: _open_vessel("glass", mm(24.0), mm(26.0), mm(90.0), mm(5.0)),
    "flask": _flask,
    "two_cubes_handle": _two_cubes_handle,
    "crystal_tube": _crystal_tube,
    "plastic_bolt": _plastic_bolt,
    "bearing_shaft": _bearing_shaft,
    "metal_fixture": _metal_fixture,
    "mug": lambda: _pybullet_mesh("objects/mug.obj", "mug", 1.0, repair=True),
    "duck": lambda: _pybullet_mesh("duck.obj", "duck", 0.05, repair=False),
    "bunny": lambda: _pybullet_mesh("bunny.obj", "bunny", 0.1, repair=False),
    **HOUSEHOLD,
}


def names() -> list[str]:
    return list(_BUILDERS)


@cache
def get(name: str) -> ObjectModel:
    """The built-in object ``name`` (built on first request, then shared: grids and samples are cached on it)."""
    try:
        builder = _BUILDERS[name]
    except KeyError:
        raise ModelError(f"unknown object {name!r}; built-in objects are {', '.join(_BUILDERS)}") from None
    return builder()


def catalogue() -> list[tuple[str, np.ndarray, str]]:
    """(name, extent (3,) in metres, symmetry description) of every built-in object."""
    return [(name, get(name).extent, get(name).symmetry.description) for name in _BUILDERS]
