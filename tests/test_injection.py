"""User text that reaches generated source (the chain file's path) cannot inject code."""

from __future__ import annotations

import importlib.util
import os
import sys

import pytest

from kinsens.cli import main
from kinsens.model.chain import builtin_path


@pytest.mark.skipif(sys.platform == "win32", reason="newlines in file names")
@pytest.mark.parametrize(
    "name",
    [
        'evil\nimport os; os.system("touch PWNED")\n#.toml',
        'evil\rimport os; os.system("touch PWNED")\r#.toml',
        "evil\u2028import os; os.system('touch PWNED')\u2028#.toml",
        'evil"""\nimport os; os.system("touch PWNED")\n""".toml',
    ],
    ids=["newline", "carriage-return", "line-separator", "triple-quote"],
)
def test_chain_path_cannot_inject_code_into_a_generated_module(tmp_path, monkeypatch, capsys, name):
    chain_file = tmp_path / name
    chain_file.write_text(builtin_path("PPPP-Rt-Rz").read_text().replace('name = "PPPP-Rt-Rz"', 'name = "Evil"'))
    out = tmp_path / "out"
    assert main(["generate", str(chain_file), "--out", str(out)]) == 0
    module_path = out / "evil.py"
    text = module_path.read_text()
    header = [line for line in text.splitlines() if line.startswith("# file:")]
    assert len(header) == 1 and "import os" in header[0], "the path stays inside one comment line"
    assert text.isascii()
    monkeypatch.chdir(tmp_path)
    spec = importlib.util.spec_from_file_location("evil_kernel", module_path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert not os.path.exists(tmp_path / "PWNED")
    assert module.CHAIN_NAME == "Evil"
