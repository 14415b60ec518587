"""Every public name of sqp_tan has a docstring that matches its signature.

Public names are each module's ``__all__`` plus the names re-exported by
``sqp_tan/__init__.py``. For every public function and class (and the public
methods and properties defined in those classes) the numpydoc docstring is
parsed with :mod:`numpydoc.docscrape` and checked:

* public functions, classes and modules have a docstring;
* every name in ``Parameters`` / ``Other Parameters`` is a parameter of the
  signature (for a class: of ``__init__``); ``*args`` / ``**kwargs`` entries
  (e.g. ``**options``) match the signature's variadic parameters;
* every name in a dataclass's ``Attributes`` section is a field, property or
  class attribute;
* the docstring has no section numpydoc does not know (numpydoc silently drops
  such a section from the rendered documentation).

Gaps that are known and reported to the module's owner are listed in
``KNOWN_GAPS``, one string per gap, so the test still fails on any new one.
When a listed gap is fixed, delete its line (a stale entry only warns).
"""

from __future__ import annotations

import dataclasses
import importlib
import inspect
import pkgutil
import warnings

import pytest

import sqp_tan

numpydoc_docscrape = pytest.importorskip(
    "numpydoc.docscrape", reason="numpydoc is not installed (pip install '.[docs]')")

# Known gaps, reported to the owners of the modules; each is "<qualified name>: <problem>".
# Remove an entry once it is fixed (stale entries only warn).
KNOWN_GAPS: set[str] = set()
# (Fixed so far: sqp_tan.world.dem.GridTerrain had an "Off-map policy" section, which
# numpydoc drops; it is now part of Notes.)


# ---------------------------------------------------------------------------- collection
def public_modules() -> list:
    """The sqp_tan modules (not private, importable) and the package itself."""
    mods = [sqp_tan]
    for info in sorted(pkgutil.iter_modules(sqp_tan.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        mods.append(importlib.import_module(f"sqp_tan.{info.name}"))
    return mods


def public_objects() -> dict[str, object]:
    """``qualified name -> object`` of every public name (deduplicated by identity).

    Functions and classes are named after the module that defines them, so a
    name re-exported by ``sqp_tan/__init__.py`` is checked once, under its home.
    """
    out: dict[str, object] = {}
    seen: set[int] = set()

    def add(mod_name, name, obj):
        if id(obj) in seen:
            return
        seen.add(id(obj))
        if inspect.isclass(obj) or inspect.isfunction(obj):
            home = getattr(obj, "__module__", "") or mod_name
            qual = f"{home}.{obj.__qualname__}"
        else:
            qual = f"{mod_name}.{name}"
        out[qual] = obj

    mods = public_modules()
    for mod in mods[1:] + mods[:1]:          # submodules first, the package last
        for name in getattr(mod, "__all__", ()):
            add(mod.__name__, name, getattr(mod, name))
    for name, obj in vars(sqp_tan).items():  # re-exports not listed in __all__
        if name.startswith("_") or inspect.ismodule(obj):
            continue
        if (getattr(obj, "__module__", "") or "").startswith("sqp_tan."):
            add("sqp_tan", name, obj)
    return out


def _is_documentable(obj) -> bool:
    return inspect.isclass(obj) or inspect.isfunction(obj) or inspect.isbuiltin(obj)


def _own_members(cls):
    """Public methods and properties defined in ``cls`` itself (not inherited)."""
    for name, value in vars(cls).items():
        if name.startswith("_"):
            continue
        if isinstance(value, (staticmethod, classmethod)):
            value = value.__func__
        if inspect.isfunction(value) or isinstance(value, property):
            yield name, value


# ---------------------------------------------------------------------------- checks
def _parse(doc: str, where: str):
    """numpydoc parse; returns ``(NumpyDocString, [unknown section names])``."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        parsed = numpydoc_docscrape.NumpyDocString(doc)
    unknown = []
    for w in caught:
        msg = str(w.message)
        if msg.startswith("Unknown section"):
            unknown.append(msg[len("Unknown section "):].split(" in the docstring")[0])
    return parsed, unknown


def _documented_names(parsed, section: str) -> list[str]:
    names = []
    for param in parsed[section]:
        for part in param.name.split(","):
            part = part.strip()
            if part:
                names.append(part)
    return names


def _signature(obj):
    try:
        if inspect.isclass(obj):
            init = obj.__dict__.get("__init__")
            if init is None and not any("__init__" in vars(b) for b in obj.__mro__[1:-1]):
                return None  # no __init__ of its own anywhere: nothing to compare
            return inspect.signature(obj)
        return inspect.signature(obj)
    except (TypeError, ValueError):
        return None


def _param_problems(qual: str, obj, parsed) -> list[str]:
    sig = _signature(obj)
    if sig is None:
        return []
    params = sig.parameters
    var_pos = any(p.kind is p.VAR_POSITIONAL for p in params.values())
    var_kw = any(p.kind is p.VAR_KEYWORD for p in params.values())
    named = {n for n, p in params.items()
             if p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)}
    problems = []
    for section in ("Parameters", "Other Parameters"):
        for name in _documented_names(parsed, section):
            bare = name.lstrip("*")
            if name.startswith("**"):
                ok = var_kw
            elif name.startswith("*"):
                ok = var_pos
            else:
                ok = bare in named
            if not ok:
                problems.append(f"{qual}: {section} documents {name!r}, which is not a "
                                f"parameter of {qual.rsplit('.', 1)[-1]}{sig}")
    return problems


def _attribute_problems(qual: str, cls, parsed) -> list[str]:
    if not dataclasses.is_dataclass(cls):
        return []
    fields = {f.name for f in dataclasses.fields(cls)}
    problems = []
    for name in _documented_names(parsed, "Attributes"):
        if name in fields or hasattr(cls, name):
            continue
        problems.append(f"{qual}: Attributes documents {name!r}, which is neither a field "
                        "nor an attribute of the class")
    return problems


def docstring_gaps() -> list[str]:
    """Every gap found, as ``"<qualified name>: <problem>"`` strings."""
    gaps = []
    for mod in public_modules():
        if not (mod.__doc__ or "").strip():
            gaps.append(f"{mod.__name__}: module has no docstring")
    for qual, obj in public_objects().items():
        if not _is_documentable(obj):
            continue  # data: constants and registries carry no docstring of their own
        doc = obj.__doc__ if inspect.isclass(obj) else inspect.getdoc(obj)
        if not (doc or "").strip():
            gaps.append(f"{qual}: {'class' if inspect.isclass(obj) else 'function'} "
                        "has no docstring")
            continue
        parsed, unknown = _parse(inspect.cleandoc(doc), qual)
        gaps += [f"{qual}: unknown numpydoc section {u!r} (dropped from the rendered docs; "
                 "use Notes)" for u in unknown]
        gaps += _param_problems(qual, obj, parsed)
        if not inspect.isclass(obj):
            continue
        gaps += _attribute_problems(qual, obj, parsed)
        for mname, member in _own_members(obj):
            mdoc = inspect.getdoc(member.fget if isinstance(member, property) else member)
            if not (mdoc or "").strip():
                continue  # method docstrings are encouraged, not required
            mqual = f"{qual}.{mname}"
            mparsed, munknown = _parse(mdoc, mqual)
            gaps += [f"{mqual}: unknown numpydoc section {u!r} (dropped from the rendered "
                     "docs; use Notes)" for u in munknown]
            if inspect.isfunction(member):
                gaps += _param_problems(mqual, member, mparsed)
    return gaps


# ---------------------------------------------------------------------------- tests
def test_public_names_are_collected():
    objs = public_objects()
    for name in ("sqp_tan.planning.problem.ParticleOCP", "sqp_tan.planning.scp.solve_scp",
                 "sqp_tan.estimation.fisher.fisher_information",
                 "sqp_tan.campaign.scenario.Scenario"):
        assert name in objs


def test_every_public_name_is_documented_and_matches_its_signature():
    gaps = docstring_gaps()
    new = sorted(set(gaps) - KNOWN_GAPS)
    stale = sorted(KNOWN_GAPS - set(gaps))
    if stale:
        warnings.warn("KNOWN_GAPS entries that are fixed now (delete them):\n  "
                      + "\n  ".join(stale), stacklevel=1)
    assert not new, ("docstring gaps (fix the docstring; see tests/test_docstrings.py):\n  "
                     + "\n  ".join(new))


def _f_ok(a, b=1, *args, **options):
    """Doc.

    Parameters
    ----------
    a, b : int
    *args
    **options
    """


def _f_bad(a):
    """Doc.

    Parameters
    ----------
    a : int
    c : int

    Weird section
    -------------
    text
    """


class _C:
    """Doc.

    Parameters
    ----------
    x : float
    """

    def __init__(self, x):
        self.x = x


@pytest.mark.parametrize("obj, n_problems", [(_f_ok, 0), (_f_bad, 1), (_C, 0)])
def test_the_checker_itself(obj, n_problems):
    parsed, unknown = _parse(inspect.getdoc(obj), "x")
    assert len(_param_problems("m.x", obj, parsed)) == n_problems
    assert bool(unknown) == (obj is _f_bad)
