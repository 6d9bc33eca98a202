"""``kinsens import-urdf``: the serial chain of a URDF between two links, as a stack chain file."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

from kinsens.cli.chainfile import stack_chain_toml
from kinsens.core.errors import UsageError
from kinsens.core.fileio import check_output_path, read_input, write_atomic
from kinsens.model.chain import parse_chain
from kinsens.model.units import parse_quantity
from kinsens.model.urdf import MAX_URDF_BYTES, parse_urdf

__all__ = ["run", "urdf_to_toml", "DEFAULT_REPEATABILITY"]

#: The repeatabilities given when the command line names none: (prismatic, revolute), as typed.
DEFAULT_REPEATABILITY = ("1 um", "10 urad")


def urdf_to_toml(
    data: bytes,
    tip: str,
    base: str | None,
    rep_prismatic: float,
    rep_revolute: float,
    file: str,
    given: tuple[bool, bool] = (False, False),
) -> str:
    """The stack chain file text of a URDF's chain base..tip (validated by loading it).

    *rep_prismatic* (m) and *rep_revolute* (rad) are every stage's repeatability;
    *given* says which of them the user chose (the description says so) and
    which are the defaults.
    """
    urdf = parse_urdf(data, tip, base, file=file)
    name = re.sub(r"[^A-Za-z0-9_.+-]", "_", f"{urdf.robot}-{urdf.tip}")[:64].lstrip("_.+-") or "urdf"
    stages = [
        {
            "name": st.name,
            "joint": st.joint,
            "variable": st.variable,
            "placement": st.placement,
            "axis": st.axis,
            "range": st.range,
            "repeatability": rep_prismatic if st.joint == "prismatic" else rep_revolute,
        }
        for st in urdf.stages
    ]
    renamed = [f"{s.joint_name} -> {s.name}" for s in urdf.stages if s.name != s.joint_name]
    kinds = [k for k, present in (("prismatic", "prismatic"), ("revolute", "revolute")) if any(st.joint == present for st in urdf.stages)]
    values = {"prismatic": (rep_prismatic, "m", given[0]), "revolute": (rep_revolute, "rad", given[1])}
    reps = ", ".join(f"{values[k][0]!r} {values[k][1]} per {k} stage ({'given' if values[k][2] else 'the default'})" for k in kinds)
    description = (
        f"Imported from {Path(file).name}: robot {urdf.robot}, links {urdf.base} .. {urdf.tip}; "
        f"repeatabilities: {reps or 'none (no moving stage)'}."
        + (f" Renamed joints: {', '.join(renamed)}." if renamed else "")
    )
    text = stack_chain_toml(name, description, stages, urdf.tool)
    parse_chain(text, file=f"{file} (imported)")  # what is written must load
    return text


def run(args: argparse.Namespace) -> int:
    """``kinsens import-urdf FILE.urdf --tip LINK [--base LINK] [--out FILE.toml] [--repeatability-* Q]``."""
    if args.out is not None:
        check_output_path(args.out, (".toml",), what="--out")  # before any work; x.TOML is a .toml file
    given = (args.repeatability_prismatic is not None, args.repeatability_revolute is not None)
    rep_p = parse_quantity(args.repeatability_prismatic or DEFAULT_REPEATABILITY[0], "length", where="--repeatability-prismatic")
    rep_r = parse_quantity(args.repeatability_revolute or DEFAULT_REPEATABILITY[1], "angle", where="--repeatability-revolute")
    for flag, value in (("--repeatability-prismatic", rep_p), ("--repeatability-revolute", rep_r)):
        if not value > 0:
            raise UsageError(f"{flag} must be positive")
    data = read_input(args.file, args.file, "URDF file", MAX_URDF_BYTES)  # chain files' reader: a FIFO never blocks
    text = urdf_to_toml(data, args.tip, args.base, rep_p, rep_r, args.file, given)
    if args.out is None:
        print(text, end="")
        return 0
    written = write_atomic(args.out, text)
    print(f"wrote {written}")
    return 0
