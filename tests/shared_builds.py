"""Builds a test session makes once and shares between its xdist workers (conftest.session_once), and the
background start of the longest of them.

``once(root, name, make)`` fills ``root/name`` by ``make(folder)`` under an exclusive file lock, once: the first
asker builds, the others wait on the lock and then read the same folder; ``root/name/.complete`` marks a
finished build, and a failed or killed one leaves no folder that looks finished.

``python tests/shared_builds.py ROOT NAME OPTIONS`` builds the FMU set ``NAME`` (``build_fmus`` options as
JSON) the same way, in a process of its own: conftest starts it when the session begins, so the cross-compile
runs beside the tests that need no FMU instead of in front of the first test that does.
"""

from __future__ import annotations

import contextlib
import json
import shutil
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


if __name__ == "__main__":
    root, name, options = Path(sys.argv[1]), sys.argv[2], json.loads(sys.argv[3])
    once(root, name, fmu_set_maker(options))
