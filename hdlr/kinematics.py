"""Rigid Denavit–Hartenberg kinematics of the HIAB033-like crane (eq:Tenc, eq:gentranf).

This is the model the controller believes in: it knows the six active joints only, so the
bending of the booms (the passive `lift_flex` and `tilt_flex` joints of the plant) is invisible
to it. Velocities and Jacobians use Drake's order, angular first: V = [w; v].
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix

JOINT_NAMES = ("slew", "lift", "tilt", "wrist_roll", "wrist_pitch", "tool_roll")


@dataclasses.dataclass(frozen=True)
class DhJoint:
    """One row of the DH table: theta = q + theta_offset, then d along z, a along x, alpha about x."""

    d: float
    a: float
    alpha: float
    theta_offset: float = 0.0


@dataclasses.dataclass(frozen=True)
class IkResult:
    q: np.ndarray
    success: bool
    position_error_m: float
    rotation_error_rad: float
    reason: str = ""


class GoalRejected(ValueError):
    """A task-space goal that the crane must not be sent to, with the reason."""


def dh_transform(theta: float, d: float, a: float, alpha: float) -> np.ndarray:
    """The homogeneous transform T_i of eq:gentranf."""
    ct, st = math.cos(theta), math.sin(theta)
    ca, sa = math.cos(alpha), math.sin(alpha)
    T = np.empty((4, 4))
    T[0] = (ct, -st * ca, st * sa, a * ct)
    T[1] = (st, ct * ca, -ct * sa, a * st)
    T[2] = (0.0, sa, ca, d)
    T[3] = (0.0, 0.0, 0.0, 1.0)
    return T


def rotation_error(R_BA: np.ndarray, R_BD: np.ndarray) -> np.ndarray:
    """Quaternion orientation error from A to D, expressed in B (the paper's delta r).

    Returns 2 * sign(w) * vec(q_D * q_A^-1): for small errors the rotation vector that takes
    A onto D; the sign picks the short way round.
    """
    R_err = RotationMatrix(R_BD @ R_BA.T)
    quat = R_err.ToQuaternion()
    w = quat.w()
    vec = np.array([quat.x(), quat.y(), quat.z()])
    return 2.0 * (vec if w >= 0.0 else -vec)


def rotation_angle(R_BA, R_BD) -> float:
    """Geodesic angle between two rotations (rad): the angle of R_BD R_BAᵀ. Takes
    RotationMatrix or 3×3 arrays; the one rotation-angle helper of hdlr."""
    R_BA, R_BD = (R.matrix() if isinstance(R, RotationMatrix) else np.asarray(R)
                  for R in (R_BA, R_BD))
    cos_angle = 0.5 * (np.trace(R_BD @ R_BA.T) - 1.0)
    return math.acos(float(np.clip(cos_angle, -1.0, 1.0)))  # np.clip keeps a NaN a NaN


def direction_angle(a, b) -> float:
    """Angle between two directions (rad); neither needs unit length."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    cos_angle = np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b))
    return math.acos(float(np.clip(cos_angle, -1.0, 1.0)))


def axis_offset(p_a, R_a, p_b, R_b) -> tuple[float, float]:
    """(distance between the positions, angle in deg between the z axes) of two poses of an object
    symmetric about its z axis (the peg): the spin about that axis is not compared."""
    distance = float(np.linalg.norm(np.asarray(p_a, dtype=float) - np.asarray(p_b, dtype=float)))
    return distance, math.degrees(direction_angle(np.asarray(R_a)[:, 2], np.asarray(R_b)[:, 2]))


_I3 = np.eye(3)


def hat(w: np.ndarray) -> np.ndarray:
    """The skew matrix [w] with [w] x = w × x."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def so3_exp(theta: np.ndarray) -> np.ndarray:
    """The rotation matrix of the rotation vector theta (Rodrigues' formula)."""
    angle = float(np.linalg.norm(theta))
    K = hat(theta)
    if angle < 1e-9:
        return _I3 + K
    return _I3 + (math.sin(angle) / angle) * K + ((1 - math.cos(angle)) / angle**2) * K @ K


def so3_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector of R (angle in [0, pi])."""
    angle_axis = RotationMatrix(R).ToAngleAxis()
    return angle_axis.angle() * angle_axis.axis()


@dataclasses.dataclass(frozen=True)
class CraneKinematics:
    """Rigid kinematic model: a DH chain B -> 6 followed by the fixed tool transform 6 -> T."""

    dh: tuple[DhJoint, ...]
    X_6T: RigidTransform
    q_lower: np.ndarray
    q_upper: np.ndarray
    v_max: np.ndarray
    joint_names: tuple[str, ...] = JOINT_NAMES

    @property
    def num_joints(self) -> int:
        return len(self.dh)

    def frames(self, q: np.ndarray) -> list[np.ndarray]:
        """T_B0 .. T_B6 as 4x4 arrays (eq:Tenc, partial products)."""
        T = np.eye(4)
        result = [T]
        for qi, joint in zip(q, self.dh):
            T = T @ dh_transform(qi + joint.theta_offset, joint.d, joint.a, joint.alpha)
            result.append(T)
        return result

    def pose_matrix(self, q: np.ndarray) -> np.ndarray:
        """X_BT(q) as a 4x4 array (fast path for the 1 ms loop)."""
        return self.frames(q)[-1] @ self._T_6T

    def __post_init__(self):
        # The 1 ms loop multiplies by the tool transform; convert it to 4x4 once.
        object.__setattr__(self, "_T_6T", self.X_6T.GetAsMatrix4())
        columns = [np.array([getattr(j, f) for j in self.dh], dtype=float)
                   for f in ("d", "a", "alpha", "theta_offset")]
        object.__setattr__(self, "dh_arrays", tuple(columns))

    @property
    def T_6T(self) -> np.ndarray:
        return self._T_6T

    def X_BT(self, q: np.ndarray) -> RigidTransform:
        """Forward kinematics: pose of the TCP in the base frame."""
        return RigidTransform(self.pose_matrix(np.asarray(q, dtype=float)))

    def pose_and_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """X_BT as 4x4 and the geometric Jacobian J (6 x n, rows [w; v] of T's origin in B)."""
        n = self.num_joints
        axes = np.empty((n, 3))
        origins = np.empty((n, 3))
        T = np.eye(4)
        for i, (qi, joint) in enumerate(zip(q, self.dh)):
            # Joint i turns about z of frame i-1 through its origin.
            axes[i] = T[:3, 2]
            origins[i] = T[:3, 3]
            T = T @ dh_transform(qi + joint.theta_offset, joint.d, joint.a, joint.alpha)
        T_BT = T @ self._T_6T
        r = T_BT[:3, 3] - origins
        J = np.empty((6, n))
        J[:3] = axes.T
        # z x r per joint, written out: np.cross costs more than the rest of this function.
        J[3] = axes[:, 1] * r[:, 2] - axes[:, 2] * r[:, 1]
        J[4] = axes[:, 2] * r[:, 0] - axes[:, 0] * r[:, 2]
        J[5] = axes[:, 0] * r[:, 1] - axes[:, 1] * r[:, 0]
        return T_BT, J

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        return self.pose_and_jacobian(q)[1]

    def within_limits(self, q: np.ndarray, margin: float = 0.0) -> bool:
        q = np.asarray(q)
        return bool(np.all(q >= self.q_lower + margin) and np.all(q <= self.q_upper - margin))

    def solve_ik(
        self,
        X_BT_goal: RigidTransform,
        q_seed: np.ndarray,
        *,
        damping: float = 1e-3,
        max_iterations: int = 200,
        position_tolerance: float = 1e-7,
        rotation_tolerance: float = 1e-7,
    ) -> IkResult:
        """Damped-least-squares Newton iterations from q_seed, clamped to the joint limits.

        Fails (success=False, with a reason) when the goal cannot be reached inside the limits.
        """
        T_goal = X_BT_goal.GetAsMatrix4()
        q = np.clip(np.asarray(q_seed, dtype=float), self.q_lower, self.q_upper)
        position_error = rotation_angle_error = math.inf
        for _ in range(max_iterations):
            T, J = self.pose_and_jacobian(q)
            e_w = rotation_error(T[:3, :3], T_goal[:3, :3])
            e_v = T_goal[:3, 3] - T[:3, 3]
            position_error = float(np.linalg.norm(e_v))
            rotation_angle_error = float(np.linalg.norm(e_w))
            if position_error < position_tolerance and rotation_angle_error < rotation_tolerance:
                return IkResult(q, True, position_error, rotation_angle_error)
            dq = dls_solve(J, np.concatenate([e_w, e_v]), damping)
            # Limit the step so Newton stays in its region of convergence far from the goal.
            step = np.max(np.abs(dq))
            if step > 0.2:
                dq *= 0.2 / step
            q = np.clip(q + dq, self.q_lower, self.q_upper)
        at_limit = [
            name
            for name, qi, lo, hi in zip(self.joint_names, q, self.q_lower, self.q_upper)
            if qi <= lo + 1e-6 or qi >= hi - 1e-6
        ]
        reason = (
            f"unreachable: stopped {position_error * 1e3:.1f} mm / "
            f"{math.degrees(rotation_angle_error):.2f} deg from the goal"
        )
        if at_limit:
            reason += f" with joint(s) {', '.join(at_limit)} at their limits"
        return IkResult(q, False, position_error, rotation_angle_error, reason)


def dls_solve(J: np.ndarray, x: np.ndarray, damping: float) -> np.ndarray:
    """Damped-least-squares inverse: J^T (J J^T + lambda^2 I)^-1 x."""
    JJt = J @ J.T
    JJt.flat[:: JJt.shape[0] + 1] += damping**2
    return J.T @ np.linalg.solve(JJt, x)


def hiab033_kinematics() -> CraneKinematics:
    """DH model of `hdlr/models/crane/hiab033.sdf` (derivation in the model's README)."""
    half_pi = math.pi / 2
    dh = (
        DhJoint(d=1.60, a=0.20, alpha=half_pi),  # slew: pillar height, lift pivot offset
        DhJoint(d=0.0, a=2.70, alpha=0.0),  # lift: main boom length
        DhJoint(d=0.0, a=0.0, alpha=half_pi, theta_offset=half_pi),  # tilt
        DhJoint(d=2.20, a=0.0, alpha=-half_pi),  # wrist roll: outer boom length
        DhJoint(d=0.0, a=0.0, alpha=half_pi),  # wrist pitch
        DhJoint(d=0.30, a=0.0, alpha=0.0),  # tool roll: wrist centre to flange face
    )
    # Camera (TCP) in DH frame 6: 0.15 m above the tool axis, Drake camera axes, 12 deg down.
    R_6T = RotationMatrix.MakeZRotation(half_pi) @ RotationMatrix.MakeXRotation(math.radians(-12.0))
    X_6T = RigidTransform(R_6T, [0.15, 0.0, 0.0])
    q_lower = np.array([-2.967, -0.349, -2.618, -1.745, -1.745, -3.1416])
    q_upper = np.array([2.967, 1.309, 0.349, 1.745, 1.745, 3.1416])
    v_max = np.array([0.30, 0.20, 0.25, 0.60, 0.60, 0.80])
    return CraneKinematics(dh, X_6T, q_lower, q_upper, v_max)


def check_goal(
    kinematics: CraneKinematics,
    X_BT_start: RigidTransform,
    X_BT_goal: RigidTransform,
    q_seed: np.ndarray,
    *,
    limit_margin: float = 0.02,
    path_samples: int = 8,
) -> np.ndarray:
    """Refuse a goal that is not finite or that leaves the workspace or the joint limits.

    The straight task-space path to the goal is checked at `path_samples` points, since the
    trajectory follows it. Returns the joint solution at the goal; raises GoalRejected.
    """
    T_goal = X_BT_goal.GetAsMatrix4()
    if not np.all(np.isfinite(T_goal)):
        raise GoalRejected("goal pose is not finite (NaN or infinity)")
    q = np.asarray(q_seed, dtype=float)
    p0 = X_BT_start.translation()
    R0 = X_BT_start.rotation()
    w_total = rotation_error(R0.matrix(), X_BT_goal.rotation().matrix())
    for s in np.linspace(0.0, 1.0, path_samples + 1)[1:]:
        R_s = R0 if not np.any(w_total) else RotationMatrix(so3_exp(s * w_total)) @ R0
        p_s = p0 + s * (X_BT_goal.translation() - p0)
        result = kinematics.solve_ik(RigidTransform(R_s, p_s), q)
        where = "goal" if s == 1.0 else f"{s:.0%} of the way to the goal"
        if not result.success:
            raise GoalRejected(f"{where} is outside the workspace: {result.reason}")
        if not kinematics.within_limits(result.q, limit_margin):
            names = [
                name
                for name, qi, lo, hi in zip(
                    kinematics.joint_names, result.q, kinematics.q_lower, kinematics.q_upper
                )
                if qi < lo + limit_margin or qi > hi - limit_margin
            ]
            raise GoalRejected(f"{where} needs joint(s) {', '.join(names)} beyond their limits")
        q = result.q
    return q

