"""``kinsens generate``: numpy kernels of chains, or a check that they are current."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterable
from pathlib import Path

from kinsens.codegen.render import check_module, generate, module_path
from kinsens.core.errors import UsageError
from kinsens.core.fileio import check_output_folder
from kinsens.model.chain import Chain, builtin_chains, load_chain


def _chains(names: Iterable[str]) -> list[Chain]:
    chains = [load_chain(n) for n in names]
    seen: dict[str, str] = {}
    for c in chains:
        if c.module_name in seen:
            raise UsageError(f"chains {seen[c.module_name]} and {c.name} would both write {c.module_name}.py")
        seen[c.module_name] = c.name
    return chains


def run(args: argparse.Namespace) -> int:
    """``kinsens generate [CHAIN ...] [--out DIR] [--check]``.

    The chains given (paths or built-in names), or every built-in chain when
    none is given, are written into ``--out`` (default ``./generated`` of the
    current folder, as ``--help`` says; never into the installed package).
    ``--check`` writes nothing; it exits 1 naming each missing or stale
    module of that folder, 0 when everything is current.  (The kernels the
    package itself loads are found by :func:`kinsens.codegen.kernels.candidates`.)
    """
    chains = _chains(args.chains) if args.chains else _chains(builtin_chains())
    out_dir = Path(args.out) if args.out else Path("generated")
    if args.check:
        problems = []
        for chain in chains:
            path = module_path(chain, out_dir)
            reason = check_module(chain, path)
            if reason:
                problems.append(f"{path}: {reason}")
        for line in problems:
            sys.stderr.write(f"stale: {line}\n")
        if problems:
            sys.stderr.write("run `kinsens generate` to regenerate\n")
            return 1
        print(f"{len(chains)} kernel module(s) current in {out_dir}")
        return 0
    check_output_folder(out_dir, what="--out")  # the rule of every output: what holds the folder exists
    for chain in chains:
        path = generate(chain, out_dir)
        print(f"{chain.name}: {path}")
    return 0
