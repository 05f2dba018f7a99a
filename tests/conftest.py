import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import shared_builds
from pcwmodel import Robot


def _free_loopback_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# Telemetry is on by default in `pcw sim` and `pcw demo`; the tests that run those commands publish on a free
# loopback port of their own, never on the well-known 7447 a user's router or dashboard may hold.
os.environ.setdefault("PCW_TELEMETRY_ENDPOINT", f"tcp/127.0.0.1:{_free_loopback_port()}")


@pytest.fixture(scope="session")
def default_robot() -> Robot:
    return Robot.default()


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20050418)


def _shared_root(tmp_path_factory) -> Path:
    """A folder every process of this test session sees: under pytest-xdist the parent of the workers' own
    base folders (pytest-of-USER/pytest-N/), else this session's base folder."""
    base = tmp_path_factory.getbasetemp()
    return base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base


@pytest.fixture(scope="session")
def session_once(tmp_path_factory):
    """``session_once(name, make)`` -> a folder filled by ``make(folder)`` once per test session, whichever xdist
    worker asks first; the others wait for it on a file lock and then use the same folder. A ``make`` that fails
    leaves no folder behind (the next asker tries again). The tests only read these folders."""
    root = _session_once_root(tmp_path_factory)
    return lambda name, make: shared_builds.once(root, name, make)


def _session_once_root(tmp_path_factory) -> Path:
    root = _shared_root(tmp_path_factory) / "session-once"
    root.mkdir(exist_ok=True)
    return root


@pytest.fixture(scope="session")
def shared_fmus(session_once):
    """``shared_fmus(name, **build_fmus_options)`` -> (folder, paths as build_fmus returns them): each set of FMUs
    built once per test session (session_once); each test extracts what it runs into its own tmp_path."""

    def get(name: str, **options):
        folder = session_once(f"fmus-{name}", shared_builds.fmu_set_maker(options))
        recorded = json.loads((folder / "built.json").read_text())
        assert recorded["options"] == repr(options), f"shared FMU set {name!r} asked for with other options"
        return folder, [folder / p for p in recorded["paths"]]

    return get


# The FMU sets and the Wine prefix made in the background from the session's start, when a selected test needs
# them: the cross-compile of every platform takes about 30 s of wall time and wineboot about 13 s, which the
# tests that need neither fill.
def _background_fmu_sets() -> dict:
    """fixture -> (set name, build options): exactly what the fixture asks shared_fmus for."""
    from pcw_hil import fmus

    return {"default_fmus": ("default", {}),
            "hil_fmus": ("hil", {"models": list(fmus.MODELS), "platforms": ["native"]})}


@pytest.fixture(scope="session", autouse=True)
def _background_fmu_builds(request, tmp_path_factory):
    root = _session_once_root(tmp_path_factory)
    needed = {f for item in request.session.items for f in getattr(item, "fixturenames", ())}
    started = []
    jobs = {fixture: [f"fmus-{name}", json.dumps(options)] for fixture, (name, options) in _background_fmu_sets().items()}
    jobs["wine"] = ["wine-prefix"]  # tests/test_fmu_portable.py's fixture
    for fixture, args in jobs.items():
        if fixture not in needed:
            continue
        try:  # one worker starts it
            (root / f"{args[0]}.background").open("x").close()
        except FileExistsError:
            continue
        started.append(subprocess.Popen([sys.executable, str(Path(__file__).with_name("shared_builds.py")),
                                         str(root), *args], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
    yield
    for proc in started:  # a session that ends first (-x, Ctrl-C) leaves no build behind; an unfinished set
        if proc.poll() is None:  # has no .complete, so a later asker would build it again
            proc.terminate()
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()


@pytest.fixture(scope="session")
def default_fmus(shared_fmus):
    """The FMUs of ``pcw fmu build`` with its defaults (every platform this machine can build), once per
    session: (folder, the .fmu and .ssp paths)."""
    name, options = _background_fmu_sets()["default_fmus"]
    return shared_fmus(name, **options)


@pytest.fixture(scope="session")
def hil_fmus(shared_fmus):
    """PCWBase and PCWController built once per test session for the HIL bench tests (tests/test_hil*.py), as
    pcw_hil.fmus.ensure builds them (this machine's binaries)."""
    from pcw_hil import fmus

    name, options = _background_fmu_sets()["hil_fmus"]
    folder, _ = shared_fmus(name, **options)
    fmus.ensure(folder)  # every file the bench loads is there: nothing is built here
    return folder


def pytest_configure(config):
    config.addinivalue_line("markers", "fmu_build: the test builds FMUs itself; it runs after the session's "
                                       "background FMU build (its stage trees are then compiled already)")
    config.addinivalue_line("markers", "slow: a long run (seconds of simulated closed loop on the Python reference, "
                                       "a build); deselect with -m 'not slow' for a quick pass")


@pytest.fixture(scope="session")
def robot(default_robot) -> Robot:
    """The default robot (an alias of default_robot for the model tests)."""
    return default_robot


@pytest.fixture(scope="session")
def gains(default_robot):
    """The designed gains of the default robot at the default 4 ms control period and one period of delay."""
    from pcwmodel.simulate import designed_gains

    return designed_gains(default_robot, 0.004, 1)


@pytest.fixture(scope="session")
def c_lib():
    """The C core's library (built on demand), or a skip where CMake or a compiler is missing."""
    from pcwmodel import cengine

    if not cengine.available():
        pytest.skip("C engine unavailable (CMake or a C compiler missing)")
    return cengine.load()


# Under pytest-xdist (`pytest -n auto --dist loadgroup`, the Quickstart), the FMU- and HIL-building tests run
# on every worker: each FMU set is built once per session (shared_fmus), and builds that share the stage cache
# take its lock (pcwmodel.fmu.build.stage_lock). The tests that use a module's costly fixture (a run of the
# paper's pipeline, the Python reference's closed loop) share one worker: spread over two, each worker would
# compute the fixture again. (xdist sends such groups out first, largest first.)
COSTLY_MODULE_FIXTURES = ("tiny_paper", "python_reference", "shuttle_runs")


def pytest_collection_modifyitems(config, items):
    for item in items:
        if any(name in COSTLY_MODULE_FIXTURES for name in getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.xdist_group(f"fixtures-of-{item.module.__name__}"))
    # The modules that use the cross-compiled FMUs run last (whole, so their module fixtures are set up once):
    # the background build started with the session (_background_fmu_builds) has finished by then, and no worker
    # waits for it.
    late = {item.module.__name__ for item in items
            if "default_fmus" in getattr(item, "fixturenames", ()) or item.get_closest_marker("fmu_build")}
    items[:] = sorted(items, key=lambda item: item.module.__name__ in late)
