"""No function over 80 lines of code and no module over 600 lines (issue #22).

A function's lines of code are the lines from its ``def`` to its last line,
without its docstring, blank lines and comment-only lines; the lines of a nested
function or class count towards the function around it as well. A module's size
is its number of lines, all included. Functions are named ``path::qualname``
(``sqp_tan/world/dem.py::GridTerrain._eval_block``), modules by their path
relative to the repository.
"""

from __future__ import annotations

import ast
import warnings
from pathlib import Path

#: the package's source tree next to this test (not an installed copy)
REPO = Path(__file__).resolve().parents[1]
PACKAGE = REPO / "sqp_tan"

MAX_FUNCTION_LINES = 80
MAX_MODULE_LINES = 600

# Known offenders (none left: the last ones were split in release 0.2); each would be a
# "path::qualname" (function) or a "path" (module). Empty this set once they are fixed;
# an entry that no longer offends only warns.
KNOWN_EXCEPTIONS: set[str] = set()


def _docstring_lines(node) -> range:
    """The line numbers of a function's docstring (empty when it has none)."""
    body = node.body
    if (body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant)
            and isinstance(body[0].value.value, str)):
        return range(body[0].lineno, body[0].end_lineno + 1)
    return range(0)


def code_lines(node, lines: list[str]) -> int:
    """Lines of code of a function node: no docstring, blank or comment-only lines."""
    doc = _docstring_lines(node)
    count = 0
    for ln in range(node.lineno, node.end_lineno + 1):
        if ln in doc:
            continue
        text = lines[ln - 1].strip()
        if text and not text.startswith("#"):
            count += 1
    return count


def _functions(tree: ast.Module):
    """``(qualname, node)`` of every function and method, nested ones included."""
    stack = [(node, "") for node in reversed(tree.body)]
    while stack:
        node, prefix = stack.pop()
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            name = f"{prefix}{node.name}"
            if not isinstance(node, ast.ClassDef):
                yield name, node
            stack.extend((child, f"{name}.") for child in reversed(node.body))
        else:
            # statements under if/with/try/except/match: functions defined there too
            stack.extend((child, prefix) for child in reversed(list(ast.iter_child_nodes(node))))


def offences(source: str, where: str) -> list[tuple[str, str]]:
    """``(key, description)`` of every limit that the module ``source`` breaks."""
    lines = source.splitlines()
    found = []
    if len(lines) > MAX_MODULE_LINES:
        found.append((where, f"{where}: module of {len(lines)} lines "
                             f"(limit {MAX_MODULE_LINES})"))
    for qualname, node in _functions(ast.parse(source)):
        n = code_lines(node, lines)
        if n > MAX_FUNCTION_LINES:
            key = f"{where}::{qualname}"
            found.append((key, f"{key} (line {node.lineno}): {n} lines of code "
                               f"(limit {MAX_FUNCTION_LINES})"))
    return found


def _package_offences() -> list[tuple[str, str]]:
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        where = path.relative_to(REPO).as_posix()
        found += offences(path.read_text(encoding="utf-8"), where)
    return found


def test_counting_follows_the_rule():
    # the def line, 78 assignments and the return: 80 lines of code
    body = "\n".join(f"    x{i} = {i}" for i in range(MAX_FUNCTION_LINES - 2))
    short = ('def f():\n    """Doc\n\n    string."""\n    # a comment\n\n'
             f"{body}\n    return x0\n")
    tree = ast.parse(short)
    assert code_lines(tree.body[0], short.splitlines()) == MAX_FUNCTION_LINES
    assert offences(short, "m.py") == []
    long = short.replace("    return x0\n", "    y = 1\n    return x0\n")
    nested = "class C:\n    def g(self):\n" + "".join(
        f"        {line}\n" for line in long.splitlines())
    assert [k for k, _ in offences(long, "m.py")] == ["m.py::f"]
    assert [k for k, _ in offences(nested, "m.py")] == ["m.py::C.g", "m.py::C.g.f"]
    assert [k for k, _ in offences("\n" * MAX_MODULE_LINES + "x = 1\n", "m.py")] == ["m.py"]


def test_no_long_function_or_module():
    found = _package_offences()
    new = [text for key, text in found if key not in KNOWN_EXCEPTIONS]
    assert not new, ("functions over 80 lines of code or modules over 600 lines (split "
                     "them; issue #22):\n  " + "\n  ".join(new))
    stale = sorted(KNOWN_EXCEPTIONS - {key for key, _ in found})
    if stale:
        warnings.warn(f"KNOWN_EXCEPTIONS entries that are within the limits now (delete "
                      f"them): {stale}", stacklevel=1)
