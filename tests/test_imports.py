"""The project's modules import one another without a cycle, and only downwards
through the layers below, counting the imports written inside functions (which
defer a cycle to run time rather than remove it)."""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _modules() -> dict[str, Path]:
    mods = {}
    for pkg in ("harness", "drivers"):
        for f in (REPO / pkg).rglob("*.py"):
            parts = f.relative_to(REPO).with_suffix("").parts
            mods[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = f
    return mods


def _imports(name: str, path: Path, mods: dict) -> set[str]:
    """The project modules ``name`` imports anywhere in its source: ``from P import m``
    counts as importing P.m where that is a module, else P."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(up + ([base] if base else []))
            out.update(f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base for a in node.names)
    return {m for m in out if m in mods and m != name}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, found = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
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
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_the_cycle_finder_finds_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycle_between_the_projects_modules():
    mods = _modules()
    assert {"harness.run", "harness.campaign.report", "drivers.pybullet"} <= mods.keys()
    graph = {n: _imports(n, p, mods) for n, p in mods.items()}
    assert "harness.campaign.runner" in graph["harness.campaign.report"]     # the graph sees the imports
    assert _cycles(graph) == []


# Each module's layer, lowest first: a module imports its own layer and those below.
# Matched by the longest prefix (a module, or a package and everything in it);
# "harness" itself names the package's __init__ only, so a new module of harness/
# that no entry names fails the test and is placed on purpose. Every module of
# drivers/ is a driver's.
LAYERS = (
    # the model: geometry, the robot's description, the sensors' models, the
    # messages a driver and the loop exchange, the strict config loader, utilities
    ("model", ("harness", "harness.config", "harness.resources", "harness.world", "harness.urdf", "harness.board",
               "harness.sensors", "harness.pixels", "harness.messages", "harness.motor", "harness.timing",
               "harness.trace", "harness.impairments", "harness.sonar_ring", "drivers.errors")),
    ("control", ("harness.control",)),              # pure math: numpy in, numpy out
    ("scenario", ("harness.scenario",)),            # a run's typed configuration: model and control keys
    ("perception", ("harness.perception", "harness.perception.sonar_occluder")),
    ("drivers", ("drivers",)),
    ("runtime", ("harness.loop", "harness.run", "harness.summary", "harness.video", "harness.run_plots")),
    ("tools", ("drivers.conformance", "harness.campaign", "harness.falsify", "harness.tools", "harness.canlog",
               "harness.faults",
               "harness.cli",
               "harness.__main__")),
)
_RANK = {prefix: i for i, (_, prefixes) in enumerate(LAYERS) for prefix in prefixes}


def _layer(module: str) -> int | None:
    if module == "harness":
        return _RANK["harness"]
    parts = module.split(".")
    for n in range(len(parts), 1 if parts[0] == "harness" else 0, -1):
        rank = _RANK.get(".".join(parts[:n]))
        if rank is not None:
            return rank
    return None


def _upward(graph: dict[str, set[str]]) -> list[str]:
    """Every import of a module from a higher layer, as 'a (layer) imports b (layer)'."""
    out = []
    for a in sorted(graph):
        for b in sorted(graph[a]):
            if _layer(b) > _layer(a):
                out.append(f"{a} ({LAYERS[_layer(a)][0]}) imports {b} ({LAYERS[_layer(b)][0]})")
    return out


def test_the_layer_check_finds_an_upward_import():
    assert _upward({"harness.world": {"harness.control.laws"}, "harness.control.laws": set()}) == [
        "harness.world (model) imports harness.control.laws (control)"]
    assert _upward({"drivers.pybullet": {"harness.perception.target", "drivers.base"},
                    "drivers.base": set(), "harness.perception.target": set()}) == []


def test_every_module_has_a_layer():
    assert [m for m in _modules() if _layer(m) is None] == []
    assert _layer("harness.a_new_module") is None and _layer("harness") == 0      # placed on purpose
    assert _layer("drivers.a_new_backend") == _RANK["drivers"]


def test_modules_import_only_their_own_layer_and_those_below():
    mods = _modules()
    graph = {n: _imports(n, p, mods) for n, p in mods.items()}
    assert "harness.messages" in graph["drivers.base"]          # the graph sees the imports
    assert _upward(graph) == []


def test_only_the_cli_and_the_tools_import_the_tools():
    """harness.tools (bench, placement search) is for developers: the runtime, the
    drivers and the campaign never import it; the CLI imports a tool when its command runs."""
    mods = _modules()
    assert "harness.tools.bench" in mods
    importers = {n for n, p in mods.items()
                 if any(m == "harness.tools" or m.startswith("harness.tools.") for m in _imports(n, p, mods))}
    assert "harness.cli" in importers                                           # the check sees the CLI's
    assert importers - {"harness.cli"} == {n for n in importers if n.startswith("harness.tools")}


def test_the_layout_page_names_every_module():
    """docs/layout.md maps every module: by its path, or by its name in its package's row."""
    page = (REPO / "docs" / "layout.md").read_text(encoding="utf-8")
    missing = []
    for name, path in _modules().items():
        rel = path.relative_to(REPO).as_posix()
        if path.name == "__init__.py":
            pkg = path.parent.relative_to(REPO).as_posix()
            if f"`{pkg}/`" not in page and f"`{path.parent.name}`" not in page and name != "harness":
                missing.append(name)
        elif f"`{rel}`" not in page and f"`{path.stem}`" not in page and f"`{name.partition('.')[2]}`" not in page:
            missing.append(name)
    assert missing == []
