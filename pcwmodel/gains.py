"""Controller gain design with python-control (SPEC section 6; written up in docs/control-design.md).

Dynamic controllers (D1, D2, D2X): with exact inverse dynamics each task axis is a double integrator
e_dd = u. Its state feedback u = -[K_p, K_v] [e, e_d] is placed by Ackermann's formula at a double pole
-omega_n (critical damping), then checked in discrete time: zero-order hold at T_c, velocity from the
backward difference of positions (what encoder increments give), and the actuation delay of the CAN cycle.

Kinematic controller (K): an outer pose loop nu_cmd = nu_d + k e around joint-velocity PI servos. An inner
loop of bandwidth omega_v = 2 zeta omega_n and an outer gain k = omega_n^2 / omega_v give the characteristic
polynomial s^2 + 2 zeta omega_n s + omega_n^2: the same closed-loop poles as the dynamic controllers, which
is how K and D are compared at equal bandwidth.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import control as ct
import numpy as np

from .dynamics import aom
from .kinematics import constraint_matrix, joint_scale, trailing_steer
from .robot import Robot


@dataclass
class Gains:
    """Designed gains and the figures that justify them.

    kp (1/s^2), kv (1/s): task-space PD of D1/D2/D2X. k_kin (1/s): outer pose gain of K.
    joint_kp (N m s/rad), joint_ki (N m/rad): K's per-joint velocity PI, interleaved.
    """

    kp: float
    kv: float
    k_kin: float
    joint_kp: np.ndarray
    joint_ki: np.ndarray
    period_s: float
    delay_periods: int
    report: dict = field(default_factory=dict)


def _discrete_margins(loop) -> dict:
    gm, pm, _, wpc, wgc, _ = ct.stability_margins(loop)
    poles = ct.poles(ct.feedback(loop, 1))
    return {"gain_margin_db": float(20 * np.log10(gm)) if np.isfinite(gm) and gm > 0 else float("inf"),
            "phase_margin_deg": float(pm), "crossover_rad_s": float(wgc),
            "max_closed_loop_pole_radius": float(np.max(np.abs(poles)))}


def design(robot: Robot, period_s: float = 0.004, omega_n: float = 10.0, damping: float = 1.0,
           delay_periods: int = 1, phi=None) -> Gains:
    """Design all controllers' gains for ``robot`` at control period ``period_s``.

    ``omega_n`` (rad/s) and ``damping`` set the common closed-loop poles; ``delay_periods`` is the actuation
    delay (one CAN cycle by default) used in the margin checks; ``phi`` the configuration at which K's joint
    gains are sized (default: wheels trailing along +y).
    """
    if not (np.isfinite(period_s) and period_s > 0):
        raise ValueError(f"period_s: must be > 0, got {period_s!r}")
    if not (np.isfinite(omega_n) and omega_n > 0) or not (np.isfinite(damping) and damping > 0):
        raise ValueError(f"omega_n, damping: must be > 0, got {omega_n!r}, {damping!r}")
    # --- dynamic controllers: double integrator, Ackermann pole placement --------------------------------
    a = np.array([[0.0, 1.0], [0.0, 0.0]])
    b = np.array([[0.0], [1.0]])
    p1 = -damping * omega_n + omega_n * np.sqrt(complex(damping ** 2 - 1))
    p2 = -damping * omega_n - omega_n * np.sqrt(complex(damping ** 2 - 1))
    k = np.real(np.asarray(ct.acker(a, b, [p1, p2]))).ravel()
    kp, kv = float(k[0]), float(k[1])

    t = period_s
    z = ct.tf([1, 0], [1], t)
    plant_pos = ct.c2d(ct.tf([1], [1, 0, 0]), t, method="zoh")  # force/mass -> position
    delay = ct.tf([1], [1] + [0] * delay_periods, t) if delay_periods else 1
    pd = kp + kv * (z - 1) / (t * z)  # velocity by backward difference of positions
    dyn_loop = ct.minreal(pd * plant_pos * delay, verbose=False)
    report = {"dynamic": {"kp_1_s2": kp, "kv_1_s": kv, **_discrete_margins(dyn_loop)}}
    cont_d = ct.feedback(ct.tf([kv, kp], [1, 0, 0]), 1)
    report["dynamic"]["closed_loop_poles"] = [complex(p).real for p in ct.poles(cont_d)]
    report["dynamic"]["bandwidth_rad_s"] = float(ct.bandwidth(cont_d))

    # --- kinematic controller: joint-velocity PI inside a pose P loop ------------------------------------
    omega_v = 2 * damping * omega_n
    k_kin = omega_n ** 2 / omega_v
    omega_i = omega_v / 10.0  # PI zero a decade below the velocity-loop crossover
    if phi is None:
        phi = trailing_steer(robot, [0.0, 1.0, 0.0])
    amat = constraint_matrix(robot, phi)
    jac = amat / joint_scale(robot)[:, None]
    lam, _ = aom(robot, phi, np.zeros(3))
    pinv_t = jac @ np.linalg.inv(jac.T @ jac)
    joint_inertia = np.diag(pinv_t @ lam @ pinv_t.T)  # min-norm joint-space inertia, diagonal
    # Independent servos drop the off-diagonal coupling; scale so the base-level velocity loop has
    # eigenvalues of geometric mean omega_v (the off-diagonal terms are what the joints then fight over).
    base_rates = np.linalg.eigvals(np.linalg.solve(lam, jac.T @ np.diag(omega_v * joint_inertia) @ jac)).real
    scale = omega_v / np.exp(np.mean(np.log(base_rates)))
    joint_kp = omega_v * scale * joint_inertia
    joint_ki = omega_i * joint_kp
    rates = base_rates * scale
    # Margin of the fastest base direction: integrator plant rate/s with the PI, ZOH, delay.
    worst = float(rates.max())
    pi = 1 + omega_i * t * z / (z - 1)
    vel_plant = ct.c2d(ct.tf([worst], [1, 0, 0]), t, method="zoh") * (z - 1) / (t * z)
    kin_inner = ct.minreal(pi * vel_plant * delay, verbose=False)
    outer = ct.feedback(ct.tf([k_kin * omega_v], [1, omega_v, 0]), 1)
    report["kinematic"] = {
        "k_kin_1_s": k_kin, "velocity_loop_rad_s": omega_v, "pi_zero_rad_s": omega_i,
        "base_velocity_loop_rates_rad_s": sorted(rates.tolist()),
        "inner_loop": _discrete_margins(kin_inner),
        "closed_loop_poles": [complex(p).real for p in ct.poles(outer)],
        "bandwidth_rad_s": float(ct.bandwidth(outer)),
    }
    return Gains(kp=kp, kv=kv, k_kin=k_kin, joint_kp=joint_kp, joint_ki=joint_ki, period_s=period_s,
                 delay_periods=delay_periods, report=report)
