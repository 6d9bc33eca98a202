"""The notebooks run top to bottom in a fresh kernel, and are committed with their outputs.

Each notebook in ``notebooks/`` is executed with nbclient on *this* interpreter
(a throw-away kernelspec pointing at ``sys.executable``, so a different
``python`` on PATH cannot be picked up), in a temporary working folder, with a
per-cell timeout.  A cell that raises fails the test.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")

NOTEBOOK_DIR = Path(__file__).resolve().parent.parent / "notebooks"
NOTEBOOKS = sorted(NOTEBOOK_DIR.glob("*.ipynb"))
CELL_TIMEOUT = 180  # seconds per cell (each notebook takes seconds on a laptop)


def _outputs(nb, kind: str) -> list:
    return [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if o.get("output_type") == kind or kind in o.get("data", {})]


def _kernel_manager(workdir: Path):
    from jupyter_client.kernelspec import KernelSpecManager
    from jupyter_client.manager import KernelManager

    kdir = workdir / "kernels" / "kinsens-test"
    kdir.mkdir(parents=True)
    spec = {"argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"], "display_name": "kinsens test", "language": "python"}
    (kdir / "kernel.json").write_text(json.dumps(spec))
    ksm = KernelSpecManager(kernel_dirs=[str(kdir.parent)], ensure_native_kernel=False)
    return KernelManager(kernel_name="kinsens-test", kernel_spec_manager=ksm)


def test_there_are_notebooks():
    names = [p.name for p in NOTEBOOKS]
    assert len(names) >= 3, names


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_committed_with_outputs(path):
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    assert nb.nbformat == 4
    assert nb.metadata["kernelspec"]["name"] == "python3"
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert code, "no code cells"
    # executed top to bottom, in order, once
    assert [c.execution_count for c in code] == list(range(1, len(code) + 1))
    assert not _outputs(nb, "error"), "a committed output is an error"
    assert any(c.outputs for c in code)


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_executes(path, tmp_path):
    nb = nbformat.read(path, as_version=4)
    committed_images = len(_outputs(nb, "image/png"))
    for cell in nb.cells:
        if cell.cell_type == "code":
            cell.outputs = []
            cell.execution_count = None
    client = nbclient.NotebookClient(
        nb,
        km=_kernel_manager(tmp_path),
        timeout=CELL_TIMEOUT,
        resources={"metadata": {"path": str(tmp_path)}},
    )
    client.execute()  # raises CellExecutionError on the first failing cell
    assert not _outputs(nb, "error")
    # the pictures the committed copy shows are produced again
    assert len(_outputs(nb, "image/png")) == committed_images
    # nothing was written next to the notebook run (it works in tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["kernels"]
