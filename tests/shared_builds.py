"""Builds a test session makes once and shares between its xdist workers (conftest.session_once), and the
background start of the longest of them.

``once(root, name, make)`` fills ``root/name`` by ``make(folder)`` under an exclusive file lock, once: the first
asker builds, the others wait on the lock and then read the same folder; ``root/name/.complete`` marks a
finished build, and a failed or killed one leaves no folder that looks finished.

``python tests/shared_builds.py ROOT NAME [OPTIONS]`` makes the FMU set ``NAME`` (``build_fmus`` options as
JSON), or the Wine prefix (``wine-prefix``), the same way, in a process of its own: conftest starts these when
the session begins, so the cross-compile and wineboot run beside the tests that need neither, instead of in
front of the first test that does.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path


@contextlib.contextmanager
def file_lock(path: Path):
    """An exclusive flock on ``path`` across the session's processes (released when the holder ends)."""
    import fcntl

    with open(path, "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def once(root: Path, name: str, make) -> Path:
    folder = root / name
    with file_lock(root / f"{name}.lock"):
        if not (folder / ".complete").is_file():
            if folder.exists():
                shutil.rmtree(folder)
            folder.mkdir()
            try:
                make(folder)
            except BaseException:
                shutil.rmtree(folder, ignore_errors=True)
                raise
            (folder / ".complete").write_text("")
    return folder


def fmu_set_maker(options: dict):
    """``make(folder)`` for an FMU set: ``build_fmus(folder, **options)`` and a record of what was asked."""

    def make(folder: Path) -> None:
        from pcwmodel.fmu import build as fmu_build

        paths = fmu_build.build_fmus(folder, **options)
        (folder / "built.json").write_text(json.dumps({
            "options": repr(options), "paths": [str(Path(p).relative_to(folder)) for p in paths]}))

    return make


def wine():
    """(wine, its environment, ``make(folder)``): a prefix kept beside the FMU build cache; ``make`` creates it
    (wineboot) or brings it up to date, or fails naming the missing package. None for wine where it is missing."""
    from pcwmodel.fmu import build as fmu_build

    exe = shutil.which("wine") or shutil.which("wine64")
    prefix = Path(fmu_build.stage_root()).parent / "wineprefix"
    env = {**os.environ, "WINEPREFIX": str(prefix), "WINEDEBUG": "-all"}

    def make(_folder: Path) -> None:
        if exe is None:
            raise RuntimeError("Wine is not installed (Debian/Ubuntu: apt-get install wine wine64)")
        subprocess.run([exe, "wineboot", "--init"], env=env, check=True, capture_output=True, timeout=600)

    return exe, env, make


if __name__ == "__main__":
    root, name = Path(sys.argv[1]), sys.argv[2]
    once(root, name, wine()[2] if name == "wine-prefix" else fmu_set_maker(json.loads(sys.argv[3])))
