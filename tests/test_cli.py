"""The pcw command: help for every subcommand, a short run writes its files, bad input exits 2 and says why."""

import json
import subprocess
import sys

import pytest

from pcwmodel.cli import build_parser, main

SUBCOMMANDS = ["demo", "sim", "paper", "scenarios", "robot", "gains"]


@pytest.mark.parametrize("command", SUBCOMMANDS)
def test_help(command, capsys):
    with pytest.raises(SystemExit) as exc:
        main([command, "--help"])
    assert exc.value.code == 0
    assert "usage: pcw " + command in capsys.readouterr().out


def test_parser_knows_all_subcommands():
    text = build_parser().format_help()
    for command in SUBCOMMANDS:
        assert command in text


def test_sim_writes_series_metrics_and_plots(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["sim", "paper-shuttle", "--controller", "D1", "--duration", "0.4", "--out", str(out), "--quiet"]) == 0
    names = {p.name for p in out.iterdir()}
    assert {"timeseries.csv", "timeseries.npz", "metrics.json", "pose.png", "tracking_error.png",
            "torque_drive.png", "torque_steer.png", "slip.png"} <= names
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["controller"] == "D1" and metrics["settings"]["duration_s"] == 0.4
    header = (out / "timeseries.csv").read_text().splitlines()[0].split(",")
    assert "t" in header and "torque_7" in header
    assert str(out) in capsys.readouterr().out


def test_bad_robot_file_exits_2_naming_the_field(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('[geometry]\nsteer_axis_radius_m = 0.3\nsteer_axis_angle_deg = [45, 135, 225, 315]\n'
                   'caster_offset_m = 0.04\nwheel_radius_m = -0.075\n')
    assert main(["robot", "--robot", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "geometry.wheel_radius_m" in err and "-0.075" in err


def test_unknown_scenario_exits_2(capsys):
    assert main(["sim", "no-such-scenario", "--quiet"]) == 2
    assert "no-such-scenario" in capsys.readouterr().err


def test_console_script_entry_point():
    proc = subprocess.run([sys.executable, "-m", "pcwmodel.cli", "scenarios"], capture_output=True, text=True)
    assert proc.returncode == 0
    assert "paper-shuttle" in proc.stdout


def test_demo_writes_a_comparison_of_all_controllers(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--duration", "0.3", "--out", str(out), "--workers", "1", "--quiet"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics) == {"K", "D1", "D2", "D2X"}
    for name in ("tracking_error.png", "torque_drive.png", "torque_steer.png", "slip.png", "steer.png", "pose.png"):
        assert (out / name).stat().st_size > 1000, name
    for controller in metrics:
        assert (out / controller / "timeseries.csv").exists()
    printed = capsys.readouterr().out
    assert all(f"{c}: tracking RMS" in printed for c in ("K", "D1", "D2", "D2X"))
