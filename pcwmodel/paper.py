"""Reproduce the paper's experiments (its Figs. 3-9) and judge its four findings (SPEC section 9).

``run_paper(out)`` runs the paper-shuttle under K, D1, D2 and D2X on a grid of robots (b/r in {0.27, 0.53,
1.0} x joint friction on/off; the default robot is b/r = 0.53 with friction), computes the forward-kinematic
sensitivity analytically and by Monte Carlo, and writes figures, ``metrics.json`` and ``report.md``.

Each finding is judged over the whole grid: "reproduced" if it holds for every robot, "not reproduced" if
for none, "parameter-dependent" otherwise. Gains are the same designed gains for every controller and are
never tuned per finding.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .batch import Job, run_jobs
from .control import CONTROLLERS
from .kinematics import forward_matrix, trailing_steer
from .robot import Robot
from .scenarios import load

CASTER_OFFSETS_M = (0.020, 0.040, 0.075)  # with r = 0.075 m: b/r = 0.27, 0.53, 1.0
DEFAULT_CASE = (0.040, True)
SLIP_CONTROLLERS = ("D1", "D2", "D2X")
STRAIGHT_WINDOW_S = (1.0, 4.0)  # moving in a straight line, no steering (the paper's Fig. 5)
EQUAL_REL = 0.02  # two slip energies within 2 % are "equal", not "less"


# --- the robots of the sweep ---------------------------------------------------------------------------------


def case_robot(base: Robot, offset_m: float, joint_friction: bool) -> Robot:
    robot = base.replace(b=np.full(base.n, offset_m), name=f"b{offset_m * 1e3:.0f}mm-{'fric' if joint_friction else 'nofric'}")
    return robot if joint_friction else robot.without_joint_friction()


def case_label(offset_m: float, joint_friction: bool, r_m: float = 0.075) -> str:
    return f"b/r={offset_m / r_m:.2f}, joint friction {'on' if joint_friction else 'off'}"


# --- Fig. 8: forward-kinematic sensitivity -------------------------------------------------------------------


def encoder_rate_noise(robot: Robot, period_s: float) -> float:
    """Std of a joint rate from two quantised positions over one period: q/(T sqrt(6)), q = 2 pi / counts."""
    return 2 * np.pi / robot.encoder_counts / period_s / np.sqrt(6.0)


def fk_sensitivity(robot: Robot, phi_t: np.ndarray, sigma: float, samples: int, seed: int = 0) -> dict:
    """RMS base-velocity error of FK1 and FK2 for i.i.d. joint-rate noise of std ``sigma`` along phi_t (T, N).

    Analytic: sigma sqrt(mean_t diag(F_t F_t^T)). Monte Carlo: ``samples`` noise draws per time step.
    Also returns one noise realisation's error time series (for the figure).
    """
    rng = np.random.default_rng(seed)
    out: dict = {}
    example_noise = rng.normal(0.0, sigma, (len(phi_t), 2 * robot.n))
    for model in ("FK1", "FK2"):
        mats = np.array([forward_matrix(robot, phi, model) for phi in phi_t])  # (T, 3, 2N)
        analytic = sigma * np.sqrt(np.mean(np.einsum("tij,tij->ti", mats, mats), axis=0))
        sq = np.zeros(3)
        batch = max(1, samples // 10)
        for start in range(0, samples, batch):
            noise = rng.normal(0.0, sigma, (min(batch, samples - start), len(phi_t), 2 * robot.n))
            err = np.einsum("tij,stj->sti", mats, noise)
            sq += (err ** 2).sum(axis=(0, 1))
        mc = np.sqrt(sq / (samples * len(phi_t)))
        out[model] = {"analytic": analytic.tolist(), "monte_carlo": mc.tolist(),
                      "example_error": -np.einsum("tij,tj->ti", mats, example_noise)}
    return out


def sensitivity_by_ratio(base: Robot, sigma: float, ratios=(0.27, 0.53, 1.0, 2.0), random_configs: int = 400) -> list:
    """Analytic FK1/FK2 RMS (per unit of sigma) at the straight configuration and over random steer angles."""
    rng = np.random.default_rng(1)
    random_phi = rng.uniform(-np.pi, np.pi, (random_configs, base.n))
    rows = []
    for ratio in ratios:
        robot = base.replace(b=np.full(base.n, ratio * float(base.r[0])))
        straight = trailing_steer(robot, [0.0, 1.0, 0.0])
        for label, phis in (("straight", straight[None, :]), ("random", random_phi)):
            row = {"b_over_r": ratio, "configuration": label}
            for model in ("FK1", "FK2"):
                mats = np.array([forward_matrix(robot, phi, model) for phi in phis])
                row[f"{model.lower()}_rms"] = (sigma * np.sqrt(np.mean(np.einsum("tij,tij->ti", mats, mats), axis=0))).tolist()
            rows.append(row)
    return rows


# --- findings ---------------------------------------------------------------------------------------------------


@dataclass
class Finding:
    number: int
    claim: str
    verdict: str
    evidence: list[str] = field(default_factory=list)
    explanation: str = ""
    headline: str = ""  # the default robot's deciding numbers


def _verdict(holds: list[bool]) -> str:
    if all(holds):
        return "reproduced"
    if not any(holds):
        return "not reproduced"
    return "parameter-dependent"


def finding_tracking(case_metrics: dict) -> tuple[list[str], list[bool], list[str]]:
    """Finding 1 per robot: y RMS of D1 and D2 below K's, and K's x and theta peaks above D1's and D2's."""
    holds, evidence = [], []
    for label, m in case_metrics.items():
        y_ok = all(m[c]["tracking_rms"]["y_mm"] < m["K"]["tracking_rms"]["y_mm"] for c in ("D1", "D2"))
        peak_ok = all(m["K"]["tracking_peak"][k] > max(m["D1"]["tracking_peak"][k], m["D2"]["tracking_peak"][k])
                      for k in ("x_mm", "theta_mrad"))
        holds.append(y_ok and peak_ok)
        evidence.append(
            f"{label}: y RMS K {m['K']['tracking_rms']['y_mm']:.2f} / D1 {m['D1']['tracking_rms']['y_mm']:.2f} / "
            f"D2 {m['D2']['tracking_rms']['y_mm']:.2f} mm ({'D below K' if y_ok else 'not below K'}); "
            f"peaks x K {m['K']['tracking_peak']['x_mm']:.2f} / D1 {m['D1']['tracking_peak']['x_mm']:.2f} / "
            f"D2 {m['D2']['tracking_peak']['x_mm']:.2f} mm, theta K {m['K']['tracking_peak']['theta_mrad']:.2f} / "
            f"D1 {m['D1']['tracking_peak']['theta_mrad']:.2f} / D2 {m['D2']['tracking_peak']['theta_mrad']:.2f} mrad "
            f"({'K highest' if peak_ok else 'K not highest'})")
    return list(case_metrics), holds, evidence


def finding_torques(case_metrics: dict) -> tuple[list[str], list[bool], list[str]]:
    """Finding 2 per robot: across-wheel torque spread of D1 and D2 below K's, for drive and for steer."""
    holds, evidence = [], []
    for label, m in case_metrics.items():
        parts = {j: all(m[c]["torque_spread_nm"][j] < m["K"]["torque_spread_nm"][j] for c in ("D1", "D2"))
                 for j in ("drive", "steer")}
        holds.append(all(parts.values()))
        evidence.append(
            f"{label}: spread drive K {m['K']['torque_spread_nm']['drive']:.3f} / D1 {m['D1']['torque_spread_nm']['drive']:.3f}"
            f" / D2 {m['D2']['torque_spread_nm']['drive']:.3f} N m ({'D more even' if parts['drive'] else 'D not more even'}); "
            f"steer K {m['K']['torque_spread_nm']['steer']:.3f} / D1 {m['D1']['torque_spread_nm']['steer']:.3f}"
            f" / D2 {m['D2']['torque_spread_nm']['steer']:.3f} N m ({'D more even' if parts['steer'] else 'D not more even'})")
    return list(case_metrics), holds, evidence


def finding_sensitivity(by_ratio: list, shuttle: dict) -> tuple[list[str], list[bool], list[str]]:
    """Finding 3 per b/r and configuration: FK2 RMS >= FK1 RMS on every axis, strictly on some when b != r.

    At b = r the two models are the same estimator, so there the finding 'holds' as the equality it must be.
    """
    labels, holds, evidence = [], [], []
    for row in by_ratio:
        fk1, fk2 = np.array(row["fk1_rms"]), np.array(row["fk2_rms"])
        geq = bool(np.all(fk2 >= fk1 * (1 - 1e-9)))
        strictly = bool(np.any(fk2 > fk1 * 1.01))
        equal = bool(np.allclose(fk1, fk2, rtol=1e-9))
        ok = geq and (strictly if abs(row["b_over_r"] - 1.0) > 1e-9 else equal)
        holds.append(ok)
        labels.append(f"b/r={row['b_over_r']:.2f} {row['configuration']}")
        evidence.append(f"b/r={row['b_over_r']:.2f} {row['configuration']}: FK2/FK1 RMS ratio [x, y, theta] = "
                        f"[{', '.join(f'{v:.3f}' for v in fk2 / fk1)}]")
    a1, a2 = np.array(shuttle["fk1_rms"]["analytic"]), np.array(shuttle["fk2_rms"]["analytic"])
    m1, m2 = np.array(shuttle["fk1_rms"]["monte_carlo"]), np.array(shuttle["fk2_rms"]["monte_carlo"])
    evidence.insert(0, f"shuttle, default robot, sigma = {shuttle['noise_rad_s']:.3f} rad/s: FK1 RMS "
                       f"[{a1[0] * 1e3:.2f} mm/s, {a1[1] * 1e3:.2f} mm/s, {a1[2] * 1e3:.2f} mrad/s] (MC "
                       f"[{m1[0] * 1e3:.2f}, {m1[1] * 1e3:.2f}, {m1[2] * 1e3:.2f}]), FK2 RMS "
                       f"[{a2[0] * 1e3:.2f}, {a2[1] * 1e3:.2f}, {a2[2] * 1e3:.2f}] (MC "
                       f"[{m2[0] * 1e3:.2f}, {m2[1] * 1e3:.2f}, {m2[2] * 1e3:.2f}])")
    return labels, holds, evidence


def slip_relation(d1: float, d2: float) -> str:
    if abs(d2 - d1) <= EQUAL_REL * max(d1, d2):
        return "equal"
    return "less" if d2 < d1 else "more"


def finding_slip(sweep: list, ablation: dict | None = None) -> tuple[list[str], list[bool], list[str]]:
    """Finding 4 per robot: D2's slip energy (the headline scalar) below D1's by more than EQUAL_REL.

    The evidence also gives the internal part of the slip energy (wheels disagreeing), which is the part a
    torque distribution can influence; the verdict is on the total, as the paper's claim is about slip.
    """
    by_case: dict = {}
    for row in sweep:
        by_case.setdefault((row["b_over_r"], row["joint_friction"]), {})[row["controller"]] = row
    labels, holds, evidence = [], [], []
    for (ratio, fric), rows in sorted(by_case.items()):
        d1, d2, dx = (rows[c]["slip_energy_j"] for c in SLIP_CONTROLLERS)
        i1, i2, ix = (rows[c]["internal_slip_energy_j"] for c in SLIP_CONTROLLERS)
        rel = slip_relation(d1, d2)
        holds.append(rel == "less")
        label = f"b/r={ratio:.2f}, joint friction {'on' if fric else 'off'}"
        labels.append(label)
        evidence.append(f"{label}: slip energy D1 {d1:.4f} J, D2 {d2:.4f} J (D2/D1 = {d2 / d1:.2f}: {rel}), "
                        f"D2X {dx:.4f} J; internal part D1 {i1 * 1e3:.2f} mJ, D2 {i2 * 1e3:.2f} mJ "
                        f"({slip_relation(i1, i2)}), D2X {ix * 1e3:.2f} mJ; internal force RMS D1 "
                        f"{rows['D1']['internal_force_rms_n']:.2f}, D2 {rows['D2']['internal_force_rms_n']:.2f}, "
                        f"D2X {rows['D2X']['internal_force_rms_n']:.2f} N")
    if ablation:  # not a case of the verdict: it shows what the encoder noise contributes
        e = {c: ablation[c] for c in SLIP_CONTROLLERS}
        evidence.append(f"ablation ({ablation['description']}): slip energy D1 {e['D1']['slip_energy_j']:.4f} J, "
                        f"D2 {e['D2']['slip_energy_j']:.4f} J, D2X {e['D2X']['slip_energy_j']:.4f} J; internal part "
                        f"D1 {e['D1']['internal_slip_energy_j'] * 1e3:.2f} mJ, D2 {e['D2']['internal_slip_energy_j'] * 1e3:.2f} mJ, "
                        f"D2X {e['D2X']['internal_slip_energy_j'] * 1e3:.2f} mJ")
    return labels, holds, evidence


EXPLANATIONS = {
    1: ("With exact inverse dynamics and acceleration feed-forward the dynamic controllers need no tracking error "
        "to produce the force that accelerates the base, so their y error is set by what the model leaves out: "
        "uncompensated joint friction and rolling resistance, for which the PD law has no integral action, and the "
        "tyres' creep, which the encoders cannot see (the feed-forward makes the one-cycle delay nearly harmless). K's independent joint PI loops integrate friction away in steady motion but know "
        "nothing of the coupling between joints. When the casters flip after the reversal every steer joint "
        "turns 180 degrees in about a second; the steer links' inertia then loads the base sideways and K, which "
        "cannot anticipate it, shows peaks in x and theta, while the D controllers' feed-forward includes the links' inertia."),
    2: ("Scheme 1 is the least-norm solution of J^T Gamma = F, which spreads the load over all joints; scheme 2 "
        "is the least-norm contact force, which on a symmetric base in straight motion gives equal drive torques. "
        "K's servos each react to their own velocity error; measurement noise and the fight between redundant "
        "loops through the floor make the torques uneven. Evenness is a property of the distribution, not of the "
        "dynamic model: in straight motion the steer torques of the dynamic schemes are small and set by the "
        "steer links' own dynamics, so the steer spread can go either way."),
    3: ("FK1 weights joint-rate residuals equally; for i.i.d. joint-rate noise it is therefore the Gauss-Markov "
        "(best linear unbiased) estimator, and any other linear unbiased estimator, FK2 included, has a covariance "
        "at least as large: Cov(FK2) - Cov(FK1) is positive semi-definite. FK2 weights contact-point velocities, "
        "i.e. joint rates scaled by b and r; the further b/r is from 1, the more it over-weights the noisy rows. "
        "At b = r the two are identical. The paper's 'D2 more sensitive' is forced for this noise model; it would "
        "reverse for noise i.i.d. in contact velocity."),
    4: ("Part of the slip is unavoidable: a regularised Coulomb contact needs a creep |s| = eps |f| / (mu N) to "
        "transmit any traction force, so the slip energy has a rigid part that every distribution pays for the same "
        "motion, and only its internal part (wheels disagreeing) depends on how torque is distributed. "
        "Scheme 2's contact forces have no internal component only quasi-statically, for massless modules. Its "
        "steer torques are b f_x, small when b is small, and they must also accelerate the steer links and rotors; "
        "the shortfall is taken from the lateral contact forces, which then squeeze the base and make the wheels "
        "slip. Joint friction adds torque errors of the same kind. So whether D2 slips less than D1 depends on b/r, "
        "module inertia and joint friction; at b = r the two schemes coincide. D2X, which first gives every module "
        "the torque its own dynamics needs and only then distributes the chassis wrench by least-norm contact "
        "forces, keeps the internal force near zero and is the principled form of the paper's idea. Encoder "
        "quantisation matters too: velocities differenced from 4096-count encoders at 250 Hz are noisy, the D "
        "laws turn that noise into force noise, and FK2 (D2's odometry) passes more of it than FK1 (finding 3); "
        "the ablation with near-ideal encoders shows how much of each total is due to it."),
}
CLAIMS = {
    1: "Tracking error: D1/D2 below K in y; K peaks at the reversals in x and theta (Figs. 4-5)",
    2: "Torques more even across the 8 actuators under D1/D2 than under K (Figs. 6-7)",
    3: "FK2 more sensitive than FK1 to joint-rate disturbance (Fig. 8)",
    4: "D2 slips less than D1 (Fig. 9)",
}


def assess(metrics: dict) -> list[Finding]:
    """The four findings judged from ``metrics`` (the dict written to metrics.json)."""
    cases = metrics["cases"]
    findings = []
    for number, (labels, holds, evidence) in (
        (1, finding_tracking(cases)),
        (2, finding_torques(cases)),
        (3, finding_sensitivity(metrics["sensitivity"]["by_b_over_r"], metrics["sensitivity"])),
        (4, finding_slip(metrics["slip_sweep"], metrics.get("encoder_ablation"))),
    ):
        verdict = _verdict(holds)
        held = [lab for lab, ok in zip(labels, holds) if ok]
        failed = [lab for lab, ok in zip(labels, holds) if not ok]
        evidence.append(f"holds in {len(held)} of {len(holds)} cases")
        where = (f" Here it holds for {'; '.join(held) if held else 'none of the cases'}"
                 f" and fails for {'; '.join(failed) if failed else 'none'}.")
        default = case_label(*DEFAULT_CASE)
        headline = next((e for e in evidence if e.startswith(default + ":")), evidence[0])
        findings.append(Finding(number, CLAIMS[number], verdict, evidence, EXPLANATIONS[number] + where, headline))
    return findings


def write_report(metrics: dict, path: Path) -> list[Finding]:
    findings = assess(metrics)
    lines = ["# The paper's findings, re-done in simulation", "",
             f"Default robot (assumed parameters, b/r = 0.53), paper-shuttle, {metrics['settings']['duration_s']:.1f} s, "
             f"plant step {metrics['settings']['plant_step_s'] * 1e3:.0f} ms, control period "
             f"{metrics['settings']['control_period_s'] * 1e3:.0f} ms, one-period actuation delay, the same designed gains "
             "for every controller. Each finding is judged over the grid b/r in {0.27, 0.53, 1.0} x joint friction "
             "on/off: *reproduced* if it holds for every robot, *not reproduced* if for none, *parameter-dependent* "
             "otherwise.", "",
             "| # | paper's finding | verdict | deciding numbers |", "| --- | --- | --- | --- |"]
    for f in findings:
        lines.append(f"| {f.number} | {f.claim} | **{f.verdict}** | {f.evidence[-1]}; {f.headline} |")
    lines.append("")
    for f in findings:
        lines += [f"## Finding {f.number}: {f.claim}", "", f"Verdict: **{f.verdict}**.", ""]
        lines += [f"- {e}" for e in f.evidence]
        lines += ["", f.explanation, ""]
    lines += ["## Headline numbers (default robot)", "",
              "| controller | RMS x (mm) | RMS y (mm) | RMS theta (mrad) | peak x | peak y | peak theta | "
              "drive spread (N m) | steer spread (N m) | slip energy (J) | internal force RMS (N) |",
              "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for c in CONTROLLERS:
        m = metrics[c]
        r, p = m["tracking_rms"], m["tracking_peak"]
        lines.append(f"| {c} | {r['x_mm']:.2f} | {r['y_mm']:.2f} | {r['theta_mrad']:.2f} | {p['x_mm']:.2f} | "
                     f"{p['y_mm']:.2f} | {p['theta_mrad']:.2f} | {m['torque_spread_nm']['drive']:.3f} | "
                     f"{m['torque_spread_nm']['steer']:.3f} | {m['slip_energy_j']:.4f} | {m['internal_force_rms_n']:.2f} |")
    lines.append("")
    path.write_text("\n".join(lines))
    return findings


# --- figures -----------------------------------------------------------------------------------------------------


def _figures(out: Path, default_runs: dict, sens: dict, t_sens: np.ndarray, metrics: dict) -> list[Path]:
    from . import plots
    import matplotlib.pyplot as plt

    runs = [default_runs[c] for c in CONTROLLERS]
    paths = []
    scen = load("paper-shuttle")
    t = np.linspace(0, scen.duration_s, 1001)
    pos, vel, _ = scen.trajectory.sample(t)
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.6))
    axes[0].plot(t, pos[:, 1], label="y_d (m)")
    axes[0].plot(t, 100 * pos[:, 0], label="x_d (cm)")
    axes[0].set_xlabel("time (s)")
    axes[0].legend()
    axes[0].set_title("Fig. 3: desired trajectory")
    axes[1].plot(t, vel[:, 1], label="v_y,d (m/s)")
    axes[1].set_xlabel("time (s)")
    axes[1].legend()
    axes[2].plot(pos[:, 0] * 1e3, pos[:, 1])
    axes[2].set_xlabel("x_d (mm)")
    axes[2].set_ylabel("y_d (m)")
    axes[2].set_title("path (x exaggerated)")
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "fig3_trajectory.png", dpi=110)
    plt.close(fig)
    paths.append(out / "fig3_trajectory.png")
    paths.append(plots.tracking_error(runs, out / "fig4_tracking_error.png", title="Fig. 4: tracking error, whole run"))
    paths.append(plots.tracking_error(runs, out / "fig5_tracking_error_straight.png", window=STRAIGHT_WINDOW_S,
                                      title=f"Fig. 5: tracking error, straight segment {STRAIGHT_WINDOW_S[0]:.0f}-{STRAIGHT_WINDOW_S[1]:.0f} s"))
    paths.append(plots.torques(runs, out / "fig6_drive_torques.png", "drive"))
    paths.append(plots.torques(runs, out / "fig7_steer_torques.png", "steer"))

    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for k, (ax, unit) in enumerate(zip(axes, ("x (mm/s)", "y (mm/s)", "theta (mrad/s)"))):
        for model, color in (("FK2", "tab:orange"), ("FK1", "tab:blue")):
            ax.plot(t_sens, 1e3 * sens[model]["example_error"][:, k], lw=0.6, color=color,
                    label=f"{model} (RMS {1e3 * sens[model]['analytic'][k]:.1f})")
        ax.set_ylabel(f"error {unit}")
        ax.legend(fontsize=8, loc="upper right")
        ax.grid(alpha=0.3)
    axes[0].set_title(f"Fig. 8: base-velocity error under i.i.d. joint-rate noise, sigma = {metrics['sensitivity']['noise_rad_s']:.3f} rad/s")
    axes[-1].set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(out / "fig8_fk_sensitivity.png", dpi=110)
    plt.close(fig)
    paths.append(out / "fig8_fk_sensitivity.png")

    fig, axes = plt.subplots(len(runs), 2, figsize=(12, 2.2 * len(runs) + 0.6), sharex=True)
    for row, res in zip(axes, runs):
        rates = res.joint_rate_measured[:, 1::2]
        speed = rates * res.robot.r  # wheel-centre speeds, comparable across wheels
        for i in range(res.robot.n):
            row[0].plot(res.t, rates[:, i], lw=0.7, label=f"wheel {i}")
            row[1].plot(res.t, 1e3 * (speed[:, i] - speed.mean(axis=1)), lw=0.6, label=f"wheel {i}")
        row[0].set_ylabel(f"{res.controller}\nrho_dot meas. (rad/s)")
        row[1].set_ylabel("r rho_dot - wheel mean (mm/s)")
        for ax in row:
            ax.grid(alpha=0.3)
    axes[0, 0].legend(ncol=4, fontsize=8)
    axes[0, 0].set_title("Fig. 9: measured drive joint rates")
    axes[0, 1].set_title("disagreement between wheels (spikes = slip or steering)")
    axes[-1, 0].set_xlabel("time (s)")
    axes[-1, 1].set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(out / "fig9_drive_rates.png", dpi=110)
    plt.close(fig)
    paths.append(out / "fig9_drive_rates.png")
    paths.append(plots.slip(runs, out / "fig9b_slip_speed.png"))
    paths.append(plots.steer_angles(runs, out / "steer_angles.png"))

    sweep = metrics["slip_sweep"]
    labels = sorted({(r["b_over_r"], r["joint_friction"]) for r in sweep})
    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    width = 0.25
    for j, c in enumerate(SLIP_CONTROLLERS):
        vals = [next(r for r in sweep if (r["b_over_r"], r["joint_friction"]) == lab and r["controller"] == c) for lab in labels]
        x = np.arange(len(labels)) + (j - 1) * width
        axes[0].bar(x, [v["slip_energy_j"] for v in vals], width, label=c, color=plots.COLORS[c])
        axes[1].bar(x, [v["internal_force_rms_n"] for v in vals], width, label=c, color=plots.COLORS[c])
    for ax, title in zip(axes, ("slip energy (J)", "internal force RMS (N)")):
        ax.set_xticks(np.arange(len(labels)))
        ax.set_xticklabels([f"b/r {b:.2f}\nfric {'on' if f else 'off'}" for b, f in labels], fontsize=8)
        ax.set_title(title)
        ax.grid(alpha=0.3, axis="y")
        ax.legend()
    fig.tight_layout()
    fig.savefig(out / "sweep_slip.png", dpi=110)
    plt.close(fig)
    paths.append(out / "sweep_slip.png")
    return paths


# --- the whole job ---------------------------------------------------------------------------------------------


def _controller_metrics(m: dict) -> dict:
    keys = ("tracking_rms", "tracking_peak", "torque_spread_nm", "slip_energy_j", "internal_slip_energy_j",
            "internal_force_rms_n",
            "drive_speed_spread_rms_mps", "slip_speed_peak_mps", "odometry_final_error_mm", "saturated_fraction")
    return {k: m[k] for k in keys}


def run_paper(out: Path, quick: bool = False, workers: int | None = None, progress: bool = True,
              robot: Robot | None = None) -> dict:
    """Run everything and write figures, metrics.json and report.md into ``out``; returns the metrics."""
    start = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    base = robot if robot is not None else Robot.default()
    duration = 6.5 if quick else 10.0  # quick still covers the reversal at 5 s and the flip after it
    options = {"duration_s": duration}
    cases = [(b, fric) for b in CASTER_OFFSETS_M for fric in (True, False)]
    jobs = [Job("paper-shuttle", c, case_robot(base, b, fric), options, tag=(b, fric, c))
            for (b, fric) in cases for c in CONTROLLERS]
    # Ablation for finding 4: the default robot without joint friction, with near-ideal encoders (2^20 counts).
    fine = case_robot(base, DEFAULT_CASE[0], False).replace(encoder_counts=2 ** 20)
    jobs += [Job("paper-shuttle", c, fine, options, tag=("fine-encoders", c)) for c in SLIP_CONTROLLERS]
    results = run_jobs(jobs, workers=workers, progress=progress, desc="paper: shuttle runs")
    by_tag = {job.tag: res for job, res in zip(jobs, results)}
    r0 = float(base.r[0])
    default_runs = {c: by_tag[(*DEFAULT_CASE, c)] for c in CONTROLLERS}

    period = default_runs["D1"].settings["control_period_s"]
    sigma = encoder_rate_noise(base, period)
    phi_t = default_runs["D1"].steer
    sens = fk_sensitivity(base.replace(b=np.full(base.n, DEFAULT_CASE[0])), phi_t, sigma, samples=50 if quick else 400)
    metrics: dict = {c: _controller_metrics(default_runs[c].metrics) for c in CONTROLLERS}
    metrics["sensitivity"] = {
        "noise_rad_s": sigma, "units": "[m/s, m/s, rad/s]",
        "fk1_rms": {k: sens["FK1"][k] for k in ("analytic", "monte_carlo")},
        "fk2_rms": {k: sens["FK2"][k] for k in ("analytic", "monte_carlo")},
        "by_b_over_r": sensitivity_by_ratio(base, sigma, random_configs=100 if quick else 400),
    }
    metrics["slip_sweep"] = [
        {"b_over_r": round(b / r0, 2), "joint_friction": fric, "controller": c,
         "slip_energy_j": by_tag[(b, fric, c)].metrics["slip_energy_j"],
         "internal_slip_energy_j": by_tag[(b, fric, c)].metrics["internal_slip_energy_j"],
         "internal_force_rms_n": by_tag[(b, fric, c)].metrics["internal_force_rms_n"]}
        for (b, fric) in cases for c in SLIP_CONTROLLERS]
    metrics["encoder_ablation"] = {
        "description": "default robot, joint friction off, 2^20-count encoders instead of 4096",
        **{c: {"slip_energy_j": by_tag[("fine-encoders", c)].metrics["slip_energy_j"],
               "internal_slip_energy_j": by_tag[("fine-encoders", c)].metrics["internal_slip_energy_j"],
               "internal_force_rms_n": by_tag[("fine-encoders", c)].metrics["internal_force_rms_n"]}
           for c in SLIP_CONTROLLERS}}
    metrics["cases"] = {case_label(b, fric, r0): {c: _controller_metrics(by_tag[(b, fric, c)].metrics) for c in CONTROLLERS}
                        for (b, fric) in cases}
    metrics["settings"] = {**default_runs["D1"].settings, "quick": quick,
                           "monte_carlo_samples": 50 if quick else 400}
    del metrics["settings"]["robot"]
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    findings = write_report(metrics, out / "report.md")
    figures = _figures(out, default_runs, sens, default_runs["D1"].t, metrics)
    elapsed = time.perf_counter() - start
    for f in findings:
        print(f"finding {f.number}: {f.verdict:20s} {f.claim}")
    print(f"pcw paper{' --quick' if quick else ''}: {len(jobs)} simulations in {elapsed:.0f} s; wrote metrics.json, "
          f"report.md and {len(figures)} figures to {out}/")
    return metrics
