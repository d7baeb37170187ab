"""The package's import structure, read from the source with ``ast``: every module of every subpackage
placed in a layer, no cycles, imports only down the layers, MuJoCo confined to the robot description and
the simulation, every subpackage shipped, and a command line that starts without torch."""

import ast
import importlib
import importlib.metadata
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

import torch_nnosc

PACKAGE = Path(torch_nnosc.__file__).resolve().parent
REPO = PACKAGE.parent

# low (0) to high; a module may import its own layer or a lower one, never a higher one.
# "base" is the package's own top-level modules; every other layer is the subpackage of that name.
LAYERS = ["base", "model", "compiled", "control", "sim", "hardware", "workflow", "cli"]
LAYER_INDEX = {name: i for i, name in enumerate(LAYERS)}
# the top-level modules, each placed by name (a new one must be placed here)
TOP_LEVEL = {
    "__init__": "base",
    "errors": "base",
    "choices": "base",
    "_checks": "base",
    "_io": "base",
    "_machine": "base",
    "__main__": "cli",  # ``python -m torch_nnosc`` is the command line
}
SUBPACKAGES = [name for name in LAYERS if name != "base"]


def layer_of(module: str) -> str | None:
    """The layer of a module named as :func:`import_graph` names it, or None where it has none."""
    head, _, _ = module.partition(".")
    if head in SUBPACKAGES:
        return head
    return TOP_LEVEL.get(module)


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _import_nodes(tree: ast.AST):
    """Every Import/ImportFrom at module and function level, except under ``if TYPE_CHECKING:``
    (those never run)."""
    stack = [tree]
    while stack:
        node = stack.pop()
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            stack.extend(node.orelse)
            continue
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node
        stack.extend(ast.iter_child_nodes(node))


def module_names(root: Path) -> dict[str, Path]:
    """``{name: path}`` for every ``*.py`` under ``root``, at any depth: ``"__init__"`` for the package
    itself, ``"a"`` for ``a.py`` or ``a/__init__.py``, ``"a.b"`` for ``a/b.py``."""
    names = {}
    for path in sorted(root.rglob("*.py")):
        parts = list(path.relative_to(root).with_suffix("").parts)
        if parts[-1] == "__init__" and len(parts) > 1:
            parts.pop()
        names[".".join(parts)] = path
    return names


def import_graph(root: Path, package: str) -> dict[str, set[str]]:
    """``{module: {modules of the package it imports}}`` for every ``*.py`` under ``root`` (named as
    :func:`module_names` names them). Resolves ``from .x import y``, ``from . import x`` (a module, or
    a name of the package's ``__init__``), ``from ..x import y``, ``import package.a.b`` and
    ``from package.a.b import y``. Importing ``a.b`` also runs the package ``a``: it counts, except
    where ``a`` is a package the importer itself sits in (Python has already loaded it)."""
    paths = module_names(root)
    modules = set(paths)
    packages = {name for name, path in paths.items() if path.name == "__init__.py"}

    def name(parts: list[str]) -> str:
        return ".".join(parts) if parts else "__init__"

    def containers(me: str) -> set[str]:
        """The packages ``me`` sits in (the root included)."""
        parts = [] if me == "__init__" else me.split(".")
        return {name(parts[:k]) for k in range(len(parts))}

    def target(me: str, dotted: list[str], names: list[str] | None) -> set[str]:
        """``import package.<dotted>`` (names None) or ``from package.<dotted> import <names>``."""
        found = {name(dotted[:k]) for k in range(len(dotted))} - containers(me)  # the parents it runs
        found &= modules
        if names is None or name(dotted) not in packages:
            if name(dotted) in modules:
                found.add(name(dotted))
            return found
        for n in names:  # from a package: a submodule, or a name its __init__ defines
            sub = name([*dotted, n])
            found.add(sub if sub in modules else name(dotted))
        return found

    graph: dict[str, set[str]] = {}
    for me, path in paths.items():
        # the package "from ." means: the module's own package (a package's __init__: itself)
        here = [] if me == "__init__" else me.split(".")
        if path.name != "__init__.py":
            here = here[:-1]
        deps: set[str] = set()
        for node in _import_nodes(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                for alias in node.names:
                    parts = alias.name.split(".")
                    if parts[0] == package:
                        deps |= target(me, parts[1:], None)
            elif node.level > 0:
                if node.level - 1 > len(here):  # beyond the package: not ours
                    continue
                base = here[: len(here) - (node.level - 1)]
                dotted = base + (node.module.split(".") if node.module else [])
                deps |= target(me, dotted, [a.name for a in node.names])
            elif node.module and node.module.split(".")[0] == package:
                deps |= target(me, node.module.split(".")[1:], [a.name for a in node.names])
        deps.discard(me)
        graph[me] = deps
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """A cycle ``[a, b, ..., a]`` of the directed graph, or None (depth-first search)."""
    state: dict[str, int] = {}
    path: list[str] = []

    def visit(node):
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return path[path.index(nxt) :] + [nxt]
            if state.get(nxt) is None:
                found = visit(nxt)
                if found:
                    return found
        state[node] = 2
        path.pop()
        return None

    for node in sorted(graph):
        if node not in state:
            found = visit(node)
            if found:
                return found
    return None


@pytest.fixture(scope="module")
def graph():
    return import_graph(PACKAGE, "torch_nnosc")


def test_the_graph_reader_sees_every_import_form(tmp_path):
    """The reader itself, on a synthetic nested package: relative (one and two dots), absolute,
    ``from . import``, function-level and TYPE_CHECKING imports, a package's ``__init__`` run by an
    import of one of its modules, imports beyond the package, and a cycle through a function-level
    import."""
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text(
        "__version__ = '1'\nfrom typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .c import C\n"
    )
    (pkg / "a.py").write_text("from . import b, __version__\nimport pkg.c\n")
    (pkg / "b.py").write_text("def f():\n    from pkg.c import g\n    return g\n")
    (pkg / "c.py").write_text("import os\n\ndef g():\n    from .a import x\n")
    (pkg / "f.py").write_text("import pkg.sub.d\nfrom .. import elsewhere\nfrom ...x import y\n")
    (pkg / "sub" / "__init__.py").write_text("from .d import D\n")
    (pkg / "sub" / "d.py").write_text("from .. import a\nfrom ..c import g\nfrom . import e\nimport pkg.sub.e\n")
    (pkg / "sub" / "e.py").write_text("from pkg import c\nfrom pkg.sub import D\n")
    g = import_graph(pkg, "pkg")
    assert g == {
        "__init__": set(),
        "a": {"b", "__init__", "c"},
        "b": {"c"},
        "c": {"a"},
        "f": {"sub", "sub.d"},  # importing pkg.sub.d runs pkg/sub/__init__.py first
        "sub": {"sub.d"},
        "sub.d": {"a", "c", "sub.e"},  # its own package is loaded already: not an edge
        "sub.e": {"c", "sub"},  # a name of sub/__init__.py
    }
    assert find_cycle(g) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None
    assert find_cycle({"sub": {"sub.d"}, "sub.d": {"sub.e"}, "sub.e": {"sub"}}) == ["sub", "sub.d", "sub.e", "sub"]


def test_the_layer_map_places_top_level_modules_by_name_and_the_rest_by_folder():
    assert layer_of("errors") == "base" and layer_of("__main__") == "cli"
    assert layer_of("model.robot") == "model" and layer_of("sim") == "sim" and layer_of("cli") == "cli"
    assert layer_of("a_new_module") is None and layer_of("hardware.arm") == "hardware"


def test_every_module_has_a_layer(graph):
    """Every ``.py`` file under the package is a module of the graph and has a layer: a new top-level
    module must be placed in TOP_LEVEL, a new folder in LAYERS; a placed name that is gone fails too."""
    files = {p.relative_to(PACKAGE).as_posix() for p in PACKAGE.rglob("*.py")}
    assert len(files) == len(graph)  # no two files share a name (a.py beside a/__init__.py)
    unplaced = sorted(m for m in graph if layer_of(m) is None)
    assert unplaced == [], f"modules in no layer: {unplaced}"
    gone = sorted(set(TOP_LEVEL) - set(graph)) + sorted(set(SUBPACKAGES) - set(graph))
    assert gone == [], f"placed but missing: {gone}"


def test_every_subpackage_is_a_package_and_is_shipped():
    """Each folder of Python files is a package (an ``__init__.py``) and is listed in pyproject.toml's
    ``[tool.setuptools] packages`` (a folder missing there would be left out of the wheel)."""
    listed = set(tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    folders = {p.parent for p in PACKAGE.rglob("*.py")}
    dotted = {".".join(("torch_nnosc", *f.relative_to(PACKAGE).parts)) for f in folders}
    assert {f for f in folders if not (f / "__init__.py").is_file()} == set()
    assert dotted == {"torch_nnosc", *(f"torch_nnosc.{name}" for name in SUBPACKAGES)}
    assert dotted <= listed, f"not in pyproject.toml: {sorted(dotted - listed)}"


def test_the_graph_reads_the_real_imports(graph):
    """Spot checks that the reader finds module-level, function-level and ``from ... import`` imports
    across the subpackages."""
    assert {
        "control.observer",
        "control.laws",
        "control.networks",
        "model.kinematics",
        "compiled.kernel",
    } <= graph["control.controllers"]
    assert {"workflow.checkpoint", "workflow.experiment", "workflow.config"} <= graph["cli"]  # function-level
    assert "sim.plant" in graph["workflow.build"]  # function-level
    assert "__init__" in graph["workflow.checkpoint"]  # from torch_nnosc import __version__
    assert "cli" in graph["__main__"]
    assert graph["__init__"] == set()  # only TYPE_CHECKING imports there


def test_there_is_no_import_cycle(graph):
    assert find_cycle(graph) is None, f"import cycle: {' -> '.join(find_cycle(graph))}"


def test_imports_go_down_the_layers_only(graph):
    """base (errors, choices, checks, io) → model → compiled → control → sim → workflow → cli: a
    module imports its own layer or a lower one."""
    upward = sorted(
        f"{a} ({layer_of(a)}) imports {b} ({layer_of(b)})"
        for a, deps in graph.items()
        for b in deps
        if LAYER_INDEX[layer_of(b)] > LAYER_INDEX[layer_of(a)]
    )
    assert upward == []


def _absolute(node: ast.Import | ast.ImportFrom) -> bool:
    return isinstance(node, ast.Import) or node.level == 0


def test_only_the_robot_and_the_simulation_import_mujoco_and_only_the_simulation_steps_it():
    """The robot description (model/robot.py, with the sidecar's edits of the model in model/sidecar.py)
    compiles the model; sim/ is the only place that steps MuJoCo."""
    importers, steppers = set(), set()
    for module, path in module_names(PACKAGE).items():
        tree = ast.parse(path.read_text())
        for node in _import_nodes(tree):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""]
            if _absolute(node) and any(n.split(".")[0] == "mujoco" for n in names):
                importers.add(module)
        for node in ast.walk(tree):
            if isinstance(node, ast.Attribute) and node.attr in ("mj_step", "mj_step1", "mj_step2", "rollout"):
                steppers.add(module)
    in_sim = {m for m in importers | steppers if layer_of(m) == "sim"}
    assert importers - in_sim == {"model.robot", "model.sidecar", "model.mujoco_log"}
    assert "sim.plant" in importers
    assert steppers - in_sim == set() and "sim.plant" in steppers


def _python(code: str, *args) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, *args, "-c", code] if code else [sys.executable, *args],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "PYTHONWARNINGS": ""},
    )


HEAVY = ("torch", "numpy", "mujoco", "yaml", "pytorch_kinematics", "matplotlib")


@pytest.mark.slow
def test_the_command_line_starts_without_torch():
    """``import torch_nnosc.cli`` and ``python -m torch_nnosc --help`` load none of the heavy
    dependencies (checked in sys.modules at exit)."""
    check = f"import sys; heavy = {HEAVY!r}; print(sorted(m for m in sys.modules if m.split('.')[0] in heavy))"
    proc = _python(f"import torch_nnosc.cli\n{check}")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]"
    run_help = (
        "import runpy, sys\nsys.argv = ['nnosc', '--help']\ntry:\n"
        "    runpy.run_module('torch_nnosc', run_name='__main__', alter_sys=True)\n"
        "except SystemExit as exc:\n    code = exc.code\n"
        f"{check}\nprint('exit', code)"
    )
    proc = _python(run_help)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.strip().splitlines()
    assert lines[-1] == "exit 0" and lines[-2] == "[]"
    assert "usage: nnosc" in proc.stdout and {"train", "eval", "compare"} <= set(proc.stdout.split())
    proc = _python("", "-X", "importtime", "-m", "torch_nnosc", "--help")  # the real command, every import
    assert proc.returncode == 0, proc.stderr
    imported = {
        line.split("|")[-1].strip().split(".")[0]
        for line in proc.stderr.splitlines()
        if line.startswith("import time:")
    }
    assert "torch_nnosc" in imported and not imported & set(HEAVY)


def test_every_public_name_resolves():
    """Every name of ``torch_nnosc.__all__`` resolves (lazily) to the object its defining module
    holds under that name, and an unknown name is an AttributeError."""
    assert len(torch_nnosc.__all__) == len(set(torch_nnosc.__all__))
    for name in torch_nnosc.__all__:
        value = getattr(torch_nnosc, name)
        assert value is not None, name
        if name != "__version__":
            assert value.__module__.startswith("torch_nnosc."), (name, value.__module__)
            assert getattr(importlib.import_module(value.__module__), name) is value, name
    assert set(torch_nnosc.__all__) <= set(dir(torch_nnosc))
    with pytest.raises(AttributeError, match="no attribute 'not_a_name'"):
        torch_nnosc.not_a_name  # noqa: B018


def test_the_version_comes_from_the_installed_metadata():
    assert torch_nnosc.__version__ == importlib.metadata.version("torch-nnosc")
    assert torch_nnosc.__version__ != "0+unknown"


def test_py_typed_is_in_the_package():
    """PEP 561 marker next to the sources."""
    assert (PACKAGE / "py.typed").is_file()


@pytest.mark.slow
def test_a_built_wheel_ships_py_typed_the_assets_and_the_presets(tmp_path):
    """Build a wheel from a copy of the source (offline, no isolation) and look inside it: every module
    of every subpackage, the PEP 561 marker, the embedded robots, the plant's C source and every robot's
    three presets ship."""
    import shutil
    import zipfile

    pytest.importorskip("setuptools")
    pytest.importorskip("wheel")
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(REPO / name, src / name)
    for name in ("torch_nnosc", "configs"):
        shutil.copytree(REPO / name, src / name, ignore=shutil.ignore_patterns("__pycache__"))
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "--no-index",
            "-q",
            "-w",
            str(tmp_path / "dist"),
            str(src),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    (wheel,) = (tmp_path / "dist").glob("*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for path in (src / "torch_nnosc").rglob("*.py"):
        assert path.relative_to(src).as_posix() in names
    for robot in ("puma560", "ur5e", "panda", "fr3"):
        assert f"torch_nnosc/model/assets/{robot}.xml" in names
        for preset in ("nn_observer", "nn_filtered", "lagrangian"):
            assert f"torch_nnosc/configs/{robot}/{preset}.yaml" in names
    assert "torch_nnosc/sim/csrc/plant.c" in names
    assert "torch_nnosc/py.typed" in names
