"""The ``kinsens`` command line.

Every sub-command's arguments are declared here; each command has its own
module in this package (``kinsens.cli.<command>``) whose ``run(args) -> int``
calls the computing layers, renders their frozen results as text or JSON and
picks the exit status (the table ``_HANDLERS``).  The modules are imported
only when their command runs, so start-up stays fast.  Only this package
prints or exits.  Input errors (:class:`~kinsens.core.errors.KinsensError`) become one
line ``error: ...`` on stderr and exit status 2, without a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from kinsens.core.version import __version__
from kinsens.core.errors import KinsensError

__all__ = ["main", "build_parser"]

#: command -> (module, function)
_HANDLERS: dict[str, tuple[str, str]] = {
    "derive": ("kinsens.cli.derive", "run"),
    "check-paper": ("kinsens.cli.check_paper", "run"),
    "generate": ("kinsens.cli.generate", "run"),
    "sigma": ("kinsens.cli.sigma", "run"),
    "reproduce": ("kinsens.cli.reproduce", "run"),
    "mc": ("kinsens.cli.mc", "run"),
    "plot": ("kinsens.cli.plot", "run"),
    "batch": ("kinsens.cli.batch", "run"),
}


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are one line and exit status 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"error: {self.prog}: {message}\n")
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``kinsens`` command."""
    parser = _Parser(prog="kinsens", description="Error propagation through stacks of precision stages.")
    parser.add_argument("--version", action="version", version=f"kinsens {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    p = sub.add_parser("derive", help="closed-form d, R, J_v, J_w of a chain")
    p.add_argument("chain", metavar="CHAIN", help="built-in chain name or path to a .toml")
    fmt = p.add_mutually_exclusive_group()
    fmt.add_argument("--latex", action="store_true", help="LaTeX output")
    fmt.add_argument("--json", action="store_true", help="JSON output")
    p.add_argument("--base", action="store_true", help="express in the base frame (base_rotation)")

    p = sub.add_parser("check-paper", help="compare the PPPP-Rt-Rz derivation with the paper's Eqs. 1-4")
    p.add_argument("--json", action="store_true")

    p = sub.add_parser("generate", help="generate numpy kernels")
    p.add_argument("chains", metavar="CHAIN", nargs="*", help="chain files (none: every built-in)")
    p.add_argument("--out", metavar="DIR", default=None, help="output folder (default ./generated)")
    p.add_argument("--check", action="store_true", help="write nothing; exit 1 if anything is missing or stale")

    p = sub.add_parser("sigma", help="certified worst-case sigma_r, sigma_p of a chain")
    p.add_argument("chain", metavar="CHAIN")
    act = p.add_mutually_exclusive_group()
    act.add_argument("--scenario", metavar="NAME")
    act.add_argument("--active", metavar="a,b,...", help="comma-separated stage names")
    p.add_argument("--json", action="store_true")
    _search_limits(p)
    p.epilog = "exit status: 0 both maxima certified, 1 computed but not certified, 2 bad input"

    p = sub.add_parser("reproduce", help="the paper's Eqs. 11-16 and Table 3, paper beside computed")
    p.add_argument("--json", action="store_true")
    p.add_argument("--markdown", action="store_true")
    p.add_argument("--plot", metavar="FILE.png", default=None, help="also write a chart of paper vs computed")

    p = sub.add_parser("mc", help="Monte Carlo check through the nonlinear forward kinematics")
    p.add_argument("chain", metavar="CHAIN")
    p.add_argument("--scenario", metavar="NAME")
    p.add_argument("--samples", metavar="N", type=int, default=100_000)
    p.add_argument("--seed", metavar="K", type=_non_negative_int, default=0)
    p.add_argument("--workspace", action="store_true", help="also sample configurations over the workspace")
    p.add_argument("--vertex-fraction", metavar="F", type=float, default=0.0,
                   help="fraction of error samples put at random vertices of the box (default 0: uniform)")
    p.add_argument("--json", action="store_true")

    p = sub.add_parser("plot", help="heat map of sigma_p or sigma_r over the workspace")
    p.add_argument("chain", metavar="CHAIN")
    p.add_argument("--scenario", metavar="NAME")
    p.add_argument("--index", choices=("sigma_p", "sigma_r"), default="sigma_p")
    p.add_argument("--out", metavar="FILE.png", required=True)

    p = sub.add_parser("batch", help="run a batch file of sensitivity cases")
    p.add_argument("file", metavar="FILE")
    p.add_argument("--out", metavar="PATH", default=None, help="CSV, or JSON if PATH ends in .json (default: FILE's stem + .csv beside FILE)")
    p.add_argument("--workers", metavar="N", type=int, default=1, help="local worker processes (default 1: this process)")
    p.add_argument("--scheduler", metavar="ADDRESS", default=None, help="run on a dask.distributed scheduler (extra 'dask')")
    p.add_argument("--resume", action="store_true", help="skip the cases finished by an interrupted run (PATH.partial.jsonl)")
    _search_limits(p)
    return parser


def _search_limits(p: argparse.ArgumentParser) -> None:
    """--budget and --time-limit of the worst-case search (sigma, batch)."""
    p.add_argument("--budget", metavar="WORK", type=_non_negative_number, default=None,
                   help="work units per worst-case search (evaluations x sign vectors; default 8,000,000, "
                        "about 10 s on 2 cores); results depend on it, never on timing")
    p.add_argument("--time-limit", metavar="SECONDS", type=_non_negative_number, default=None,
                   help="wall-clock safety cap per worst-case search (default 120 s); a search it cuts short "
                        "says 'time limit reached'")


def _non_negative_number(text: str) -> float:
    """argparse type: a finite number >= 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid number {text!r}") from None
    if not (value >= 0 and value < float("inf")):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text}")
    return value


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``kinsens`` command; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help(sys.stderr)
        return 2
    module_name, func_name = _HANDLERS[args.command]
    try:
        handler = getattr(importlib.import_module(module_name), func_name)
        return int(handler(args) or 0)
    except KinsensError as exc:
        sys.stderr.write(f"error: {_one_line(str(exc))}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("error: interrupted\n")
        return 130
    except BrokenPipeError:
        return 0
    except OSError as exc:  # an output folder that is a file, a read-only or missing place, a full disk
        where = exc.filename if exc.filename is not None else ""
        what = exc.strerror or type(exc).__name__
        sys.stderr.write(f"error: {_one_line(f'{where}: {what}' if where else what)}\n")
        return 2


def _non_negative_int(text: str) -> int:
    """argparse type: an integer >= 0 (a seed)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid integer {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be a non-negative integer, got {value}")
    return value


def _one_line(text: str) -> str:
    return " ".join(text.split())


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
