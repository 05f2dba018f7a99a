"""Closed-loop simulation: a controller at the control rate driving the plant at the plant rate.

The wiring is explicit: encoders -> controller -> (actuation delay) -> sample-and-hold torques -> plant.
``simulate`` returns a ``SimulationResult`` with time series at the control rate, the SPEC section 5 slip
metrics integrated at the plant rate, and writers for CSV, NPZ and JSON.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .control import CONTROLLERS, make
from .gains import Gains, design
from .kinematics import constraint_matrix
from .plant import Plant
from .robot import Robot
from .scenarios import Scenario, load


class SimulationError(ValueError):
    """Bad simulation settings; the message names the setting and the value."""


@dataclass
class SimulationResult:
    """Time series (at the control rate) and metrics of one closed-loop run.

    Series: t (K,); pose, pose_desired, pose_odometry (K, 3) world [X, Y, Theta]; torque (K, 2N) applied;
    joint_rate (K, 2N) true; joint_rate_measured (K, 2N); steer (K, N) true angles; slip, contact_force
    (K, N, 2) in the C frames; internal_force (K,) norm of (I - A A^+) f (N).
    """

    scenario: str
    controller: str
    robot: Robot
    series: dict[str, np.ndarray]
    metrics: dict
    settings: dict = field(default_factory=dict)

    def __getattr__(self, name):
        series = self.__dict__.get("series", {})
        if name in series:
            return series[name]
        raise AttributeError(name)

    def to_npz(self, path) -> Path:
        path = Path(path)
        np.savez_compressed(path, **self.series)
        return path

    def to_csv(self, path) -> Path:
        """One row per control step; vector series flattened into numbered columns."""
        path = Path(path)
        cols, names = [], []
        for key, arr in self.series.items():
            flat = arr.reshape(arr.shape[0], -1)
            if flat.shape[1] == 1:
                names.append(key)
            else:
                names += [f"{key}_{j}" for j in range(flat.shape[1])]
            cols.append(flat)
        np.savetxt(path, np.hstack(cols), delimiter=",", header=",".join(names), comments="", fmt="%.9g")
        return path

    def metrics_json(self, path) -> Path:
        path = Path(path)
        path.write_text(json.dumps({"scenario": self.scenario, "controller": self.controller,
                                    "settings": self.settings, "metrics": self.metrics}, indent=2))
        return path


def tracking_metrics(pose, pose_desired) -> tuple[dict, dict]:
    """RMS and peak of true - desired pose: x, y in mm (world), theta in mrad."""
    err = pose - pose_desired
    err[:, 2] = np.arctan2(np.sin(err[:, 2]), np.cos(err[:, 2]))
    scale = np.array([1e3, 1e3, 1e3])
    rms = np.sqrt(np.mean(err ** 2, axis=0)) * scale
    peak = np.max(np.abs(err), axis=0) * scale
    keys = ("x_mm", "y_mm", "theta_mrad")
    return dict(zip(keys, map(float, rms))), dict(zip(keys, map(float, peak)))


def simulate(scenario, controller: str = "D2", robot: Robot | None = None, *, plant_step_s: float = 1e-3,
             control_period_s: float = 0.004, delay_periods: int = 1, gains: Gains | None = None,
             duration_s: float | None = None, progress: bool = False) -> SimulationResult:
    """Run ``scenario`` (a name, a TOML path or a Scenario) under ``controller`` ("K", "D1", "D2", "D2X").

    ``delay_periods`` control periods pass between an encoder sample and the torque it produces taking
    effect (one CAN cycle by default, as on the bus). Torques are held between control instants.
    """
    scen: Scenario = load(scenario)
    robot = robot if robot is not None else Robot.default()
    if controller not in CONTROLLERS:
        raise SimulationError(f"controller: expected one of {', '.join(CONTROLLERS)}, got {controller!r}")
    ratio = control_period_s / plant_step_s
    if not (np.isfinite(ratio) and ratio >= 1 and abs(ratio - round(ratio)) < 1e-9):
        raise SimulationError(f"control_period_s: must be a whole multiple of plant_step_s ({plant_step_s!r}), "
                              f"got {control_period_s!r}")
    if not isinstance(delay_periods, int) or delay_periods < 0:
        raise SimulationError(f"delay_periods: must be a non-negative integer, got {delay_periods!r}")
    ratio = int(round(ratio))
    duration = scen.duration_s if duration_s is None else float(duration_s)
    if not (np.isfinite(duration) and duration > 0):
        raise SimulationError(f"duration_s: must be > 0, got {duration_s!r}")

    plant = Plant(robot, plant_step_s)
    traj = scen.trajectory
    pose0 = traj.evaluate(np.asarray(0.0))[0]
    state = plant.initial_state(pose=pose0, phi=scen.initial_steer(robot))
    gains = gains if gains is not None else design(robot, control_period_s, delay_periods=delay_periods)
    ctrl = make(controller, robot, traj, gains=gains, period_s=control_period_s,
                initial_joints=plant.encoders(state), initial_pose=pose0)

    n, steps = robot.n, int(round(duration / control_period_s))
    rec = {k: np.zeros((steps,) + shape) for k, shape in (
        ("t", ()), ("pose", (3,)), ("pose_desired", (3,)), ("pose_odometry", (3,)), ("twist", (3,)),
        ("torque", (2 * n,)), ("torque_command", (2 * n,)), ("joint_rate", (2 * n,)),
        ("joint_rate_measured", (2 * n,)), ("steer", (n,)), ("slip", (n, 2)), ("contact_force", (n, 2)),
        ("internal_force", ()), ("force_command", (3,)))}
    pending = [np.zeros(2 * n) for _ in range(delay_periods)]
    slip_energy = internal_slip_energy = friction_energy = 0.0
    iterations = []
    unconverged = 0
    ticks = range(steps)
    if progress:
        from tqdm import tqdm
        ticks = tqdm(ticks, desc=f"{scen.name} {controller}", unit="step", leave=False)
    lay = plant.layout
    info = None
    prev_joints = plant.encoders(state)
    for k in ticks:
        t = k * control_period_s
        joints = plant.encoders(state)
        out = ctrl.step(t, joints)
        pending.append(out.torque)
        held = plant.saturate(pending.pop(0))
        rec["t"][k] = t
        rec["pose"][k] = state.q[0:3]
        rec["pose_odometry"][k] = out.pose_hat
        rec["twist"][k] = state.u[0:3]
        rec["torque"][k] = held
        rec["torque_command"][k] = out.torque
        rec["joint_rate"][k] = lay.u_to_joints(state.u)
        rec["force_command"][k] = out.force
        rec["steer"][k] = state.q[lay.steer]
        rec["joint_rate_measured"][k] = (joints - prev_joints) / control_period_s
        prev_joints = joints
        for _ in range(ratio):
            state, info = plant.step(state, held)
            slip_energy += info.slip_power * plant_step_s
            internal_slip_energy += info.internal_slip_power * plant_step_s
            friction_energy += info.friction_power * plant_step_s
            iterations.append(info.iterations)
            unconverged += not info.converged
        rec["slip"][k] = info.slip
        rec["contact_force"][k] = info.contact_force
        a = constraint_matrix(robot, state.q[lay.steer])
        f = info.contact_force.ravel()
        rec["internal_force"][k] = np.linalg.norm(f - a @ np.linalg.solve(a.T @ a, a.T @ f))  # |(I - A A^+) f|
        if not np.all(np.isfinite(state.u)):
            raise SimulationError(f"the plant diverged at t = {t:.3f} s (non-finite velocities)")

    rec["pose_desired"] = traj.sample(rec["t"])[0]
    rms, peak = tracking_metrics(rec["pose"], rec["pose_desired"])
    drive, steer = rec["torque"][:, 1::2], rec["torque"][:, 0::2]
    drive_rates = rec["joint_rate"][:, 1::2] * robot.r  # wheel-centre speeds (m/s) are comparable across wheels
    metrics = {
        "tracking_rms": rms, "tracking_peak": peak,
        "odometry_final_error_mm": float(np.linalg.norm(rec["pose_odometry"][-1, :2] - rec["pose"][-1, :2]) * 1e3),
        "torque_spread_nm": {"drive": float(np.mean(np.std(drive, axis=1))), "steer": float(np.mean(np.std(steer, axis=1)))},
        "torque_rms_nm": {"drive": float(np.sqrt(np.mean(drive ** 2))), "steer": float(np.sqrt(np.mean(steer ** 2)))},
        "slip_energy_j": float(slip_energy),
        "internal_slip_energy_j": float(internal_slip_energy),
        "joint_friction_energy_j": float(friction_energy),
        "internal_force_rms_n": float(np.sqrt(np.mean(rec["internal_force"] ** 2))),
        "slip_speed_peak_mps": float(np.max(np.linalg.norm(rec["slip"], axis=2))),
        "drive_speed_spread_rms_mps": float(np.sqrt(np.mean(np.var(drive_rates, axis=1)))),
        "saturated_fraction": float(np.mean(np.abs(rec["torque_command"]) >= robot.torque_limit)),
        "newton_iterations_mean": float(np.mean(iterations)),
        "newton_iterations_max": int(np.max(iterations)),
        "newton_unconverged_steps": int(unconverged),
    }
    settings = {"plant_step_s": plant_step_s, "control_period_s": control_period_s, "delay_periods": delay_periods,
                "duration_s": duration, "robot": robot.name, "gains": {"kp": gains.kp, "kv": gains.kv, "k_kin": gains.k_kin}}
    return SimulationResult(scen.name, controller, robot, rec, metrics, settings)
