"""The house's rules over the import graph of the project's own packages (every import statement, at module
level or inside a function): no circle anywhere, and each layer imports only the layers below it
(../shared/DESIGN.md; the table in the README)."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("dualarm", "app", "worker", "replay", "jobs", "storage", "envs", "migrations")

# What each package may import of the project (besides itself).
ALLOWED = {
    "envs": set(),
    "jobs": {"envs", "storage"},  # storage: jobs.enqueue queues through it
    "storage": {"jobs"},  # only jobs.vocabulary, jobs.artifacts and jobs.outcomes: checked below
    "replay": {"envs"},
    "worker": {"envs", "jobs", "storage", "replay"},  # replay: the worker makes a recorded episode's `.viser`
    "app": {"envs", "jobs", "storage", "replay"},
    "migrations": {"storage", "jobs"},
    "dualarm": {"app", "envs", "jobs", "storage", "replay", "worker"},
}
# The modules of jobs/ that import nothing of the project: the storage layer may use them.
JOBS_LEAVES = {"jobs", "jobs.vocabulary", "jobs.artifacts", "jobs.outcomes"}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _graph() -> dict[str, set[str]]:
    modules = {}
    for package in PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            modules[_module_name(path)] = path
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        is_package = path.name == "__init__.py"
        edges = set()
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:  # relative: resolve against this module's package
                    base = name.split(".")
                    base = base if is_package else base[:-1]
                    base = base[: len(base) - (node.level - 1)]
                    stem = ".".join(base + ([node.module] if node.module else []))
                else:
                    stem = node.module
                targets = [stem] + [f"{stem}.{a.name}" for a in node.names]
            for t in targets:
                # the longest project module the import names (``from storage import results`` -> storage.results)
                while t and t not in modules:
                    t = t.rpartition(".")[0]
                if t and t != name:
                    edges.add(t)
        graph[name] = edges
    return graph


GRAPH = _graph()


def test_the_graph_is_the_projects():
    assert {"app.main", "jobs.config", "storage.queue", "worker.loop", "envs.dual_arm_env", "replay.scene"} <= set(GRAPH)
    assert "storage.queue" in GRAPH["jobs.enqueue"] and "jobs.vocabulary" in GRAPH["storage.queue"]


def _cycles(graph):
    """Every import circle, each as one path (Tarjan's strongly connected components of more than one module)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    return out


def test_no_import_circle():
    assert _cycles(GRAPH) == []


def test_the_cycle_finder_finds_a_circle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_each_layer_imports_only_the_layers_below_it(package):
    bad = sorted(
        f"{module} imports {target}"
        for module, targets in GRAPH.items() if module.split(".")[0] == package
        for target in targets
        if target.split(".")[0] != package and target.split(".")[0] not in ALLOWED[package]
    )
    assert bad == []


def test_storage_uses_only_the_leaves_of_the_domain():
    bad = sorted(f"{m} imports {t}" for m, ts in GRAPH.items() if m.startswith("storage") for t in ts
                 if t.startswith("jobs") and t not in JOBS_LEAVES)
    assert bad == []
    leaves_import = {t for m in JOBS_LEAVES for t in GRAPH.get(m, ())} - JOBS_LEAVES
    assert leaves_import == set(), "jobs' leaf modules must import nothing of the project but each other"
