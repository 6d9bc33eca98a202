"""The one writer of ``benchmarks/RESULTS.md``: each benchmark replaces its own dated section.

A section holds the date (UTC), the machine (processor, cores, Python, numpy), the load
average at the start and the end of the run, the exact command, and the table as the
benchmark printed it.  Sections of other benchmarks are kept as they are.
"""

from __future__ import annotations

import datetime as _dt
import os
import platform
import re
import shlex
import sys
from collections.abc import Sequence
from pathlib import Path

RESULTS = Path(__file__).resolve().with_name("RESULTS.md")
_HEAD = "# Benchmark results\n\nWritten by the benchmarks themselves (`--results`); each section names its command.\n"


def machine() -> str:
    """One line: processor, cores, Python and numpy versions."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text(encoding="utf-8").splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import numpy

    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, numpy {numpy.__version__}"


def write_section(key: str, title: str, table: Sequence[str], load_start: float, notes: Sequence[str] = (),
                  path: Path = RESULTS) -> Path:
    """Replace (or add) section *key* of *path* with *table* (Markdown lines) and its provenance."""
    now = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    command = "python " + " ".join(shlex.quote(a) for a in [os.path.relpath(sys.argv[0]), *sys.argv[1:]])
    body = [
        f"<!-- section: {key} -->",
        f"## {title}",
        "",
        f"- date: {now}",
        f"- machine: {machine()}",
        f"- load average (1 min): {load_start:.2f} at the start, {os.getloadavg()[0]:.2f} at the end",
        f"- command: `{command}`",
        *[f"- {n}" for n in notes],
        "",
        *table,
        f"<!-- end: {key} -->",
    ]
    text = path.read_text(encoding="utf-8") if path.exists() else _HEAD
    pattern = re.compile(rf"<!-- section: {re.escape(key)} -->.*?<!-- end: {re.escape(key)} -->", re.S)
    block = "\n".join(body)
    text = pattern.sub(lambda _m: block, text) if pattern.search(text) else text.rstrip("\n") + "\n\n" + block
    path.write_text(text.rstrip("\n") + "\n", encoding="utf-8")
    return path
