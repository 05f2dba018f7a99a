"""The batch runner: results in job order, per-step progress from worker processes while runs are still going,
failures re-raised, and Ctrl-C that drops queued runs and terminates running ones (checked on a real process
group with SIGINT, as a terminal sends it)."""

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import ClassVar

import pytest

from pcwmodel import batch
from pcwmodel.batch import Job, run_jobs
from pcwmodel.errors import InputError, SimulationError

ROOT = Path(__file__).resolve().parents[1]
HANG_GUARD_S = 60  # only so a broken runner cannot hang the suite; nothing here asserts on time


def counting_runner(job, progress):
    """Reports every step of a run of ``job.options['steps']`` steps and returns what it saw."""
    total = job.options["steps"]
    if progress:
        for k in range(1, total + 1):
            progress(k, total)
    return (job.tag, os.getpid(), callable(progress))


def waiting_runner(job, progress):
    """Reports half its steps, then waits until the parent has shown that report (a file appears)."""
    go = Path(job.options["go"]) / f"seen-{job.tag}"
    progress(5, 10)
    deadline = time.monotonic() + HANG_GUARD_S
    while not go.exists() and time.monotonic() < deadline:
        time.sleep(0.01)
    progress(10, 10)
    return go.exists()


def failing_runner(job, progress):
    if job.tag == 1:
        raise SimulationError(f"duration_s: must be > 0, got {job.options['bad']}")
    return job.tag


def _jobs(n, **options):
    return [Job("paper-shuttle", "D2", None, dict(options), tag=i) for i in range(n)]


@pytest.mark.parametrize("workers", [1, 2])
def test_results_come_back_in_job_order(workers):
    results = run_jobs(_jobs(5, steps=3), workers=workers, progress=False, runner=counting_runner)
    assert [r[0] for r in results] == list(range(5))
    assert all(r[2] is False for r in results)  # no bar: the runner is told not to report
    if workers == 2:
        assert all(r[1] != os.getpid() for r in results)


def test_runner_gets_a_progress_callable_when_a_bar_is_shown():
    results = run_jobs(_jobs(2, steps=4), workers=1, progress=True, runner=counting_runner)
    assert all(r[2] is True for r in results)


class RecordingBar:
    """Stands in for the tqdm bar; marks each run's half-way report as seen so the worker may finish."""

    events: ClassVar[list] = []
    go: ClassVar[Path] = Path()

    def __init__(self, jobs, desc):
        RecordingBar.events = []

    def report(self, index, done, total):
        RecordingBar.events.append(("report", index, done, total))
        if done < total:
            (RecordingBar.go / f"seen-{index}").touch()

    def run_done(self, index):
        RecordingBar.events.append(("done", index))

    def close(self):
        pass


@pytest.mark.parametrize("workers", [1, 2])
def test_progress_reaches_the_parent_while_runs_are_going(workers, tmp_path, monkeypatch):
    monkeypatch.setattr(batch, "_Bar", RecordingBar)
    RecordingBar.go = tmp_path
    jobs = _jobs(3, go=str(tmp_path))
    results = run_jobs(jobs, workers=workers, progress=True, runner=waiting_runner)
    assert results == [True, True, True]  # each run saw its half-way report reach the parent's bar
    events = RecordingBar.events
    for i in range(3):
        half = events.index(("report", i, 5, 10))
        assert half < events.index(("done", i))


def test_bar_counts_steps_over_all_runs():
    bar = batch._Bar(4, "test")
    try:
        bar.report(0, 50, 100)
        assert bar.bar.n == 50 and bar.bar.total == 400  # runs not started yet counted at the known length
        bar.report(1, 30, 200)
        assert bar.bar.n == 80 and bar.bar.total == 600
        bar.run_done(0)
        assert bar.bar.n == 130
    finally:
        bar.close()


def test_a_failed_run_is_raised_in_the_parent():
    with pytest.raises(SimulationError, match="duration_s: must be > 0, got -1"):
        run_jobs(_jobs(4, bad=-1), workers=2, progress=False, runner=failing_runner)


@pytest.mark.parametrize("workers", [0, -3, 1.5, True])
def test_workers_must_be_a_positive_integer(workers):
    with pytest.raises(InputError, match="workers"):
        run_jobs(_jobs(2, steps=1), workers=workers, progress=False, runner=counting_runner)


# --- Ctrl-C on a real process group -------------------------------------------------------------------------

STUB = '''
import os, time
from pathlib import Path

def hanging(job, progress):
    folder = Path(os.environ["MARKS"])
    (folder / f"started-{job.controller}").write_text(str(os.getpid()))
    progress(1, 1000)
    time.sleep(600)
    (folder / f"finished-{job.controller}").write_text("")
'''

DRIVER = '''
import faulthandler, signal, sys
# A terminal's foreground job gets SIGINT at its default. A suite started as a shell's background job passes it
# on ignored, and Python keeps an inherited SIG_IGN: the Ctrl-C below would never arrive. Set what a terminal gives.
signal.signal(signal.SIGINT, signal.default_int_handler)
faulthandler.register(signal.SIGUSR1, all_threads=True)  # the test asks for every thread's stack on a hang
import pcwmodel.batch as batch
import stub
from pcwmodel.cli import main

batch.simulate_job = stub.hanging
sys.exit(main({argv!r}))
'''


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0]
    except FileNotFoundError:
        return False
    return state not in ("Z", "X")


def test_ctrl_c_in_demo_stops_the_workers_and_exits_130(tmp_path):
    marks = tmp_path / "marks"
    marks.mkdir()
    (tmp_path / "stub.py").write_text(textwrap.dedent(STUB))
    argv = ["demo", "--controllers", "K,D1,D2,D2X", "--workers", "2", "--out", str(tmp_path / "out")]
    (tmp_path / "driver.py").write_text(DRIVER.format(argv=argv))
    env = {**os.environ, "PYTHONPATH": f"{tmp_path}{os.pathsep}{ROOT}", "MARKS": str(marks)}
    proc = subprocess.Popen([sys.executable, str(tmp_path / "driver.py")], cwd=tmp_path, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + HANG_GUARD_S
        while len(list(marks.glob("started-*"))) < 2 and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.05)
        started = sorted(marks.glob("started-*"))
        assert len(started) == 2, proc.stderr.read() if proc.poll() is not None else "workers did not start"
        pids = [int(p.read_text()) for p in started]
        os.killpg(proc.pid, signal.SIGINT)  # what a terminal's Ctrl-C does: the whole foreground group
        try:
            _, err = proc.communicate(timeout=HANG_GUARD_S)
        except subprocess.TimeoutExpired:
            os.kill(proc.pid, signal.SIGUSR1)  # where it hangs: every thread's stack, on its stderr
            time.sleep(2)
            os.killpg(proc.pid, signal.SIGKILL)
            _, err = proc.communicate()
            pytest.fail(f"no exit {HANG_GUARD_S} s after SIGINT; the stacks:\n{err[-6000:]}")
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, err
    assert "pcw demo: interrupted" in err and "Traceback" not in err
    assert not any(_alive(pid) for pid in pids)  # running workers were terminated, not waited for
    assert len(list(marks.glob("started-*"))) == 2  # queued runs were dropped
    assert not list(marks.glob("finished-*"))
    assert not (tmp_path / "out").exists()
