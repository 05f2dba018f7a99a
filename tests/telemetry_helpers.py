"""Helpers shared by the telemetry tests: free loopback ports and child processes that print JSON."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

zenoh = pytest.importorskip("zenoh", reason="eclipse-zenoh is not installed (pip install eclipse-zenoh)")


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


def child(code: str, *args: str) -> subprocess.Popen:
    """A Python child running ``code`` with the worktree on its path; stdout is a pipe of lines."""
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.Popen([sys.executable, "-c", code, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env, cwd=str(ROOT))


def wait_line(proc: subprocess.Popen, want: str, timeout_s: float = 15.0) -> str:
    """Read the child's stdout until a line starting with ``want`` (fails with its stderr otherwise)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            if proc.poll() is not None:
                break
            continue
        if line.startswith(want):
            return line[len(want):].strip()
    proc.kill()
    raise AssertionError(f"child never printed {want!r}; stderr:\n{proc.stderr.read()}")


def finish(proc: subprocess.Popen, timeout_s: float = 20.0) -> dict:
    """The JSON the child prints last, after it exits."""
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        raise AssertionError(f"child did not finish; stderr:\n{err}")
    lines = [x for x in out.splitlines() if x.startswith("RESULT ")]
    assert lines, f"child printed no RESULT (rc {proc.returncode}); stderr:\n{err}"
    return json.loads(lines[-1][len("RESULT "):])


# a subscriber child: collects every telemetry sample until run_finished (or a timeout), prints a summary
SUBSCRIBER = r"""
import json, sys
from pcwmodel.telemetry.tools import Receiver
endpoint, role, robot = sys.argv[1], sys.argv[2], sys.argv[3]
rx = Receiver(robot, endpoint=endpoint, role=role)
print("READY", rx.role, flush=True)
seqs, events, t = {}, [], {}
def keep(r, stream, payload, now):
    if stream == "faults":
        events.append(payload["code"])
    else:
        seqs.setdefault(stream, []).append(payload["seq"])
        t.setdefault(stream, []).append(payload["t"])
rx.follow(keep, runs=None if "--all-runs" in sys.argv else 1,
          timeout_s=float(sys.argv[4]) if len(sys.argv) > 4 and sys.argv[4][0].isdigit() else 20)
missing = {f"{r}/{s}": st.missing for (r, s), st in rx.stats.items()}
rx.close()
print("RESULT " + json.dumps({"seqs": seqs, "t": t, "events": events, "invalid": rx.invalid, "missing": missing}),
      flush=True)
"""


# a subscriber that follows several runs: per robot and stream, samples received and missing (by seq, tail
# included), and each run's own account of what it lost (run_finished: samples, lost_samples)
SOAK_SUBSCRIBER = r"""
import json, sys
from pcwmodel.telemetry.tools import Receiver
rx = Receiver("*", endpoint=sys.argv[1], role="client")
print("READY", rx.role, flush=True)
details = {}
def keep(r, stream, payload, now):
    if stream == "faults" and payload["code"] == "run_finished":
        details[r] = {"samples": payload["detail"]["samples"], "lost": payload["detail"]["lost_samples"]}
rx.follow(keep, runs=int(sys.argv[2]), timeout_s=float(sys.argv[3]))
out = {f"{r}/{s}": [st.count, st.missing] for (r, s), st in rx.stats.items() if s != "faults"}
rx.close()
print("RESULT " + json.dumps({"streams": out, "runs": details}), flush=True)
"""


def soak(sim_s: float, ep: str, controllers=("k", "d1", "d2", "d2x"), workers: int = 2, out_dir=None) -> dict:
    """4 runs of ``sim_s`` s in parallel (``pcw demo``, C engine) through a ``pcw router``, watched by two
    subscribers and a recorder (``pcw telemetry record``); every sample of every run and stream must be received
    or counted as lost by its publisher. Returns the counts and a one-line summary."""
    out_dir = Path(out_dir or ROOT / "tmp" / "soak")
    out_dir.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    cli = [sys.executable, "-m", "pcwmodel.cli"]
    router = subprocess.Popen(cli + ["router", "--endpoint", ep], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True, env=env, cwd=str(ROOT))
    procs = [router]
    try:
        wait_line(router, "zenoh router")
        subs = [child(SOAK_SUBSCRIBER, ep, str(len(controllers)), str(60 + 20 * sim_s)) for _ in range(2)]
        procs += subs
        for s in subs:
            wait_line(s, "READY")
        mcap = out_dir / "soak.mcap"
        recorder = subprocess.Popen(cli + ["telemetry", "record", "--out", str(mcap), "--endpoint", ep,
                                           "--until-finished", str(len(controllers)),
                                           "--duration", str(20 + 4 * sim_s)], stdout=subprocess.PIPE,
                                    stderr=subprocess.PIPE, text=True, env=env, cwd=str(ROOT))
        procs.append(recorder)
        # the recorder says "recording ..." once its subscriber is declared (a loaded machine takes seconds to
        # import and connect); then a moment for the subscription to reach the router
        first = recorder.stderr.readline()
        assert first.startswith("recording"), first + recorder.stderr.read()
        time.sleep(0.5)
        t0 = time.monotonic()
        demo = subprocess.run(cli + ["demo", "--controllers", ",".join(controllers), "--workers", str(workers),
                                     "--duration", str(sim_s), "--quiet",
                                     "--telemetry-endpoint", ep, "--telemetry-linger", "1",
                                     "--out", str(out_dir / "demo")],
                              capture_output=True, text=True, timeout=120 + 30 * sim_s, cwd=str(ROOT), env=env)
        demo_s = time.monotonic() - t0
        assert demo.returncode == 0, demo.stderr[-2000:]
        results = [finish(s, timeout_s=60 + 20 * sim_s) for s in subs]
        rec_out, rec_err = recorder.communicate(timeout=60 + 10 * sim_s)
    finally:
        for p in procs:
            if p.poll() is None:
                p.terminate()
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
    received = sum(v[0] for r in results for v in r["streams"].values())
    missing = sum(v[1] for r in results for v in r["streams"].values())
    lost = sum(d["lost"] for r in results[:1] for d in r["runs"].values())
    samples = {robot: d["samples"] for robot, d in results[0]["runs"].items()}
    summary = (f"{len(samples)} runs x {sorted(set(samples.values()))} samples in {demo_s:.1f} s wall; 2 subscribers "
               f"received {received} stream samples, missing {missing}, publishers lost {lost}; recorder: "
               f"{rec_out.strip().splitlines()[0] if rec_out.strip() else rec_err.strip()[-200:]}")
    return {"subscribers": results, "recorder": rec_out, "recorder_err": rec_err, "samples": samples,
            "mcap": mcap, "summary": summary}


def record_run(out: Path, count_s: float = 0.4, info: dict | None = None) -> dict:
    """A recorder (``tools.record``, router on a free loopback port) of a synthetic run of ``count_s`` s of sim
    time published by a client ``TelemetryPublisher`` as robot ``r1``; the recorder's result and ``sent``."""
    import threading

    from pcwmodel import Robot
    from pcwmodel.telemetry import feed, tools
    from pcwmodel.telemetry.publisher import TelemetryPublisher

    info = info or {"robot": Robot.default().to_dict(), "scenario": "synthetic-circle", "controller": "none"}
    ep = endpoint()
    rx = tools.Receiver("*", endpoint=ep, role="router")
    result = {}
    thread = threading.Thread(target=lambda: result.update(tools.record(rx, out, duration_s=15,
                                                                        until_finished=True)))
    thread.start()
    try:
        pub = TelemetryPublisher("r1", endpoint=ep, role="client")
        result["sent"] = feed.run(pub, duration_s=count_s, info=info)
        thread.join(15)
    finally:
        rx.close()
    return result
