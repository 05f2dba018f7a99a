"""Command line: ``pcw demo``, ``pcw sim SCENARIO``, ``pcw paper``, ``pcw scenarios``, ``pcw robot``, ``pcw gains``.

Each command does its whole job with defaults, prints where its results went, and exits non-zero on
failure (2 for bad input, with a message that names the bad field and value).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from .control import CONTROLLERS
from .robot import Robot


def _robot(path) -> Robot:
    return Robot.default() if path is None else Robot.from_toml(path)


def _sim_options(args) -> dict:
    options = {"plant_step_s": args.plant_step, "control_period_s": args.control_period,
               "delay_periods": args.delay}
    if getattr(args, "duration", None) is not None:
        options["duration_s"] = args.duration
    return options


def _write_run(result, folder: Path, plots: bool) -> list[Path]:
    from . import plots as plotting

    folder.mkdir(parents=True, exist_ok=True)
    written = [result.to_csv(folder / "timeseries.csv"), result.to_npz(folder / "timeseries.npz"),
               result.metrics_json(folder / "metrics.json")]
    if plots:
        written += plotting.result_plots(result, folder)
    return written


def _summary_line(result) -> str:
    m = result.metrics
    rms = m["tracking_rms"]
    return (f"{result.controller:>4}: tracking RMS x {rms['x_mm']:6.2f} mm  y {rms['y_mm']:6.2f} mm  "
            f"theta {rms['theta_mrad']:6.2f} mrad | slip energy {m['slip_energy_j']:.4f} J | "
            f"internal force RMS {m['internal_force_rms_n']:6.2f} N | drive torque spread "
            f"{m['torque_spread_nm']['drive']:.3f} N m")


def cmd_sim(args) -> int:
    from .simulate import simulate

    robot = _robot(args.robot)
    start = time.perf_counter()
    result = simulate(args.scenario, args.controller, robot, progress=not args.quiet, **_sim_options(args))
    out = Path(args.out) if args.out else Path("pcw-results") / f"{result.scenario}-{args.controller}"
    written = _write_run(result, out, not args.no_plots)
    print(_summary_line(result))
    print(f"simulated {result.settings['duration_s']:.1f} s in {time.perf_counter() - start:.1f} s; "
          f"wrote {len(written)} files to {out}/ (metrics.json, timeseries.csv/.npz"
          f"{', PNG plots' if not args.no_plots else ''})")
    return 0


def cmd_demo(args) -> int:
    """The paper's shuttle under every controller, side by side."""
    from . import plots as plotting
    from .batch import Job, run_jobs

    robot = _robot(args.robot)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    jobs = [Job(args.scenario, c, robot, _sim_options(args)) for c in CONTROLLERS]
    results = run_jobs(jobs, workers=args.workers, progress=not args.quiet, desc=f"{args.scenario}, 4 controllers")
    for res in results:
        _write_run(res, out / res.controller, plots=False)
    figures = [plotting.tracking_error(results, out / "tracking_error.png"),
               plotting.torques(results, out / "torque_drive.png", "drive"),
               plotting.torques(results, out / "torque_steer.png", "steer"),
               plotting.slip(results, out / "slip.png"),
               plotting.steer_angles(results, out / "steer.png"),
               plotting.pose(results[-1], out / "pose.png")]
    summary = {res.controller: res.metrics for res in results}
    (out / "metrics.json").write_text(json.dumps(summary, indent=2))
    for res in results:
        print(_summary_line(res))
    print(f"{args.scenario}: 4 controllers in {time.perf_counter() - start:.1f} s; wrote metrics.json, "
          f"{len(figures)} PNG plots and per-controller time series to {out}/")
    return 0


def cmd_paper(args) -> int:
    from .paper import run_paper

    run_paper(Path(args.out), quick=args.quick, workers=args.workers, progress=not args.quiet)
    return 0


def cmd_scenarios(args) -> int:
    from .scenarios import builtin_names, load

    for name in builtin_names():
        scen = load(name)
        print(f"{name:15s} {scen.duration_s:5.1f} s  {scen.description}")
    return 0


def cmd_robot(args) -> int:
    robot = _robot(args.robot)
    print(json.dumps(robot.to_dict(), indent=2))
    print(f"valid: {robot.n} modules, total mass {robot.total_mass:.1f} kg, b/r = {robot.b.mean() / robot.r.mean():.3f}",
          file=sys.stderr)
    return 0


def cmd_gains(args) -> int:
    from .gains import design

    gains = design(_robot(args.robot), args.control_period, omega_n=args.omega_n, delay_periods=args.delay)
    report = dict(gains.report)
    report["kinematic"]["joint_kp_nms_per_rad"] = gains.joint_kp.tolist()
    report["kinematic"]["joint_ki_nm_per_rad"] = gains.joint_ki.tolist()
    print(json.dumps(report, indent=2, default=str))
    return 0


def _add_sim_options(p, duration=True):
    p.add_argument("--robot", metavar="TOML", help="robot description file (default: the shipped default robot)")
    p.add_argument("--plant-step", type=float, default=1e-3, metavar="S", help="plant step in s (default 0.001)")
    p.add_argument("--control-period", type=float, default=0.004, metavar="S",
                   help="control period in s, a multiple of the plant step (default 0.004 = 250 Hz)")
    p.add_argument("--delay", type=int, default=1, metavar="N",
                   help="actuation delay in control periods, as on the CAN bus (default 1)")
    if duration:
        p.add_argument("--duration", type=float, default=None, metavar="S",
                       help="simulate only the first S seconds (default: the whole scenario)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="pcw", description=__doc__.splitlines()[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("demo", help="the paper's shuttle under K, D1, D2 and D2X, with plots")
    p.add_argument("--out", default="pcw-demo", help="output folder (default ./pcw-demo)")
    p.add_argument("--scenario", default="paper-shuttle", help="scenario name or TOML file (default paper-shuttle)")
    p.add_argument("--workers", type=int, default=None, help="parallel processes (default: all cores)")
    _add_sim_options(p)
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("sim", help="simulate one scenario under one controller")
    p.add_argument("scenario", help="scenario name (see `pcw scenarios`) or a scenario TOML file")
    p.add_argument("--controller", default="D2", choices=CONTROLLERS, help="controller (default D2)")
    p.add_argument("--out", default=None, help="output folder (default ./pcw-results/SCENARIO-CONTROLLER)")
    p.add_argument("--no-plots", action="store_true", help="write data only")
    _add_sim_options(p)
    p.set_defaults(func=cmd_sim)

    p = sub.add_parser("paper", help="reproduce the paper's Figs. 3-9, metrics and sweeps")
    p.add_argument("--out", default="pcw-paper", help="output folder (default ./pcw-paper)")
    p.add_argument("--quick", action="store_true", help="reduced durations and Monte Carlo sizes (for CI)")
    p.add_argument("--workers", type=int, default=None, help="parallel processes (default: all cores)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_paper)

    p = sub.add_parser("scenarios", help="list the shipped scenarios")
    p.set_defaults(func=cmd_scenarios)

    p = sub.add_parser("robot", help="validate a robot file and print it (default: the shipped robot)")
    p.add_argument("--robot", metavar="TOML", help="robot description file")
    p.set_defaults(func=cmd_robot)

    p = sub.add_parser("gains", help="print the controller gain design and its margins")
    p.add_argument("--robot", metavar="TOML", help="robot description file")
    p.add_argument("--control-period", type=float, default=0.004, metavar="S", help="control period (s)")
    p.add_argument("--omega-n", type=float, default=10.0, metavar="RAD_S", help="closed-loop natural frequency")
    p.add_argument("--delay", type=int, default=1, metavar="N", help="actuation delay in control periods")
    p.set_defaults(func=cmd_gains)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, FileNotFoundError) as exc:  # every input error of the package is a ValueError
        print(f"pcw {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
