"""Robot description: default values (SPEC section 7), TOML validation and round trips."""

import math
import re

import numpy as np
import pytest

from pcwmodel import Robot, RobotError
from physics_ref import random_robot

GOOD_TOML = """\
name = "test"

[geometry]
steer_axis_radius_m = [0.30, 0.30, 0.30, 0.30]
steer_axis_angle_deg = [45.0, 135.0, 225.0, 315.0]
caster_offset_m = 0.040
wheel_radius_m = 0.075

[chassis]
mass_kg = 88.0
inertia_kgm2 = 6.0
cg_m = [0.02, -0.01]

[steer_link]
mass_kg = 3.0
inertia_kgm2 = 0.012
cg_from_contact_m = 0.010

[contact]
friction_coefficient = 0.7
"""


def write(tmp_path, text, name="robot.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def replace_line(text, key, new_line):
    """Replace the line that assigns ``key`` (first occurrence)."""
    pattern = re.compile(rf"^{re.escape(key)}\s*=.*$", re.M)
    assert pattern.search(text), key
    return pattern.sub(new_line, text, count=1)


# --- default robot ---------------------------------------------------------------------------------------


def test_default_geometry(default_robot):
    r = default_robot
    assert r.n == 4
    np.testing.assert_allclose(r.h, 0.30, rtol=0, atol=1e-15)
    np.testing.assert_allclose(np.rad2deg(r.beta), [45, 135, 225, 315], atol=1e-12)
    np.testing.assert_allclose(r.b, 0.040, atol=1e-15)
    np.testing.assert_allclose(r.r, 0.075, atol=1e-15)
    # square layout: steer axes at (+-0.3/sqrt2, +-0.3/sqrt2)
    s = 0.30 / math.sqrt(2)
    np.testing.assert_allclose(np.abs(r.steer_axes), s, atol=1e-14)
    np.testing.assert_allclose(r.steer_axes.sum(axis=0), 0.0, atol=1e-14)


def test_default_masses_and_loads(default_robot):
    r = default_robot
    assert r.chassis_mass == pytest.approx(88.0)
    assert r.link_mass == pytest.approx(3.0)
    assert r.total_mass == pytest.approx(100.0)
    # N_i = 100 kg * 9.81 / 4 = 245.25 N
    np.testing.assert_allclose(r.normal_load, 100.0 * 9.81 / 4, rtol=1e-12)
    assert abs(r.normal_load[0] - 245.0) < 1.0
    assert r.normal_load.sum() == pytest.approx(r.total_mass * r.gravity)


def test_default_other_parameters(default_robot):
    r = default_robot
    assert r.chassis_inertia == pytest.approx(6.0)
    np.testing.assert_allclose(r.chassis_cg, [0.02, -0.01])
    assert r.link_inertia == pytest.approx(0.012)
    # link CG 0.030 m from the steer axis, e = b - 0.030 = 0.010 m from the contact
    assert r.link_cg_from_contact == pytest.approx(0.010)
    np.testing.assert_allclose(r.b - r.link_cg_from_contact, 0.030, atol=1e-15)
    assert r.wheel_inertia == pytest.approx(0.0150)
    assert r.steer_rotor_inertia == pytest.approx(0.0048)
    assert r.mu == pytest.approx(0.7)
    assert r.eps == pytest.approx(0.005)
    assert (r.steer_viscous, r.steer_coulomb) == pytest.approx((0.05, 0.2))
    assert (r.drive_viscous, r.drive_coulomb) == pytest.approx((0.02, 0.1))
    assert r.rolling_resistance == pytest.approx(0.01)
    assert r.torque_limit == pytest.approx(15.0)
    assert r.encoder_counts == 4096


def test_robot_arrays_are_immutable(default_robot):
    with pytest.raises(ValueError):
        default_robot.b[0] = 1.0


def test_without_joint_friction_and_replace(default_robot):
    f = default_robot.without_joint_friction()
    assert (f.steer_viscous, f.steer_coulomb, f.drive_viscous, f.drive_coulomb, f.rolling_resistance) == (0, 0, 0, 0, 0)
    np.testing.assert_array_equal(f.b, default_robot.b)
    assert f.chassis_mass == default_robot.chassis_mass
    g = default_robot.replace(mu=0.0)
    assert g.mu == 0.0
    with pytest.raises(RobotError, match="wheel_radius_m"):
        default_robot.replace(r=-0.1)


# --- round trips ---------------------------------------------------------------------------------------------


def _assert_same_robot(a: Robot, b: Robot):
    for fld in ("h", "beta", "b", "r", "chassis_cg"):
        np.testing.assert_allclose(getattr(a, fld), getattr(b, fld), rtol=1e-14, atol=1e-15)
    for fld in ("chassis_mass", "chassis_inertia", "link_mass", "link_inertia", "link_cg_from_contact",
                "wheel_inertia", "steer_rotor_inertia", "mu", "eps", "rolling_resistance", "steer_viscous",
                "steer_coulomb", "drive_viscous", "drive_coulomb", "coulomb_smoothing", "torque_limit",
                "encoder_counts", "gravity", "name"):
        assert getattr(a, fld) == getattr(b, fld), fld


def test_round_trip_default(default_robot):
    _assert_same_robot(Robot.from_dict(default_robot.to_dict()), default_robot)


def test_round_trip_random_robots(rng):
    for _ in range(5):
        robot = random_robot(rng, mu=float(rng.uniform(0.1, 1.0)), encoder_counts=int(rng.integers(100, 10000)),
                             name="random")
        _assert_same_robot(Robot.from_dict(robot.to_dict()), robot)


def test_from_toml_good_file(tmp_path, default_robot):
    robot = Robot.from_toml(write(tmp_path, GOOD_TOML))
    assert robot.name == "test"
    np.testing.assert_allclose(robot.beta, default_robot.beta)
    np.testing.assert_allclose(robot.b, [0.04] * 4)  # scalar broadcast to every module
    assert robot.total_mass == pytest.approx(100.0)


# --- bad files --------------------------------------------------------------------------------------------------


def _raises_naming(path, *fragments):
    with pytest.raises(RobotError) as info:
        Robot.from_toml(path)
    msg = str(info.value)
    for frag in fragments:
        assert frag in msg, f"{frag!r} not in {msg!r}"
    return msg


@pytest.mark.parametrize("value, shown", [("-0.075", "-0.075"), ("0", "0"), ("0.0", "0.0")])
def test_bad_wheel_radius(tmp_path, value, shown):
    text = replace_line(GOOD_TOML, "wheel_radius_m", f"wheel_radius_m = {value}")
    _raises_naming(write(tmp_path, text), "geometry.wheel_radius_m", shown)


def test_bad_wheel_radius_one_module(tmp_path):
    text = replace_line(GOOD_TOML, "wheel_radius_m", "wheel_radius_m = [0.075, 0.075, -0.02, 0.075]")
    _raises_naming(write(tmp_path, text), "geometry.wheel_radius_m", "-0.02")


def test_zero_caster_offset(tmp_path):
    text = replace_line(GOOD_TOML, "caster_offset_m", "caster_offset_m = 0.0")
    _raises_naming(write(tmp_path, text), "geometry.caster_offset_m", "0.0")


@pytest.mark.parametrize("key, line, field", [
    ("wheel_radius_m", "wheel_radius_m = nan", "geometry.wheel_radius_m"),
    ("caster_offset_m", "caster_offset_m = [0.04, nan, 0.04, 0.04]", "geometry.caster_offset_m"),
    ("steer_axis_angle_deg", "steer_axis_angle_deg = [45.0, 135.0, inf, 315.0]", "geometry.steer_axis_angle_deg"),
    ("mass_kg", "mass_kg = nan", "chassis.mass_kg"),
    ("cg_m", "cg_m = [nan, 0.0]", "chassis.cg_m"),
    ("friction_coefficient", "friction_coefficient = nan", "contact.friction_coefficient"),
])
@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_non_finite_values(tmp_path, key, line, field):
    text = replace_line(GOOD_TOML, key, line)
    msg = _raises_naming(write(tmp_path, text), field)
    assert "nan" in msg or "inf" in msg


def test_colinear_wheels(tmp_path):
    text = replace_line(GOOD_TOML, "steer_axis_radius_m", "steer_axis_radius_m = [0.3, 0.3, 0.6]")
    text = replace_line(text, "steer_axis_angle_deg", "steer_axis_angle_deg = [0.0, 180.0, 0.0]")
    msg = _raises_naming(write(tmp_path, text), "geometry", "colinear")
    assert "0.6" in msg  # the offending positions are shown


def test_colinear_wheels_four_modules_on_a_diagonal(tmp_path):
    # all four steer axes on the line y = x (none coincide)
    text = replace_line(GOOD_TOML, "steer_axis_radius_m", "steer_axis_radius_m = [0.3, 0.3, 0.1, 0.2]")
    text = replace_line(text, "steer_axis_angle_deg", "steer_axis_angle_deg = [45.0, 225.0, 45.0, 225.0]")
    _raises_naming(write(tmp_path, text), "geometry", "colinear")


def test_non_colinear_three_modules_accepted(tmp_path):
    text = replace_line(GOOD_TOML, "steer_axis_radius_m", "steer_axis_radius_m = 0.3")
    text = replace_line(text, "steer_axis_angle_deg", "steer_axis_angle_deg = [90.0, 210.0, 330.0]")
    assert Robot.from_toml(write(tmp_path, text)).n == 3


def test_coincident_steer_axes(tmp_path):
    text = replace_line(GOOD_TOML, "steer_axis_angle_deg", "steer_axis_angle_deg = [45.0, 45.0, 225.0, 315.0]")
    _raises_naming(write(tmp_path, text), "geometry")


def test_fewer_than_two_modules(tmp_path):
    text = replace_line(GOOD_TOML, "steer_axis_radius_m", "steer_axis_radius_m = [0.3]")
    text = replace_line(text, "steer_axis_angle_deg", "steer_axis_angle_deg = [45.0]")
    msg = _raises_naming(write(tmp_path, text), "geometry.")
    assert "N = 1" in msg or "1 module" in msg


@pytest.mark.parametrize("old_key, new_line, fragment", [
    ("mass_kg", "mas_kg = 88.0", "chassis.mas_kg"),
    ("friction_coefficient", "friction_coeficient = 0.7", "contact.friction_coeficient"),
])
def test_unknown_field(tmp_path, old_key, new_line, fragment):
    text = replace_line(GOOD_TOML, old_key, new_line)
    _raises_naming(write(tmp_path, text), fragment)


def test_unknown_section(tmp_path):
    text = GOOD_TOML.replace("[chassis]", "[chasis]")
    _raises_naming(write(tmp_path, text), "chasis")


@pytest.mark.parametrize("key, line, field, shown", [
    ("caster_offset_m", "caster_offset_m = [0.04, 0.04, 0.04]", "geometry.caster_offset_m", "3"),
    ("steer_axis_radius_m", "steer_axis_radius_m = [0.3, 0.3, 0.3, 0.3, 0.3]", "geometry.steer_axis_radius_m", "5"),
    ("wheel_radius_m", "wheel_radius_m = [0.075, 0.075]", "geometry.wheel_radius_m", "2"),
    ("cg_m", "cg_m = [0.02, -0.01, 0.0]", "chassis.cg_m", "0.0"),
])
def test_wrong_length_lists(tmp_path, key, line, field, shown):
    text = replace_line(GOOD_TOML, key, line)
    _raises_naming(write(tmp_path, text), field, shown)


@pytest.mark.parametrize("key", ["steer_axis_radius_m", "steer_axis_angle_deg", "caster_offset_m", "wheel_radius_m"])
def test_missing_geometry_field(tmp_path, key):
    text = re.sub(rf"^{key}\s*=.*\n", "", GOOD_TOML, flags=re.M)
    _raises_naming(write(tmp_path, text), f"geometry.{key}", "missing")


def test_invalid_toml_syntax(tmp_path):
    path = write(tmp_path, GOOD_TOML + "\n[geometry\nbroken = \n")
    _raises_naming(path, str(path), "TOML")


def test_missing_file(tmp_path):
    with pytest.raises(RobotError, match="not found"):
        Robot.from_toml(tmp_path / "nope.toml")


@pytest.mark.parametrize("key, line, field, shown", [
    ("mass_kg", "mass_kg = -88.0", "chassis.mass_kg", "-88.0"),
    ("inertia_kgm2", "inertia_kgm2 = 0.0", "chassis.inertia_kgm2", "0.0"),
    ("friction_coefficient", "friction_coefficient = -0.1", "contact.friction_coefficient", "-0.1"),
    ("mass_kg", 'mass_kg = "88"', "chassis.mass_kg", "88"),
])
def test_bad_scalar_fields(tmp_path, key, line, field, shown):
    text = replace_line(GOOD_TOML, key, line)
    _raises_naming(write(tmp_path, text), field, shown)


def test_bad_encoder_counts(tmp_path):
    text = GOOD_TOML + "\n[actuators]\nencoder_counts_per_rev = 4096.5\n"
    _raises_naming(write(tmp_path, text), "actuators.encoder_counts_per_rev", "4096.5")


def test_non_numeric_geometry_value_names_field(tmp_path):
    text = replace_line(GOOD_TOML, "wheel_radius_m", 'wheel_radius_m = "big"')
    _raises_naming(write(tmp_path, text), "geometry.wheel_radius_m", "big")
