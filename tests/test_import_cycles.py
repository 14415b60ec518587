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


def import_graph(deferred: bool = False) -> dict[str, set[str]]:
    """``module -> modules of sqp_tan it imports`` (at import time, or anywhere)."""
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
            deps.update(t for t in targets if t in paths and t != name)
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
    assert "sqp_tan.errors" in graph["sqp_tan.scp"]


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
#: estimators, went when ``estimate`` moved to ``sqp_tan.fixed_flight``); a new one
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
