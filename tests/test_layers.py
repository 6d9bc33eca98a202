"""The package's layering: imports go only downward, and only ``cli/`` talks to the terminal.

Layers, bottom to top: ``core`` < ``model`` < ``codegen`` < ``analysis`` < ``studies``
< ``plots`` < ``cli``; the package's ``__init__`` and ``__main__`` are the facade on
top.  A module may import its own layer and any layer below, never one above.  The
checks read the source with :mod:`ast` (imports inside functions count too), and
are run on a small fake package to show that they catch violations.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import kinsens

LAYERS = ("core", "model", "codegen", "analysis", "studies", "plots", "cli")
FACADE = len(LAYERS)
PACKAGE_DIR = Path(kinsens.__file__).resolve().parent
#: Package data, not code of a layer: the generated kernels (numpy only) and the templates,
#: which an installed wheel carries inside the package.
DATA_FOLDERS = ("generated", "templates", "chains")


def _modules(root: Path) -> list[Path]:
    return sorted(p for p in root.rglob("*.py") if not set(p.relative_to(root).parts[:-1]) & set(DATA_FOLDERS))


def layer_of(module: str, package: str = "kinsens") -> int | None:
    """Layer index of a dotted module name inside *package* (None: outside the package)."""
    parts = module.split(".")
    if parts[0] != package:
        return None
    if len(parts) == 1 or parts[1] in ("__init__", "__main__"):
        return FACADE
    if parts[1] in LAYERS:
        return LAYERS.index(parts[1])
    raise AssertionError(f"{module}: module outside every layer (add it to a layer folder)")


def module_name(path: Path, root: Path, package: str) -> str:
    rel = path.relative_to(root).with_suffix("")
    parts = [package, *rel.parts]
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _imports(tree: ast.AST, current: str, is_package: bool) -> list[tuple[int, str]]:
    """(line, absolute module) of every import in *tree*."""
    out: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = current.split(".")
                drop = node.level - 1 if is_package else node.level
                base = base[: len(base) - drop] if drop else base
                prefix = ".".join(base)
                mod = f"{prefix}.{node.module}" if node.module else prefix
            else:
                mod = node.module or ""
            out.append((node.lineno, mod))
            # `from kinsens import plots` names a module of a layer
            for a in node.names:
                out.append((node.lineno, f"{mod}.{a.name}"))
    return out


def _terminal_calls(tree: ast.AST) -> list[tuple[int, str]]:
    """print(), sys.exit(), exit(), quit() and any use of sys.stdout / sys.stderr."""
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in ("print", "exit", "quit"):
            out.append((node.lineno, f"{node.func.id}()"))
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id == "sys":
            if node.attr in ("exit", "stdout", "stderr"):
                out.append((node.lineno, f"sys.{node.attr}"))
        if isinstance(node, ast.Raise) and node.exc is not None:
            exc = node.exc.func if isinstance(node.exc, ast.Call) else node.exc
            if isinstance(exc, ast.Name) and exc.id == "SystemExit":
                out.append((node.lineno, "raise SystemExit"))
    return out


def violations(root: Path, package: str = "kinsens") -> list[str]:
    """Every layering and terminal-use violation of the package whose folder is *root*."""
    problems = []
    for path in _modules(root):
        name = module_name(path, root, package)
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        own = layer_of(name, package)
        assert own is not None
        for line, target in _imports(tree, name, path.name == "__init__.py"):
            try:
                other = layer_of(target, package)
            except AssertionError:
                other = None  # `from kinsens.x import Name`: the module itself is checked
            if other is not None and other > own:
                problems.append(f"{path.relative_to(root)}:{line}: {LAYERS[own] if own < FACADE else 'facade'} imports {target} (layer {LAYERS[other] if other < FACADE else 'facade'})")
        if own < LAYERS.index("cli"):
            for line, what in _terminal_calls(tree):
                problems.append(f"{path.relative_to(root)}:{line}: {what} outside cli/")
    return problems


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def _is_module(root: Path, package: str, dotted: str) -> bool:
    parts = dotted.split(".")
    if parts[0] != package:
        return False
    rel = Path(*parts[1:]) if len(parts) > 1 else Path()
    return (root / rel).with_suffix(".py").is_file() or (root / rel / "__init__.py").is_file()


def private_uses(root: Path, package: str = "kinsens") -> list[str]:
    """Every use of another module's underscore name: imported by name, or read as ``module._name``.

    Dunder names (``__version__``) are public.  A module's own names are its own
    business; an underscore module (``cli/_opt.py``) imported from elsewhere counts.
    """
    problems = []
    for path in _modules(root):
        name = module_name(path, root, package)
        is_package = path.name == "__init__.py"
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        where = f"{path.relative_to(root)}"
        modules: dict[str, str] = {}  # local name -> the package module it is bound to
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = name.split(".")
                    drop = node.level - 1 if is_package else node.level
                    base = base[: len(base) - drop] if drop else base
                    mod = ".".join(base) + (f".{node.module}" if node.module else "")
                else:
                    mod = node.module or ""
                if mod.split(".")[0] != package:
                    continue
                if any(_private(p) for p in mod.split(".")) and mod != name:
                    problems.append(f"{where}:{node.lineno}: imports the private module {mod}")
                for a in node.names:
                    if _private(a.name) and (mod != name or _is_module(root, package, f"{mod}.{a.name}")):
                        problems.append(f"{where}:{node.lineno}: imports {a.name} from {mod}")
                    if _is_module(root, package, f"{mod}.{a.name}"):
                        modules[a.asname or a.name] = f"{mod}.{a.name}"
            elif isinstance(node, ast.Import):
                for a in node.names:
                    if a.name.split(".")[0] != package:
                        continue
                    if any(_private(p) for p in a.name.split(".")):
                        problems.append(f"{where}:{node.lineno}: imports the private module {a.name}")
                    if a.asname:
                        modules[a.asname] = a.name
        for node in ast.walk(tree):
            if (
                isinstance(node, ast.Attribute)
                and isinstance(node.value, ast.Name)
                and node.value.id in modules
                and modules[node.value.id] != name
                and _private(node.attr)
            ):
                problems.append(f"{where}:{node.lineno}: reads {node.attr} of {modules[node.value.id]}")
    return sorted(set(problems))


def test_no_module_uses_another_modules_underscore_names():
    assert private_uses(PACKAGE_DIR) == []


@pytest.mark.parametrize(
    "files, expected",
    [
        ({"analysis/a.py": "_x = 1\n", "studies/b.py": "from kinsens.analysis.a import _x\n"}, "imports _x from kinsens.analysis.a"),
        ({"cli/_opt.py": "x = 1\n", "cli/c.py": "from kinsens.cli import _opt\n"}, "imports _opt from kinsens.cli"),
        ({"cli/_opt.py": "x = 1\n", "cli/c.py": "from kinsens.cli._opt import x\n"}, "imports the private module kinsens.cli._opt"),
        ({"analysis/a.py": "_C = {}\n", "studies/b.py": "from kinsens.analysis import a\na._C.clear()\n"}, "reads _C of kinsens.analysis.a"),
        ({"analysis/a.py": "_C = {}\n", "studies/b.py": "import kinsens.analysis.a as g\ng._C.clear()\n"}, "reads _C of kinsens.analysis.a"),
        ({"analysis/a.py": "_C = {}\n", "analysis/b.py": "def f():\n    from .a import _C\n"}, "imports _C from kinsens.analysis.a"),
    ],
)
def test_the_private_name_check_catches_uses(tmp_path, files, expected):
    found = private_uses(_fake(tmp_path, files))
    assert any(expected in v for v in found), found


def test_the_private_name_check_accepts_own_names_dunders_and_public_names(tmp_path):
    root = _fake(
        tmp_path,
        {
            "core/version.py": "__version__ = '1'\n",
            "analysis/a.py": "_x = 1\ny = _x\nfrom kinsens.core.version import __version__\n",
            "studies/b.py": "from kinsens.analysis import a\nz = a.y\nimport numpy as np\nw = np._NoValue\n",
        },
    )
    assert private_uses(root) == []


def test_every_module_is_in_a_layer():
    for path in _modules(PACKAGE_DIR):
        layer_of(module_name(path, PACKAGE_DIR, "kinsens"))


def test_kinsens_imports_only_downward_and_only_cli_talks_to_the_terminal():
    assert violations(PACKAGE_DIR) == []


def _fake(tmp_path: Path, files: dict[str, str]) -> Path:
    root = tmp_path / "kinsens"
    for rel, text in files.items():
        p = root / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text, encoding="utf-8")
    for d in [root, *[p for p in root.rglob("*") if p.is_dir()]]:
        (d / "__init__.py").touch()
    return root


@pytest.mark.parametrize(
    "files, expected",
    [
        ({"model/chain.py": "from kinsens.analysis.sensitivity import sigma\n"}, "model imports kinsens.analysis.sensitivity"),
        ({"model/chain.py": "def f():\n    from ..cli import main\n"}, "model imports kinsens.cli"),
        ({"core/errors.py": "from kinsens import plots\n"}, "core imports kinsens.plots"),
        ({"analysis/x.py": "import kinsens.studies.batch\n"}, "analysis imports kinsens.studies.batch"),
        ({"codegen/render.py": "print('hello')\n"}, "print() outside cli/"),
        ({"studies/batch.py": "import sys\nsys.exit(1)\n"}, "sys.exit outside cli/"),
        ({"plots.py": "import sys\nsys.stderr.write('x')\n"}, "sys.stderr outside cli/"),
        ({"analysis/m.py": "raise SystemExit(2)\n"}, "raise SystemExit outside cli/"),
    ],
)
def test_the_check_catches_violations(tmp_path, files, expected):
    root = _fake(tmp_path, files)
    found = violations(root)
    assert any(expected in v for v in found), found


def test_the_check_accepts_downward_imports_and_cli_output(tmp_path):
    root = _fake(
        tmp_path,
        {
            "core/errors.py": "import os\n",
            "model/chain.py": "from kinsens.core.errors import ChainError\nfrom ..core import errors\n",
            "analysis/s.py": "from kinsens.model.chain import Chain\nfrom kinsens.codegen import kernels\n",
            "cli/sigma.py": "import sys\nfrom kinsens.analysis.s import x\nprint(1)\nsys.exit(0)\n",
            "__init__.py": "from kinsens.cli import main\n",
        },
    )
    assert violations(root) == []


def test_a_module_outside_every_layer_is_refused(tmp_path):
    root = _fake(tmp_path, {"stray.py": "x = 1\n"})
    with pytest.raises(AssertionError, match="outside every layer"):
        violations(root)


def test_package_data_is_not_a_layer(tmp_path):
    # an installed wheel carries the generated kernels and templates inside the package
    root = _fake(tmp_path, {"generated/pppp_rt_rz.py": "import numpy\n", "core/errors.py": "import os\n"})
    assert violations(root) == []
