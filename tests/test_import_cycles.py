"""No import cycle among the package's modules.

Two graphs: the imports run when a module is imported (module level, outside
``TYPE_CHECKING``), where a cycle is an error waiting to happen, and every
import including the deferred ones inside functions, where a cycle is a tangle
of responsibilities (the compare package once had one).
"""

import ast
from pathlib import Path

import sqp_tan

ROOT = Path(sqp_tan.__file__).parent


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _top_level_imports(tree: ast.Module):
    """Import nodes executed at import time: module level, not under TYPE_CHECKING."""
    stack = list(tree.body)
    while stack:
        node = stack.pop()
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node
        elif isinstance(node, ast.If):
            if "TYPE_CHECKING" not in ast.unparse(node.test):
                stack.extend(node.body + node.orelse)
        elif isinstance(node, ast.Try):
            stack.extend(node.body + node.orelse + node.finalbody)
            for h in node.handlers:
                stack.extend(h.body)


def _all_imports(tree: ast.Module):
    return (n for n in ast.walk(tree) if isinstance(n, (ast.Import, ast.ImportFrom)))


def import_graph(deferred: bool = False, also: frozenset = frozenset()) -> dict[str, set[str]]:
    """``module -> modules of sqp_tan it imports`` (at import time, or anywhere); the
    names in ``also`` count as modules too (as targets only)."""
    imports = _all_imports if deferred else _top_level_imports
    paths = {_module_name(p): p for p in ROOT.rglob("*.py")}
    graph = {}
    for name, path in paths.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        deps = set()
        for node in imports(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                base = package
                for _ in range(node.level - 1):
                    base = base.rpartition(".")[0]
                mod = node.module or ""
                base = (f"{base}.{mod}" if mod else base) if node.level else mod
                # `from pkg import sub` imports the submodule sub when there is one
                targets = [base] + [f"{base}.{a.name}" for a in node.names]
            deps.update(t for t in targets if (t in paths or t in also) and t != name)
        graph[name] = deps
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` as a list of nodes (first == last), or None."""
    state: dict[str, int] = {}
    path: list[str] = []

    def visit(node):
        state[node] = 1
        path.append(node)
        for dep in sorted(graph[node]):
            if state.get(dep) == 1:
                return path[path.index(dep):] + [dep]
            if dep not in state:
                found = visit(dep)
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


def test_find_cycle_detects_a_cycle():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set(), "c": {"a", "b"}}) is None
    assert cycles({"a": {"b"}, "b": {"a"}, "c": {"a"}, "d": {"d"}}) == [{"a", "b"}]


def test_graph_sees_relative_imports():
    graph = import_graph()
    assert "sqp_tan.compare.results" in graph["sqp_tan.compare.casadi_model"]
    assert "sqp_tan.errors" in graph["sqp_tan.planning.scp"]


def cycles(graph: dict[str, set[str]]) -> list[set[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    out = []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(comp)

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


#: deferred-import cycles still allowed (none: the last one, closed_loop <->
#: estimators, went when ``estimate`` moved to ``sqp_tan.loop.fixed_flight``); a new one
#: fails the test
KNOWN_DEFERRED_CYCLES: list[set] = []


def test_no_import_cycle():
    cycle = find_cycle(import_graph())
    assert cycle is None, " -> ".join(cycle)


def test_deferred_import_cycles():
    found = cycles(import_graph(deferred=True))
    assert not [c for c in found if c.intersection({"sqp_tan.compare"}) or
                any(m.startswith("sqp_tan.compare.") for m in c)], found
    assert sorted(map(sorted, found)) == sorted(map(sorted, KNOWN_DEFERRED_CYCLES)), found


# ----------------------------------------------------------------------------- layers
#: the stages in the order data flows; a module may import from its own stage and
#: from the stages before it, never from one after it (any import, deferred ones too)
LAYERS = ("world", "estimation", "planning", "loop", "campaign", "compare", "cli")
#: the base modules every stage may use (and which import no stage)
BASE = {"sqp_tan", "sqp_tan._lazy", "sqp_tan._moved", "sqp_tan._version", "sqp_tan.errors",
        "sqp_tan._typing",
        "sqp_tan.registry", "sqp_tan._validation", "sqp_tan._io", "sqp_tan._progress",
        "sqp_tan._workers",
        "sqp_tan.__main__"}


def layer_of(module: str) -> str | None:
    """The stage of ``sqp_tan.<stage>[.x]``, or None for a base module."""
    if module in BASE:
        return None
    return module.split(".")[1]


def upward_imports(graph: dict[str, set[str]]) -> list[tuple[str, str]]:
    """Every ``(importer, imported)`` pair that climbs back up :data:`LAYERS`."""
    bad = []
    for src, deps in graph.items():
        s = layer_of(src)
        for dep in deps:
            d = layer_of(dep)
            if s is None:
                # the base imports no stage: ``sqp_tan`` itself loads them on use only
                if d is not None and src != "sqp_tan.__main__":
                    bad.append((src, dep))
            elif d is not None and LAYERS.index(d) > LAYERS.index(s):
                bad.append((src, dep))
    return sorted(bad)


def test_every_module_has_a_layer():
    for name in import_graph():
        assert layer_of(name) is None or layer_of(name) in LAYERS, name


def test_imports_run_down_the_layers():
    assert upward_imports(import_graph(deferred=True)) == []


def test_layer_check_catches_an_upward_import():
    graph = import_graph(deferred=True)
    graph["sqp_tan.world.terrain"] = graph["sqp_tan.world.terrain"] | {"sqp_tan.planning.scp"}
    graph["sqp_tan.errors"] = graph["sqp_tan.errors"] | {"sqp_tan.loop.record"}
    assert upward_imports(graph) == [("sqp_tan.errors", "sqp_tan.loop.record"),
                                     ("sqp_tan.world.terrain", "sqp_tan.planning.scp")]


def test_the_package_imports_only_new_paths():
    """No module of the package imports a path of the flat layout (those are for users'
    old scripts only, through ``sqp_tan._moved``)."""
    from sqp_tan._moved import MOVED

    old = frozenset(f"sqp_tan.{o}" for o in MOVED if o not in ("campaign", "world"))
    bad = {(src, dep) for src, deps in import_graph(deferred=True, also=old).items()
           for dep in deps if dep in old}
    assert not bad, bad


def test_old_paths_are_the_same_modules():
    import importlib

    from sqp_tan._moved import MOVED

    for o, n in MOVED.items():
        if o in ("campaign", "world"):
            continue
        old = importlib.import_module(f"sqp_tan.{o}")
        new = importlib.import_module(f"sqp_tan.{n}")
        assert old is new, o
        assert new.__spec__.name == f"sqp_tan.{n}"
