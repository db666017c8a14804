"""The import contract of the package: every module imports only from its own layer or the
layers below it, and no module takes part in an import cycle.

Layers, bottom to top (docs/layout.md):

0. ``core``: classes, elements, frames, geometry, camera geometry and preprocessing
   (``camera``), can_bus, checkpoint files, the reference's JSON formats, the error base.
1. ``drawing``: the pictures of map elements (``visualization``).
2. ``model``: the network, its configs, its losses and matcher.
3. ``runtime``: the ``Predictor``, its execution paths, the int8 path, the CPU's features.
4. ``data``: dataset reading, ground truth, synthetic data, the PyTorch dataset, the
   rendered frames the applications calibrate the int8 path on.
5. ``evaluation``: Chamfer AP and its reports.
6. ``training``: the training loop.
7. ``ros``: the mapper node.
8. ``bag``: the bag tools (they replay through the node).
9. ``tools``: the command lines and benchmarks, on top of everything.

The checker reads the sources with ``ast`` (nothing is imported), so it sees every import,
also those inside functions and under ``TYPE_CHECKING``. Each module gets its layer from
``LAYER_OF``, an explicit table of module-name prefixes (the longest matching one wins); a
module that no entry covers is an error, so a new package has to be placed deliberately.

Two more rules keep the structure visible: the package's own modules are imported at the top
of files, except the few imports in ``LATE_IMPORTS`` that keep torch out of commands that do
not need it; and the modules in ``LIGHT_MODULES`` import neither torch nor rclpy.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import pytest

PACKAGE = "maptr_ros"
PACKAGE_DIR = Path(__file__).resolve().parents[1] / PACKAGE

LAYERS: tuple[str, ...] = (
    "core",
    "drawing",
    "model",
    "runtime",
    "data",
    "evaluation",
    "training",
    "ros",
    "bag",
    "tools",
)

#: Module-name prefixes (without ``maptr_ros.``) to layers; the longest matching prefix wins.
LAYER_OF: dict[str, str] = {
    "": "core",  # the package's own __init__
    "classes": "core",
    "elements": "core",
    "errors": "core",
    "frames": "core",
    "geometry": "core",
    "camera": "core",
    "can_bus": "core",
    "checkpoint": "core",
    "formats": "core",
    "stamps": "core",
    "tracking": "core",
    "local_map": "core",
    "visualization": "drawing",
    "model": "model",
    "runtime": "runtime",
    "data": "data",
    "data.cli": "tools",
    "evaluation": "evaluation",
    "evaluation.cli": "tools",
    "evaluation.compare": "tools",
    "training": "training",
    "training.cli": "tools",
    "ros": "ros",
    "bag": "bag",
    "bag.cli": "tools",
    "bench": "tools",
    "export": "tools",
    "convert_official": "tools",
    "demo": "tools",
}


#: The only imports of package modules inside functions, each to keep torch out of a
#: command that does not need it (importing torch takes seconds on a small machine).
LATE_IMPORTS: dict[tuple[str, str], str] = {
    ("maptr_ros.bag.cli", "maptr_ros.bag.offline"): "only maptr-bag offline runs the network",
    ("maptr_ros.evaluation.cli", "maptr_ros.evaluation.split_inference"): (
        "only maptr-eval --checkpoint runs the network"
    ),
}

#: Modules that import neither torch nor rclpy, for the commands and tools that need neither.
LIGHT_MODULES: tuple[str, ...] = (
    "maptr_ros.camera.preprocess",
    "maptr_ros.camera.rig_calibration",
    "maptr_ros.formats.reference_json",
    "maptr_ros.visualization",
    "maptr_ros.data.cli",
    "maptr_ros.evaluation.cli",
    "maptr_ros.evaluation.compare",
    "maptr_ros.evaluation.plots",
    "maptr_ros.evaluation.temporal",
    "maptr_ros.bag.cli",
    "maptr_ros.ros.camera_input",
    "maptr_ros.runtime.device_policy",
)


@dataclass(frozen=True)
class ImportEdge:
    """One import of a package module by another, with the line it is on; ``late`` for an
    import inside a function (not at module level, nor under a module-level ``if``)."""

    importer: str
    imported: str
    line: int
    late: bool = False


def module_name(path: Path, root: Path) -> str:
    """``maptr_ros.a.b`` of ``root/a/b.py`` (``maptr_ros.a`` of ``root/a/__init__.py``)."""
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join([PACKAGE, *parts])


def read_sources(root: Path) -> dict[str, str]:
    """Every module of the package under ``root``: module name to source text."""
    return {module_name(p, root): p.read_text() for p in sorted(root.rglob("*.py"))}


def _absolute(importer: str, is_package: bool, node: ast.ImportFrom) -> str:
    if not node.level:
        return node.module or ""
    base = importer.split(".") if is_package else importer.split(".")[:-1]
    base = base[: len(base) - node.level + 1]
    return ".".join([*base, node.module] if node.module else base)


def package_imports(sources: Mapping[str, str], packages: Iterable[str] = ()) -> list[ImportEdge]:
    """The imports of package modules by package modules, wherever in a file they are.

    ``from maptr_ros.a import b`` counts as an import of ``maptr_ros.a.b`` when that is a
    module, else of ``maptr_ros.a``. ``packages`` names the modules that are packages
    (``__init__``), for relative imports.
    """
    is_package = set(packages)
    edges = []
    for importer, source in sources.items():
        tree = ast.parse(source)
        early = {id(n) for n in _module_level(tree.body)}
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = _absolute(importer, importer in is_package, node)
                targets = [
                    f"{base}.{alias.name}" if f"{base}.{alias.name}" in sources else base
                    for alias in node.names
                ]
            else:
                continue
            for target in dict.fromkeys(targets):
                if target == PACKAGE or target.startswith(f"{PACKAGE}."):
                    edges.append(ImportEdge(importer, target, node.lineno, id(node) not in early))
    return edges


def _module_level(body: list[ast.stmt]) -> Iterable[ast.stmt]:
    """The statements run on import: the module's own, and those of its ``if``/``try``
    blocks (``if TYPE_CHECKING:``, optional imports)."""
    for stmt in body:
        yield stmt
        if isinstance(stmt, ast.If | ast.Try):
            yield from _module_level(stmt.body)
            yield from _module_level(stmt.orelse)
            for handler in getattr(stmt, "handlers", []):
                yield from _module_level(handler.body)


def layer_of(module: str) -> str:
    """The layer of a package module (``LAYER_OF``); LookupError for a module no entry covers."""
    name = module.removeprefix(PACKAGE).removeprefix(".")
    matches = [p for p in LAYER_OF if p in ("", name) or name.startswith(f"{p}.")]
    best = max(matches, key=len)
    if best == "" and name:
        msg = f"{module} has no layer: add it to LAYER_OF in test/test_layers.py"
        raise LookupError(msg)
    return LAYER_OF[best]


def upward_imports(edges: Iterable[ImportEdge]) -> list[str]:
    """Imports of a higher layer by a lower one, as readable lines."""
    problems = []
    for edge in edges:
        low, high = layer_of(edge.importer), layer_of(edge.imported)
        if LAYERS.index(high) > LAYERS.index(low):
            problems.append(
                f"{edge.importer} ({low}) imports {edge.imported} ({high}), line {edge.line}"
            )
    return problems


def import_cycles(edges: Iterable[ImportEdge]) -> list[list[str]]:
    """The import cycles among package modules (each as its modules in import order)."""
    graph: dict[str, set[str]] = {}
    for edge in edges:
        if edge.imported != edge.importer:
            graph.setdefault(edge.importer, set()).add(edge.imported)
    cycles, state = [], {}  # state: 1 on the current path, 2 done
    path: list[str] = []

    def visit(module: str) -> None:
        state[module] = 1
        path.append(module)
        for nxt in sorted(graph.get(module, ())):
            if state.get(nxt) == 1:
                cycles.append([*path[path.index(nxt) :], nxt])
            elif nxt not in state:
                visit(nxt)
        path.pop()
        state[module] = 2

    for module in sorted(graph):
        if module not in state:
            visit(module)
    return cycles


def _packages(root: Path) -> list[str]:
    return [module_name(p, root) for p in root.rglob("__init__.py")]


def _edges() -> list[ImportEdge]:
    return package_imports(read_sources(PACKAGE_DIR), _packages(PACKAGE_DIR))


def test_every_module_has_a_layer() -> None:
    unplaced = []
    for module in read_sources(PACKAGE_DIR):
        try:
            layer_of(module)
        except LookupError as exc:
            unplaced.append(str(exc))
    assert not unplaced, "\n".join(unplaced)


def test_no_module_imports_a_higher_layer() -> None:
    problems = upward_imports(_edges())
    assert not problems, "\n".join(problems)


def test_there_is_no_import_cycle() -> None:
    cycles = import_cycles(_edges())
    assert not cycles, "\n".join(" -> ".join(c) for c in cycles)


def test_package_modules_are_imported_at_the_top_but_for_the_listed_ones() -> None:
    late = sorted({(e.importer, e.imported): e.line for e in _edges() if e.late}.items(), key=str)
    unlisted = [f"{a} imports {b} in a function, line {n}" for (a, b), n in late
                if (a, b) not in LATE_IMPORTS]  # fmt: skip
    assert not unlisted, "\n".join(unlisted)
    assert {pair for pair, _ in late} == set(LATE_IMPORTS)  # the table lists no stale entry


def test_the_light_modules_import_neither_torch_nor_rclpy() -> None:
    script = (
        "import importlib, sys\n"
        f"for name in {list(LIGHT_MODULES)!r}:\n"
        "    importlib.import_module(name)\n"
        "    heavy = [m for m in ('torch', 'rclpy') if m in sys.modules]\n"
        "    if heavy:\n"
        "        sys.exit(f'{name} imports {heavy[0]}')\n"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]


def test_the_checker_sees_a_lower_layer_importing_a_higher_one() -> None:
    sources = {
        f"{PACKAGE}.frames": "def f():\n    from maptr_ros.runtime.predictor import Predictor\n",
        f"{PACKAGE}.runtime.predictor": "from maptr_ros import frames\n",
        f"{PACKAGE}.model.maptr": "from ..training import trainer\n",
        f"{PACKAGE}.training.trainer": "import maptr_ros.model.maptr\n",
    }
    edges = package_imports(sources, [f"{PACKAGE}.model"])
    assert [e.late for e in edges] == [True, False, False, False]
    problems = upward_imports(edges)
    assert problems == [
        f"{PACKAGE}.frames (core) imports {PACKAGE}.runtime.predictor (runtime), line 2",
        f"{PACKAGE}.model.maptr (model) imports {PACKAGE}.training.trainer (training), line 1",
    ]
    assert upward_imports(package_imports({f"{PACKAGE}.runtime.predictor": sources[
        f"{PACKAGE}.runtime.predictor"]})) == []  # fmt: skip


@pytest.mark.parametrize(
    ("importer", "imported", "layers"),
    [
        # the camera geometry is core: it may not reach into the network
        ("camera.preprocess", "model.config", "(core) imports maptr_ros.model.config (model)"),
        # the runtime is given its int8 calibration frames; it does not render them
        ("runtime.predictor", "data.calibration_frames", "(runtime) imports"),
        # the node knows nothing of bags, and the bag tools nothing of the command lines
        ("ros.node", "bag.replay", "(ros) imports maptr_ros.bag.replay (bag)"),
        ("bag.replay", "bag.cli", "(bag) imports maptr_ros.bag.cli (tools)"),
        ("ros.map_inference", "bench.inference", "(ros) imports maptr_ros.bench.inference"),
        ("model.maptr", "runtime.quantize", "(model) imports maptr_ros.runtime.quantize"),
    ],
)
def test_the_checker_refuses_each_planted_violation(
    importer: str, imported: str, layers: str
) -> None:
    sources = {
        f"{PACKAGE}.{importer}": f"from {PACKAGE}.{imported} import thing\n",
        f"{PACKAGE}.{imported}": "thing = 1\n",
    }
    [problem] = upward_imports(package_imports(sources))
    assert problem.startswith(f"{PACKAGE}.{importer} ")
    assert layers in problem
    # the other way round is allowed
    flipped = {
        f"{PACKAGE}.{imported}": f"from {PACKAGE}.{importer} import thing\n",
        f"{PACKAGE}.{importer}": "thing = 1\n",
    }
    assert upward_imports(package_imports(flipped)) == []


def test_the_unplaced_module_collection_runs(monkeypatch) -> None:
    """``test_every_module_has_a_layer`` collects what ``layer_of`` raises."""
    monkeypatch.setattr(
        sys.modules[__name__], "read_sources", lambda _root: {f"{PACKAGE}.newpackage.x": ""}
    )
    with pytest.raises(AssertionError, match=r"maptr_ros\.newpackage\.x has no layer"):
        test_every_module_has_a_layer()


def test_the_checker_sees_an_import_cycle_inside_a_layer() -> None:
    sources = {
        f"{PACKAGE}.data.a": "from maptr_ros.data.b import x\n",
        f"{PACKAGE}.data.b": "def g():\n    from maptr_ros.data import a\n",
        f"{PACKAGE}.data.c": "from maptr_ros.data.a import y\n",
    }
    cycles = import_cycles(package_imports(sources))
    assert cycles == [[f"{PACKAGE}.data.a", f"{PACKAGE}.data.b", f"{PACKAGE}.data.a"]]
    assert not upward_imports(package_imports(sources))


def test_a_module_without_a_layer_is_an_error() -> None:
    with pytest.raises(LookupError, match=r"maptr_ros\.newpackage\.thing has no layer"):
        layer_of(f"{PACKAGE}.newpackage.thing")
