"""`pcw paper`: forced findings are asserted; for the others every verdict must follow from its numbers."""

import copy
import json
import re

import numpy as np
import pytest

from pcwmodel import Robot, paper
from pcwmodel.control import make
from pcwmodel.dynamics import aom
from pcwmodel.kinematics import constraint_matrix, joint_scale, trailing_steer
from pcwmodel.scenarios import load
from pcwmodel.simulate import simulate

FIGURES = ["fig3_trajectory.png", "fig4_tracking_error.png", "fig5_tracking_error_straight.png",
           "fig6_drive_torques.png", "fig7_steer_torques.png", "fig8_fk_sensitivity.png", "fig9_drive_rates.png"]


@pytest.fixture(scope="module")
def quick_paper(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    metrics = paper.run_paper(out, quick=True, workers=2, progress=False)
    return out, metrics


# --- findings the mathematics forces ------------------------------------------------------------------------


def test_fk2_at_least_as_sensitive_as_fk1_for_iid_joint_noise():
    rng = np.random.default_rng(3)
    for b in (0.02, 0.04, 0.075, 0.12):
        robot = Robot.default().replace(b=np.full(4, b))
        phi_t = rng.uniform(-np.pi, np.pi, (60, 4))
        sens = paper.fk_sensitivity(robot, phi_t, sigma=0.2, samples=400, seed=1)
        fk1, fk2 = np.array(sens["FK1"]["analytic"]), np.array(sens["FK2"]["analytic"])
        assert np.all(fk2 >= fk1 * (1 - 1e-12))
        if b != 0.075:
            assert np.any(fk2 > 1.02 * fk1)
        else:
            np.testing.assert_allclose(fk1, fk2, rtol=1e-9)
        # Monte Carlo (400 x 60 draws) agrees with the analytic RMS to a few percent.
        for model in ("FK1", "FK2"):
            np.testing.assert_allclose(sens[model]["monte_carlo"], sens[model]["analytic"], rtol=0.05)


def test_encoder_noise_level_matches_quantisation_statistics():
    robot = Robot.default()
    q = 2 * np.pi / robot.encoder_counts
    rng = np.random.default_rng(0)
    x0 = rng.uniform(0, 100, 200000)
    x1 = x0 + rng.uniform(0, 1, x0.size)
    rate = (np.round(x1 / q) - np.round(x0 / q)) * q / 0.004
    true = (x1 - x0) / 0.004
    assert np.std(rate - true) == pytest.approx(paper.encoder_rate_noise(robot, 0.004), rel=0.02)


def test_d1_and_d2_coincide_when_b_equals_r():
    robot = Robot.default().replace(b=np.full(4, 0.075))
    d1 = simulate("paper-shuttle", "D1", robot, duration_s=1.2)
    d2 = simulate("paper-shuttle", "D2", robot, duration_s=1.2)
    np.testing.assert_allclose(d1.torque, d2.torque, atol=1e-9)
    np.testing.assert_allclose(d1.pose, d2.pose, atol=1e-12)


def test_d1_and_d2_differ_when_b_differs_from_r():
    d1 = simulate("paper-shuttle", "D1", duration_s=1.2)
    d2 = simulate("paper-shuttle", "D2", duration_s=1.2)
    assert np.abs(d1.torque - d2.torque).max() > 1e-3


@pytest.mark.parametrize("name", ["D1", "D2", "D2X"])
def test_controllers_satisfy_duality(name):
    """J^T Gamma = F for D1 and D2; for D2X, J^T Gamma equals the AOM force of the same command."""
    robot = Robot.default()
    scen = load("paper-shuttle")
    rng = np.random.default_rng(5)
    phi = trailing_steer(robot, [0.1, 0.5, 0.2]) + rng.normal(0, 0.05, 4)
    joints = np.zeros(8)
    joints[0::2] = phi
    ctrl = make(name, robot, scen.trajectory, initial_joints=joints)
    for k in range(1, 6):
        joints = joints + rng.normal(0, 0.01, 8)
        out = ctrl.step(0.4 * k, joints)
        phi_used = joints[0::2]
        jac = constraint_matrix(robot, phi_used) / joint_scale(robot)[:, None]
        if name == "D2X":
            a_cmd = ctrl.command_acceleration(0.4 * k, out.pose_hat, out.nu_hat)
            lam, mu = aom(robot, phi_used, out.nu_hat)
            np.testing.assert_allclose(jac.T @ out.torque, lam @ a_cmd + mu, rtol=1e-6, atol=1e-6)
        else:
            np.testing.assert_allclose(jac.T @ out.torque, out.force, rtol=1e-10, atol=1e-10)


# --- verdict logic on synthetic numbers ---------------------------------------------------------------------


def _case(k_y, d_y, k_peak, d_peak, k_spread, d_spread):
    def ctrl(y, peak, spread):
        return {"tracking_rms": {"x_mm": 1.0, "y_mm": y, "theta_mrad": 1.0},
                "tracking_peak": {"x_mm": peak, "y_mm": 1.0, "theta_mrad": peak},
                "torque_spread_nm": {"drive": spread, "steer": spread}}
    d = ctrl(d_y, d_peak, d_spread)
    return {"K": ctrl(k_y, k_peak, k_spread), "D1": d, "D2": copy.deepcopy(d), "D2X": copy.deepcopy(d)}


@pytest.mark.parametrize("pattern, verdict", [([True, True], "reproduced"), ([False, False], "not reproduced"),
                                              ([True, False], "parameter-dependent")])
def test_tracking_and_torque_verdicts_follow_the_numbers(pattern, verdict):
    cases = {f"case{i}": (_case(3.0, 1.0, 5.0, 2.0, 0.3, 0.1) if ok else _case(1.0, 3.0, 2.0, 5.0, 0.1, 0.3))
             for i, ok in enumerate(pattern)}
    for fn in (paper.finding_tracking, paper.finding_torques):
        labels, holds, _ = fn(cases)
        assert holds == pattern and labels == list(cases)
        assert paper._verdict(holds) == verdict


def test_slip_verdict_uses_a_tolerance_for_equality():
    rows = []
    for ratio, d1, d2 in ((0.27, 1.0, 0.5), (0.53, 1.0, 1.01), (1.0, 1.0, 1.5)):
        for c, e in (("D1", d1), ("D2", d2), ("D2X", 0.4)):
            rows.append({"b_over_r": ratio, "joint_friction": True, "controller": c, "slip_energy_j": e,
                         "internal_slip_energy_j": e / 10, "internal_force_rms_n": 1.0})
    labels, holds, evidence = paper.finding_slip(rows)
    assert holds == [True, False, False]
    assert "equal" in evidence[1] and "more" in evidence[2]
    assert paper._verdict(holds) == "parameter-dependent"


# --- the quick run end to end --------------------------------------------------------------------------------


def test_quick_run_writes_every_figure_and_the_report(quick_paper):
    out, _ = quick_paper
    for name in FIGURES + ["metrics.json", "report.md", "sweep_slip.png"]:
        assert (out / name).stat().st_size > 1000, name


def test_metrics_json_has_the_documented_shape(quick_paper):
    out, _ = quick_paper
    m = json.loads((out / "metrics.json").read_text())
    for c in ("K", "D1", "D2", "D2X"):
        assert set(m[c]["tracking_rms"]) == {"x_mm", "y_mm", "theta_mrad"}
        assert set(m[c]["tracking_peak"]) == {"x_mm", "y_mm", "theta_mrad"}
        assert set(m[c]["torque_spread_nm"]) == {"drive", "steer"}
        assert m[c]["slip_energy_j"] > 0 and m[c]["internal_force_rms_n"] > 0
    for key in ("fk1_rms", "fk2_rms"):
        assert len(m["sensitivity"][key]["analytic"]) == 3 and len(m["sensitivity"][key]["monte_carlo"]) == 3
    grid = {(r["b_over_r"], r["joint_friction"], r["controller"]) for r in m["slip_sweep"]}
    assert grid == {(br, f, c) for br in (0.27, 0.53, 1.0) for f in (True, False) for c in ("D1", "D2", "D2X")}


def test_at_b_equal_r_the_sweep_shows_d1_equal_d2(quick_paper):
    _, m = quick_paper
    for fric in (True, False):
        e = {r["controller"]: r["slip_energy_j"] for r in m["slip_sweep"] if r["b_over_r"] == 1.0 and r["joint_friction"] == fric}
        assert e["D1"] == pytest.approx(e["D2"], rel=1e-6)


def test_report_verdicts_follow_from_metrics_json(quick_paper):
    out, _ = quick_paper
    m = json.loads((out / "metrics.json").read_text())
    report = (out / "report.md").read_text()
    findings = paper.assess(m)
    rows = re.findall(r"^\| (\d) \| .*? \| \*\*(.+?)\*\* \|", report, flags=re.M)
    assert [(int(n), v) for n, v in rows] == [(f.number, f.verdict) for f in findings]
    for f in findings:
        assert f.verdict in ("reproduced", "parameter-dependent", "not reproduced")
        for line in f.evidence:
            assert line in report
    # Finding 3 is forced by Gauss-Markov and must come out reproduced whatever the robot.
    assert findings[2].verdict == "reproduced"
    # The headline table quotes metrics.json.
    assert f"{m['D2']['slip_energy_j']:.4f}" in report
