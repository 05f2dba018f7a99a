"""Plots of simulation results (matplotlib, headless). Each function writes one PNG and returns its path."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

WHEELS = ("wheel 0", "wheel 1", "wheel 2", "wheel 3")
COLORS = {"K": "tab:red", "D1": "tab:blue", "D2": "tab:green", "D2X": "tab:purple"}


def _save(fig, path) -> Path:
    path = Path(path)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def tracking_error(results, path, window=None, title="Tracking error (true - desired)") -> Path:
    """x, y (mm) and theta (mrad) error over time, one curve per result; ``window`` = (t0, t1) to zoom."""
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for res in results:
        err = res.pose - res.pose_desired
        err[:, 2] = np.arctan2(np.sin(err[:, 2]), np.cos(err[:, 2]))
        sel = slice(None) if window is None else (res.t >= window[0]) & (res.t <= window[1])
        for k, (ax, label) in enumerate(zip(axes, ("x error (mm)", "y error (mm)", "theta error (mrad)"))):
            ax.plot(res.t[sel], 1e3 * err[sel, k], color=COLORS.get(res.controller), lw=1, label=res.controller)
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
    axes[0].legend(ncol=4, fontsize=8)
    axes[0].set_title(title)
    axes[-1].set_xlabel("time (s)")
    return _save(fig, path)


def pose(result, path) -> Path:
    """Path in the plane (desired, true, odometry) and the heading over time."""
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(10, 4.5))
    for series, style, label in ((result.pose_desired, "k--", "desired"), (result.pose, "C0-", "true"),
                                 (result.pose_odometry, "C1:", "odometry")):
        ax.plot(series[:, 0], series[:, 1], style, lw=1.2, label=label)
        ax2.plot(result.t, np.rad2deg(series[:, 2]), style, lw=1.2, label=label)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("X (m)")
    ax.set_ylabel("Y (m)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    ax.set_title(f"{result.scenario} / {result.controller}: path")
    ax2.set_xlabel("time (s)")
    ax2.set_ylabel("Theta (deg)")
    ax2.grid(alpha=0.3)
    return _save(fig, path)


def torques(results, path, joint: str = "drive") -> Path:
    """Applied torques of one joint kind ("drive" or "steer") for the 4 wheels, one panel per result."""
    k = 1 if joint == "drive" else 0
    fig, axes = plt.subplots(len(results), 1, figsize=(8, 2.2 * len(results) + 0.6), sharex=True, squeeze=False)
    for ax, res in zip(axes[:, 0], results):
        for i in range(res.robot.n):
            ax.plot(res.t, res.torque[:, 2 * i + k], lw=0.8, label=f"wheel {i}")
        ax.set_ylabel(f"{res.controller}\n{joint} torque (N m)")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(ncol=4, fontsize=8)
    axes[-1, 0].set_xlabel("time (s)")
    return _save(fig, path)


def slip(results, path) -> Path:
    """Per-wheel slip speed |s_i| and measured drive rates, one row per result."""
    fig, axes = plt.subplots(len(results), 2, figsize=(11, 2.2 * len(results) + 0.6), sharex=True, squeeze=False)
    for row, res in zip(axes, results):
        speed = np.linalg.norm(res.slip, axis=2)
        for i in range(res.robot.n):
            row[0].plot(res.t, 1e3 * speed[:, i], lw=0.8, label=f"wheel {i}")
            row[1].plot(res.t, res.joint_rate_measured[:, 2 * i + 1], lw=0.8, label=f"wheel {i}")
        row[0].set_ylabel(f"{res.controller}\nslip speed (mm/s)")
        row[1].set_ylabel("measured drive rate (rad/s)")
        for ax in row:
            ax.grid(alpha=0.3)
    axes[0, 0].legend(ncol=4, fontsize=8)
    axes[-1, 0].set_xlabel("time (s)")
    axes[-1, 1].set_xlabel("time (s)")
    return _save(fig, path)


def steer_angles(results, path) -> Path:
    """True steer angles (deg, unwrapped) over time: caster flips show as 180 deg swings."""
    fig, axes = plt.subplots(len(results), 1, figsize=(8, 2.0 * len(results) + 0.6), sharex=True, squeeze=False)
    for ax, res in zip(axes[:, 0], results):
        for i in range(res.robot.n):
            ax.plot(res.t, np.rad2deg(res.steer[:, i]), lw=0.9, label=f"wheel {i}")
        ax.set_ylabel(f"{res.controller}\nsteer (deg)")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(ncol=4, fontsize=8)
    axes[-1, 0].set_xlabel("time (s)")
    return _save(fig, path)


def result_plots(result, folder) -> list[Path]:
    """The standard set for one run: pose, tracking error, torques, slip, steer angles."""
    folder = Path(folder)
    return [pose(result, folder / "pose.png"),
            tracking_error([result], folder / "tracking_error.png"),
            torques([result], folder / "torque_drive.png", "drive"),
            torques([result], folder / "torque_steer.png", "steer"),
            slip([result], folder / "slip.png"),
            steer_angles([result], folder / "steer.png")]
