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
    "jobs": {"envs"},  # the domain is pure: it validates, storage.enqueue queues
    "storage": {"jobs"},  # storage.enqueue validates a job's config (jobs.validation) before it queues it
    "replay": {"envs"},
    "worker": {"envs", "jobs", "storage", "replay"},  # replay: the worker makes a recorded episode's `.viser`
    "app": {"envs", "jobs", "storage", "replay"},
    "migrations": {"storage", "jobs"},
    "dualarm": {"app", "envs", "jobs", "storage", "replay", "worker"},
}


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
    assert "storage.queue" in GRAPH["storage.enqueue"] and "jobs.validation" in GRAPH["storage.enqueue"]
    assert "jobs.vocabulary" in GRAPH["storage.queue"]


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


def _third_party(package: str) -> set[str]:
    """The top-level names of what ``package``'s modules import from outside the project."""
    names = set()
    for path in (ROOT / package).rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                names |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
                names.add(node.module.split(".")[0])
    return names - set(PACKAGES)


def test_the_domain_touches_no_database_and_no_learning_library():
    # jobs/ validates and plans; queueing is storage's, training the worker's: the API process imports jobs/
    assert _third_party("jobs") & {"sqlalchemy", "alembic", "torch", "stable_baselines3", "pybullet"} == set()


def test_the_service_layer_is_the_http_service_only():
    # the CLI client, its argument parsing and the process supervision are the command's (dualarm/), not app/'s
    assert _third_party("app") & {"argparse", "subprocess", "signal", "urllib", "uvicorn", "tqdm", "viser"} == set()


LIBRARY_PACKAGES = ("dualarm", "app", "worker", "replay", "jobs", "storage", "envs")  # not bench, scripts, migrations, tests


def test_no_function_of_the_library_is_longer_than_60_lines():
    long = sorted(
        f"{path.relative_to(ROOT)}:{node.lineno} {node.name} ({node.end_lineno - node.lineno + 1} lines)"
        for package in LIBRARY_PACKAGES for path in (ROOT / package).rglob("*.py")
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path)))
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.end_lineno - node.lineno + 1 > 60
    )
    assert long == []


# SB3's private state that the training code once reached into; its public API (a subclass's ``train``,
# ``load(force_reset=...)``, callbacks) says the same
SB3_PRIVATE = {"_n_updates", "_last_obs", "_last_original_obs", "_last_episode_starts", "_episode_num", "_total_timesteps"}


def test_the_worker_uses_only_sb3s_public_api():
    used = sorted(
        f"{path.relative_to(ROOT)}:{node.lineno} .{node.attr}"
        for path in (ROOT / "worker").rglob("*.py")
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path)))
        if isinstance(node, ast.Attribute) and node.attr in SB3_PRIVATE
    )
    assert used == []
