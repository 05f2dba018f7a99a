"""The plant: the base's multibody model on a floor with regularised Coulomb tyres (SPEC section 5).

Slip is emergent: each wheel's material contact point slides with velocity s_i = A_i nu - B_i qdot_i (the
residual of eq. 4) and the floor pushes back with f_i = -mu N_i s_i / sqrt(|s_i|^2 + eps^2). The contact
law is stiff (eigenvalues ~1e4 1/s), so each step is fully implicit in the velocities:

    u_next = argmin Phi(u),  Phi = 1/2 (u - u_n)^T M (u - u_n) - h Q0 . u + h sum mu N_i sqrt(|G_i u|^2 + eps^2)
                                   + h sum_j (1/2 c_j u_j^2 + F_j w0 log cosh(u_j / w0)),

a strictly convex problem solved by Newton's method with an Armijo line search; then q += h u_next
(the pose on SE(2)). Q0 = joint torques - c(q_n, u_n).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg.lapack import dposv as _posv

from .kinematics import se2_step
from .multibody import Layout, model
from .robot import Robot


class PlantError(ValueError):
    """Bad input to the plant; the message names the input and the value."""


@dataclass
class PlantState:
    """Plain-data plant state.

    q = [X, Y, Theta, phi_0..phi_{N-1}, rho_0..rho_{N-1}] (m, rad), world pose then joints.
    u = [v_x, v_y, w, phi_dot_0.., rho_dot_0..] with (v_x, v_y, w) the base twist in B (m/s, rad/s).
    """

    q: np.ndarray
    u: np.ndarray
    t: float = 0.0

    def copy(self) -> "PlantState":
        return PlantState(self.q.copy(), self.u.copy(), self.t)

    @property
    def pose(self) -> np.ndarray:
        return self.q[0:3]

    @property
    def nu(self) -> np.ndarray:
        return self.u[0:3]

    def phi(self, n: int) -> np.ndarray:
        return self.q[3:3 + n]


@dataclass
class StepInfo:
    """What one plant step produced: the implicit step's contact state (new speeds, start-of-step angles)."""

    torque: np.ndarray        # applied (saturated) joint torques, interleaved (N m)
    slip: np.ndarray          # (N, 2) slip velocity of each contact point in its C frame (m/s)
    contact_force: np.ndarray  # (N, 2) floor force on each wheel in its C frame (N)
    slip_power: float         # sum -f . s >= 0 (W)
    internal_slip_power: float  # the part of slip_power from wheels disagreeing (W), 0 <= it <= slip_power
    friction_power: float     # power dissipated in joint friction and rolling resistance (W)
    iterations: int           # Newton iterations used
    converged: bool = True    # False if the iteration cap was hit (the step is then the last iterate)


class Plant:
    """Steps a ``PlantState`` forward by ``step_s`` under held joint torques.

    The plant owns only constants derived from the robot; the state is passed in and a new one returned.
    """

    def __init__(self, robot: Robot, step_s: float = 1e-3, tolerance: float = 1e-9, max_iterations: int = 30):
        if not (np.isfinite(step_s) and step_s > 0):
            raise PlantError(f"step_s: must be a positive number of seconds, got {step_s!r}")
        self.robot, self.h = robot, float(step_s)
        self.tolerance, self.max_iterations = tolerance, max_iterations
        # Newton steps smaller than this (m/s, rad/s) are taken without a line search: far below eps and w0.
        self.trust_step = 0.02 * min(robot.eps, robot.coulomb_smoothing)
        self.layout = lay = Layout(robot.n)
        self.mu_n = robot.mu * robot.normal_load
        n = robot.n
        self.viscous = np.zeros(lay.size)
        self.viscous[lay.steer] = robot.steer_viscous
        self.viscous[lay.drive] = robot.drive_viscous
        self.coulomb = np.zeros(lay.size)
        self.coulomb[lay.steer] = robot.steer_coulomb
        self.coulomb[lay.drive] = robot.drive_coulomb + robot.rolling_resistance * robot.normal_load * robot.r
        self.w0 = robot.coulomb_smoothing
        self.eps2 = robot.eps ** 2
        self.count_per_rad = robot.encoder_counts / (2 * np.pi)
        self._n = n
        self._model = model(robot)
        self._diag = np.diag_indices(lay.size)
        self._log2 = np.log(2.0)

    # --- construction of states -----------------------------------------------------------------------
    def initial_state(self, pose=(0.0, 0.0, 0.0), phi=None, rho=None, nu=(0.0, 0.0, 0.0)) -> PlantState:
        """A rolling state at ``pose`` with steer angles ``phi`` (default: all 0) and base twist ``nu``."""
        from .kinematics import inverse

        n, lay = self._n, self.layout
        for key, value, size in (("pose", pose, 3), ("phi", phi, n), ("rho", rho, n), ("nu", nu, 3)):
            if value is None:
                continue
            arr = np.asarray(value, dtype=float)
            if arr.shape != (size,) or not np.all(np.isfinite(arr)):
                raise PlantError(f"initial state: {key} must be {size} finite numbers, got {value!r}")
        q = np.zeros(lay.size)
        q[0:3] = pose
        q[lay.steer] = np.zeros(n) if phi is None else phi
        q[lay.drive] = np.zeros(n) if rho is None else rho
        u = np.zeros(lay.size)
        u[0:3] = nu
        qdot = inverse(self.robot, q[lay.steer], nu)
        u[lay.steer], u[lay.drive] = qdot[0::2], qdot[1::2]
        if not np.all(np.isfinite(q)):
            raise PlantError(f"initial state: non-finite pose or joint angle {q.tolist()}")
        return PlantState(q, u, 0.0)

    # --- sensors ------------------------------------------------------------------------------------------
    def encoders(self, state: PlantState) -> np.ndarray:
        """Quantised joint positions, interleaved [phi_0, rho_0, ...] (rad), as the drives report them."""
        joints = self.layout.u_to_joints(np.concatenate([np.zeros(3), state.q[3:]]))
        return np.round(joints * self.count_per_rad) / self.count_per_rad

    # --- the step -------------------------------------------------------------------------------------------
    def saturate(self, torque) -> np.ndarray:
        torque = np.asarray(torque, dtype=float)
        if torque.shape != (2 * self._n,):
            raise PlantError(f"torque: expected {2 * self._n} joint torques (interleaved), got shape {torque.shape}")
        bad = ~np.isfinite(torque)
        if bad.any():
            i = int(np.argmax(bad))
            raise PlantError(f"torque[{i}] ({'steer' if i % 2 == 0 else 'drive'} joint of module {i // 2}) "
                             f"is {torque[i]!r}; torques must be finite")
        lim = self.robot.torque_limit
        return np.clip(torque, -lim, lim)

    def step(self, state: PlantState, torque) -> tuple[PlantState, StepInfo]:
        """Advance one step with joint torques ``torque`` (interleaved, N m; saturated at the limit)."""
        gamma = self.saturate(torque)
        lay, h = self.layout, self.h
        phi = state.q[lay.steer]
        m, c, g = self._model.terms(phi, state.u)
        u_n = state.u
        q0 = lay.joints_to_u(gamma) - c
        mu_n, eps2, visc, coul, w0 = self.mu_n, self.eps2, self.viscous, self.coulomb, self.w0
        gx, gy = g[0::2], g[1::2]
        log2 = self._log2

        def objective(u, sx, sy):
            du = u - u_n
            x = np.abs(u) / w0
            logcosh = x + np.log1p(np.exp(-2.0 * x)) - log2
            return (0.5 * du @ (m @ du) - h * (q0 @ u) + h * (mu_n @ np.sqrt(sx * sx + sy * sy + eps2))
                    + h * (0.5 * visc @ (u * u) + (coul * w0) @ logcosh))

        u = u_n.copy()
        sx, sy = gx @ u, gy @ u
        phi_u = None  # evaluated only when a line search needs it
        # Convergence test before paying for a Hessian: the gradient scaled by 1/M_jj estimates the
        # remaining Newton step (conservatively, as the Hessian's diagonal is at least M's).
        inv_diag_m = 1.0 / np.diag(m)
        iterations, converged = 0, False
        for iterations in range(1, self.max_iterations + 1):
            rho = np.sqrt(sx * sx + sy * sy + eps2)
            k = mu_n / rho
            th = np.tanh(u / w0)
            grad = m @ (u - u_n) - h * q0 + h * ((k * sx) @ gx + (k * sy) @ gy + visc * u + coul * th)
            if iterations > 1 and (np.abs(grad) * inv_diag_m).max() < self.tolerance * (1.0 + np.abs(u).max()):
                iterations -= 1  # count Newton solves
                converged = True
                break
            # Hessian of the tyre term: G^T blockdiag(k_i (I - s_i s_i^T / rho_i^2)) G.
            gs = (np.sqrt(k) / rho)[:, None] * (sx[:, None] * gx + sy[:, None] * gy)
            hess = m + h * ((gx.T * k) @ gx + (gy.T * k) @ gy - gs.T @ gs)
            hess[self._diag] += h * (visc + coul * (1.0 - th * th) / w0)
            _, d, info_ = _posv(hess, -grad)  # the Hessian is symmetric positive definite: Cholesky
            if info_ != 0:  # not expected; keep the step well defined anyway
                d = np.linalg.solve(hess, -grad)
            if np.abs(d).max() < self.trust_step:
                # Inside the quadratic region (steps far below eps and w0): take the full Newton step.
                u = u + d
                sx, sy = gx @ u, gy @ u
                phi_u = None
                continue
            if phi_u is None:
                phi_u = objective(u, sx, sy)
            slope = grad @ d
            alpha = 1.0
            while True:  # Armijo backtracking; Phi is strictly convex so this terminates
                u_try = u + alpha * d
                sx_t, sy_t = gx @ u_try, gy @ u_try
                phi_try = objective(u_try, sx_t, sy_t)
                if phi_try <= phi_u + 1e-4 * alpha * slope or alpha < 1e-8:
                    break
                alpha *= 0.5
            u, phi_u, sx, sy = u_try, phi_try, sx_t, sy_t

        s = np.column_stack([sx, sy])
        f = -(mu_n / np.sqrt(sx * sx + sy * sy + eps2))[:, None] * s
        q = state.q.copy()
        q[0:3] = se2_step(state.q[0:3], h * u[0:3])
        q[3:] += h * u[3:]
        friction_power = float(visc @ (u * u) + coul @ (u * np.tanh(u / w0)))
        # Split the slip power sum k_i |s_i|^2 (f_i = -k_i s_i) into a rigid part, the slip explained by one
        # common base-motion error (projection on range(A) in the k-weighted metric), and an internal part,
        # the wheels disagreeing. Both are non-negative and they add up exactly.
        a = g[:, 0:3]
        s_flat, f_flat = s.ravel(), f.ravel()
        kk = np.repeat(mu_n / np.sqrt(sx * sx + sy * sy + eps2), 2)
        if kk[0] > 0:
            s_int = s_flat - a @ np.linalg.solve(a.T @ (kk[:, None] * a), a.T @ (kk * s_flat))
        else:  # frictionless floor: no slip power to split
            s_int = np.zeros_like(s_flat)
        info = StepInfo(torque=gamma, slip=s, contact_force=f, slip_power=float(-(f_flat @ s_flat)),
                        internal_slip_power=float(kk @ (s_int * s_int)), friction_power=friction_power,
                        iterations=iterations, converged=converged)
        return PlantState(q, u, state.t + h), info
