"""The registry of built-in chains: the chain files shipped in ``kinsens/chains``, by name."""

from __future__ import annotations

from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from types import MappingProxyType

__all__ = ["BUILTIN_FILES", "builtin_path", "builtin_name", "builtin_chains"]

#: Built-in chain name -> file name in ``kinsens/chains``.
BUILTIN_FILES: Mapping[str, str] = MappingProxyType(
    {
        "PPPP-Rt-Rz": "pppp_rt_rz.toml",
        "PPPP-Rz-Rt": "pppp_rz_rt.toml",
        "PPP-Rz-P-Rt": "ppp_rz_p_rt.toml",
    }
)


def builtin_path(name: str) -> Path:
    """Path of a built-in chain file, by chain name."""
    ref = resources.files("kinsens") / "chains" / BUILTIN_FILES[name]
    return Path(str(ref))


def builtin_name(name: str) -> str | None:
    """The built-in chain called *name* in any letter case (``"pppp-rt-rz"`` -> ``"PPPP-Rt-Rz"``), else None."""
    for known in BUILTIN_FILES:
        if known.lower() == name.lower():
            return known
    return None


def builtin_chains() -> tuple[str, ...]:
    """Names of the built-in chains."""
    return tuple(BUILTIN_FILES)

