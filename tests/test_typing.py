"""The package's type annotations: mypy passes on ``sqp_tan/``, and every public
function and method is fully annotated (``py.typed`` promises both).

mypy is configured in ``pyproject.toml`` (``[tool.mypy]``: ``disallow_untyped_defs``,
``disallow_incomplete_defs``); the second test holds the public surface to that
even if the configuration is loosened, by reading the signatures themselves.
"""

import importlib
import importlib.util
import inspect
import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest

import sqp_tan

ROOT = Path(__file__).resolve().parents[1]
#: a hang guard only (a cold run takes about a minute on one core), never a timing check
MYPY_TIMEOUT_S = 1800


def test_mypy_clean():
    if importlib.util.find_spec("mypy") is None:
        pytest.fail("mypy is not installed: pip install -e '.[test]'")
    if not (ROOT / "pyproject.toml").is_file() or not (ROOT / "sqp_tan").is_dir():
        pytest.skip("not run from a source checkout")
    # the configuration (and the cache, .mypy_cache) is the checkout's
    proc = subprocess.run([sys.executable, "-m", "mypy", "sqp_tan"], cwd=ROOT,
                          capture_output=True, text=True, timeout=MYPY_TIMEOUT_S)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def public_modules():
    """``sqp_tan`` and each of its modules that is public (no ``_`` in its path) and
    declares ``__all__``."""
    yield sqp_tan
    for info in pkgutil.walk_packages(sqp_tan.__path__, "sqp_tan."):
        if any(part.startswith("_") for part in info.name.split(".")[1:]):
            continue
        try:
            module = importlib.import_module(info.name)
        except ModuleNotFoundError as exc:  # an optional extra that is not installed
            if (exc.name or "").startswith("sqp_tan"):
                raise
            continue
        if hasattr(module, "__all__"):
            yield module


def _functions_of(obj, where):
    """``(qualified name, function)`` of a public function, or of every public method
    (and ``__init__``, ``__call__``) of a class the package defines, its bases in the
    package included."""
    if inspect.isfunction(obj):
        if obj.__module__.startswith("sqp_tan"):
            yield where, obj
        return
    if not inspect.isclass(obj) or not obj.__module__.startswith("sqp_tan"):
        return
    for klass in obj.__mro__:
        if not klass.__module__.startswith("sqp_tan"):
            continue
        for name, member in vars(klass).items():
            if name.startswith("_") and name not in ("__init__", "__call__"):
                continue
            if isinstance(member, (staticmethod, classmethod)):
                member = member.__func__
            if isinstance(member, property):
                for accessor in (member.fget, member.fset):
                    if accessor is not None:
                        yield f"{where}.{name}", accessor
            elif inspect.isfunction(member) and member.__module__.startswith("sqp_tan"):
                yield f"{where}.{name}", member


def missing_annotations(func) -> list[str]:
    """The parameters of ``func`` without an annotation (``self`` and ``cls`` need
    none), and ``return`` when the return type is not annotated."""
    sig = inspect.signature(func, follow_wrapped=False)
    params = list(sig.parameters.values())
    if params and params[0].name in ("self", "cls") and "." in func.__qualname__:
        params = params[1:]
    missing = [p.name for p in params if p.annotation is inspect.Parameter.empty]
    if sig.return_annotation is inspect.Signature.empty:
        missing.append("return")
    return missing


def public_functions():
    seen = {}
    for module in public_modules():
        for name in module.__all__:
            obj = getattr(module, name)
            for where, func in _functions_of(obj, f"{module.__name__}.{name}"):
                seen.setdefault(func, where)
    return [(where, func) for func, where in seen.items()]


def test_public_api_fully_annotated():
    found = public_functions()
    # the walk sees the whole surface (389 functions and methods in release 0.2)
    assert len(found) > 300
    names = {where for where, _ in found}
    assert {"sqp_tan.solve_scp", "sqp_tan.ParticleFilter.update",
            "sqp_tan.Scenario.default"} <= names
    bad = [f"{where}: {', '.join(missing)}" for where, func in found
           if (missing := missing_annotations(func))]
    assert not bad, "not fully annotated:\n" + "\n".join(sorted(bad))


def test_missing_annotations_sees_each_gap():
    def bare(a, b: int, *args, c=1, **kw) -> None: ...

    def no_return(a: int): ...

    class K:
        def method(self, x: int) -> int: ...

    assert missing_annotations(bare) == ["a", "args", "c", "kw"]
    assert missing_annotations(no_return) == ["return"]
    assert missing_annotations(K.method) == []


# ------------------------------------------------------------------ the lazy packages' stubs
#: the packages whose names load on first use (``sqp_tan._lazy``); a type checker cannot
#: see through their ``__getattr__``, so each has an ``__init__.pyi`` that names them
LAZY_PACKAGES = ("sqp_tan", "sqp_tan.world", "sqp_tan.campaign", "sqp_tan.compare")


def lazy_names(package: str) -> dict[str, tuple[str, str | None]]:
    """``public name -> (module path relative to the package, name in it or None for a
    module)`` as the package's ``_NAMES`` and ``_MODULES`` define them."""
    pkg = importlib.import_module(package)
    out: dict[str, tuple[str, str | None]] = {}
    for module, names in pkg._NAMES.items():
        for name in names:
            out[name] = (module, name)
    modules = pkg._MODULES
    modules = dict(modules) if isinstance(modules, dict) else {m: m for m in modules}
    for attr, module in modules.items():
        # a module under another name (a flat-layout alias) not in __all__ stays untyped:
        # a stub exports ``import a as b`` only through __all__
        if attr == module.rpartition(".")[2] or attr in pkg.__all__:
            out[attr] = (module, None)
    if hasattr(pkg, "__version__"):
        out["__version__"] = ("_version", "__version__")
    return out


def stub_names(path: Path) -> dict[str, tuple[str, str | None]]:
    """The same mapping read from an ``__init__.pyi``: ``from .a.b import c as c`` is
    ``c -> ("a.b.c", None)`` when ``a.b.c`` is a module, else ``("a.b", "c")``."""
    import ast

    package = path.parent
    out: dict[str, tuple[str, str | None]] = {}
    for node in ast.parse(path.read_text()).body:
        if not isinstance(node, ast.ImportFrom) or node.level != 1:
            continue
        base = node.module or ""
        for alias in node.names:
            assert alias.asname, f"{path}: re-export {alias.name} as a name (X as X)"
            sub = f"{base}.{alias.name}" if base else alias.name
            as_module = (package / Path(*sub.split("."))).with_suffix(".py").is_file() or \
                (package / Path(*sub.split(".")) / "__init__.py").is_file()
            out[alias.asname] = (sub, None) if as_module else (base, alias.name)
    return out


@pytest.mark.parametrize("package", LAZY_PACKAGES)
def test_lazy_package_stub_matches(package):
    pkg = importlib.import_module(package)
    stub = Path(pkg.__file__).with_suffix(".pyi")
    assert stub.is_file(), f"{package} loads names lazily and needs {stub.name}"
    assert stub_names(stub) == lazy_names(package), \
        f"{stub} is out of date: python {Path(__file__).name} --write-stubs"


def _isort(text: str) -> tuple[int, str]:
    """isort's order of imported names: CONSTANTS, then Classes, then functions."""
    name = text.split(" as ")[0]
    return (0 if name.isupper() else 1 if name[:1].isupper() else 2, name)


def write_stub(package: str) -> Path:
    """Write the ``__init__.pyi`` of a lazy package from its ``_NAMES`` / ``_MODULES``."""
    pkg = importlib.import_module(package)
    by_module: dict[str, list[str]] = {}
    for name, (module, attr) in lazy_names(package).items():
        head, _, tail = module.rpartition(".")
        key, imported = ((head, f"{tail} as {name}") if attr is None
                         else (module, f"{attr} as {attr}"))
        by_module.setdefault(key, []).append(imported)
    lines = ['"""Type information for the names this package loads on first use (written by',
             f'``python tests/{Path(__file__).name} --write-stubs`` from ``_NAMES`` and',
             '``_MODULES``; a test checks it is current)."""', ""]
    for key in sorted(by_module):  # one name a line, as isort writes ``as`` imports
        lines += [f"from .{key} import {n}" for n in sorted(set(by_module[key]), key=_isort)]
    lines += ["", "__all__ = [", *(f'    "{n}",' for n in pkg.__all__), "]", ""]
    path = Path(pkg.__file__).with_suffix(".pyi")
    path.write_text("\n".join(lines))
    return path


if __name__ == "__main__":  # pragma: no cover - the stubs' writer
    if sys.argv[1:] == ["--write-stubs"]:
        for p in LAZY_PACKAGES:
            print(write_stub(p))
