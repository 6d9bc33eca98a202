"""Where the package's data lives: chain files, templates, generated kernels.

In a source checkout (editable install, or running from ``src/``) the
templates and generated kernels are the top-level ``templates/`` and
``generated/`` folders; in a wheel they ship inside the package as
``kinsens/templates`` and ``kinsens/generated``.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["package_dir", "templates_dir", "generated_dir", "chains_dir", "source_root"]


def package_dir() -> Path:
    """The installed ``kinsens`` package folder."""
    return Path(__file__).resolve().parents[1]


def source_root() -> Path | None:
    """The repository root when running from a source checkout, else None."""
    root = package_dir().parents[1]
    if (root / "pyproject.toml").is_file() and (root / "templates").is_dir():
        return root
    return None


def _data_dir(name: str) -> Path:
    inside = package_dir() / name
    if inside.is_dir():
        return inside
    root = source_root()
    if root is not None:
        return root / name
    return inside


def templates_dir() -> Path:
    """Folder of the jinja2 templates."""
    return _data_dir("templates")


def generated_dir() -> Path:
    """Folder of the committed kernels of the built-in chains."""
    return _data_dir("generated")


def chains_dir() -> Path:
    """Folder of the built-in chain files."""
    return package_dir() / "chains"
