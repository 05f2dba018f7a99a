"""Torque distribution: joint torques Gamma that produce an operational force F (paper eqs. 15-16).

Both schemes satisfy the force/velocity duality J^T Gamma = F with J = B^-1 A; they differ in which norm
they minimise over the (2N - 3)-dimensional null space.
"""

from __future__ import annotations

import numpy as np

from .kinematics import check_finite, constraint_matrix, joint_scale
from .robot import Robot


def _inputs(robot: Robot, phi, force):
    phi = check_finite("phi", phi, (robot.n,))
    force = check_finite("F", force, (3,))
    return constraint_matrix(robot, phi), joint_scale(robot), force


def scheme1_from(a: np.ndarray, d: np.ndarray, force: np.ndarray) -> np.ndarray:
    """Scheme 1 for a precomputed A and diag(B) = d (no input checks; for inner loops)."""
    j = a / d[:, None]
    return j @ np.linalg.solve(j.T @ j, force)


def scheme2_from(a: np.ndarray, d: np.ndarray, force: np.ndarray) -> np.ndarray:
    """Scheme 2 for a precomputed A and diag(B) = d (no input checks; for inner loops)."""
    return d * (a @ np.linalg.solve(a.T @ a, force))


def scheme1(robot: Robot, phi, force) -> np.ndarray:
    """Scheme 1 (eq. 15): Gamma = J (J^T J)^-1 F, the least-norm joint torques with J^T Gamma = F."""
    return scheme1_from(*_inputs(robot, phi, force))


def scheme2(robot: Robot, phi, force) -> np.ndarray:
    """Scheme 2 (eq. 16): Gamma = B A (A^T A)^-1 F = B f*, with f* the least-norm contact forces, A^T f = F.

    Quasi-statically (massless wheels) the contact forces B^-1 Gamma then have no internal component.
    """
    return scheme2_from(*_inputs(robot, phi, force))


def contact_forces(robot: Robot, gamma) -> np.ndarray:
    """Quasi-static contact forces in the C frames, f = B^-1 Gamma (2N,), [f_x0, f_y0, f_x1, ...] (N)."""
    gamma = check_finite("Gamma", gamma, (2 * robot.n,))
    return gamma / joint_scale(robot)


def internal_projector(a: np.ndarray) -> np.ndarray:
    """I - A A^+: projects contact forces onto the internal (squeezing) subspace, dimension 2N - 3.

    A has full column rank for every steer configuration of a valid robot, so A^+ = (A^T A)^-1 A^T.
    """
    return np.eye(a.shape[0]) - a @ np.linalg.solve(a.T @ a, a.T)


def internal_forces(robot: Robot, phi, gamma) -> np.ndarray:
    """Internal part of the quasi-static contact forces, f_int = (I - A A^+) B^-1 Gamma (2N,), N."""
    phi = check_finite("phi", phi, (robot.n,))
    gamma = check_finite("Gamma", gamma, (2 * robot.n,))
    a = constraint_matrix(robot, phi)
    return internal_projector(a) @ (gamma / joint_scale(robot))
