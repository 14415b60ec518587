"""The documentation builds with warnings as errors, covers every module, and its
tutorials run.

* :func:`test_docs_build` runs exactly the command of the README and CI,
  ``python -m sphinx -W --keep-going -b html docs docs/_build/html``, into a
  temporary directory (skipped when Sphinx, numpydoc or myst-parser is missing).
* :func:`test_every_module_has_an_api_page`: a module of ``sqp_tan`` with an
  ``__all__`` needs ``docs/api/sqp_tan.<module>.rst`` (listed in
  ``docs/api/index.rst``; the build fails on a page outside every toctree).
* :func:`test_tutorial_runs`: the `````python`` blocks of each tutorial in
  ``docs/tutorials/`` are concatenated and run as one script in a fresh
  interpreter in a temporary directory, so a tutorial cannot rot. Blocks
  written as `````{code-block} python`` are shown but not run (use them for
  output or for code that needs what a tutorial cannot have).
"""

from __future__ import annotations

import importlib.util
import os
import pkgutil
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

import sqp_tan

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
TUTORIALS = sorted((DOCS / "tutorials").glob("*.md"))

# Modules a tutorial needs beyond the core package (skipped, with the reason, without them).
REQUIRES = {"03_solver_comparison": ("sqp_tan.compare",), "06_campaign_analysis": ("xarray",),
            "07_fixed_wing": ("casadi",)}

_FENCE = re.compile(r"^```python[ \t]*\n(.*?)^```[ \t]*$", re.MULTILINE | re.DOTALL)


def _missing(*modules: str) -> list[str]:
    return [m for m in modules if importlib.util.find_spec(m) is None]


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["MPLBACKEND"] = "Agg"
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env.setdefault("OMP_NUM_THREADS", "1")
    # the offline build: no intersphinx inventories fetched from the network
    env.pop("SQP_TAN_INTERSPHINX", None)
    return env


def test_docs_build(tmp_path):
    missing = _missing("sphinx", "numpydoc", "myst_parser")
    if missing:
        pytest.skip(f"documentation tools not installed ({', '.join(missing)}): "
                    "pip install '.[docs]'")
    out = tmp_path / "html"
    cmd = [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-b", "html",
           str(DOCS), str(out)]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, env=_env(),
                          timeout=600)
    elapsed = time.perf_counter() - t0
    assert proc.returncode == 0, (
        f"sphinx failed (exit {proc.returncode}, {elapsed:.1f} s):\n{proc.stderr[-8000:]}")
    for page in ("index.html", "theory.html", "api/index.html", "api/sqp_tan.planning.scp.html"):
        assert (out / page).is_file(), page
    for tut in TUTORIALS:
        assert (out / "tutorials" / f"{tut.stem}.html").is_file(), tut.name
    html = (out / "api" / "sqp_tan.planning.problem.html").read_text(encoding="utf-8")
    assert "ParticleOCP" in html and "register_fisher_cost" in html


#: the stage subpackages, each of whose public modules has a page of its own
STAGES = ("world", "estimation", "planning", "loop", "campaign")


def _public_modules() -> list[str]:
    """Public modules with an ``__all__``: the top level's and every stage's."""
    names = []
    found = [(f"sqp_tan.{i.name}", i) for i in pkgutil.iter_modules(sqp_tan.__path__)]
    for stage in STAGES:
        pkg = importlib.import_module(f"sqp_tan.{stage}")
        found += [(f"{pkg.__name__}.{i.name}", i) for i in pkgutil.iter_modules(pkg.__path__)]
    for name, info in found:
        if info.name.startswith("_"):
            continue
        mod = importlib.import_module(name)
        if getattr(mod, "__all__", None):
            names.append(mod.__name__)
    return sorted(names)


def test_every_module_has_an_api_page():
    index = (DOCS / "api" / "index.rst").read_text(encoding="utf-8")
    missing, unlisted = [], []
    for name in _public_modules():
        page = DOCS / "api" / f"{name}.rst"
        if not page.is_file() or f".. automodule:: {name}" not in page.read_text("utf-8"):
            missing.append(name)
        elif not re.search(rf"^\s+{re.escape(name)}\s*$", index, re.MULTILINE):
            unlisted.append(name)
    assert not missing, (f"modules without an API page docs/api/<module>.rst: {missing} "
                         "(a title and '.. automodule:: <module>' is enough)")
    assert not unlisted, f"API pages not listed in docs/api/index.rst: {unlisted}"


def test_site_lists_the_pages_of_the_other_issues():
    index = (DOCS / "index.md").read_text(encoding="utf-8")
    for page in ("theory", "solvers", "performance", "results", "api/index"):
        assert re.search(rf"^{re.escape(page)}\s*$", index, re.MULTILINE), page


def tutorial_code(path: Path) -> str:
    """The `````python`` blocks of a MyST tutorial, joined into one script."""
    blocks = _FENCE.findall(path.read_text(encoding="utf-8"))
    return "\n\n".join(f"# --- block {i + 1}\n{b}" for i, b in enumerate(blocks))


def test_tutorials_exist():
    assert len(TUTORIALS) >= 5, [t.name for t in TUTORIALS]
    for tut in TUTORIALS:
        assert tutorial_code(tut).strip(), f"{tut.name} has no ```python block"


@pytest.mark.parametrize("tutorial", TUTORIALS, ids=[t.stem for t in TUTORIALS])
def test_tutorial_runs(tutorial, tmp_path):
    missing = _missing(*REQUIRES.get(tutorial.stem, ()))
    if missing:
        pytest.skip(f"{tutorial.name} needs {', '.join(missing)}, which is not available")
    script = tmp_path / f"{tutorial.stem}.py"
    script.write_text(tutorial_code(tutorial), encoding="utf-8")
    proc = subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True,
                          text=True, env=_env(), timeout=600)
    assert proc.returncode == 0, (
        f"{tutorial.name} failed (exit {proc.returncode}):\n--- stdout\n{proc.stdout[-4000:]}"
        f"\n--- stderr\n{proc.stderr[-6000:]}")


def _conf():
    spec = importlib.util.spec_from_file_location("sqp_tan_docs_conf", DOCS / "conf.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_intersphinx_is_opt_in(tmp_path):
    """Offline by default; the network only when asked; local inventories always."""
    conf = _conf()
    names = set(conf.INTERSPHINX_TARGETS)
    assert {"python", "numpy", "scipy", "cvxpy", "xarray"} <= names
    empty = {"SQP_TAN_INVENTORIES": str(tmp_path)}
    assert conf.intersphinx_setup(empty) == {}
    assert conf.intersphinx_setup({**empty, "SQP_TAN_INTERSPHINX": "0"}) == {}
    online = conf.intersphinx_setup({**empty, "SQP_TAN_INTERSPHINX": "1"})
    assert set(online) == names and all(inv is None for _, inv in online.values())
    (tmp_path / "numpy.inv").write_bytes(b"# Sphinx inventory version 2\n")
    local = conf.intersphinx_setup(empty)
    assert local == {"numpy": (conf.INTERSPHINX_TARGETS["numpy"], str(tmp_path / "numpy.inv"))}
    mixed = conf.intersphinx_setup({**empty, "SQP_TAN_INTERSPHINX": "yes"})
    assert mixed["numpy"][1] == str(tmp_path / "numpy.inv") and mixed["scipy"][1] is None
