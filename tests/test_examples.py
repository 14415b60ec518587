"""The example scripts run (at their small default sizes) and write a valid summary."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


@pytest.mark.parametrize("script", ["default_study.py", "custom_terrain.py",
                                    "jacksboro_flight.py", "paper_study.py"])
def test_example_runs(script, tmp_path):
    proc = subprocess.run([sys.executable, str(EXAMPLES / script), "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert set(summary["policies"]) == {"fisher", "straight"}
    T = summary["scenario"]["T"]
    for p in summary["policies"].values():
        assert len(p["rmse"]["horizontal"]) == T + 1
    assert (tmp_path / "rmse.png").stat().st_size > 0


def test_fixed_wing_example_runs(tmp_path):
    pytest.importorskip("casadi")
    proc = subprocess.run([sys.executable, str(EXAMPLES / "fixed_wing.py"), "--quick",
                           "--out", str(tmp_path)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    for name in ("default", "jacksboro"):
        summary = json.loads((tmp_path / name / "summary.json").read_text())
        assert summary["scenario"]["dynamics"] == "fixed-wing"
        lo, hi = summary["comparison"]["intervals"]["rmse_horizontal_time_avg"]
        assert lo <= summary["comparison"]["rmse_horizontal_time_avg"] <= hi
        assert (tmp_path / name / "trajectories.png").stat().st_size > 0
        assert f"{name}: time-averaged horizontal RMSE" in proc.stdout
