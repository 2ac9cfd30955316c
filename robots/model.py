"""Robot kinematics of a URDF tree, spoken in GTSAM's conventions, on two exact float64 paths.

:class:`RobotModel` evaluates one :class:`~manipgraph.robots.urdf.UrdfDescription`
and adds mimic joints: the public joint vector ``q`` holds the **actuated**
joints only (document order); every mimic joint follows
``multiplier · q[driver] + offset``.  Two backends compute the same thing:

* ``"compiled"`` (the default on the CPU) — the tree's joints in compiled loops
  (:func:`manipgraph.kernels.tree_fk`, :func:`~manipgraph.kernels.tree_jacobian`)
  over the configurations of one call: microseconds for one configuration, the
  per-step case of every kinematic factor, sensor mount and scene step;
* ``"torch"`` (the default on another device) — a pytorch-kinematics chain, for
  batched work on a GPU.

Both take every joint origin and axis from the float64 parse
(:class:`~manipgraph.robots.urdf.JointSpec`): pytorch-kinematics itself rounds
URDF origins to float32 before any cast, so its chain's offsets and axes are
replaced by the parsed ones.

Jacobians are body-frame (right-perturbation) Jacobians in GTSAM's tangent
order [ω; v]::

    T(q + dq) ≈ T(q) · Exp(J(q) dq),      J = [Rᵀ J_ω ; Rᵀ J_v] · M

where ``[J_v; J_ω]`` is the world-frame geometric Jacobian of the link origin
and ``M`` the (all movable joints × actuated joints) mimic map.  Poses
are relative to the URDF root link (call it ``B``, the robot base).

Bad joint vectors raise :class:`~manipgraph.errors.MeasurementError` naming
the joint (count, NaN, limits); unknown links raise
:class:`~manipgraph.errors.ModelError`.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Literal

import gtsam
import numpy as np
import pytorch_kinematics as pk
import torch
import trimesh
from numpy.typing import ArrayLike
from pytorch_kinematics.transforms import Transform3d

from manipgraph import kernels, se3
from manipgraph.errors import ConfigError, MeasurementError, ModelError
from manipgraph.robots.urdf import Mimic, UrdfDescription, load_urdf, parse_urdf

LIMIT_TOLERANCE = 1e-6  # rad or m beyond a URDF limit still accepted (encoder rounding)


Backend = Literal["auto", "compiled", "torch"]


class RobotModel:
    """Forward kinematics, Jacobians and joint-noise propagation of one URDF model.

    ``tool_link`` is the link used when a call names none (``panda_grasptarget``
    for the Panda).  ``device`` is a torch device ("cpu", "cuda") for the torch
    backend; ``backend="auto"`` is the compiled one on the CPU and torch elsewhere.
    """

    def __init__(self, description: UrdfDescription, *, tool_link: str, device: str = "cpu",
                 backend: Backend = "auto"):
        if backend not in ("auto", "compiled", "torch"):
            raise ConfigError(f"backend: unknown {backend!r}; choose 'auto', 'compiled' or 'torch'")
        self.description = description
        self.device = torch.device(device)
        if backend == "compiled" and self.device.type != "cpu":
            raise ConfigError(f"backend 'compiled' runs on the CPU, not on device '{device}'; use backend='torch'")
        self.backend = ("compiled" if self.device.type == "cpu" else "torch") if backend == "auto" else backend
        self._chain = _float64_chain(description, self.device)
        self._pk_joints = list(self._chain.get_joint_parameter_names())
        actuated = description.actuated_joints
        self.joint_names: tuple[str, ...] = tuple(j.name for j in actuated)
        self.lower = np.array([j.lower for j in actuated])
        self.upper = np.array([j.upper for j in actuated])
        M = np.zeros((len(self._pk_joints), len(actuated)))
        c = np.zeros(len(self._pk_joints))
        mimic = {m.joint: m for m in description.mimics}
        for i, name in enumerate(self._pk_joints):
            if name in mimic:
                M[i, self.joint_names.index(mimic[name].driver)] = mimic[name].multiplier
                c[i] = mimic[name].offset
            else:
                M[i, self.joint_names.index(name)] = 1.0
        self.mimic_map = M  # q_all = M q + mimic_offset (pytorch-kinematics joint order)
        self.mimic_offset = c
        self._M = torch.as_tensor(M, dtype=torch.float64, device=self.device)
        self._c = torch.as_tensor(c, dtype=torch.float64, device=self.device)
        limits = np.c_[self.lower - LIMIT_TOLERANCE, self.upper + LIMIT_TOLERANCE]
        self._tree = _Tree(description, self._pk_joints, M, c, limits)
        self._serial: dict[str, tuple[pk.SerialChain, list[int]]] = {}
        self._scratch = threading.local()
        self.tool_link = self._check_link(tool_link)

    @classmethod
    def from_urdf(cls, path: str | Path, *, tool_link: str, package_dirs: tuple[str | Path, ...] = (),
                  extra_mimics: tuple[Mimic, ...] = (), device: str = "cpu", backend: Backend = "auto") -> RobotModel:
        """Any robot from its URDF file: the path a user's own arm and gripper take (docs/own-robot.md).

        ``tool_link`` is the link a kinematic factor and :meth:`fk` use when they name none (the gripper's base
        or flange; a tool-centre point beyond it is the ``tcp=`` of the kinematic factors).  Joints with a
        ``<mimic>`` element follow their driver and are not inputs: ``q`` holds the actuated joints only, in
        document order (:attr:`joint_names`); ``extra_mimics`` declares couplings a file leaves out (a gripper
        whose fingers share one motor).  A mesh ``package://pkg/meshes/m.stl`` is looked up as
        ``pkg/meshes/m.stl`` and ``meshes/m.stl`` under the URDF's folder, each folder of ``package_dirs`` (the
        folder that holds ``pkg``) and the three folders above the URDF; ``<transmission>`` and the other
        elements kinematics does not need are ignored.  Units are the URDF's: metres and radians.  ``backend``
        as for the constructor."""
        return cls(load_urdf(path, package_dirs=package_dirs, extra_mimics=extra_mimics),
                   tool_link=tool_link, device=device, backend=backend)

    @classmethod
    def from_urdf_string(cls, text: str, *, tool_link: str, extra_mimics: tuple[Mimic, ...] = (),
                         device: str = "cpu", backend: Backend = "auto") -> RobotModel:
        return cls(parse_urdf(text, extra_mimics=extra_mimics), tool_link=tool_link, device=device, backend=backend)

    # ------------------------------------------------------------------ queries
    @property
    def name(self) -> str:
        return self.description.name

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @property
    def links(self) -> tuple[str, ...]:
        return self.description.links

    @property
    def root_link(self) -> str:
        return self.description.root_link

    def check_joints(self, q: ArrayLike, *, check_limits: bool = True) -> np.ndarray:
        """Validate joint values: (n,) or (B, n), finite, within limits → float array (B, n)."""
        Q = np.atleast_2d(np.asarray(q, dtype=float))
        if Q.ndim != 2 or Q.shape[1] != self.n_joints:
            raise MeasurementError(
                f"joint vector of shape {np.shape(q)} for robot '{self.name}': expected (n,) or (B, n) with "
                f"n = {self.n_joints} actuated joints {list(self.joint_names)} (mimic joints are not inputs)")
        bad = ~np.isfinite(Q)
        if bad.any():
            b, j = np.argwhere(bad)[0]
            raise MeasurementError(f"joint '{self.joint_names[j]}' of robot '{self.name}' is {Q[b, j]} "
                                   f"(configuration {b}); drop or repair the reading before FK")
        if check_limits:
            out = (Q < self.lower - LIMIT_TOLERANCE) | (Q > self.upper + LIMIT_TOLERANCE)
            if out.any():
                b, j = np.argwhere(out)[0]
                raise MeasurementError(
                    f"joint '{self.joint_names[j]}' of robot '{self.name}' = {Q[b, j]:.6g} is outside its limits "
                    f"[{self.lower[j]:.6g}, {self.upper[j]:.6g}] (configuration {b}); check the units (rad / m) "
                    "and the encoder offset")
        return Q

    def random_configuration(self, rng: np.random.Generator, margin: float = 0.9) -> np.ndarray:
        """A joint vector drawn uniformly from the central ``margin`` fraction of every joint's range (seeded)."""
        if not 0.0 < margin <= 1.0:
            raise MeasurementError(f"margin must be in (0, 1], got {margin}")
        mid, half = (self.lower + self.upper) / 2, (self.upper - self.lower) / 2
        return mid + margin * half * rng.uniform(-1.0, 1.0, self.n_joints)

    def all_joint_values(self, q: ArrayLike, *, check_limits: bool = True) -> dict[str, np.ndarray]:
        """Every movable joint (mimic joints included) for ``q``: name → (B,) values."""
        Q = self.check_joints(q, check_limits=check_limits) @ self.mimic_map.T + self.mimic_offset
        return {name: Q[:, i] for i, name in enumerate(self._pk_joints)}

    # ------------------------------------------------------------ kinematics
    def fk_matrices(self, q: ArrayLike, link: str | None = None, *, check_limits: bool = True) -> np.ndarray:
        """``B_T_L`` as (B, 4, 4) homogeneous matrices for B configurations (one batched FK)."""
        link = self._check_link(link or self.tool_link)
        if self.backend == "compiled":
            return self._compiled_fk(q, (link,), check_limits)[:, 0]
        Q = self.check_joints(q, check_limits=check_limits)
        with torch.no_grad():
            T = self._chain.forward_kinematics_tensor(self._all(Q))[self._chain.frame_to_idx[link]]
        return T.cpu().numpy()

    def fk_links(self, q: ArrayLike, links: Sequence[str], *, check_limits: bool = True) -> dict[str, np.ndarray]:
        """``B_T_L`` (B, 4, 4) of every link in ``links`` from one batched FK (one pass over the tree for all)."""
        links = tuple(self._check_link(link) for link in links)
        if self.backend == "compiled":
            unique = tuple(dict.fromkeys(links))
            T = self._compiled_fk(q, unique, check_limits)
            return {link: T[:, k] for k, link in enumerate(unique)}
        Q = self.check_joints(q, check_limits=check_limits)
        with torch.no_grad():
            T = self._chain.forward_kinematics_tensor(self._all(Q))
        return {link: T[self._chain.frame_to_idx[link]].cpu().numpy() for link in links}

    def fk_batch(self, q: ArrayLike, link: str | None = None, *, check_limits: bool = True) -> list[gtsam.Pose3]:
        """``B_T_L`` as Pose3 for each of B configurations."""
        return [gtsam.Pose3(T) for T in self.fk_matrices(q, link, check_limits=check_limits)]

    def fk(self, q: ArrayLike, link: str | None = None, *, check_limits: bool = True) -> gtsam.Pose3:
        """``B_T_L`` for one configuration ``q`` of shape (n,)."""
        return gtsam.Pose3(self.fk_matrices(self._single(q), link, check_limits=check_limits)[0])

    def jacobian_batch(self, q: ArrayLike, link: str | None = None, L_T_X: gtsam.Pose3 | None = None, *,
                       check_limits: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """``B_T_X`` (B, 4, 4) and body Jacobians (B, 6, n) in [ω; v] of frame X = L · L_T_X."""
        link = self._check_link(link or self.tool_link)
        if self.backend == "compiled":
            T_np, J_np = self._compiled_jacobian(q, link, check_limits)
        else:
            Q = self.check_joints(q, check_limits=check_limits)
            serial, cols = self._serial_chain(link)
            with torch.no_grad():
                J_world, T = serial.jacobian(self._all(Q)[:, cols], ret_eef_pose=True)  # [v; ω] world, (B, 6, m)
                Rt = T[:, :3, :3].transpose(1, 2)
                J_body = torch.cat([Rt @ J_world[:, 3:], Rt @ J_world[:, :3]], dim=1) @ self._M[cols]
            T_np, J_np = T.cpu().numpy(), J_body.cpu().numpy()
        if L_T_X is not None:
            T_np = T_np @ L_T_X.matrix()
            J_np = se3.adjoint(L_T_X.inverse()) @ J_np
        return T_np, J_np

    def jacobian(self, q: ArrayLike, link: str | None = None, L_T_X: gtsam.Pose3 | None = None, *,
                 check_limits: bool = True) -> tuple[gtsam.Pose3, np.ndarray]:
        """``(B_T_X, J)`` for one configuration: ``T(q + dq) ≈ T(q) Exp(J dq)``, J of shape (6, n)."""
        T, J = self.jacobian_batch(self._single(q), link, L_T_X, check_limits=check_limits)
        return gtsam.Pose3(T[0]), J[0]

    def pose_covariance(self, q: ArrayLike, cov_q: ArrayLike, link: str | None = None,
                        L_T_X: gtsam.Pose3 | None = None) -> tuple[gtsam.Pose3, np.ndarray]:
        """``(B_T_X, J Σq Jᵀ)``: first-order body-frame 6×6 covariance from joint noise.

        ``cov_q`` is an (n, n) joint covariance or (n,) joint standard deviations.
        """
        C = np.asarray(cov_q, dtype=float)
        if C.shape == (self.n_joints,):
            if not np.all(C > 0):
                raise MeasurementError(f"joint sigmas must all be > 0 (rad / m) for joints {list(self.joint_names)}, "
                                       f"got {C.tolist()}")
            C = np.diag(C ** 2)
        if C.shape != (self.n_joints, self.n_joints) or not np.all(np.isfinite(C)):
            raise MeasurementError(f"cov_q must be finite with shape ({self.n_joints},) (sigmas) or "
                                   f"({self.n_joints}, {self.n_joints}) for joints {list(self.joint_names)}, "
                                   f"got shape {C.shape}")
        if not np.allclose(C, C.T) or np.linalg.eigvalsh(C).min() < -1e-15:
            raise MeasurementError("cov_q must be symmetric positive semi-definite")
        T, J = self.jacobian(q, link, L_T_X)
        return T, J @ C @ J.T

    def inverse_kinematics(self, B_T_target: gtsam.Pose3, q0: ArrayLike, link: str | None = None, *,
                           tol: float = 1e-10, max_iter: int = 200, damping: float = 1e-4,
                           max_step: float = 0.2) -> np.ndarray:
        """Joint vector with ``fk(q, link) == B_T_target``: damped Gauss–Newton on the body error
        ``Local(T(q), target)``, steps of at most ``max_step`` per joint, clamped to the joint
        limits, started at ``q0``."""
        q = np.clip(self.check_joints(q0, check_limits=False)[0], self.lower, self.upper)
        for _ in range(max_iter):
            T, J = self.jacobian(q, link)
            err = T.localCoordinates(B_T_target)
            if err @ err < tol ** 2:
                return q
            dq = J.T @ np.linalg.solve(J @ J.T + damping ** 2 * np.eye(6), err)
            dq *= min(1.0, max_step / max(np.max(np.abs(dq)), 1e-300))
            q = np.clip(q + dq, self.lower, self.upper)
        raise ModelError(f"inverse kinematics of '{link or self.tool_link}' on robot '{self.name}' did not converge "
                         f"(body error {np.linalg.norm(err):.3g}); the target is out of reach or q0 is too far")

    # ------------------------------------------------------------- geometry
    def visual_mesh(self, link: str) -> trimesh.Trimesh:
        """The link's visual geometry as one mesh in link coordinates, in metres (URDF ``scale`` applied)."""
        link = self._check_link(link)
        parts = []
        for v in (v for v in self.description.visuals if v.link == link):
            if v.kind == "mesh":
                m = trimesh.load(v.mesh_path, force="mesh")
                m.apply_transform(np.diag(np.append(v.scale, 1.0)))
            elif v.kind == "box":
                m = trimesh.creation.box(extents=v.size)
            elif v.kind == "cylinder":
                m = trimesh.creation.cylinder(radius=v.size[0], height=v.size[1])
            else:
                m = trimesh.creation.icosphere(radius=v.size[0])
            m.apply_transform(v.L_T_V.matrix())
            parts.append(m)
        if not parts:
            raise ModelError(f"link '{link}' of robot '{self.name}' has no <visual> geometry")
        return trimesh.util.concatenate(parts)

    # -------------------------------------------------------------- helpers
    def _check_link(self, link: str) -> str:
        if link not in self._chain.frame_to_idx:
            raise ModelError(f"link '{link}' is not in robot '{self.name}'; its links are {list(self.links)}")
        return link

    def _single(self, q: ArrayLike) -> np.ndarray:
        q_ = np.asarray(q, dtype=float)
        if q_.ndim != 1:
            raise MeasurementError(f"expected one joint vector of shape ({self.n_joints},), got {q_.shape}; "
                                   "use the *_batch methods for several configurations")
        return q_[None]

    def _all(self, Q: np.ndarray) -> torch.Tensor:
        # A copy: readings arrive as read-only arrays (records freeze theirs), which torch cannot wrap.
        return torch.tensor(Q, dtype=torch.float64, device=self.device) @ self._M.T + self._c

    def _serial_chain(self, link: str) -> tuple[pk.SerialChain, list[int]]:
        if link not in self._serial:
            serial = pk.SerialChain(self._chain, link, dtype=torch.float64, device=self.device)
            self._serial[link] = (serial, [self._pk_joints.index(n) for n in serial.get_joint_parameter_names()])
        return self._serial[link]

    def _batch(self, q: ArrayLike) -> np.ndarray:
        Q = np.asarray(q, dtype=np.float64)
        if Q.ndim == 1:
            Q = Q[None]
        if Q.ndim != 2 or Q.shape[1] != self.n_joints or not Q.flags.c_contiguous:
            Q = np.ascontiguousarray(self.check_joints(q, check_limits=False))
        return Q

    def _plan(self, links: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
        plan = self._tree.plans.get(links)
        return self._tree.plan(tuple(self._check_link(link) for link in links)) if plan is None else plan

    def _buffers(self, shapes: tuple[tuple[int, ...], ...]) -> tuple[np.ndarray, ...]:
        """This thread's arrays of ``shapes`` for a single configuration: a compiled call given arrays it has
        not seen pays for their allocation again (page faults under load); these are reused, results copied out."""
        store = self._scratch.__dict__
        if shapes not in store:
            store[shapes] = tuple(np.empty(shape) for shape in shapes)
        return store[shapes]

    def _compiled_fk(self, q: ArrayLike, links: tuple[str, ...], check_limits: bool) -> np.ndarray:
        Q = self._batch(q)
        steps, geometry = self._plan(links)
        shape = (Q.shape[0], len(links), 4, 4)
        if Q.shape[0] == 1:
            Q_in, out = self._buffers((Q.shape, shape))
            Q_in[:] = Q
        else:
            Q_in, out = Q, np.empty(shape)
        if kernels.tree_fk(Q_in, self._tree.limits, check_limits, steps, geometry, out) >= 0:
            self.check_joints(Q, check_limits=check_limits)  # raises, naming the joint
        return out.copy() if Q_in is not Q else out

    def _compiled_jacobian(self, q: ArrayLike, link: str, check_limits: bool) -> tuple[np.ndarray, np.ndarray]:
        Q = self._batch(q)
        steps, geometry = self._plan((link,))
        shapes = ((Q.shape[0], 4, 4), (Q.shape[0], 6, self.n_joints))
        if Q.shape[0] == 1:
            Q_in, T, J = self._buffers((Q.shape, *shapes))
            Q_in[:] = Q
        else:
            Q_in, (T, J) = Q, (np.empty(shape) for shape in shapes)
        if kernels.tree_jacobian(Q_in, self._tree.limits, check_limits, steps, geometry, T, J) >= 0:
            self.check_joints(Q, check_limits=check_limits)
        return (T.copy(), J.copy()) if Q_in is not Q else (T, J)


class _Tree:
    """The URDF's joints as the plans of :func:`manipgraph.kernels.tree_fk`: the joints one query runs, in
    breadth-first order, with the float64 origins and axes of the parse and the mimic maps
    (``q_all = M q + c`` over ``movable``)."""

    def __init__(self, description: UrdfDescription, movable: list[str], M: np.ndarray, c: np.ndarray,
                 limits: np.ndarray):
        self.root = description.root_link
        children: dict[str, list] = {}
        for j in description.joints:
            children.setdefault(j.parent, []).append(j)
        self.order, frontier = [], [self.root]
        while frontier:
            level = [j for link in frontier for j in children.get(link, [])]
            self.order += level
            frontier = [j.child for j in level]
        self.incoming = {j.child: j for j in self.order}
        self.limits = np.ascontiguousarray(limits, dtype=np.float64)  # (n, 2), tolerance included
        self.driver = {name: int(np.argmax(M[i] != 0.0)) for i, name in enumerate(movable)}  # actuated driver
        self.multiplier = {name: float(M[i, self.driver[name]]) for i, name in enumerate(movable)}
        self.offset = {name: float(c[i]) for i, name in enumerate(movable)}
        self.plans: dict[tuple[str, ...], tuple[np.ndarray, np.ndarray]] = {}

    def plan(self, links: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
        """``(steps, geometry)`` for the root → link paths of ``links`` (output slot k: ``links[k]``; the root
        link as a fixed identity step); a path's target is its plan's last step."""
        on_path = set()
        for link in links:
            while link in self.incoming:
                on_path.add(link)
                link = self.incoming[link].parent
        kinds = {"fixed": 0, "revolute": 1, "continuous": 1, "prismatic": 2}
        slot = {link: k for k, link in reversed(list(enumerate(links)))}
        index: dict[str, int] = {}
        steps, geometry = [], []
        if self.root in slot:
            index[self.root] = 0
            steps.append((-1, 0, 0, slot[self.root]))
            geometry.append(np.r_[np.eye(4)[:3].ravel(), np.zeros(3), 1.0, 0.0])
        for j in self.order:
            if j.child not in on_path:
                continue
            index[j.child] = len(steps)
            movable = j.type != "fixed"
            steps.append((index.get(j.parent, -1), kinds[j.type], self.driver[j.name] if movable else 0,
                          slot.get(j.child, -1)))
            geometry.append(np.r_[j.P_T_C.matrix()[:3].ravel(), j.axis, self.multiplier.get(j.name, 1.0),
                                  self.offset.get(j.name, 0.0)])
        plan = (np.array(steps, dtype=np.int64).reshape(-1, 4), np.array(geometry, dtype=np.float64).reshape(-1, 17))
        self.plans[links] = plan
        return plan


def _float64_chain(description: UrdfDescription, device: torch.device) -> pk.Chain:
    """The pytorch-kinematics chain of ``description`` with every joint origin and axis from the float64 parse
    (its URDF reader rounds origins to float32 before any cast)."""
    specs = {j.name: j for j in description.joints}
    parsed = pk.build_chain_from_urdf(description.skeleton)
    stack = [parsed._root]
    while stack:
        frame = stack.pop()
        spec = specs.get(frame.joint.name)
        if spec is not None:
            frame.joint.offset = Transform3d(matrix=torch.tensor(spec.P_T_C.matrix(), dtype=torch.float64))
            frame.joint.axis = torch.tensor(spec.axis, dtype=torch.float64)
        if frame.link.offset is not None:  # the skeleton's links have no origin: an identity
            frame.link.offset = frame.link.offset.to("cpu", dtype=torch.float64)
        stack.extend(frame.children)
    return pk.Chain(parsed._root, dtype=torch.float64, device=device)
