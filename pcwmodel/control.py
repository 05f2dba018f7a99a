"""Controllers K, D1, D2 and D2X (SPEC section 6).

Every controller runs at the control period on sampled encoder positions only, never on plant truth:
joint rates are encoder increments over the period, the pose is dead reckoning (FK1 for K and D1, FK2 for
D2 and D2X) and the base twist is the forward model applied to the increments.

- K: nu_cmd = nu_d + k e (pose error in B), qdot_cmd = IK(nu_cmd), independent joint-velocity PI servos.
- D1: F = Lambda (nu_dot_d + K_v e_dot + K_p e) + mu (eq. 14), Gamma = scheme 1 (eq. 15).
- D2: the same F, Gamma = scheme 2 (eq. 16).
- D2X: exact inverse dynamics of the module chains (the multibody model under rolling), then the least-norm
  contact forces that give the chassis its wrench, so the internal force is zero even with heavy modules.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np

from .distribution import scheme1_from, scheme2_from
from .dynamics import aom
from .gains import Gains, design
from .kinematics import Odometry, constraint_matrix, forward_matrix, joint_scale, se2_step
from .multibody import Layout, inertial_to_body_acceleration, model
from .robot import Robot
from .scenarios import Trajectory

CONTROLLERS = ("K", "D1", "D2", "D2X")


class ControlError(ValueError):
    """Bad controller input; the message names the input and the value."""


@dataclass
class ControlOutput:
    """One control step's result: torques and the estimates they were computed from."""

    torque: np.ndarray       # interleaved joint torques (N m), before the drives' saturation
    pose_hat: np.ndarray     # odometry pose [X, Y, Theta] (world)
    nu_hat: np.ndarray       # estimated twist in B
    force: np.ndarray        # operational force F requested (zeros for K)


class Controller(abc.ABC):
    """Common part: encoder-based estimation and the tracking errors in frame B."""

    name = "?"
    odometry_model = "FK1"

    def __init__(self, robot: Robot, trajectory: Trajectory, gains: Gains | None = None,
                 period_s: float = 0.004, initial_joints=None, initial_pose=(0.0, 0.0, 0.0)):
        if not (np.isfinite(period_s) and period_s > 0):
            raise ControlError(f"period_s: must be > 0, got {period_s!r}")
        self.robot, self.trajectory, self.period = robot, trajectory, float(period_s)
        self.gains = gains if gains is not None else design(robot, period_s)
        self.odometry = Odometry(robot, self.odometry_model, initial_pose)
        self._last = None if initial_joints is None else np.asarray(initial_joints, float).copy()
        self._d = joint_scale(robot)

    def _check(self, joints) -> np.ndarray:
        joints = np.asarray(joints, dtype=float)
        if joints.shape != (2 * self.robot.n,):
            raise ControlError(f"joints: expected {2 * self.robot.n} positions (interleaved), got shape {joints.shape}")
        bad = ~np.isfinite(joints)
        if bad.any():
            i = int(np.argmax(bad))
            raise ControlError(f"joints[{i}] is {joints[i]!r}; encoder positions must be finite")
        return joints

    def estimate(self, joints):
        """Update odometry from new encoder positions; return (phi, qdot_hat, nu_hat, pose_hat)."""
        joints = self._check(joints)
        if self._last is None:
            self._last = joints.copy()
        dq = joints - self._last
        phi_mid = 0.5 * (joints[0::2] + self._last[0::2])
        self._last = joints.copy()
        fk = forward_matrix(self.robot, phi_mid, self.odometry_model)
        nu_dt = fk @ dq
        self.odometry.pose = se2_step(self.odometry.pose, nu_dt)
        return joints[0::2], dq / self.period, nu_dt / self.period, self.odometry.pose.copy()

    def errors(self, t: float, pose_hat: np.ndarray, nu_hat: np.ndarray):
        """Pose error e, velocity error e_dot, desired twist and acceleration, all in frame B."""
        pos, vel, acc = self.trajectory.evaluate(np.asarray(t))
        c, s = np.cos(pose_hat[2]), np.sin(pose_hat[2])
        rot_t = np.array([[c, s], [-s, c]])
        e = np.empty(3)
        e[:2] = rot_t @ (pos[:2] - pose_hat[:2])
        e[2] = np.arctan2(np.sin(pos[2] - pose_hat[2]), np.cos(pos[2] - pose_hat[2]))
        nu_d = np.concatenate([rot_t @ vel[:2], vel[2:]])
        acc_d = np.concatenate([rot_t @ acc[:2], acc[2:]])  # inertial acceleration expressed in B
        # d/dt of the B-frame position error includes the frame's rotation: -w z x e.
        e_dot = nu_d - nu_hat
        e_dot[0] += nu_hat[2] * e[1]
        e_dot[1] -= nu_hat[2] * e[0]
        return e, e_dot, nu_d, acc_d

    @abc.abstractmethod
    def step(self, t: float, joints) -> ControlOutput:
        """Joint torques for time ``t`` (s) from encoder positions ``joints`` (interleaved, rad)."""


class KinematicController(Controller):
    """K: pose P loop around independent joint-velocity PI servos, FK1 odometry."""

    name = "K"
    odometry_model = "FK1"

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.integral = np.zeros(2 * self.robot.n)

    def step(self, t, joints) -> ControlOutput:
        phi, qdot_hat, nu_hat, pose_hat = self.estimate(joints)
        e, _, nu_d, _ = self.errors(t, pose_hat, nu_hat)
        nu_cmd = nu_d + self.gains.k_kin * e
        qdot_cmd = constraint_matrix(self.robot, phi) @ nu_cmd / self._d
        err = qdot_cmd - qdot_hat
        g = self.gains
        torque = g.joint_kp * err + g.joint_ki * self.integral
        lim = self.robot.torque_limit
        # Conditional integration (anti-windup): freeze a joint's integrator while it is saturated
        # and the error would push it further.
        free = (np.abs(torque) < lim) | (np.sign(err) != np.sign(torque))
        self.integral += np.where(free, err * self.period, 0.0)
        return ControlOutput(torque, pose_hat, nu_hat, np.zeros(3))


class DynamicController(Controller):
    """D1 / D2: AOM inverse dynamics in task space (eq. 14) and a torque distribution scheme."""

    scheme = 1

    def command_acceleration(self, t, pose_hat, nu_hat):
        e, e_dot, _, acc_d = self.errors(t, pose_hat, nu_hat)
        return acc_d + self.gains.kv * e_dot + self.gains.kp * e

    def step(self, t, joints) -> ControlOutput:
        phi, _, nu_hat, pose_hat = self.estimate(joints)
        a_cmd = self.command_acceleration(t, pose_hat, nu_hat)
        lam, mu = aom(self.robot, phi, nu_hat)
        force = lam @ a_cmd + mu
        a = constraint_matrix(self.robot, phi)
        torque = scheme1_from(a, self._d, force) if self.scheme == 1 else scheme2_from(a, self._d, force)
        return ControlOutput(torque, pose_hat, nu_hat, force)


class D1Controller(DynamicController):
    name, odometry_model, scheme = "D1", "FK1", 1


class D2Controller(DynamicController):
    name, odometry_model, scheme = "D2", "FK2", 2


class D2XController(DynamicController):
    """D2X: exact inverse dynamics of chassis and module chains, least-norm contact forces, FK2 odometry."""

    name, odometry_model = "D2X", "FK2"

    def step(self, t, joints) -> ControlOutput:
        phi, _, nu_hat, pose_hat = self.estimate(joints)
        a_cmd = self.command_acceleration(t, pose_hat, nu_hat)
        robot, lay = self.robot, Layout(self.robot.n)
        a = constraint_matrix(robot, phi)
        d = self._d
        # The rolling motion u = T(phi) nu and its derivative for the commanded acceleration.
        qdot = a @ nu_hat / d
        u = np.concatenate([nu_hat, qdot[0::2], qdot[1::2]])
        nu_body_dot = inertial_to_body_acceleration(u, a_cmd)
        delta = 1e-6
        phi_dot = qdot[0::2]
        da = (constraint_matrix(robot, phi + delta * phi_dot) - constraint_matrix(robot, phi - delta * phi_dot)) / (2 * delta)
        qdd = (a @ nu_body_dot + da @ nu_hat) / d
        u_dot = np.concatenate([nu_body_dot, qdd[0::2], qdd[1::2]])
        m, c, _ = model(robot).terms(phi, u)
        need = m @ u_dot + c  # = S^T Gamma + G^T f
        # Base rows: A^T f = need[0:3]; take the least-norm f (no internal force).
        f = a @ np.linalg.solve(a.T @ a, need[0:3])
        # Joint rows: need_phi = Gamma_phi - b f_x, need_rho = Gamma_rho - r f_y.
        torque = lay.u_to_joints(need) + d * f
        return ControlOutput(torque, pose_hat, nu_hat, need[0:3])


def make(name: str, robot: Robot, trajectory: Trajectory, **kwargs) -> Controller:
    """A controller by name: one of "K", "D1", "D2", "D2X"."""
    classes = {"K": KinematicController, "D1": D1Controller, "D2": D2Controller, "D2X": D2XController}
    if name not in classes:
        raise ControlError(f"controller: expected one of {', '.join(CONTROLLERS)}, got {name!r}")
    return classes[name](robot, trajectory, **kwargs)
