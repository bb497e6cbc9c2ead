"""Locate the shipped Jinja templates and geometry, installed (wheel) or from a source checkout."""

from pathlib import Path

_PKG = Path(__file__).resolve().parent


def data_dir(name: str) -> Path:
    """Folder `templates` or `geometry`: inside the wheel (calib/_data) or at the repository root."""
    for candidate in (_PKG / "_data" / name, _PKG.parent / name):
        if candidate.is_dir():
            return candidate
    raise FileNotFoundError(f"snowcal data folder {name!r} not found; reinstall snowcal")
