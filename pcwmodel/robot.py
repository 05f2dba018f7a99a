"""Robot description: geometry, inertias, friction and actuator limits of a PCW base (SPEC section 7).

A robot is plain data in SI units. It is read from a TOML file whose every field carries its unit in its
name; validation happens once, at construction, and names the offending field and value.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .tomlio import read_packaged, read_toml


class RobotError(ValueError):
    """A robot description is invalid; the message names the field and the bad value."""


def _array(value, n: int | None, name: str) -> np.ndarray:
    if isinstance(value, bool) or (isinstance(value, (list, tuple)) and any(isinstance(v, bool) for v in value)):
        raise RobotError(f"{name}: expected numbers, got {value!r}")
    try:
        arr = np.atleast_1d(np.asarray(value, dtype=float))
    except (TypeError, ValueError):
        raise RobotError(f"{name}: expected a number or a list of numbers, got {value!r}") from None
    if arr.ndim != 1:
        raise RobotError(f"{name}: expected a number or a list of numbers, got {value!r}")
    if n is not None and arr.size == 1:
        arr = np.full(n, arr[0])
    if n is not None and arr.size != n:
        raise RobotError(f"{name}: expected {n} values (one per module), got {arr.size}: {value!r}")
    return arr


@dataclass(frozen=True, eq=False)
class Robot:
    """A PCW base with N modules. Arrays are per module, index i = 0..N-1 (SPEC section 1).

    Attributes (SI units):
        h, beta: steer-axis polar position in frame B (m, rad).
        b, r: caster offset and wheel radius (m).
        chassis_mass, chassis_inertia, chassis_cg: kg, kg m^2 about the CG, (2,) m in B.
        link_mass, link_inertia, link_cg_from_contact: steer link (fork + wheel body): kg, kg m^2, e in m.
        wheel_inertia, steer_rotor_inertia: I_w on rho and J_s on phi (kg m^2).
        mu, eps: tyre friction coefficient and slip regularisation (m/s).
        rolling_resistance: c_rr, torque c_rr N r on each drive joint.
        steer_viscous, steer_coulomb, drive_viscous, drive_coulomb: N m s and N m.
        coulomb_smoothing: w0 (rad/s) of tanh-regularised Coulomb joint friction.
        torque_limit: N m per joint. encoder_counts: counts per joint revolution.
    """

    h: np.ndarray
    beta: np.ndarray
    b: np.ndarray
    r: np.ndarray
    chassis_mass: float = 88.0
    chassis_inertia: float = 6.0
    chassis_cg: np.ndarray = field(default_factory=lambda: np.array([0.02, -0.01]))
    link_mass: float = 3.0
    link_inertia: float = 0.012
    link_cg_from_contact: float = 0.010
    wheel_inertia: float = 0.0150
    steer_rotor_inertia: float = 0.0048
    mu: float = 0.7
    eps: float = 0.005
    rolling_resistance: float = 0.01
    steer_viscous: float = 0.05
    steer_coulomb: float = 0.2
    drive_viscous: float = 0.02
    drive_coulomb: float = 0.1
    coulomb_smoothing: float = 0.01
    torque_limit: float = 15.0
    encoder_counts: int = 4096
    gravity: float = 9.81
    name: str = "robot"

    def __post_init__(self):
        n = np.atleast_1d(self.h).size
        for attr, key in (("h", "geometry.steer_axis_radius_m"), ("beta", "geometry.steer_axis_angle_deg"),
                          ("b", "geometry.caster_offset_m"), ("r", "geometry.wheel_radius_m")):
            arr = _array(getattr(self, attr), n, key)
            arr.setflags(write=False)
            object.__setattr__(self, attr, arr)
        cg = _array(self.chassis_cg, None, "chassis.cg_m")
        if cg.size != 2:
            raise RobotError(f"chassis.cg_m: expected [x, y], got {self.chassis_cg!r}")
        cg.setflags(write=False)
        object.__setattr__(self, "chassis_cg", cg)
        axes = np.column_stack([self.h * np.cos(self.beta), self.h * np.sin(self.beta)])
        axes.setflags(write=False)
        object.__setattr__(self, "_axes", axes)
        self._validate()

    # --- validation -------------------------------------------------------------------------------
    def _validate(self):
        n = self.n
        if n < 2:
            raise RobotError(f"geometry.steer_axis_radius_m: a base needs at least 2 modules, got N = {n}")
        for key, arr in (("geometry.steer_axis_radius_m", self.h), ("geometry.steer_axis_angle_deg", self.beta),
                         ("geometry.caster_offset_m", self.b), ("geometry.wheel_radius_m", self.r),
                         ("chassis.cg_m", self.chassis_cg)):
            bad = ~np.isfinite(arr)
            if bad.any():
                raise RobotError(f"{key}: value must be finite, got {arr[bad][0]!r} (module {int(np.argmax(bad))})")
        for key, arr in (("geometry.steer_axis_radius_m", self.h), ("geometry.caster_offset_m", self.b),
                         ("geometry.wheel_radius_m", self.r)):
            if (arr <= 0).any():
                i = int(np.argmax(arr <= 0))
                raise RobotError(f"{key}: must be > 0, got {arr[i]!r} (module {i})")
        positive = {
            "chassis.mass_kg": self.chassis_mass, "chassis.inertia_kgm2": self.chassis_inertia,
            "steer_link.mass_kg": self.link_mass, "steer_link.inertia_kgm2": self.link_inertia,
            "drive_train.wheel_spin_inertia_kgm2": self.wheel_inertia,
            "drive_train.steer_rotor_inertia_kgm2": self.steer_rotor_inertia,
            "contact.slip_regularisation_mps": self.eps,
            "joint_friction.coulomb_smoothing_radps": self.coulomb_smoothing,
            "actuators.torque_limit_nm": self.torque_limit, "environment.gravity_mps2": self.gravity,
        }
        non_negative = {
            "contact.friction_coefficient": self.mu,  # 0 is a frictionless floor, a valid test case
            "contact.rolling_resistance": self.rolling_resistance,
            "joint_friction.steer_viscous_nms": self.steer_viscous,
            "joint_friction.steer_coulomb_nm": self.steer_coulomb,
            "joint_friction.drive_viscous_nms": self.drive_viscous,
            "joint_friction.drive_coulomb_nm": self.drive_coulomb,
        }
        for key, value in {**positive, **non_negative, "steer_link.cg_from_contact_m": self.link_cg_from_contact}.items():
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
                raise RobotError(f"{key}: must be a finite number, got {value!r}")
        for key, value in positive.items():
            if value <= 0:
                raise RobotError(f"{key}: must be > 0, got {value!r}")
        for key, value in non_negative.items():
            if value < 0:
                raise RobotError(f"{key}: must be >= 0, got {value!r}")
        if not isinstance(self.encoder_counts, int) or isinstance(self.encoder_counts, bool) or self.encoder_counts < 1:
            raise RobotError(f"actuators.encoder_counts_per_rev: must be a positive integer, got {self.encoder_counts!r}")
        axes = self.steer_axes
        if n >= 3:
            # Colinear steer axes: the contact constraints cannot fix the base's rotation about that line.
            d = axes - axes.mean(axis=0)
            if np.linalg.svd(d, compute_uv=False)[-1] < 1e-6 * max(1.0, float(np.abs(d).max())):
                raise RobotError(f"geometry: steer axes are colinear {axes.round(4).tolist()}; "
                                 "a base needs modules that are not on one line")
        dist = np.linalg.norm(axes[:, None, :] - axes[None, :, :], axis=-1) + np.eye(n) * 1e9
        if dist.min() < 1e-9:
            i, j = np.unravel_index(np.argmin(dist), dist.shape)
            raise RobotError(f"geometry: modules {i} and {j} share one steer axis at {axes[i].tolist()}")

    # --- derived quantities -------------------------------------------------------------------------
    @property
    def n(self) -> int:
        """Number of modules N."""
        return int(self.h.size)

    @property
    def steer_axes(self) -> np.ndarray:
        """(N, 2) steer-axis positions h_i [cos beta_i, sin beta_i] in B (m)."""
        return self._axes

    @property
    def total_mass(self) -> float:
        """Chassis plus all steer links (kg)."""
        return self.chassis_mass + self.n * self.link_mass

    @property
    def normal_load(self) -> np.ndarray:
        """Static normal load per wheel N_i (N): the weight shared equally."""
        return np.full(self.n, self.total_mass * self.gravity / self.n)

    # --- construction ---------------------------------------------------------------------------------
    @classmethod
    def default(cls) -> "Robot":
        """The default robot of SPEC section 7, read from the TOML file shipped with the package."""
        return cls.from_dict(read_packaged("data/robots/default.toml"), source="default.toml")

    @classmethod
    def from_toml(cls, path: str | Path) -> "Robot":
        """Read and validate a robot TOML file (see data/robots/default.toml for every field)."""
        return cls.from_dict(read_toml(path, RobotError, "robot"), source=str(path))

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "<dict>") -> "Robot":
        """Build from the nested TOML layout; unknown keys are rejected so typos cannot pass silently."""
        known = {
            "geometry": {"steer_axis_radius_m": "h", "steer_axis_angle_deg": "beta",
                         "caster_offset_m": "b", "wheel_radius_m": "r"},
            "chassis": {"mass_kg": "chassis_mass", "inertia_kgm2": "chassis_inertia", "cg_m": "chassis_cg"},
            "steer_link": {"mass_kg": "link_mass", "inertia_kgm2": "link_inertia",
                           "cg_from_contact_m": "link_cg_from_contact"},
            "drive_train": {"wheel_spin_inertia_kgm2": "wheel_inertia",
                            "steer_rotor_inertia_kgm2": "steer_rotor_inertia"},
            "contact": {"friction_coefficient": "mu", "slip_regularisation_mps": "eps",
                        "rolling_resistance": "rolling_resistance"},
            "joint_friction": {"steer_viscous_nms": "steer_viscous", "steer_coulomb_nm": "steer_coulomb",
                               "drive_viscous_nms": "drive_viscous", "drive_coulomb_nm": "drive_coulomb",
                               "coulomb_smoothing_radps": "coulomb_smoothing"},
            "actuators": {"torque_limit_nm": "torque_limit", "encoder_counts_per_rev": "encoder_counts"},
            "environment": {"gravity_mps2": "gravity"},
        }
        kwargs: dict[str, Any] = {}
        for key, value in data.items():
            if key == "name":
                kwargs["name"] = str(value)
                continue
            if key not in known:
                raise RobotError(f"{source}: unknown section [{key}] (known: {', '.join(known)})")
            if not isinstance(value, dict):
                raise RobotError(f"{source}: [{key}] must be a table, got {value!r}")
            for sub, v in value.items():
                if sub not in known[key]:
                    raise RobotError(f"{source}: unknown field {key}.{sub} (known: {', '.join(known[key])})")
                kwargs[known[key][sub]] = v
        for key in ("steer_axis_radius_m", "steer_axis_angle_deg", "caster_offset_m", "wheel_radius_m"):
            if known["geometry"][key] not in kwargs:
                raise RobotError(f"{source}: missing field geometry.{key}")
        try:
            beta = _array(kwargs["beta"], None, "geometry.steer_axis_angle_deg")
            kwargs["beta"] = np.deg2rad(beta)
            n = beta.size
            kwargs["h"] = _array(kwargs["h"], n, "geometry.steer_axis_radius_m")
            for attr in ("chassis_mass", "chassis_inertia", "link_mass", "link_inertia", "link_cg_from_contact",
                         "wheel_inertia", "steer_rotor_inertia", "mu", "eps", "rolling_resistance",
                         "steer_viscous", "steer_coulomb", "drive_viscous", "drive_coulomb",
                         "coulomb_smoothing", "torque_limit", "gravity"):
                if attr in kwargs and isinstance(kwargs[attr], int) and not isinstance(kwargs[attr], bool):
                    kwargs[attr] = float(kwargs[attr])
            return cls(**kwargs)
        except (TypeError, ValueError) as exc:
            if isinstance(exc, RobotError):
                raise RobotError(f"{source}: {exc}") from None
            raise RobotError(f"{source}: {exc}") from None

    def to_dict(self) -> dict[str, Any]:
        """The nested TOML layout (inverse of from_dict)."""
        return {
            "name": self.name,
            "geometry": {"steer_axis_radius_m": self.h.tolist(), "steer_axis_angle_deg": np.rad2deg(self.beta).tolist(),
                         "caster_offset_m": self.b.tolist(), "wheel_radius_m": self.r.tolist()},
            "chassis": {"mass_kg": self.chassis_mass, "inertia_kgm2": self.chassis_inertia,
                        "cg_m": self.chassis_cg.tolist()},
            "steer_link": {"mass_kg": self.link_mass, "inertia_kgm2": self.link_inertia,
                           "cg_from_contact_m": self.link_cg_from_contact},
            "drive_train": {"wheel_spin_inertia_kgm2": self.wheel_inertia,
                            "steer_rotor_inertia_kgm2": self.steer_rotor_inertia},
            "contact": {"friction_coefficient": self.mu, "slip_regularisation_mps": self.eps,
                        "rolling_resistance": self.rolling_resistance},
            "joint_friction": {"steer_viscous_nms": self.steer_viscous, "steer_coulomb_nm": self.steer_coulomb,
                               "drive_viscous_nms": self.drive_viscous, "drive_coulomb_nm": self.drive_coulomb,
                               "coulomb_smoothing_radps": self.coulomb_smoothing},
            "actuators": {"torque_limit_nm": self.torque_limit, "encoder_counts_per_rev": self.encoder_counts},
            "environment": {"gravity_mps2": self.gravity},
        }

    def replace(self, **changes) -> "Robot":
        """A validated copy with some attributes changed (e.g. ``robot.replace(b=0.02)``)."""
        return dataclasses.replace(self, **changes)

    def without_joint_friction(self) -> "Robot":
        """The same robot with frictionless joints and no rolling resistance."""
        return self.replace(steer_viscous=0.0, steer_coulomb=0.0, drive_viscous=0.0, drive_coulomb=0.0,
                            rolling_resistance=0.0)
