"""Reading the project's TOML data files (robots, scenarios) with errors that name the file."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib


def read_toml(path: str | Path, error: type[Exception], what: str) -> dict:
    """Parse ``path``; a missing, unreadable or malformed file raises ``error`` naming the file."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise error(f"{path}: {what} file not found") from None
    except (IsADirectoryError, PermissionError, UnicodeDecodeError) as exc:
        raise error(f"{path}: cannot read the {what} file: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: not valid TOML: {exc}") from None


def read_packaged(relative: str) -> dict:
    """Parse a TOML file shipped inside the package (``data/...``)."""
    return tomllib.loads(resources.files("pcwmodel").joinpath(relative).read_text())
