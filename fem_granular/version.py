"""The package's version, in a module of its own so that anything may read it without
importing the package root (and its lazy exports)."""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError
from importlib.metadata import version as _dist_version
from pathlib import Path

__all__ = ["__version__"]


def _version() -> str:
    """The installed distribution's version; in a source tree that was never installed,
    the one in its ``pyproject.toml``; else ``0+unknown``."""
    try:
        return _dist_version("fem-granular")
    except PackageNotFoundError:
        import tomllib

        try:
            with open(Path(__file__).resolve().parents[1] / "pyproject.toml", "rb") as f:
                return str(tomllib.load(f)["project"]["version"])
        except (OSError, KeyError, tomllib.TOMLDecodeError):
            return "0+unknown"


__version__ = _version()
