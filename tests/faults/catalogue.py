"""The fault catalogue: bad inputs to every public record, object model, ``se3`` constructor, front-end entry
point and CLI option, each with the outcome it must have.

Each :class:`Fault` is a call that must be refused with one exact error class whose message matches every
pattern in ``says`` (the field / key / option named, and the remedy).  Most cases are generated: every array
field of every record crossed with every kind of bad array (:data:`BAD_ARRAYS`), every scalar field with every
kind of bad number (:data:`BAD_NUMBERS`), every timestamp, every CLI option with values of the wrong type or
range.  The rest are the single cases of the kinds a generator cannot reach (a zero-volume mesh, ICP on the
wrong model, a rank-1 cloud, …).

:func:`classify` runs a case and names its outcome:

* ``clear`` — refused with the expected class, every pattern found (the only passing outcome);
* ``handled`` — refused with a :class:`~manipgraph.errors.ManipgraphError`, but another class or a message
  that misses the field or the remedy;
* ``silent`` — accepted (no error);
* ``raw`` — an exception from underneath (numpy, pybind, trimesh, click, …) or a traceback from the CLI.

``python -m tests.faults.catalogue`` prints the counts by outcome, overall and per entry point (and ``-v`` every
case that is not clear).
"""

from __future__ import annotations

import contextlib
import io
import re
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path

import gtsam
import numpy as np
import pybullet_data
import trimesh

from manipgraph import records as R
from manipgraph import se3
from manipgraph.errors import ConfigError, EstimationError, FactorError, ManipgraphError, MeasurementError, ModelError

X0, X1, G0 = gtsam.symbol("x", 0), gtsam.symbol("x", 1), gtsam.symbol("g", 0)


@dataclass(frozen=True)
class Fault:
    id: str
    call: Callable[[], object]
    error: type[BaseException]
    says: tuple[str, ...] = ()  # regular expressions, searched case-insensitively in the message
    cli: bool = False  # call() returns (exit status, stderr) of the CLI instead of raising


@dataclass
class Outcome:
    kind: str  # clear / handled / silent / raw
    detail: str = field(default="")


def classify(fault: Fault) -> Outcome:
    if fault.cli:
        status, err = fault.call()
        if "Traceback" in err:
            return Outcome("raw", err.strip().splitlines()[-1] if err.strip() else "traceback")
        if status == 0:
            return Outcome("silent", "exit status 0")
        missing = [p for p in fault.says if not re.search(p, err, re.I | re.S)]
        if status != fault.error or missing:
            return Outcome("handled", f"exit {status}, missing {missing}: {err.strip()[:300]}")
        return Outcome("clear", err.strip())
    try:
        fault.call()
    except ManipgraphError as exc:
        missing = [p for p in fault.says if not re.search(p, str(exc), re.I | re.S)]
        if type(exc) is not fault.error or missing:
            return Outcome("handled", f"{type(exc).__name__} missing {missing}: {exc}")
        return Outcome("clear", str(exc))
    except Exception as exc:  # anything from underneath
        return Outcome("raw", f"{type(exc).__name__}: {exc}"[:300])
    return Outcome("silent")


# ------------------------------------------------------------------ records
def _pose_ok() -> gtsam.Pose3:
    return se3.pose(t=[0.0, 0.0, 0.5])


def _spd(n: int, sigma: float) -> np.ndarray:
    return np.eye(n) * sigma ** 2


VALID: dict[type, Callable[[], dict]] = {
    R.PoseDetection: lambda: {"C_T_O": _pose_ok(), "covariance": np.diag([1e-4] * 3 + [1e-6] * 3)},
    R.CentroidObservation: lambda: {"p_C": [0.0, 0.0, 0.5], "covariance": _spd(3, 2e-3)},
    R.SilhouetteRays: lambda: {"d_C": np.tile([0.0, 0.0, 1.0], (4, 1)), "sigma": 1e-3},
    R.SilhouetteMask: lambda: {"mask": np.eye(8, dtype=bool), "K": [[500.0, 0, 4], [0, 500.0, 4], [0, 0, 1]]},
    R.ContactPoints: lambda: {"p_S": np.zeros((3, 3)), "sigma": 1e-3, "n_S": np.tile([0.0, 0.0, 1.0], (3, 1))},
    R.TactileDepthImage: lambda: {"depth": np.full((4, 5), 1e-4), "pixel_pitch": 5e-5, "max_depth": 1e-3},
    R.TactilePatch: lambda: {"p_S": np.eye(3) * 0.01, "sigma": 1e-4},
    R.ProximityBeams: lambda: {"origin_S": np.zeros((2, 3)), "direction_S": [[0.0, 0, 1], [0, 0, 1]],
                               "range": [0.05, 0.08], "sigma": 1e-3, "max_range": 0.1},
    R.JointReading: lambda: {"names": ("j1", "j2"), "q": [0.1, -0.2], "sigma": [1e-3, 1e-3]},
    R.Plane: lambda: {"n_W": [0.0, 0.0, 1.0], "offset": 0.1},
    R.TouchedCentroid: lambda: {"p_W": [0.3, 0.0, 0.1], "covariance": _spd(3, 1e-3)},
    R.PointCloud: lambda: {"p_S": [[0.0, 0.0, 0.5], [0.01, 0.0, 0.5]]},
}

ARRAY_FIELDS = [(R.PoseDetection, "covariance"), (R.CentroidObservation, "p_C"), (R.CentroidObservation, "covariance"),
                (R.SilhouetteRays, "d_C"), (R.SilhouetteMask, "K"), (R.ContactPoints, "p_S"), (R.ContactPoints, "n_S"),
                (R.TactileDepthImage, "depth"), (R.TactilePatch, "p_S"), (R.ProximityBeams, "origin_S"),
                (R.ProximityBeams, "direction_S"), (R.ProximityBeams, "range"), (R.JointReading, "q"),
                (R.JointReading, "sigma"), (R.Plane, "n_W"), (R.TouchedCentroid, "p_W"),
                (R.TouchedCentroid, "covariance"), (R.PointCloud, "p_S")]


def _nan(a):
    a = np.array(a, dtype=float)
    a.flat[-1] = np.nan
    return a


def _inf(a):
    a = np.array(a, dtype=float)
    a.flat[0] = np.inf
    return a


def _ragged(a):
    a = np.array(a, dtype=float)
    if a.ndim == 1:
        return [a.tolist(), [1.0]]
    rows = a.tolist()
    rows[-1] = rows[-1][:-1]
    return rows


def _text(a):
    return np.array(a, dtype=float).astype(str).tolist()


#: kind → (make the bad array from a valid one, patterns the message must match beyond the field name)
BAD_ARRAYS: dict[str, tuple[Callable, tuple[str, ...]]] = {
    "nan": (_nan, (r"NaN", r"drop|fix")),
    "inf": (_inf, (r"inf", r"drop|fix")),
    "complex": (lambda a: np.array(a, dtype=float) + 0j, (r"complex", r"real")),
    "bool": (lambda a: np.array(a, dtype=float) != 0.0, (r"bool", r"real|float")),
    "ragged": (_ragged, (r"ragged", r"rectangular")),
    "text": (_text, (r"non-numeric|real numbers", r"float")),
    "extra_axis": (lambda a: np.array(a, dtype=float)[None], (r"shape", r"pass")),
    "none": (lambda a: None, (r"expected|real numbers", r"pass")),
}

#: kind → (bad value, patterns beyond the field name)
BAD_NUMBERS: dict[str, tuple[object, tuple[str, ...]]] = {
    "nan": (float("nan"), (r"finite",)),
    "negative": (-1e-3, (r"> 0|≥ 0",)),
    "text": ("0.001", (r"number",)),
    "complex": (1e-3 + 1e-3j, (r"real|number",)),
    "bool": (True, (r"real|number",)),
    "array": (np.array([1e-3, 2e-3]), (r"number",)),
}

SCALAR_FIELDS = [(R.SilhouetteRays, "sigma"), (R.ContactPoints, "sigma"), (R.TactileDepthImage, "pixel_pitch"),
                 (R.TactileDepthImage, "max_depth"), (R.TactilePatch, "sigma"), (R.ProximityBeams, "sigma"),
                 (R.ProximityBeams, "max_range")]

STAMPED = [cls for cls in VALID if cls is not R.Plane]


def _record(cls, **change):
    return lambda: cls(**{**VALID[cls](), **change})


def _field(name: str) -> str:
    return rf"\b{re.escape(name)}\b"


def record_faults() -> list[Fault]:
    out = []
    for cls, name in ARRAY_FIELDS:
        for kind, (make, says) in BAD_ARRAYS.items():
            if name == "n_S" and kind == "none":
                continue  # n_S=None is the documented "no normals"
            bad = make(VALID[cls]()[name])
            out.append(Fault(f"{cls.__name__}.{name}:{kind}", _record(cls, **{name: bad}), MeasurementError,
                             (_field(name), *says)))
    for cls, name in SCALAR_FIELDS:
        for kind, (bad, says) in BAD_NUMBERS.items():
            out.append(Fault(f"{cls.__name__}.{name}:{kind}", _record(cls, **{name: bad}), MeasurementError,
                             (_field(name), *says)))
    for kind in ("nan", "text", "bool", "complex"):
        out.append(Fault(f"Plane.offset:{kind}", _record(R.Plane, offset=BAD_NUMBERS[kind][0]), MeasurementError,
                         (_field("offset"), *BAD_NUMBERS[kind][1])))
    for cls in STAMPED:
        for kind in ("nan", "negative", "text", "bool"):
            out.append(Fault(f"{cls.__name__}.stamp:{kind}", _record(cls, stamp=BAD_NUMBERS[kind][0]),
                             MeasurementError, (_field("stamp"),)))
    mm, deg = (r"millimetres", r"units\.mm"), (r"degrees", r"units\.deg")
    out += [
        Fault("CentroidObservation.p_C:mm", _record(R.CentroidObservation, p_C=[0, 0, 500.0]), MeasurementError,
              (_field("p_C"), *mm)),
        Fault("ContactPoints.p_S:mm", _record(R.ContactPoints, p_S=np.full((3, 3), 12.0)), MeasurementError,
              (_field("p_S"), *mm)),
        Fault("TouchedCentroid.p_W:mm", _record(R.TouchedCentroid, p_W=[300.0, 0, 100.0]), MeasurementError,
              (_field("p_W"), *mm)),
        Fault("PointCloud.p_S:mm", _record(R.PointCloud, p_S=[[0.0, 0.0, 500.0]]), MeasurementError,
              (_field("p_S"), *mm)),
        Fault("ProximityBeams.range:mm", _record(R.ProximityBeams, range=[50.0, 80.0], max_range=100.0),
              MeasurementError, (r"range", *mm)),
        Fault("TactileDepthImage.depth:mm", _record(R.TactileDepthImage, depth=np.full((4, 5), 0.1)),
              MeasurementError, (_field("depth"), *mm)),
        Fault("Plane.offset:mm", _record(R.Plane, offset=100.0), MeasurementError, (_field("offset"), *mm)),
        Fault("JointReading.q:degrees", _record(R.JointReading, q=[45.0, -90.0]), MeasurementError,
              (_field("q"), *deg)),
        Fault("ContactPoints.sigma:0.3 m", _record(R.ContactPoints, sigma=0.3), MeasurementError,
              (_field("sigma"), r"σ", r"metres")),
        Fault("TactilePatch.sigma:0.3 m", _record(R.TactilePatch, sigma=0.3), MeasurementError,
              (_field("sigma"), r"metres")),
        Fault("ProximityBeams.sigma:0.3 m", _record(R.ProximityBeams, sigma=0.3), MeasurementError,
              (_field("sigma"), r"metres")),
        Fault("JointReading.sigma:degrees", _record(R.JointReading, sigma=[5.0, 5.0]), MeasurementError,
              (_field("sigma"), *deg)),
        Fault("PoseDetection.covariance:metres-sized σ", _record(R.PoseDetection, covariance=np.diag(
              [1e-4] * 3 + [25.0] * 3)), MeasurementError, (r"covariance", r"metres-sized", r"units\.mm")),
        Fault("PoseDetection.covariance:rotation σ in degrees", _record(R.PoseDetection, covariance=np.diag(
              [25.0] * 3 + [1e-6] * 3)), MeasurementError, (r"covariance", *deg)),
        Fault("PoseDetection.covariance:absurdly small", _record(R.PoseDetection, covariance=np.eye(6) * 1e-30),
              MeasurementError, (r"covariance", r"below", r"squared twice")),
        Fault("CentroidObservation.covariance:metres-sized σ", _record(R.CentroidObservation,
              covariance=_spd(3, 5.0)), MeasurementError, (r"covariance", r"metres-sized")),
        Fault("TouchedCentroid.covariance:absurdly small", _record(R.TouchedCentroid, covariance=_spd(3, 1e-15)),
              MeasurementError, (r"covariance", r"below")),
        Fault("SilhouetteMask.mask:float", _record(R.SilhouetteMask, mask=np.eye(8)), MeasurementError,
              (_field("mask"), r"boolean")),
        Fault("ContactPoints.n_S:not unit", _record(R.ContactPoints, n_S=np.ones((3, 3))), MeasurementError,
              (_field("n_S"), r"normalise")),
        Fault("JointReading.names:duplicate", _record(R.JointReading, names=("j1", "j1")), MeasurementError,
              (_field("names"), r"duplicate")),
    ]
    bad_rot = gtsam.Pose3(gtsam.Rot3(np.diag([1.0, 2.0, 1.0])), np.array([0.0, 0.0, 0.5]))
    mirror = gtsam.Pose3(gtsam.Rot3(np.diag([1.0, 1.0, -1.0])), np.array([0.0, 0.0, 0.5]))
    for label, pose in (("not orthonormal", bad_rot), ("reflection", mirror)):
        out.append(Fault(f"PoseDetection.C_T_O:{label}", _record(R.PoseDetection, C_T_O=pose), MeasurementError,
                         (_field("C_T_O"), r"orthonormal", r"Rot3|orthonormalise")))
    out.append(Fault("PoseDetection.C_T_O:matrix", _record(R.PoseDetection, C_T_O=np.eye(4)), MeasurementError,
                     (_field("C_T_O"), r"gtsam\.Pose3", r"se3\.pose")))
    return out


# --------------------------------------------------------------------- se3
def se3_faults() -> list[Fault]:
    shear = np.array([[1.0, 0.2, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    bottom = np.eye(4)
    bottom[3] = [0.0, 0.0, 1.0, 1.0]
    return [
        Fault("se3.pose:shear", lambda: se3.pose(shear), MeasurementError, (r"\bR\b", r"rotation", r"orthonormalise")),
        Fault("se3.pose:complex t", lambda: se3.pose(t=[0j, 0, 0]), MeasurementError, (r"\bt\b", r"complex")),
        Fault("se3.pose:ragged t", lambda: se3.pose(t=[[0.0], [0.0, 1.0]]), MeasurementError, (r"\bt\b", r"ragged")),
        Fault("se3.pose:mm t", lambda: se3.pose(t=[0.0, 0.0, 500.0]), MeasurementError, (r"\bt\b", r"millimetres")),
        Fault("se3.from_matrix:bottom row", lambda: se3.from_matrix(bottom), MeasurementError,
              (r"bottom row", r"\[0, 0, 0, 1\]")),
        Fault("se3.from_matrix:text", lambda: se3.from_matrix([["a"] * 4] * 4), MeasurementError,
              (r"\bM\b", r"non-numeric")),
        Fault("se3.expmap:degrees", lambda: se3.expmap([90.0, 0, 0, 0, 0, 0]), MeasurementError,
              (r"\bxi\b", r"degrees", r"units\.deg")),
        Fault("se3.expmap:complex", lambda: se3.expmap(np.zeros(6) + 0j), MeasurementError, (r"\bxi\b", r"complex")),
        Fault("se3.expmap:shape", lambda: se3.expmap(np.zeros(3)), MeasurementError, (r"\bxi\b", r"shape")),
        Fault("se3.expmap:nan", lambda: se3.expmap([np.nan, 0, 0, 0, 0, 0]), MeasurementError, (r"\bxi\b", r"NaN")),
        Fault("se3.cov_body_to_world:shape", lambda: se3.cov_body_to_world(gtsam.Pose3(), np.eye(3)),
              MeasurementError, (r"cov_body", r"6×6")),
        Fault("se3.cov_body_to_world:nan", lambda: se3.cov_body_to_world(gtsam.Pose3(), np.full((6, 6), np.nan)),
              MeasurementError, (r"cov_body", r"NaN")),
        Fault("se3.cov_body_to_world:bad pose", lambda: se3.cov_body_to_world(
              gtsam.Pose3(gtsam.Rot3(np.diag([1.0, 2.0, 1.0])), np.zeros(3)), np.eye(6)), MeasurementError,
              (r"W_T_B", r"orthonormal")),
        Fault("se3.cov_from_ros:shape", lambda: se3.cov_from_ros(np.eye(3)), MeasurementError,
              (r"cov_ros", r"6×6|\(6, 6\)")),
        Fault("se3.cov_from_ros:flat list of 35", lambda: se3.cov_from_ros([0.0] * 35), MeasurementError,
              (r"cov_ros", r"36")),
        Fault("se3.look_at:nan", lambda: se3.look_at([np.nan, 0, 0], [0, 0, 0]), MeasurementError,
              (r"eye", r"NaN")),
        Fault("se3.transform_points:shape", lambda: se3.transform_points(gtsam.Pose3(), np.zeros(3)),
              MeasurementError, (r"p_B", r"\(N, 3\)")),
    ]


# ----------------------------------------------------------------- objects
@cache
def _cube():
    from manipgraph import objects

    return objects.get("calibration_cube")


@cache
def _can():
    from manipgraph import objects

    return objects.get("tomato_soup_can")


def _flat_mesh():
    """A closed, watertight mesh of zero volume: a tetrahedron whose four vertices lie in one plane."""
    import trimesh

    v = np.array([[0, 0, 0], [0.05, 0, 0], [0, 0.05, 0], [0.02, 0.02, 0]], dtype=float)
    f = np.array([[0, 1, 2], [0, 3, 1], [1, 3, 2], [2, 3, 0]])
    return trimesh.Trimesh(v, f, process=False)


def _nan_mesh():
    import trimesh

    box = trimesh.creation.box(extents=[0.05, 0.05, 0.05])
    v = np.array(box.vertices)
    v[0] = np.nan
    return trimesh.Trimesh(v, box.faces, process=False)


def _mesh_file(text: str, suffix: str) -> Path:
    import tempfile

    path = Path(tempfile.mkdtemp()) / f"bad{suffix}"
    path.write_text(text)
    return path


def object_faults() -> list[Fault]:
    from manipgraph.objects import Box, Capsule, Cylinder, Sphere, Tube, from_mesh

    def load(source, **kw):
        return lambda: from_mesh(source() if callable(source) else source, **{"units": "m", **kw})

    out = [
        Fault("Box:57 µm", lambda: Box(57e-6), ModelError, (r"size", r"below", r"units\.mm")),
        Fault("Box:57 m", lambda: Box(57.0), ModelError, (r"size", r"units\.mm")),
        Fault("Sphere:40 µm", lambda: Sphere(40e-6), ModelError, (r"radius", r"below")),
        Fault("Cylinder:height 100 m", lambda: Cylinder(0.03, 100.0), ModelError, (r"height", r"units\.mm")),
        Fault("Tube:inner ≥ outer", lambda: Tube(0.02, 0.01, 0.05), ModelError, (r"inner_radius",)),
        Fault("Capsule:nan", lambda: Capsule(np.nan, 0.05), ModelError, (r"radius", r"finite")),
        Fault("Box:complex", lambda: Box(0.05 + 0j), ModelError, (r"size", r"complex")),
        Fault("Box:text", lambda: Box("0.05"), ModelError, (r"size", r"real|number")),
        Fault("Box:bool", lambda: Box(True), ModelError, (r"size", r"bool")),
        Fault("Box:shape", lambda: Box([0.05, 0.05]), ModelError, (r"size", r"shape")),
        Fault("mesh:zero volume", load(_flat_mesh), ModelError, (r"volume", r"encloses|flat|solid")),
        Fault("mesh:NaN vertex", load(_nan_mesh), ModelError, (r"vert", r"NaN"), ),
        Fault("mesh:unparsable file", load(_mesh_file("this is not a mesh\n", ".obj")), ModelError,
              (r"bad\.obj", r"no faces|cannot be read|parse")),
        Fault("mesh:garbage stl", load(_mesh_file("solid x\nfacet normal a b c\n", ".stl")), ModelError,
              (r"bad\.stl", r"cannot be read|no faces")),
        Fault("mesh:missing file", load("/nonexistent/mesh.obj"), ModelError, (r"mesh\.obj", r"does not exist")),
        Fault("mesh:units typo", load(_nan_mesh, units="millimetres"), ModelError, (r"units", r"'mm'")),
        Fault("mesh:scale text", load(_nan_mesh, scale="2"), ModelError, (r"scale", r"number")),
        Fault("mesh:centimetres as metres", load(lambda: trimesh.creation.box(extents=[4.0, 3.0, 2.0])), ModelError,
              (r"centimetres", r"units='cm'")),
    ]
    for kind, (make, says) in BAD_ARRAYS.items():
        if kind == "none":
            continue
        out.append(Fault(f"ObjectModel.sdf:{kind}", lambda make=make: _cube().sdf(make(np.zeros((2, 3)))),
                         MeasurementError, (r"p_O", *says[:1])))
    out += [
        Fault("ObjectModel.surface_samples:n text", lambda: _cube().surface_samples("10"), MeasurementError,
              (r"\bn\b", r"positive int")),
        Fault("ObjectModel.visible:camera complex", lambda: _cube().visible(np.zeros(3) + 0j, np.zeros((1, 3)),
              np.eye(3)[:1]), MeasurementError, (r"camera_p_O", r"complex")),
    ]
    return out


# ------------------------------------------------------------------ factors
def factor_faults() -> list[Fault]:
    from manipgraph.factors.motion import regrasp
    from manipgraph.factors.tactile_contact import tactile_contact
    from manipgraph.factors.vision import vision_pose

    det = R.PoseDetection(**VALID[R.PoseDetection]())
    contacts = R.ContactPoints(p_S=np.zeros((3, 3)), sigma=1e-3)
    keys = {"text": "x0", "negative": -1, "float": 1.5, "bool": True, "over 64 bits": 2 ** 70, "none": None}
    out = []
    for label, bad in keys.items():
        out.append(Fault(f"vision_pose.C_key:{label}", lambda bad=bad: vision_pose(bad, X0, det), FactorError,
                         (r"\bC_key\b", r"GTSAM key", r"symbol_shorthand")))
        out.append(Fault(f"regrasp.X_next_key:{label}", lambda bad=bad: regrasp(X0, bad, sigmas=[1e-2] * 6),
                         FactorError, (r"X_next_key", r"GTSAM key")))
        out.append(Fault(f"tactile_contact.X_key:{label}", lambda bad=bad: tactile_contact(
            G0, bad, contacts, _cube(), mount=gtsam.Pose3()), FactorError, (r"X_key", r"GTSAM key")))
    out += [
        Fault("vision_pose:same key", lambda: vision_pose(X0, X0, det), FactorError, (r"same key|distinct",)),
        Fault("regrasp:same key", lambda: regrasp(X0, X0, sigmas=[1e-2] * 6), FactorError, (r"same key|distinct",)),
        Fault("tactile_contact:record not validated", lambda: tactile_contact(G0, X0, {"p_S": np.zeros((3, 3))},
              _cube(), mount=gtsam.Pose3()), FactorError, (r"contacts", r"ContactPoints")),
        Fault("tactile_contact:mount not orthonormal", lambda: tactile_contact(G0, X0, contacts, _cube(),
              mount=gtsam.Pose3(gtsam.Rot3(np.diag([1.0, 2.0, 1.0])), np.zeros(3))), FactorError,
              (r"mount", r"orthonormal")),
    ]
    return out


# ---------------------------------------------------------------- front-ends
def _cube_cloud(n: int, seed: int = 0) -> np.ndarray:
    p, _ = _cube().surface_samples(n, seed)
    return p + [0.0, 0.0, 0.3]


@cache
def _can_icp():
    from manipgraph.frontends.icp import IcpRegistration

    return IcpRegistration(_can(), max_correspondence_distance=0.01)


@cache
def _cube_icp():
    from manipgraph.frontends.icp import IcpRegistration

    return IcpRegistration(_cube(), max_correspondence_distance=0.01)


def _cube_in_can_cloud():
    """The calibration cube's visible faces, registered against the can model from near the truth."""
    p, n = _cube().surface_samples(800, 1)
    top = p[n[:, 2] > -0.5] + [0.0, 0.0, 0.05 - 0.0125]  # top and sides of the cube, its top on the can's cap
    return _can_icp().register(top, gtsam.Pose3(), 1e-4)


def _rank_one_cloud():
    line = np.zeros((40, 3))
    line[:, 0] = np.linspace(-0.01, 0.01, 40)
    line[:, 2] = 0.0125  # on the cube's top face, along one line
    return _cube_icp().register(line, gtsam.Pose3(), 1e-4)


def _matcher_on(n: int):
    from manipgraph.frontends.matcher import FeatureMatcher

    return FeatureMatcher(_cube(), n_runs=1).match(_cube_cloud(n) - [0.0, 0.0, 0.3], 1e-4)


def frontend_faults() -> list[Fault]:
    T = gtsam.Pose3()
    out = []
    for kind, (make, says) in BAD_ARRAYS.items():
        if kind == "none":
            continue
        out.append(Fault(f"IcpRegistration.register.p_M:{kind}", lambda make=make: _cube_icp().register(
            make(_cube_cloud(50)), T, 1e-4), MeasurementError, (r"p_M", *says[:1])))
    for kind, (bad, says) in BAD_NUMBERS.items():
        out.append(Fault(f"IcpRegistration.register.sigma:{kind}", lambda bad=bad: _cube_icp().register(
            _cube_cloud(50), T, bad), MeasurementError, (r"sigma", *says)))
    out += [
        Fault("IcpRegistration.register:init not orthonormal", lambda: _cube_icp().register(
            _cube_cloud(50), gtsam.Pose3(gtsam.Rot3(np.diag([1.0, 2.0, 1.0])), np.zeros(3)), 1e-4),
            MeasurementError, (r"M_T_O_init", r"orthonormal")),
        Fault("IcpRegistration.register:init is a matrix", lambda: _cube_icp().register(_cube_cloud(50), np.eye(4),
              1e-4), MeasurementError, (r"M_T_O_init", r"Pose3")),
        Fault("IcpRegistration.register:cube cloud on the can model", _cube_in_can_cloud, EstimationError,
              (r"inlier RMSE", r"noise|sigma", r"model|cloud")),
        Fault("IcpRegistration.register:rank-1 cloud", _rank_one_cloud, MeasurementError,
              (r"p_M", r"collinear", r"more of the surface")),
        Fault("FeatureMatcher.match:15 points", lambda: _matcher_on(15), MeasurementError,
              (r"p_M", r"15", r"points")),
        Fault("IcpRegistration:max_correspondence_distance text", lambda: __import__(
            "manipgraph.frontends.icp", fromlist=["IcpRegistration"]).IcpRegistration(
            _cube(), max_correspondence_distance="0.01"), ConfigError, (r"max_correspondence_distance", r"number")),
        Fault("FeatureMatcher:voxel_size mm", lambda: __import__(
            "manipgraph.frontends.matcher", fromlist=["FeatureMatcher"]).FeatureMatcher(_cube(), voxel_size=2.0),
            ConfigError, (r"voxel_size", r"model size")),
    ]
    return out


# --------------------------------------------------------------- estimators
def _estimators() -> dict[str, Callable]:
    from manipgraph.estimators import BatchSmoother, FilterBaseline, FixedLagTracker, IncrementalTracker

    return {"BatchSmoother": lambda **kw: BatchSmoother(check_observability=False, **kw),
            "IncrementalTracker": lambda **kw: IncrementalTracker(**kw),
            "FixedLagTracker": lambda **kw: FixedLagTracker(10.0, **kw),
            "FilterBaseline": lambda **kw: FilterBaseline("ekf", **kw)}


def _two_steps(extra: list, stamps=(0.0, 1.0)):
    from manipgraph.estimators import Step

    noise = gtsam.noiseModel.Isotropic.Sigma(6, 0.01)
    prior = gtsam.PriorFactorPose3(X0, gtsam.Pose3(), noise)
    between = gtsam.BetweenFactorPose3(X0, X1, se3.pose(t=[0.1, 0.0, 0.0]), noise)
    return [Step([prior], {X0: gtsam.Pose3()}, stamp=stamps[0]),
            Step([between, *extra], {X1: se3.pose(t=[0.12, 0.0, 0.0])}, stamp=stamps[1])]


def _raising_factor():
    from manipgraph.factors.base import custom_factor, noise_model

    def evaluate(values, want_H):
        raise KeyError("pad 3")

    return custom_factor([X1], [6], noise_model(sigmas=[0.01]), evaluate, "user")


def _run(make, steps):
    est = make()
    for step in steps:
        est.update(step)


@cache
def _xarm():
    from manipgraph.robots.model import RobotModel

    return RobotModel.from_urdf(Path(pybullet_data.getDataPath()) / "xarm" / "xarm6_with_gripper.urdf",
                                tool_link="link6")


def robot_faults() -> list[Fault]:
    """Units a user's own robot rig gets wrong: millimetres and degrees where metres and radians belong."""
    from manipgraph.factors.kinematic import kinematic_pose_factor
    from manipgraph.factors.motion import grasp_slip
    from manipgraph.robots.sensors import ContactSensor, GelSightPad, Mount

    pad = ContactSensor(0.015, 0.02)
    mm = (r"millimetres", r"units\.mm\(\)")
    return [
        Fault("Mount.L_T_S:mm", lambda: Mount("pad", pad, _xarm(), "link6", gtsam.Pose3(gtsam.Rot3(), [0, -26, 45])),
              ModelError, (r"mount 'pad'", r"L_T_S", *mm)),
        Fault("ContactSensor:mm", lambda: ContactSensor(15.0, 20.0), ModelError, (r"ContactSensor\.width", *mm)),
        Fault("GelSightPad:mm", lambda: GelSightPad(18.6, 13.9, 0.058, 1.5), ModelError, (r"GelSightPad\.width", *mm)),
        Fault("kinematic.sigma_q:2 rad", lambda: kinematic_pose_factor(G0, _xarm(), np.zeros(7), np.full(7, 2.0)),
              FactorError, (r"sigma_q", r"units\.deg\(\)", r"units\.mrad\(\)")),
        Fault("kinematic.W_T_Base:500 m", lambda: kinematic_pose_factor(
            G0, _xarm(), np.zeros(7), np.full(7, 2e-3), W_T_Base=gtsam.Pose3(gtsam.Rot3(), [500.0, 0, 0])),
            FactorError, (r"W_T_Base", *mm)),
        Fault("grasp_slip.sigmas:0.2 m", lambda: grasp_slip(X0, X1, G0, gtsam.symbol("g", 1),
                                                             sigmas=[0.01] * 3 + [0.2] * 3),
              FactorError, (r"grasp_slip", r"slip", *mm)),
        Fault("PoseDetection.covariance:rotation σ 3", _record(R.PoseDetection, covariance=np.diag(
            [3.0 ** 2] * 3 + [0.005 ** 2] * 3)), MeasurementError, (r"covariance", r"degrees", r"units\.deg\(\)")),
    ]


def graph_faults() -> list[Fault]:
    """What a graph built by hand must refuse before any estimator or GTSAM sees it."""
    import manipgraph as mg
    from manipgraph.estimators import BatchSmoother

    noise = gtsam.noiseModel.Isotropic.Sigma(6, 0.01)

    def graph(*factors, values=None):
        g = mg.Graph()
        for f in factors:
            g.add(f)
        for k, v in values or ((X0, gtsam.Pose3()),):
            g.insert(k, v)
        return g

    def nan_user_factor():
        return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(1), [X0], lambda this, v, H: np.array([np.nan]))

    skewed = np.eye(4)
    skewed[:3, :3] *= 1.01
    return [
        Fault("Graph.add:NaN in a built-in measurement", lambda: graph(gtsam.PriorFactorPose3(
            X0, gtsam.Pose3(gtsam.Rot3(), [np.nan, 0, 0]), noise)), FactorError, (r"factor 0", r"prior\(\)", r"NaN")),
        Fault("Graph.insert:NaN in a user factor at the initial values", lambda: graph(nan_user_factor()), FactorError,
              (r"factor 0", r"x0", r"non-finite", r"nothing was inserted")),
        Fault("BatchSmoother.solve:a key without an initial value", lambda: BatchSmoother().solve(graph(
            gtsam.PriorFactorPose3(X0, gtsam.Pose3(), noise), gtsam.BetweenFactorPose3(X0, X1, gtsam.Pose3(), noise))),
            EstimationError, (r"factor 1", r"x1", r"no initial value", r"graph\.insert")),
        Fault("Graph.insert:rotation 1 % off orthonormal", lambda: graph(values=((X0, gtsam.Pose3(skewed)),)),
              MeasurementError, (r"x0", r"not orthonormal", r"orthonormalise")),
        Fault("Graph.insert:Point3 factor on a pose", lambda: graph(gtsam.PriorFactorPoint3(
            X0, np.zeros(3), gtsam.noiseModel.Isotropic.Sigma(3, 0.01))), FactorError,
            (r"x0 holds a Pose3", r"PriorFactorPoint3", r"factor of the value's type")),
        Fault("Graph.insert:Rot3 under a pose factor", lambda: graph(gtsam.PriorFactorPose3(X0, gtsam.Pose3(), noise),
                                                                    values=((X0, gtsam.Rot3()),)), FactorError,
              (r"x0 holds a Rot3", r"PriorFactorPose3")),
        Fault("Graph.insert:a vector under a pose factor", lambda: graph(
            gtsam.PriorFactorPose3(X0, gtsam.Pose3(), noise), values=((X0, np.zeros(6)),)), FactorError,
            (r"x0 holds a Vector", r"PriorFactorPose3")),
    ]


def estimator_faults() -> list[Fault]:
    from manipgraph.estimators import BatchSmoother, FixedLagTracker, Step

    noise = gtsam.noiseModel.Isotropic.Sigma(6, 0.01)
    bad_factors = {
        "unknown key": (lambda: gtsam.BetweenFactorPose3(X1, gtsam.symbol("x", 99), gtsam.Pose3(), noise),
                        (r"x99", r"neither a variable")),
        "NaN measurement": (lambda: gtsam.PriorFactorPose3(X1, gtsam.Pose3(gtsam.Rot3(), np.array([np.nan, 0, 0])),
                                                           noise), (r"non-finite", r"NaN")),
        "type disagreement": (lambda: gtsam.PriorFactorPose2(X1, gtsam.Pose2(), gtsam.noiseModel.Isotropic.Sigma(3, 1)),
                              (r"x1 holds a Pose3", r"Pose2", r"factor of the value's type")),
        "user factor raises": (_raising_factor, (r"evaluation failed", r"KeyError")),
    }
    out = []
    for name, make in _estimators().items():
        for label, (factor, says) in bad_factors.items():
            out.append(Fault(f"{name}.update:{label}", lambda make=make, factor=factor: _run(
                lambda: make(on_bad_factor="raise"), _two_steps([factor()])), EstimationError,
                (r"step 1", r"rejected", *says)))
        out.append(Fault(f"{name}.update:a list", lambda make=make: make().update([]), EstimationError,
                         (r"\.update", r"expected a manipgraph\.estimators\.Step")))
        out.append(Fault(f"{name}:on_bad_factor typo", lambda make=make: make(on_bad_factor="ignore"), ConfigError,
                         (r"on_bad_factor",)))
        out.append(Fault(f"{name}.update:variable inserted twice", lambda make=make: _run(make, [
            *_two_steps([])[:1], Step([], {X0: gtsam.Pose3()}, stamp=2.0)]), EstimationError,
            (r"x0 was inserted before", r"only new variables")))
    out += [
        Fault("FixedLagTracker.update:older stamp", lambda: _run(lambda: FixedLagTracker(1.0),
              _two_steps([], stamps=(5.0, 1.0))), MeasurementError, (r"stamp", r"older than")),
        Fault("Step.values:text key", lambda: Step([], {"x0": gtsam.Pose3()}), EstimationError,
              (r"Step\.values", r"key must be an int")),
        Fault("Step.values:key over 64 bits", lambda: Step([], {2 ** 64: gtsam.Pose3()}), EstimationError,
              (r"key 18446744073709551616", r"2\*\*64")),
        Fault("BatchSmoother.solve:a list", lambda: BatchSmoother().solve([]), EstimationError,
              (r"BatchSmoother\.solve", r"manipgraph\.Graph")),
    ]
    return out


# ------------------------------------------------------------------------ CLI
def _cli(*argv: str) -> tuple[int, str]:
    """(exit status, stderr) of ``manipgraph ARGV`` run in-process through the console entry point."""
    from manipgraph.cli import main

    err, out = io.StringIO(), io.StringIO()
    saved = sys.argv
    sys.argv = ["manipgraph", *argv]
    status = 0
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
            try:
                main()
            except SystemExit as exc:
                status = exc.code if isinstance(exc.code, int) else 1
            except BaseException:  # noqa: B036 - what escapes the entry point is the user's traceback
                import traceback

                err.write(traceback.format_exc())
                status = 1
    finally:
        sys.argv = saved
    return status, err.getvalue()


def cli_faults(tmp: Path) -> list[Fault]:
    a_file = tmp / "a_file"
    a_file.write_text("x")
    tiny = ["--workers", "1", "--set", "methods=baseline", "--set", "min_turns=1", "--set", "max_turns=1"]
    base = ["run", "rubiks", *tiny]  # a fault case that is wrongly accepted then runs one short trial, not ten

    def case(label, args, status, *says):
        out = [] if args[:1] != ["run"] or "--out" in args else ["--out", str(tmp / f"out{abs(hash(label))}")]
        return Fault(f"cli:{label}", lambda: _cli(*args, *out), status, says, cli=True)

    return [
        case("--trials abc", [*base, "--trials", "abc"], 2, r"--trials", r"integer|int"),
        case("--trials 1.5", [*base, "--trials", "1.5"], 2, r"--trials", r"integer|int"),
        case("--trials 0", [*base, "--trials", "0"], 1, r"--trials", r"≥ 1"),
        case("--trials -3", [*base, "--trials", "-3"], 1, r"--trials", r"≥ 1"),
        case("--seed abc", [*base, "--seed", "abc"], 2, r"--seed", r"integer|int"),
        case("--seed -1", [*base, "--seed", "-1"], 1, r"--seed", r"≥ 0|non-negative"),
        case("--seed 2**70", [*base, "--seed", str(2 ** 70)], 1, r"--seed", r"2\^?64|64"),
        case("--workers 0", [*base, "--workers", "0"], 1, r"--workers", r"≥ 1"),
        case("--workers x", [*base, "--workers", "x"], 2, r"--workers", r"integer|int"),
        case("--out is a file", [*base, "--out", str(a_file)], 1, r"--out", r"a_file", r"not a folder"),
        case("--out under a file", [*base, "--out", str(a_file / "sub")], 1, r"--out", r"cannot"),
        case("--set float=true", [*base, "--set", "errors.tof_sigma=true"], 1, r"errors\.tof_sigma", r"number"),
        case("--set int=true", [*base, "--set", "min_turns=true"], 1, r"min_turns", r"integer"),
        case("--set float=\"text\"", [*base, "--set", "errors.tof_sigma=abc"], 1, r"errors\.tof_sigma", r"number"),
        case("--set typo", [*base, "--set", "erors.tof_sigma=0.001"], 1, r"erors", r"known keys"),
        case("--set no =", [*base, "--set", "errors.tof_sigma"], 1, r"KEY=VALUE"),
        case("--set out of range", [*base, "--set", "errors.tof_sigma=5"], 1, r"errors\.tof_sigma", r"less than"),
        case("--scheduler unreachable", ["run", "rubiks", *tiny[2:], "--scheduler", "tcp://127.0.0.1:9"], 1, r"--scheduler", r"connect"),
        case("--bogus option", [*base, "--bogus"], 2, r"--bogus", r"no such option"),
        case("unknown scenario", ["run", "rubix"], 1, r"rubix", r"known scenarios"),
        case("unknown command", ["rn", "rubiks"], 2, r"rn", r"no such command"),
        case("missing argument", ["run"], 2, r"SCENARIO", r"missing"),
        case("demo --workers abc", ["demo", "--workers", "abc"], 2, r"--workers", r"integer|int"),
    ]


def all_faults(tmp: Path) -> list[Fault]:
    return (record_faults() + se3_faults() + object_faults() + factor_faults() + frontend_faults()
            + robot_faults() + graph_faults() + estimator_faults() + cli_faults(tmp))


def main(argv: list[str]) -> None:
    import tempfile
    from collections import Counter

    faults = all_faults(Path(tempfile.mkdtemp()))
    outcomes = [(f, classify(f)) for f in faults]
    counts = Counter(o.kind for _, o in outcomes)
    print(f"{len(faults)} cases: " + ", ".join(f"{k} {counts.get(k, 0)}" for k in ("clear", "handled", "silent",
                                                                                 "raw")))
    groups: dict[str, Counter] = {}
    for f, o in outcomes:
        groups.setdefault(re.split(r"[.:]", f.id)[0], Counter())[o.kind] += 1
    for name, c in groups.items():
        print(f"  {name:24s} " + "  ".join(f"{k} {c.get(k, 0):3d}" for k in ("clear", "handled", "silent", "raw")))
    if "-v" in argv:
        for f, o in outcomes:
            if o.kind != "clear":
                print(f"{o.kind:8s} {f.id}: {o.detail[:240]}")


if __name__ == "__main__":
    main(sys.argv[1:])
