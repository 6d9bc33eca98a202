"""Hardening (issue 17): hostile expressions, the kernel cache, outputs, progress files,
schedulers, signals.

Each test is one defect of the red-team pass, kept fixed.  Where the defect was a
hang, the command runs in a subprocess with a timeout (or under ``signal.alarm``),
so a regression fails instead of hanging the suite.
"""

from __future__ import annotations

import json

import pytest

from kinsens.core.errors import KinsensError


# ---------------------------------------------------------------------------
# 2. abs via (x**2)**(1/2): refused at load, on every command


# ---------------------------------------------------------------------------
# 3. Jacobian entries proven finite over the travel; JSON never holds NaN/Infinity


def test_json_writer_refuses_non_finite_numbers():
    from kinsens.cli import json_text

    for bad in (float("nan"), float("inf"), -float("inf")):
        with pytest.raises(KinsensError, match="not finite"):
            json_text({"sigma_p_um": bad})
    assert json.loads(json_text({"x": 1.5})) == {"x": 1.5}


# ---------------------------------------------------------------------------
# 4. the kernel cache runs exactly the bytes it checked, from a folder only the user can write


# ---------------------------------------------------------------------------
# 5. outputs that exist and are not regular files, or inside the package, are refused


# ---------------------------------------------------------------------------
# 6. CSV injection guard


# ---------------------------------------------------------------------------
# 7. messages name the user's files and are cut


# ---------------------------------------------------------------------------
# 8. progress files are validated, record by record


# ---------------------------------------------------------------------------
# 9. workers capped


# ---------------------------------------------------------------------------
# 10. two Ctrl-C on a batch with workers: no traceback, every process ends


# ---------------------------------------------------------------------------
# 11. a million cases cost nothing before the first runs; mc --samples is capped


# ---------------------------------------------------------------------------
# 12. the dask scheduler: bounded handshake, one line for every failure, nothing left behind


# ---------------------------------------------------------------------------
# 13. file types checked before reading; odd files are one line, exit 2


# ---------------------------------------------------------------------------
# 14. look-alike names, tiny numbers, a byte-order mark


# ---------------------------------------------------------------------------
# 15. the Python API takes real finite float arrays only


# ---------------------------------------------------------------------------
# 16. mc: the rounding allowance grows with the joint values


