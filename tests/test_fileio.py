"""Files kinsens writes and reads (kinsens.core.fileio): every file written gets the umask's
permissions; an output that exists and is not a regular file (a FIFO, a symbolic link, a
device) or lies inside the installed package is refused before anything is computed; a failed
write names the output, not its temporary file; an input's type is checked before it is read,
so a FIFO or ``/dev/zero`` is one error line, never a hang.
"""

from __future__ import annotations

import os
import stat
import time
from pathlib import Path

import pytest
from conftest import _Deadline, _one_line, build, dumps, valid_chain_data

from kinsens.cli import main
from kinsens.core.resources import package_dir
from kinsens.model.chain import load_chain


# ---------------------------------------------------------------------------
# permissions of every file written (issue 15)


@pytest.fixture(params=[0o022, 0o077], ids=["umask022", "umask077"])
def umask(request):
    old = os.umask(request.param)
    yield request.param
    os.umask(old)


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def test_written_files_get_the_umask_permissions(umask, tmp_path, capsys, monkeypatch):
    expected = 0o666 & ~umask
    monkeypatch.setenv("KINSENS_CACHE", str(tmp_path / "cache"))
    # a kernel in --out
    spec = tmp_path / "two.toml"
    spec.write_text(dumps(valid_chain_data()))
    assert main(["generate", str(spec), "--out", str(tmp_path / "gen")]) == 0
    written = [*(tmp_path / "gen").glob("*.py")]
    # a kernel in the cache: a chain of its own, generated on first use
    from kinsens.codegen import kernels

    chain = build([dict(name="s", joint="revolute", variable="q", a="l1", alpha="0", d="0", theta="q",
                        range=["-1 rad", "1 rad"], repeatability="1 urad")], name=f"perm-{umask:o}")
    kernels.load(chain)
    written += [*(tmp_path / "cache").glob("*.py")]
    # a figure in each format, and batch CSV and JSON
    for suffix in (".png", ".svg", ".pdf"):
        assert main(["plot", "PPPP-Rt-Rz", "--scenario", "tilt", "--out", str(tmp_path / f"p{suffix}")]) == 0
        written.append(tmp_path / f"p{suffix}")
    batch = tmp_path / "b.toml"
    batch.write_text('[[runs]]\nchain = "PPPP-Rt-Rz"\nscenarios = ["tilt"]\n')
    for suffix in (".csv", ".json"):
        assert main(["batch", str(batch), "--out", str(tmp_path / f"b{suffix}")]) == 0
        written.append(tmp_path / f"b{suffix}")
    capsys.readouterr()
    assert len(written) == 7  # 2 kernels, 3 figures, 2 batch outputs
    for path in written:
        assert _mode(path) == expected, (path, oct(_mode(path)))


# ---------------------------------------------------------------------------
# outputs that exist and are not regular files, or inside the package, are refused (issue 17)


def _specials(folder: Path) -> dict[str, Path]:
    fifo = folder / "fifo.csv"
    os.mkfifo(fifo)
    target = folder / "target.csv"
    target.write_text("keep", encoding="utf-8")
    link = folder / "link.csv"
    link.symlink_to(target)
    out = {"fifo": fifo, "symlink": link}
    if os.geteuid() == 0:
        dev = folder / "null.csv"
        os.mknod(dev, stat.S_IFCHR | 0o666, os.makedev(1, 3))  # a /dev/null of our own
        out["device"] = dev
    return out


def _kind(path: Path) -> int:
    return stat.S_IFMT(os.lstat(path).st_mode)


@pytest.mark.parametrize("kind", ["fifo", "symlink", "device"])
def test_batch_out_onto_a_special_file_is_refused(sandbox, run_cli, kind, monkeypatch):
    import kinsens.studies.batch as kb

    specials = _specials(sandbox)
    if kind not in specials:
        pytest.skip("making a device node needs root")
    target = specials[kind]
    before = _kind(target)
    (sandbox / "b.toml").write_text('[[runs]]\nchain = "PPPP-Rt-Rz"\nscenarios = ["tilt"]\n', encoding="utf-8")
    calls = []
    monkeypatch.setattr(kb.worker, "evaluate_chunk", lambda *a, **k: calls.append(a) or [])
    status, out, err = run_cli("batch", "b.toml", "--out", target.name)
    _one_line(status, err, f"output {target.name} exists and is", "not a regular file")
    assert calls == []
    assert _kind(target) == before
    assert (sandbox / "target.csv").read_text(encoding="utf-8") == "keep"
    assert not (sandbox / (target.name + ".partial.jsonl")).exists()


@pytest.mark.parametrize("kind", ["fifo", "symlink", "device"])
def test_plot_and_generate_onto_a_special_file_are_refused(sandbox, run_cli, kind):
    specials = _specials(sandbox)
    if kind not in specials:
        pytest.skip("making a device node needs root")
    png = sandbox / f"{kind}.png"
    os.rename(specials[kind], png)
    before = _kind(png)
    status, out, err = run_cli("plot", "PPPP-Rt-Rz", "--out", png.name)
    _one_line(status, err, "not a regular file")
    assert _kind(png) == before
    # generate: the module path in --out is the special file
    gen = sandbox / "gen"
    gen.mkdir()
    os.rename(png, gen / "pppp_rt_rz.py")
    status, out, err = run_cli("generate", "PPPP-Rt-Rz", "--out", "gen")
    _one_line(status, err, "pppp_rt_rz.py exists and is", "not a regular file")
    assert _kind(gen / "pppp_rt_rz.py") == before


def test_reproduce_plot_onto_a_fifo_is_refused_before_computing(sandbox, run_cli):
    os.mkfifo(sandbox / "r.png")
    t0 = time.perf_counter()
    status, out, err = run_cli("reproduce", "--plot", "r.png")
    _one_line(status, err, "r.png exists and is a FIFO")
    assert out == ""
    assert time.perf_counter() - t0 < 5


def test_outputs_inside_the_installed_package_are_refused(sandbox, run_cli, monkeypatch):
    import kinsens.studies.batch as kb

    chains = package_dir() / "chains"
    builtin = chains / "pppp_rt_rz.toml"
    before = builtin.read_bytes()
    (sandbox / "b.toml").write_text('[[runs]]\nchain = "PPPP-Rt-Rz"\nscenarios = ["tilt"]\n', encoding="utf-8")
    monkeypatch.setattr(kb.worker, "evaluate_chunk", lambda *a, **k: [])
    for argv in (
        ["batch", "b.toml", "--out", str(builtin)],
        ["batch", "b.toml", "--out", str(chains / "new.csv")],
        ["plot", "PPPP-Rt-Rz", "--out", str(chains / "x.png")],
        ["generate", "PPPP-Rt-Rz", "--out", str(chains)],
        ["reproduce", "--plot", str(chains / "r.png")],
    ):
        status, out, err = run_cli(*argv)
        _one_line(status, err, "inside the installed kinsens package")
    assert builtin.read_bytes() == before
    assert sorted(p.name for p in chains.iterdir()) == sorted(
        ["pppp_rt_rz.toml", "pppp_rz_rt.toml", "ppp_rz_p_rt.toml", *[p.name for p in chains.iterdir() if p.name.startswith("__")]]
    )
    assert load_chain("PPPP-Rt-Rz").name == "PPPP-Rt-Rz"


# ---------------------------------------------------------------------------
# a failed write names the output (issue 17)


def test_a_failed_write_names_the_output_not_the_temporary_file(tmp_path, monkeypatch):
    from kinsens.core import fileio

    def fail(src, dst):
        raise OSError(28, "No space left on device", src)

    monkeypatch.setattr(fileio.os, "replace", fail)
    with pytest.raises(OSError) as info:
        fileio.write_atomic(tmp_path / "r.csv.partial.jsonl", "x")
    assert info.value.filename == str(tmp_path / "r.csv.partial.jsonl")
    assert ".tmp" not in str(info.value)
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------------------
# inputs: the file type checked before reading; odd files are one line, exit 2 (issue 17)


@pytest.mark.parametrize("command", ["derive", "sigma", "batch"])
def test_a_fifo_as_the_input_file_is_refused_without_blocking(sandbox, run_cli, command):
    os.mkfifo(sandbox / "in.toml")
    with _Deadline(30):
        status, out, err = run_cli(command, "in.toml")
    _one_line(status, err, "in.toml: ", "FIFO")


@pytest.mark.parametrize("command", ["derive", "batch"])
def test_dev_zero_and_non_utf8_inputs_are_one_line(sandbox, run_cli, command):
    (sandbox / "zero.toml").symlink_to("/dev/zero")
    with _Deadline(30):
        status, out, err = run_cli(command, "zero.toml")
    _one_line(status, err, "zero.toml: ", "character device")
    (sandbox / "latin.toml").write_bytes('name = "caf\u00e9"\n'.encode("latin-1"))
    status, out, err = run_cli(command, "latin.toml")
    _one_line(status, err, "latin.toml: ", "not UTF-8")
