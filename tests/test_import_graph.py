"""The packages' import graph, read from the source: no circle, and every import points down a layer.

Every ``import`` and ``from ... import`` counts, wherever it stands (module level, inside a function, under
``TYPE_CHECKING``): an import inside a function that dodges a circle at run time is still a circle of ideas. The
layers: the core (`dpa_guidance`) never imports the adapter; no library module imports the command line
(`dpa_edge.cli`, the top, below only its entry point `dpa_edge.__main__`); inference (the pipeline, the transition
entry point, the model and generation wings) never imports training.
"""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = {"dpa_guidance": ROOT / "dpa_guidance", "dpa_edge": ROOT / "adapters" / "dpa_edge"}
CLI = "dpa_edge.cli"
ENTRY = "dpa_edge.__main__"  # ``dpa-motion``'s entry point: the quick answers, then the CLI
TRAINING = ("dpa_edge.training", "dpa_edge.train")
INFERENCE = ("dpa_edge.pipeline", "dpa_edge.transition", "dpa_edge.model", "dpa_edge.generation")


def module_files() -> dict[str, Path]:
    """Every module of the packages by dotted name (a package by its own name, for its ``__init__.py``)."""
    modules = {}
    for package, folder in PACKAGES.items():
        for path in sorted(folder.rglob("*.py")):
            parts = [package, *path.relative_to(folder).with_suffix("").parts]
            modules[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return modules


def imported(node: ast.Import | ast.ImportFrom, module: str, is_package: bool) -> list[str]:
    """The dotted names an import statement may load: the modules, and for ``from m import a`` also ``m.a``."""
    if isinstance(node, ast.Import):
        return [alias.name for alias in node.names]
    base = node.module or ""
    if node.level:  # relative: from the module's package, one level up per extra dot
        package = module.split(".") if is_package else module.split(".")[:-1]
        package = package[: len(package) - node.level + 1]
        base = ".".join([*package, base] if base else package)
    return [base, *(f"{base}.{alias.name}" for alias in node.names)]


def import_graph() -> dict[str, set[str]]:
    """Module -> the project's modules it imports (a name that is not a module counts as its package)."""
    modules = module_files()
    graph: dict[str, set[str]] = {name: set() for name in modules}
    for name, path in modules.items():
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if not isinstance(node, (ast.Import, ast.ImportFrom)):
                continue
            for target in imported(node, name, path.name == "__init__.py"):
                while target and target not in modules:
                    target = target.rpartition(".")[0]
                if target and target != name:
                    graph[name].add(target)
    return graph


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (iterative Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found = []
    for start in graph:
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    found.append(sorted(component))
    return found


def within(module: str, prefixes: tuple[str, ...]) -> bool:
    return any(module == p or module.startswith(f"{p}.") for p in prefixes)


def upward(graph: dict[str, set[str]]) -> list[str]:
    """The imports that point up a layer, as ``"what: a -> b"``."""
    bad = []
    for module, targets in sorted(graph.items()):
        for target in sorted(targets):
            if module.startswith("dpa_guidance") and target.startswith("dpa_edge"):
                bad.append(f"core imports the adapter: {module} -> {target}")
            if target == CLI and module not in (CLI, ENTRY):
                bad.append(f"library imports the CLI: {module} -> {target}")
            if within(module, INFERENCE) and within(target, TRAINING):
                bad.append(f"inference imports training: {module} -> {target}")
    return bad


@pytest.fixture(scope="module")
def graph():
    return import_graph()


def test_the_graph_is_read_from_every_module(graph):
    assert {"dpa_guidance.sampling", "dpa_edge.cli", "dpa_edge.pipeline", "dpa_edge.data.windows"} <= set(graph)
    assert "dpa_edge.transition" in graph["dpa_edge.cli"] & graph["dpa_edge.pipeline"]  # the entry point both call
    assert "dpa_edge.io.render" in graph["dpa_edge.demo"]  # an import inside a function counts
    assert sum(map(len, graph.values())) > 150


def test_no_import_circle(graph):
    assert circles(graph) == []


def test_every_import_points_down_a_layer(graph):
    assert upward(graph) == []


def test_the_checks_catch_a_circle_a_local_import_and_an_upward_import(tmp_path, monkeypatch):
    """The checker itself: a circle closed by an import inside a function, the CLI and training imported."""
    package = tmp_path / "adapters" / "dpa_edge"
    (package / "model").mkdir(parents=True)
    (tmp_path / "dpa_guidance").mkdir()
    (tmp_path / "dpa_guidance" / "__init__.py").write_text("from dpa_edge import pipeline\n")
    (package / "__init__.py").write_text("")
    (package / "cli.py").write_text("from dpa_edge.pipeline import run\n")
    (package / "pipeline.py").write_text("def run():\n    from .model import network\n")
    (package / "model" / "__init__.py").write_text("")
    (package / "model" / "network.py").write_text("from ..training import losses\nimport dpa_edge.cli\n")
    (package / "training.py").write_text("")
    monkeypatch.setitem(PACKAGES, "dpa_guidance", tmp_path / "dpa_guidance")
    monkeypatch.setitem(PACKAGES, "dpa_edge", package)
    toy = import_graph()
    assert circles(toy) == [["dpa_edge.cli", "dpa_edge.model.network", "dpa_edge.pipeline"]]
    assert sorted(upward(toy)) == ["core imports the adapter: dpa_guidance -> dpa_edge",
                                   "core imports the adapter: dpa_guidance -> dpa_edge.pipeline",
                                   "inference imports training: dpa_edge.model.network -> dpa_edge.training",
                                   "library imports the CLI: dpa_edge.model.network -> dpa_edge.cli"]


def test_sampling_loads_no_training_module():
    """At run time too: the pipeline and the CLI's transition load the model, not the training code."""
    code = ("import sys, dpa_edge, dpa_edge.pipeline, dpa_edge.transition; "
            "print(sorted(m for m in sys.modules if m.startswith(('dpa_edge.training', 'dpa_edge.train'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
