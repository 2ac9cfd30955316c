"""URDF reading: what pytorch-kinematics needs done before it can load real models.

pytorch-kinematics parses URDF with ``urdf_parser_py``; it has no mimic joints,
no ``package://`` resolution, fails on undeclared XML namespace prefixes
(``drake:`` in the Robotiq 2F-85 of airo-models), prints noise for unknown tags
and keeps one visual per link without its mesh scale.  :func:`parse_urdf`
therefore reads the file itself and produces a :class:`UrdfDescription`:

* undeclared namespace prefixes are declared on ``<robot>`` before parsing;
* the joints and links become a *kinematic skeleton* (links, joints, origins,
  axes, limits only) that pytorch-kinematics loads cleanly — ``<transmission>``,
  ``<gazebo>``, ``drake:`` extensions, materials and inertias never reach it;
* ``<mimic>`` tags (and mimic couplings declared by the caller for URDFs that
  lack them) are kept as :class:`Mimic` records, resolved to actuated joints;
* every visual's geometry is kept with its pose, ``scale`` and a resolved
  absolute mesh path (``package://``, relative and absolute file names).

Any problem raises :class:`~manipgraph.errors.ModelError` naming the file and
the offending element.
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import gtsam
import numpy as np

from manipgraph.errors import ModelError

SUPPORTED_JOINT_TYPES = ("revolute", "continuous", "prismatic", "fixed")
# URDF spec: an omitted <axis> is (1, 0, 0).  pytorch-kinematics would assume (0, 0, 1).
DEFAULT_AXIS = (1.0, 0.0, 0.0)

_PREFIX_RE = re.compile(r"</?([A-Za-z_][\w.-]*):[A-Za-z_]|\s([A-Za-z_][\w.-]*):[A-Za-z_][\w.-]*\s*=")
_DECLARED_RE = re.compile(r"xmlns:([A-Za-z_][\w.-]*)\s*=")


@dataclass(frozen=True)
class Mimic:
    """``q[joint] = multiplier · q[driver] + offset`` (driver is an actuated joint)."""

    joint: str
    driver: str
    multiplier: float = 1.0
    offset: float = 0.0


@dataclass(frozen=True)
class JointSpec:
    name: str
    type: str  # one of SUPPORTED_JOINT_TYPES
    parent: str
    child: str
    P_T_C: gtsam.Pose3  # parent link frame → child link frame at q = 0
    axis: np.ndarray  # unit axis in the child frame
    lower: float  # rad or m; -inf when unbounded
    upper: float


@dataclass(frozen=True)
class Visual:
    """One ``<visual>`` of a link: a mesh (absolute path, per-axis scale) or a primitive."""

    link: str
    L_T_V: gtsam.Pose3
    kind: str  # "mesh", "box", "cylinder" or "sphere"
    mesh_path: Path | None = None
    scale: np.ndarray | None = None  # (3,), mesh units → metres
    size: tuple[float, ...] = ()  # box (x, y, z); cylinder (radius, length); sphere (radius,)


@dataclass(frozen=True)
class UrdfDescription:
    name: str
    source: str  # file name or "<string>", for error messages
    links: tuple[str, ...]
    joints: tuple[JointSpec, ...]
    mimics: tuple[Mimic, ...]  # resolved: every driver is actuated
    visuals: tuple[Visual, ...]
    skeleton: str  # kinematics-only URDF for pytorch-kinematics

    @property
    def root_link(self) -> str:
        children = {j.child for j in self.joints}
        return next(link for link in self.links if link not in children)

    @property
    def movable_joints(self) -> tuple[JointSpec, ...]:
        return tuple(j for j in self.joints if j.type != "fixed")

    @property
    def actuated_joints(self) -> tuple[JointSpec, ...]:
        mimicked = {m.joint for m in self.mimics}
        return tuple(j for j in self.movable_joints if j.name not in mimicked)


def load_urdf(path: str | Path, *, package_dirs: tuple[str | Path, ...] = (),
              extra_mimics: tuple[Mimic, ...] = ()) -> UrdfDescription:
    """Read a URDF file; ``package_dirs`` are searched for ``package://`` meshes."""
    path = Path(path)
    if not path.is_file():
        raise ModelError(f"URDF file {path} does not exist; pass the path of an installed model")
    return parse_urdf(path.read_text(), source=str(path), base_dir=path.parent,
                      package_dirs=package_dirs, extra_mimics=extra_mimics)


def parse_urdf(text: str, *, source: str = "<string>", base_dir: str | Path | None = None,
               package_dirs: tuple[str | Path, ...] = (), extra_mimics: tuple[Mimic, ...] = ()) -> UrdfDescription:
    """Parse URDF text (see the module docstring for what is repaired and kept)."""
    root = _parse_xml(_declare_missing_namespaces(text), source)
    if root.tag != "robot":
        raise ModelError(f"{source}: root element is <{root.tag}>, expected <robot>")
    links = tuple(_required(e, "name", source, "link") for e in root.findall("link"))
    if len(set(links)) != len(links):
        raise ModelError(f"{source}: duplicate <link> names; every link name must be unique")
    joints = tuple(_joint(e, set(links), source) for e in root.findall("joint"))
    _check_tree(links, joints, source)
    mimics = _resolve_mimics(root, joints, extra_mimics, source)
    search = _search_dirs(base_dir, package_dirs)
    visuals = tuple(v for e in root.findall("link") for v in _visuals(e, search, source))
    return UrdfDescription(name=root.get("name", ""), source=source, links=links, joints=joints,
                           mimics=mimics, visuals=visuals, skeleton=_skeleton(root.get("name", "robot"), links, joints))


def _declare_missing_namespaces(text: str) -> str:
    used = {a or b for a, b in _PREFIX_RE.findall(text)} - {"xmlns", "xml"}
    missing = sorted(used - set(_DECLARED_RE.findall(text)))
    if not missing:
        return text
    decl = "".join(f' xmlns:{p}="urn:manipgraph:undeclared:{p}"' for p in missing)
    patched, n = re.subn(r"<robot\b", "<robot" + decl, text, count=1)
    return patched if n else text


def _parse_xml(text: str, source: str) -> ET.Element:
    try:
        return ET.fromstring(text.encode())
    except ET.ParseError as exc:
        raise ModelError(f"{source}: malformed XML ({exc}); fix the element at that line") from None


def _required(e: ET.Element, attr: str, source: str, what: str) -> str:
    value = e.get(attr)
    if not value:
        raise ModelError(f"{source}: a <{what}> element has no '{attr}' attribute")
    return value


def _floats(text: str | None, n: int, default: tuple[float, ...], where: str) -> np.ndarray:
    if text is None:
        return np.array(default, dtype=float)
    try:
        v = np.array([float(x) for x in text.split()])
    except ValueError:
        raise ModelError(f"{where}: cannot read '{text}' as {n} numbers") from None
    if v.shape != (n,) or not np.all(np.isfinite(v)):
        raise ModelError(f"{where}: expected {n} finite numbers, got '{text}'")
    return v


def _origin(e: ET.Element, where: str) -> gtsam.Pose3:
    o = e.find("origin")
    xyz = _floats(None if o is None else o.get("xyz"), 3, (0.0, 0.0, 0.0), f"{where} <origin xyz>")
    rpy = _floats(None if o is None else o.get("rpy"), 3, (0.0, 0.0, 0.0), f"{where} <origin rpy>")
    # URDF rpy: fixed-axis roll about x, then pitch about y, then yaw about z: R = Rz Ry Rx.
    return gtsam.Pose3(gtsam.Rot3.Ypr(rpy[2], rpy[1], rpy[0]), xyz)


def _joint(e: ET.Element, links: set[str], source: str) -> JointSpec:
    name = _required(e, "name", source, "joint")
    where = f"{source}: joint '{name}'"
    jtype = e.get("type", "")
    if jtype not in SUPPORTED_JOINT_TYPES:
        raise ModelError(f"{where} has type '{jtype}'; supported types are {', '.join(SUPPORTED_JOINT_TYPES)} "
                         "(model floating/planar bases as a separate pose variable)")
    ends = {}
    for tag in ("parent", "child"):
        el = e.find(tag)
        link = None if el is None else el.get("link")
        if link not in links:
            raise ModelError(f"{where}: <{tag} link='{link}'> names no <link> of the model")
        ends[tag] = link
    axis_el = e.find("axis")
    axis = _floats(None if axis_el is None else axis_el.get("xyz"), 3, DEFAULT_AXIS, f"{where} <axis>")
    if jtype != "fixed":
        norm = np.linalg.norm(axis)
        if norm < 1e-12:
            raise ModelError(f"{where}: <axis xyz> is zero; a {jtype} joint needs a direction")
        axis = axis / norm
    lower, upper = -np.inf, np.inf
    limit = e.find("limit")
    if jtype in ("revolute", "prismatic") and limit is not None:
        lower = float(_floats(limit.get("lower"), 1, (0.0,), f"{where} <limit lower>")[0])
        upper = float(_floats(limit.get("upper"), 1, (0.0,), f"{where} <limit upper>")[0])
        if lower > upper:
            raise ModelError(f"{where}: <limit> lower {lower} > upper {upper}")
    return JointSpec(name, jtype, ends["parent"], ends["child"], _origin(e, where), axis, lower, upper)


def _check_tree(links: tuple[str, ...], joints: tuple[JointSpec, ...], source: str) -> None:
    names = [j.name for j in joints]
    if len(set(names)) != len(names):
        raise ModelError(f"{source}: duplicate <joint> names; every joint name must be unique")
    parent_of: dict[str, str] = {}
    for j in joints:
        if j.child in parent_of:
            raise ModelError(f"{source}: link '{j.child}' is the child of two joints ('{parent_of[j.child]}' and "
                             f"'{j.name}'); URDF describes trees only (model closed loops with <mimic>)")
        parent_of[j.child] = j.name
    roots = [link for link in links if link not in parent_of]
    if len(roots) != 1:
        raise ModelError(f"{source}: expected one root link, found {roots}; connect every link by a joint")


def _resolve_mimics(root: ET.Element, joints: tuple[JointSpec, ...], extra: tuple[Mimic, ...],
                    source: str) -> tuple[Mimic, ...]:
    movable = {j.name for j in joints if j.type != "fixed"}
    declared: dict[str, Mimic] = {}
    for e in root.findall("joint"):
        m = e.find("mimic")
        if m is not None:
            name = e.get("name")
            where = f"{source}: joint '{name}' <mimic>"
            declared[name] = Mimic(name, _required(m, "joint", source, "mimic"),
                                   float(_floats(m.get("multiplier"), 1, (1.0,), where)[0]),
                                   float(_floats(m.get("offset"), 1, (0.0,), where)[0]))
    for m in extra:
        declared[m.joint] = m
    for m in declared.values():
        for role, jn in (("mimic joint", m.joint), ("driver", m.driver)):
            if jn not in movable:
                raise ModelError(f"{source}: {role} '{jn}' of mimic '{m.joint}' is not a movable joint of the model")
    resolved = []
    for m in declared.values():
        driver, mult, off, seen = m.driver, m.multiplier, m.offset, [m.joint]
        while driver in declared:  # mimic of a mimic: compose the affine maps
            if driver in seen:
                raise ModelError(f"{source}: mimic cycle {' → '.join(seen + [driver])}; one joint must be actuated")
            seen.append(driver)
            nxt = declared[driver]
            driver, mult, off = nxt.driver, mult * nxt.multiplier, mult * nxt.offset + off
        resolved.append(Mimic(m.joint, driver, mult, off))
    return tuple(resolved)


def _search_dirs(base_dir: str | Path | None, package_dirs: tuple[str | Path, ...]) -> tuple[Path, ...]:
    # The model's own folder first (relative file names), then the caller's package
    # folders, then up to three ancestors of the model (ROS package layouts).
    if base_dir is None:
        return tuple(Path(p) for p in package_dirs)
    base = Path(base_dir).resolve()
    return (base, *(Path(p) for p in package_dirs), *list(base.parents)[:3])


def _resolve_mesh(filename: str, search: tuple[Path, ...], where: str) -> Path:
    if filename.startswith("package://"):
        rest = Path(filename[len("package://"):])
        # pybullet-style "package://meshes/x.obj" (relative to the model) and ROS-style
        # "package://<pkg>/meshes/x.obj" (the package folder is one of the search dirs).
        candidates = [d / rest for d in search] + [d / Path(*rest.parts[1:]) for d in search if len(rest.parts) > 1]
    elif filename.startswith("file://"):
        candidates = [Path(filename[len("file://"):])]
    elif Path(filename).is_absolute():
        candidates = [Path(filename)]
    else:
        candidates = [d / filename for d in search]
    for c in candidates:
        if c.is_file():
            return c.resolve()
    raise ModelError(f"{where}: mesh '{filename}' not found (searched {[str(d) for d in search]}); "
                     "pass the folder holding the package as package_dirs")


def _visuals(link_el: ET.Element, search: tuple[Path, ...], source: str) -> list[Visual]:
    link = link_el.get("name")
    out = []
    for v in link_el.findall("visual"):
        where = f"{source}: link '{link}' <visual>"
        g = v.find("geometry")
        shape = None if g is None or len(g) == 0 else g[0]
        if shape is None:
            raise ModelError(f"{where} has no <geometry>")
        L_T_V = _origin(v, where)
        if shape.tag == "mesh":
            path = _resolve_mesh(_required(shape, "filename", source, "mesh"), search, where)
            scale = _floats(shape.get("scale"), 3, (1.0, 1.0, 1.0), f"{where} <mesh scale>")
            out.append(Visual(link, L_T_V, "mesh", mesh_path=path, scale=scale))
        elif shape.tag == "box":
            out.append(Visual(link, L_T_V, "box", size=tuple(_floats(shape.get("size"), 3, (), f"{where} <box>"))))
        elif shape.tag == "cylinder":
            r = _floats(shape.get("radius"), 1, (), f"{where} <cylinder radius>")[0]
            h = _floats(shape.get("length"), 1, (), f"{where} <cylinder length>")[0]
            out.append(Visual(link, L_T_V, "cylinder", size=(float(r), float(h))))
        elif shape.tag == "sphere":
            r = _floats(shape.get("radius"), 1, (), f"{where} <sphere radius>")[0]
            out.append(Visual(link, L_T_V, "sphere", size=(float(r),)))
        else:
            raise ModelError(f"{where}: unsupported geometry <{shape.tag}>; use mesh, box, cylinder or sphere")
    return out


def _skeleton(name: str, links: tuple[str, ...], joints: tuple[JointSpec, ...]) -> str:
    robot = ET.Element("robot", name=name)
    for link in links:
        ET.SubElement(robot, "link", name=link)
    for j in joints:
        e = ET.SubElement(robot, "joint", name=j.name, type=j.type)
        ET.SubElement(e, "parent", link=j.parent)
        ET.SubElement(e, "child", link=j.child)
        ypr = j.P_T_C.rotation().ypr()
        xyz = j.P_T_C.translation()
        ET.SubElement(e, "origin", xyz=" ".join(repr(float(x)) for x in xyz),
                      rpy=" ".join(repr(float(x)) for x in (ypr[2], ypr[1], ypr[0])))
        if j.type != "fixed":
            ET.SubElement(e, "axis", xyz=" ".join(repr(float(x)) for x in j.axis))
        if np.isfinite(j.lower) and np.isfinite(j.upper):
            ET.SubElement(e, "limit", lower=repr(j.lower), upper=repr(j.upper), effort="0", velocity="0")
    return ET.tostring(robot, encoding="unicode")
