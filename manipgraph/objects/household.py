"""Household objects of the pre-touch Rubik's cube thesis's chapters 4–5, as unions of analytic primitives.

The thesis scanned real objects (Kinect Fusion reference models); it gives no
dimensions.  These stand-ins have everyday sizes, rest on the table with their
frame O's z axis up, and each carries an asymmetric detail (a nozzle, a hand,
a fruit) where the real object has one, so that a full scan fixes the pose.
Sizes in millimetres; "overall" is x × y × z of the resting object (frame O is
centred on its bounding box):

==================  ====================================================================  ===============
name                geometry                                                              overall (mm)
==================  ====================================================================  ===============
**Table 5.1**       (test objects)
``air_freshener``   spray can: cylinder r 33, h 150 + cap r 27, h 36 + nozzle 12 × 14 × 10   66 × 66 × 183
``clock``           lying on its back: rim tube r 100–110, h 46 + face disc r 101 + 2 hands  220 × 220 × 46
``cleanser``        bottle 95 × 60 × 190 + cap r 16, h 34 off-centre + spout 34 × 12 × 12    114 × 60 × 222
``controller``      body 100 × 55 × 28 + two slanted grips (capsules r 22) + two sticks r 8  194 × 91 × 46
``fruit_bowl``      bowl r 105–112, h 70, 8 mm floor, two fruits (spheres r 35, r 30) in it  224 × 224 × 78
``gripper``         lying parallel gripper: palm 60 × 90 × 45 + two fingers 70 × 14 × 20     128 × 90 × 45
``toy``             block figure: body 50 × 40 × 60, head sphere r 22, arms (capsules r 9)  104 × 44 × 100
``wallet``          folded wallet 110 × 90 × 18 + flap 110 × 45 × 4 + strap 20 × 30 × 3     110 × 90 × 21
**Chapter 4**       (Table 4.1)
``metal_bowl``      bowl r 85–90, h 60, 5 mm floor                                          180 × 180 × 60
``banana``          three capsules r 18, 60 long, in a 30°-bent arc                          205 × 79 × 36
``lemon``           capsule r 28, 20 long along x + two tips (spheres r 8)                   96 × 56 × 56
``coffee_can``      upright cylinder r 50, h 140                                             100 × 100 × 140
``hammer``          lying: handle 280 × 25 × 25, head 30 × 100 × 30, claw 40 × 30 × 22       304 × 132 × 30
``bell_pepper``     four lobes (spheres r 38) + stem r 6, h 25                               120 × 120 × 96
``soda_bottle``     lying: body r 33, 160 long + shoulder capsule r 22 + neck r 13, 60 long  240 × 66 × 66
==================  ====================================================================  ===============
"""

from __future__ import annotations

from collections.abc import Callable

import gtsam
import numpy as np

from manipgraph import se3
from manipgraph.objects.model import ObjectModel
from manipgraph.objects.primitives import Box, Capsule, Cylinder, Sphere, Tube, Union
from manipgraph.units import mm


def _at(x: float = 0.0, y: float = 0.0, z: float = 0.0, *, yaw: float = 0.0, pitch: float = 0.0) -> gtsam.Pose3:
    """Part pose from millimetres and radians: ``Rz(yaw) · Ry(pitch)``, translation (x, y, z) mm."""
    R = gtsam.Rot3.Rz(yaw).compose(gtsam.Rot3.Ry(pitch))
    return gtsam.Pose3(R, mm(np.array([x, y, z], dtype=float)))


def _centred(parts: list[tuple[ObjectModel, gtsam.Pose3]], name: str) -> Union:
    """The union moved so that its bounding box is centred on the origin of O."""
    raw = Union(parts, name=name)
    c = raw.bounds.mean(axis=0)
    shift = se3.pose(t=-c)
    return Union([(shape, shift.compose(T)) for shape, T in raw.parts], name=name)


def _air_freshener():
    return [(Cylinder(mm(33), mm(150)), _at()), (Cylinder(mm(27), mm(36)), _at(z=90)),
            (Box(mm([12, 14, 10])), _at(x=26, z=100))]


def _clock():
    return [(Tube(mm(100), mm(110), mm(46)), _at()), (Cylinder(mm(101), mm(40)), _at(z=-3)),
            (Box(mm([70, 8, 6])), _at(x=30, z=18, yaw=0.0)), (Box(mm([50, 10, 6])), _at(x=-12, y=18, z=18,
                                                                                      yaw=2.1))]


def _cleanser():
    return [(Box(mm([95, 60, 190])), _at()), (Cylinder(mm(16), mm(34)), _at(x=25, z=110)),
            (Box(mm([34, 12, 12])), _at(x=50, z=118))]


def _controller():
    return [(Box(mm([100, 55, 28])), _at()),
            (Capsule(mm(22), mm(50)), _at(x=-45, y=-22, pitch=np.pi / 2, yaw=-0.5)),
            (Capsule(mm(22), mm(50)), _at(x=45, y=-22, pitch=np.pi / 2, yaw=0.5)),
            (Cylinder(mm(8), mm(12)), _at(x=-22, y=5, z=18)), (Cylinder(mm(8), mm(12)), _at(x=22, y=-8, z=18))]


def _fruit_bowl():
    return [(Tube(mm(105), mm(112), mm(70)), _at()), (Cylinder(mm(106), mm(8)), _at(z=-31)),
            (Sphere(mm(35)), _at(x=30, y=20, z=8)), (Sphere(mm(30)), _at(x=-40, y=-15, z=3))]


def _gripper():
    return [(Box(mm([60, 90, 45])), _at()), (Box(mm([70, 14, 20])), _at(x=63, y=30, z=-12)),
            (Box(mm([70, 14, 20])), _at(x=63, y=-30, z=-12))]


def _toy():
    return [(Box(mm([50, 40, 60])), _at()), (Sphere(mm(22)), _at(z=48)),
            (Capsule(mm(9), mm(36)), _at(x=33, z=8, pitch=0.4)), (Capsule(mm(9), mm(36)), _at(x=-33, z=8, pitch=-0.4))]


def _wallet():
    return [(Box(mm([110, 90, 18])), _at()), (Box(mm([110, 45, 4])), _at(y=22, z=10)),
            (Box(mm([20, 30, 3])), _at(x=45, y=-10, z=9))]


def _metal_bowl():
    return [(Tube(mm(85), mm(90), mm(60)), _at()), (Cylinder(mm(86), mm(5)), _at(z=-27))]


def _banana():
    return [(Capsule(mm(18), mm(60)), _at(x=-52, y=-14, pitch=np.pi / 2, yaw=-0.52)),
            (Capsule(mm(18), mm(60)), _at(pitch=np.pi / 2)),
            (Capsule(mm(18), mm(60)), _at(x=52, y=-14, pitch=np.pi / 2, yaw=0.52))]


def _lemon():
    return [(Capsule(mm(28), mm(20)), _at(pitch=np.pi / 2)), (Sphere(mm(8)), _at(x=-40)), (Sphere(mm(8)), _at(x=40))]


def _coffee_can():
    return [(Cylinder(mm(50), mm(140)), _at())]


def _hammer():
    return [(Box(mm([280, 25, 25])), _at()), (Box(mm([30, 100, 30])), _at(x=140)),
            (Box(mm([40, 30, 22])), _at(x=140, y=-60, yaw=0.4))]


def _bell_pepper():
    lobes = [(Sphere(mm(38)), _at(x=sx * 22, y=sy * 22)) for sx in (-1, 1) for sy in (-1, 1)]
    return [*lobes, (Cylinder(mm(6), mm(25)), _at(x=4, z=45))]


def _soda_bottle():
    return [(Cylinder(mm(33), mm(160)), _at(pitch=np.pi / 2)), (Capsule(mm(22), mm(20)), _at(x=90, pitch=np.pi / 2)),
            (Cylinder(mm(13), mm(60)), _at(x=130, pitch=np.pi / 2))]


_PARTS: dict[str, Callable[[], list]] = {
    "air_freshener": _air_freshener, "clock": _clock, "cleanser": _cleanser, "controller": _controller,
    "fruit_bowl": _fruit_bowl, "gripper": _gripper, "toy": _toy, "wallet": _wallet,
    "metal_bowl": _metal_bowl, "banana": _banana, "lemon": _lemon, "coffee_can": _coffee_can, "hammer": _hammer,
    "bell_pepper": _bell_pepper, "soda_bottle": _soda_bottle,
}

#: Table 5.1's eight objects (the pre-touch thesis's test objects) and chapter 4's seven.
TABLE_5_1 = ("air_freshener", "clock", "cleanser", "controller", "fruit_bowl", "gripper", "toy", "wallet")
CHAPTER_4 = ("metal_bowl", "banana", "lemon", "coffee_can", "hammer", "bell_pepper", "soda_bottle")

BUILDERS: dict[str, Callable[[], ObjectModel]] = {
    name: (lambda name=name: _centred(_PARTS[name](), name)) for name in _PARTS}
