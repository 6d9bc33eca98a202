"""``kinsens derive``'s text (kinsens.cli.derive): one Jacobian entry per line when the matrix does
not fit the terminal, each reading back as the derived expression; sine terms collected; LaTeX as
one complete ``align*`` environment.
"""

from __future__ import annotations

import sympy
from conftest import run

import kinsens
from kinsens.model.chain import load_chain


# ---------------------------------------------------------------------------
# terminal width, one entry per line, LaTeX (issue 15)


def test_derive_text_fits_the_width(capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "40")
    status, out, _ = run(capsys, "derive", "PPP-Rz-P-Rt")
    assert status == 0
    assert not any(line.rstrip().endswith(">") or line.startswith(">") for line in out.splitlines())
    entries = [line for line in out.splitlines() if line.startswith("J_v[")]
    assert "J_v[0,4] = 1" in entries and len(entries) == 18  # 3 x 6, indices from 0
    # every entry reads back as the derived expression
    model = kinsens.derive(load_chain("PPP-Rz-P-Rt"))
    for line in entries:
        name, text = line.split(" = ", 1)
        i, j = (int(x) for x in name[4:-1].split(","))
        if "\n" not in text:
            assert sympy.simplify(sympy.sympify(text, locals={s.name: s for s in model.jacobian_v.free_symbols}) - model.jacobian_v[i, j]) == 0
    monkeypatch.setenv("COLUMNS", "300")
    status, out, _ = run(capsys, "derive", "PPP-Rz-P-Rt")
    assert not any(line.startswith("J_v[") for line in out.splitlines())


def test_collect_trig_collects_the_sine_terms():
    from kinsens.cli.derive import collect_trig

    t, L, hc, hg = sympy.symbols("theta_t L h_c h_g", real=True)
    expr = -L * sympy.sin(t) + hc * sympy.sin(t) - hg * sympy.sin(t) + L * sympy.cos(t)
    out = collect_trig(expr)
    assert sympy.expand(out - expr) == 0
    assert sum(1 for term in sympy.Add.make_args(out) if term.has(sympy.sin(t))) == 1
    assert sympy.Mul(hc - hg - L, sympy.sin(t)) in sympy.Add.make_args(out)


def test_derive_latex_is_one_complete_environment(capsys):
    status, out, _ = run(capsys, "derive", "PPP-Rz-P-Rt", "--latex")
    assert status == 0
    body = [line for line in out.splitlines() if not line.startswith("%")]
    assert body[0] == "\\begin{align*}" and body[-1] == "\\end{align*}"
    assert out.count("\\begin{pmatrix}") == out.count("\\end{pmatrix}") == 4
    assert all(line.rstrip().endswith("\\\\") for line in body[1:-2])
