"""Fast start: ``import sqp_tan`` and ``sqp-tan --help`` import no heavy package."""

from __future__ import annotations

import subprocess
import sys

import pytest

import sqp_tan

HEAVY = ("cvxpy", "casadi", "matplotlib", "dask", "xarray")


def _heavy_after(code: str) -> list[str]:
    probe = (f"import sys\n{code}\n"
             f"print('HEAVY:' + ','.join(m for m in {HEAVY!r} if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         check=True).stdout.splitlines()
    line = next(ln for ln in reversed(out) if ln.startswith("HEAVY:"))
    return [m for m in line[len("HEAVY:"):].split(",") if m]


@pytest.mark.parametrize("code", [
    "import sqp_tan",
    "import sqp_tan; sqp_tan.Scenario.default(); sqp_tan.errors.ParameterError",
    "from sqp_tan.cli import main; main(['--help'])",
    "from sqp_tan.cli import main; main(['run', '--help'])",
    "from sqp_tan.cli import main; main(['compare', '--help'])",
])
def test_no_heavy_import(code):
    assert _heavy_after(code) == []


def test_names_load_on_use():
    # the probe itself can detect a heavy import (so the test above can fail)
    assert "matplotlib" in _heavy_after("import sqp_tan; sqp_tan.campaign.plots")


def test_every_public_name_resolves():
    for name in sqp_tan.__all__:
        assert getattr(sqp_tan, name) is not None, name
    assert set(sqp_tan.__all__) <= set(dir(sqp_tan))
    assert sqp_tan.Scenario is sqp_tan.campaign.scenario.Scenario
    assert sqp_tan.compare.small_instance is sqp_tan.compare.instances.small_instance
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        sqp_tan.nope  # noqa: B018


def test_version_has_one_home():
    from sqp_tan._version import __version__

    assert sqp_tan.__version__ == __version__


def test_python_m_compare_runs():
    # the command tutorial 03 gives
    proc = subprocess.run([sys.executable, "-m", "sqp_tan.compare", "--help"],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert "--list-methods" in proc.stdout
