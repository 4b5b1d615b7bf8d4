"""The house's rooms: imports point one way, no cycles, no private names across modules.

Read with `ast` from the source of `magnet/` and `baselines/` (nothing is imported), so
a function-level import counts as much as one at the top of a file: the layering
is real only if no lazy import reaches upward either. The rooms, lowest first:

  0  the game (`magnet.pommerman`) and the utilities `magnet.stats`, `magnet.provenance`, `magnet.workers`
  1  agents: the interface and registry (`magnet.agents`), MAGnet (`magnet.model`), `baselines`
  2  recorded games (`magnet.replay`): the replay format, the reference's replays, viewers, terminal play
  3  the harness (`magnet.harness`): the game loop, tournaments, training, checkpoints, the store, the actor check
  4  suites (`magnet.suite`): suite files and their units; the table of what a suite can produce
     (`magnet.products`); its runs read back (`magnet.runs`) and the ladder's rungs judged on them (`magnet.rungs`)
  5  reports (`magnet.report`): tables, figures and checks read from stored runs
  6  the top: the suite runner (`magnet.runner`), the command line (`magnet.cli`), benchmarks (`magnet.bench`)

A module may import its own room and the rooms below it, never one above.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("magnet", "baselines")

# module-name prefix -> room; the longest matching prefix wins
LAYERS = {
    "magnet": 0,  # the package's own __init__ (its version)
    "magnet.pommerman": 0,
    "magnet.stats": 0,
    "magnet.provenance": 0,
    "magnet.workers": 0,
    "magnet.agents": 1,
    "magnet.model": 1,
    "baselines": 1,
    "magnet.replay": 2,
    "magnet.harness": 3,
    "magnet.suite": 4,
    "magnet.products": 4,
    "magnet.runs": 4,
    "magnet.rungs": 4,
    "magnet.report": 5,
    "magnet.runner": 6,
    "magnet.cli": 6,
    "magnet.bench": 6,
}


def module_files() -> dict[str, Path]:
    """Every module of the scanned packages by dotted name (a package by its own name)."""
    modules = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            modules[".".join(parts)] = path
    return modules


MODULES = module_files()


def is_private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def resolve(module: str, node: ast.ImportFrom) -> str:
    """The absolute module name a `from ... import` statement in `module` reads from."""
    if not node.level:
        return node.module or ""
    package = module.split(".") if MODULES[module].name == "__init__.py" else module.split(".")[:-1]
    base = package[: len(package) - node.level + 1]
    return ".".join(base + ([node.module] if node.module else []))


def project_module(name: str) -> str | None:
    """The scanned module that `name` (a module, or a name inside one) belongs to, or None if outside."""
    while name:
        if name in MODULES:
            return name
        name = name.rpartition(".")[0]
    return None


def scan(module: str) -> tuple[set[str], list[str]]:
    """(the project modules `module` imports anywhere in its body, its uses of other modules' private names)."""
    tree = ast.parse(MODULES[module].read_text(), filename=str(MODULES[module]))
    imports: set[str] = set()
    private: list[str] = []
    aliases: dict[str, str] = {}  # local name -> project module it is bound to
    where = f"{MODULES[module].relative_to(ROOT)}"
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                target = project_module(alias.name)
                if target is not None:
                    imports.add(target)
                    if alias.asname:
                        aliases[alias.asname] = alias.name
        elif isinstance(node, ast.ImportFrom):
            source = resolve(module, node)
            for alias in node.names:
                full = f"{source}.{alias.name}"
                if full in MODULES:  # `from package import module`
                    imports.add(full)
                    aliases[alias.asname or alias.name] = full
                    continue
                target = project_module(source)
                if target is None:
                    continue
                imports.add(target)
                if is_private(alias.name) and target != module:
                    private.append(f"{where}:{node.lineno}: imports {alias.name} from {target}")
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in aliases:
            if is_private(node.attr) and aliases[node.value.id] != module:
                private.append(f"{where}:{node.lineno}: uses {aliases[node.value.id]}.{node.attr}")
    imports.discard(module)
    return imports, private


GRAPH = {module: scan(module) for module in MODULES}


def layer(module: str) -> int:
    prefix = max((p for p in LAYERS if module == p or module.startswith(p + ".")), key=len)
    return LAYERS[prefix]


def strongly_connected(graph: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's strongly connected components of the import graph, iteratively."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components = []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, edges = work[-1]
            for nxt in edges:
                if nxt not in index:
                    index[nxt] = low[nxt] = len(index)
                    stack.append(nxt)
                    on_stack.add(nxt)
                    work.append((nxt, iter(sorted(graph[nxt]))))
                    break
                if nxt in on_stack:
                    low[node] = min(low[node], index[nxt])
            else:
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
                    components.append(sorted(component))
    return components


def test_every_module_has_a_room():
    assert all(layer(module) >= 0 for module in MODULES)
    assert "magnet.pommerman.engine" in MODULES and "baselines.heuristic" in MODULES  # the scan found the code


def test_no_private_name_crosses_modules():
    found = [use for module in sorted(GRAPH) for use in GRAPH[module][1]]
    assert not found, "private names used outside their module:\n" + "\n".join(found)


def test_no_import_cycles():
    graph = {module: imports for module, (imports, _) in GRAPH.items()}
    cycles = [c for c in strongly_connected(graph) if len(c) > 1]
    assert not cycles, "import cycles:\n" + "\n".join(" <-> ".join(c) for c in cycles)


def test_imports_point_downward():
    upward = [
        f"{module} (room {layer(module)}) imports {target} (room {layer(target)})"
        for module, (imports, _) in sorted(GRAPH.items())
        for target in sorted(imports)
        if layer(target) > layer(module)
    ]
    assert not upward, "imports that point upward:\n" + "\n".join(upward)


def test_the_registry_names_no_agent_above_its_room():
    """Built-in agents are named by import path and loaded lazily: those strings must point downward too."""
    tree = ast.parse(MODULES["magnet.agents.registry"].read_text())
    assigned = [n for n in ast.walk(tree) if isinstance(n, ast.Assign)]
    (table,) = [n.value for n in assigned if ast.unparse(n.targets[0]) == "_BUILTIN"]
    magnet = [n.value for n in assigned if ast.unparse(n.targets[0]) in ("_MAGNET_FACTORY", "_MAGNET_VARIANTS")]
    assert len(magnet) == 2
    targets = [ast.literal_eval(v).partition(":")[0] for v in [*table.values, *magnet]]
    assert targets and all(t in MODULES for t in targets)
    above = [t for t in targets if layer(t) > layer("magnet.agents.registry")]
    assert not above, f"the registry names agents above the agents' room: {above}"


REPORT_NAME = re.compile(r"magnet\.report(\.\w+)*(:[\w.]+)?")


def named_modules(module: str) -> list[str]:
    """The strings in `module`'s source that name a module of the reports ("magnet.report.x" or
    "magnet.report.x:function"): a lazy load by import path reaches upward as much as an import does."""
    tree = ast.parse(MODULES[module].read_text(), filename=str(MODULES[module]))
    return [n.value for n in ast.walk(tree)
            if isinstance(n, ast.Constant) and isinstance(n.value, str) and REPORT_NAME.fullmatch(n.value)]  # fmt: skip


def test_nothing_below_the_runner_reads_the_reports():
    """The runner's gate (`magnet.rungs`, on `magnet.runs`) and the table of products (`magnet.products`) sit
    below the reports, so a gated suite runs without them; the runner imports the reports only to write the
    products and the marl-eval export. Imports anywhere in a module count (a function-level one too), and so do
    import paths in strings."""
    below = sorted(m for m in MODULES if layer(m) < LAYERS["magnet.report"])
    assert {"magnet.products", "magnet.runs", "magnet.rungs", "magnet.suite", "magnet.harness.backends"} <= set(below)
    reading = [f"{m} imports {t}" for m in below for t in sorted(GRAPH[m][0]) if layer(t) == LAYERS["magnet.report"]]
    reading += [f"{m} names {name!r}" for m in below for name in named_modules(m)]
    assert not reading, "modules below the runner that read the reports:\n" + "\n".join(reading)
    report = sorted(t for t in GRAPH["magnet.runner"][0] if layer(t) == LAYERS["magnet.report"])
    assert report == ["magnet.report", "magnet.report.export"], (
        f"the runner reads more of the reports than write_products and the marl-eval export: {report}"
    )


def test_reports_play_no_games():
    """Reports read stored runs: a game a figure draws (Fig. 4's) is a unit of its suite, stored beside it."""
    playing = sorted(
        module
        for module, (imports, _) in GRAPH.items()
        if layer(module) == LAYERS["magnet.report"] and "magnet.harness.play" in imports
    )
    assert playing == [], f"report modules that run the game loop: {playing}"


def test_the_checker_sees_what_it_checks():
    """The scanner resolves relative and function-level imports, and Tarjan finds a planted cycle."""
    imports, _ = GRAPH["magnet.agents.registry"]
    assert "magnet.agents.base" in imports
    assert "magnet.pommerman.batch" in GRAPH["magnet.pommerman"][0]  # `from .batch import ...` in a package
    cycle = strongly_connected({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}})
    assert sorted(map(len, cycle)) == [1, 3]


def test_the_tests_import_no_private_names():
    """The tests use what the modules offer: a helper a test needs is public, as it is to any other caller."""
    found = []
    for path in sorted((ROOT / "tests").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.ImportFrom) and project_module(node.module or "") is not None:
                found += [f"{path.name}:{node.lineno}: {a.name}" for a in node.names if is_private(a.name)]
    assert not found, "private names imported by tests:\n" + "\n".join(found)
