"""``kinsens import-urdf``: the serial chain of a URDF between two links, as a stack chain file."""

from __future__ import annotations

import argparse

from kinsens.core.errors import UsageError
from kinsens.core.fileio import check_output_path, read_input, write_atomic
from kinsens.model.chain.writer import urdf_to_toml
from kinsens.model.units import parse_quantity
from kinsens.model.urdf import MAX_URDF_BYTES

__all__ = ["run", "urdf_to_toml", "DEFAULT_REPEATABILITY"]  # urdf_to_toml: kinsens.model.chain.writer's, re-exported

#: The repeatabilities given when the command line names none: (prismatic, revolute), as typed.
DEFAULT_REPEATABILITY = ("1 um", "10 urad")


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
