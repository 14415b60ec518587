"""The ``sqp-tan`` command line: contract, resume, bad input."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from sqp_tan import cli

TINY = ["--T", "4", "--particles", "200", "--ns", "10", "--runs", "2", "--seed", "9"]


def run(argv, capsys):
    code = cli.main(argv)
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def done(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli")
    code = cli.main(["run", *TINY, "--out", str(out), "--quiet"])
    return code, out


def test_run_writes_the_contract(done):
    code, out = done
    assert code == 0
    s = json.loads((out / "summary.json").read_text())
    assert set(s) >= {"scenario", "policies"}
    for key in ("dt", "T", "N", "Ns", "alpha", "beta", "gamma", "seed", "runs", "R", "m0",
                "P0", "Q", "target", "u_max", "terrain", "fisher_weights", "terrain_source"):
        assert key in s["scenario"], key
    assert (s["scenario"]["T"], s["scenario"]["N"], s["scenario"]["Ns"]) == (4, 200, 10)
    assert (s["scenario"]["runs"], s["scenario"]["seed"]) == (2, 9)
    for p in ("fisher", "straight"):
        q = s["policies"][p]
        assert q["runs"] == 2
        assert all(len(q["rmse"][c]) == 5 for c in ("x1", "x2", "horizontal"))
        assert all(len(q["pcrb_std"][c]) == 5 for c in ("x1", "x2"))
        assert all(isinstance(q["target_miss_m"][k], float) for k in ("mean", "median"))
        assert all(isinstance(q["scp_iterations"][k], float) for k in ("median", "max"))
        assert all(isinstance(q["time_s"][k], float) for k in ("total", "step_median"))
        # recomputed from the per-run files
        err = np.stack([np.load(out / "runs" / f"{p}_{r:04d}.npz")["x_est"]
                        - np.load(out / "runs" / f"{p}_{r:04d}.npz")["x_true"]
                        for r in range(2)])
        np.testing.assert_allclose(q["rmse"]["horizontal"],
                                   np.sqrt(np.mean(err[..., 0] ** 2 + err[..., 1] ** 2, 0)),
                                   rtol=1e-12)
    for png in ("trajectories.png", "rmse.png", "scp.png", "nees.png"):
        assert (out / png).stat().st_size > 10_000, png
    assert len(list((out / "runs").glob("*.npz"))) == 4


def test_rerun_resumes_and_prints_the_table(done, capsys):
    _, out = done
    before = {f.name: f.stat().st_mtime_ns for f in (out / "runs").glob("*.npz")}
    s0 = json.loads((out / "summary.json").read_text())
    code, stdout, _ = run(["run", *TINY, "--out", str(out), "--no-plots"], capsys)
    assert code == 0
    assert "0 run(s) computed, 4 reused" in stdout
    assert "fisher" in stdout and "straight" in stdout and "RMSE_h" in stdout
    assert before == {f.name: f.stat().st_mtime_ns for f in (out / "runs").glob("*.npz")}
    s1 = json.loads((out / "summary.json").read_text())
    assert s1 == s0


def test_config_file_and_overrides(tmp_path, capsys):
    cfg = tmp_path / "sc.toml"
    cfg.write_text("T = 3\nN = 150\nNs = 5\nruns = 1\nbeta = 0.0\n")
    out = tmp_path / "o"
    code, _, err = run(["run", "--config", str(cfg), "--runs", "2", "--policy", "straight",
                        "--out", str(out), "--quiet", "--no-plots"], capsys)
    assert code == 0, err
    s = json.loads((out / "summary.json").read_text())
    assert (s["scenario"]["T"], s["scenario"]["N"], s["scenario"]["runs"]) == (3, 150, 2)
    assert list(s["policies"]) == ["straight"]
    # --fresh recomputes
    code, stdout, _ = run(["run", "--config", str(cfg), "--policy", "straight", "--runs", "2",
                           "--out", str(out), "--fresh", "--no-plots"], capsys)
    assert code == 0 and "2 run(s) computed, 0 reused" in stdout


@pytest.mark.parametrize("argv, match", [
    (["run", "--start", "1"], "X,Y"),
    (["run", "--start", "a,b"], "X,Y"),
    (["run", "--target", "1,2,3"], "X,Y"),
    (["run", "--runs", "-1"], "positive integer"),
    (["run", "--runs", "two"], "positive integer"),
    (["run", "--particles", "0"], "positive integer"),
    (["run", "--dt", "-5"], "> 0"),
    (["run", "--jobs", "0"], "positive integer or -1"),
    (["run", "--policy", "zigzag"], "invalid choice"),
    (["run", "--solver", "gurobi"], "invalid choice"),
    (["run", "--terrain", "map.xyz"], "map.xyz"),
    (["run", "--terrain", "no-such-map"], "no-such-map"),
    (["run", "--config", "/nonexistent/sc.toml"], "does not exist"),
    (["run", "--particles", "20", "--ns", "50"], "Ns must be <= N"),
    (["fly"], "invalid choice"),
    ([], "required"),
])
def test_bad_input_exits_2_with_a_message(argv, match, capsys, tmp_path):
    code, _, err = run([*argv, "--out", str(tmp_path)] if argv[:1] == ["run"] else argv,
                       capsys)
    assert code == 2
    assert match in err
    assert "Traceback" not in err
    assert not (tmp_path / "summary.json").exists()


def test_bad_toml_exits_2(tmp_path, capsys):
    cfg = tmp_path / "bad.toml"
    cfg.write_text("T = = 3\n")
    code, _, err = run(["run", "--config", str(cfg), "--out", str(tmp_path)], capsys)
    assert code == 2 and "not valid TOML" in err
    cfg.write_text("T = 3\nspeed = 4\n")
    code, _, err = run(["run", "--config", str(cfg), "--out", str(tmp_path)], capsys)
    assert code == 2 and "unknown scenario key" in err


def test_help_documents_every_option(capsys):
    code, out, _ = run(["run", "--help"], capsys)
    assert code == 0
    for opt in ("--policy", "--runs", "--seed", "--T", "--dt", "--particles", "--ns",
                "--alpha", "--beta", "--gamma", "--terrain", "--start", "--target",
                "--config", "--solver", "--jobs", "--dask", "--out", "--quiet",
                "--no-plots", "--fresh", "--resume", "--fisher-model"):
        assert opt in out, opt
    assert "(s)" in out and "m^2" in out and "[20]" in out


def test_python_dash_m():
    res = subprocess.run([sys.executable, "-m", "sqp_tan", "--help"], capture_output=True,
                         text=True, timeout=600)  # a hang guard, not a speed check
    assert res.returncode == 0 and "run" in res.stdout


def test_planar_terrain_file_pcrb_equals_kalman(tmp_path, capsys):
    from sqp_tan.estimation.kalman import kalman_filter
    from sqp_tan.loop.record import RunResult
    from sqp_tan.world.dynamics import double_integrator_matrices
    from sqp_tan.world.grid_files import save_terrain_npz

    a, b, h0 = 0.03, -0.02, 300.0
    x = np.linspace(0.0, 12_000.0, 61)
    y = np.linspace(-4_000.0, 4_000.0, 41)
    X, Y = np.meshgrid(x, y)
    path = tmp_path / "plane.npz"
    save_terrain_npz(path, x, y, h0 + a * X + b * Y)
    out = tmp_path / "o"
    code, _, err = run(["run", "--terrain", str(path), "--policy", "straight", "--T", "5",
                        "--particles", "300", "--ns", "10", "--runs", "2", "--out", str(out),
                        "--estimator", "pf", "--quiet", "--no-plots"], capsys)
    assert code == 0, err
    s = json.loads((out / "summary.json").read_text())
    sc = s["scenario"]
    assert sc["terrain"] == str(path)
    assert 0 < sc["m0"][0] < sc["target"][0] < 12_000.0       # placed from the extent
    F, B = double_integrator_matrices(sc["dt"])
    H = np.array([-a, -b, 1.0, 0, 0, 0])
    std = []
    for r in range(2):
        run_r = RunResult.load(out / "runs" / f"straight_{r:04d}.npz")
        kf = kalman_filter(F, B, sc["Q"], H, -h0, sc["R"], sc["m0"], sc["P0"], run_r.u, run_r.z)
        np.testing.assert_allclose(run_r.J, kf.info, rtol=1e-7, atol=1e-12)
        std.append(np.sqrt(np.diagonal(kf.cov, axis1=1, axis2=2)))
    np.testing.assert_allclose(s["policies"]["straight"]["pcrb_std"]["x1"],
                               np.mean(std, axis=0)[:, 0], rtol=1e-7)


def test_a_campaign_whose_filter_collapses_says_so_loudly(tmp_path, capsys):
    """An altimeter far more precise than the map (R = 1e-8 m^2): every measurement
    is rejected or collapses the filter. Exit 0, but stderr and summary say so."""
    out = tmp_path / "o"
    code, _, err = run(["run", "--T", "3", "--particles", "100", "--ns", "5", "--runs", "1",
                        "--R", "1e-8", "--out", str(out), "--quiet", "--no-plots"], capsys)
    assert code == 0, err
    s = json.loads((out / "summary.json").read_text())
    for p in ("fisher", "straight"):
        assert s["policies"][p]["health"]["filter_trouble_rate"] > 0.5
        assert f"sqp-tan: warning: {p}: the filter collapsed or rejected the measurement" in err
    assert len(s["warnings"]) == 2
    # a healthy campaign has none
    code, _, err = run(["run", "--T", "3", "--particles", "100", "--ns", "5", "--runs", "1",
                        "--out", str(tmp_path / "ok"), "--quiet", "--no-plots"], capsys)
    assert code == 0 and "warning" not in err
    assert "warnings" not in json.loads((tmp_path / "ok" / "summary.json").read_text())


def test_compare_out_defaults_to_the_current_folder():
    from sqp_tan.cli import build_parser

    args = build_parser().parse_args(["compare"])
    assert args.out == "sqp_tan_compare"


@pytest.mark.parametrize("extra, warned", [
    (["--start=-50000,0"], "the straight line from start to target needs 2000 m/s"),
    (["--start", "0,-30000"], "needs 1054 m/s"),
    (["--T", "2"], "needs 500 m/s over T dt = 20 s"),
    (["--dt", "1"], "needs 3333 m/s"),
    (["--T", "3"], None),
])
def test_an_implausible_speed_is_reported(extra, warned, tmp_path, capsys):
    code, _, err = run(["run", "--T", "3", "--particles", "50", "--ns", "5", "--runs", "1",
                        "--policy", "straight", *extra, "--out", str(tmp_path), "--quiet",
                        "--no-plots"], capsys)
    assert code == 0, err
    warnings = json.loads((tmp_path / "summary.json").read_text()).get("warnings", [])
    if warned:
        assert "sqp-tan: warning: " in err and warned in err, err
        assert "beyond a plausible flight speed" in err
        assert warned in warnings[0]                         # recorded in the summary
    else:
        assert "warning" not in err and not warnings, err


@pytest.mark.parametrize("bad", [
    ["--config", "/nonexistent/scenario.toml"],
    ["--terrain", "/nonexistent/map.npz"],
    ["--T", "3", "--particles", "10", "--ns", "50"],          # Ns > N: refused by the scenario
])
@pytest.mark.parametrize("command", ["run", "sweep"])
def test_a_refusal_leaves_no_output_folder_behind(tmp_path, capsys, bad, command):
    # issue 26: bad input used to exit 2 and leave an empty OUT/runs/ behind
    out = tmp_path / "new" / "camp"
    extra = ["--grid", "beta=0.01,0.02"] if command == "sweep" else []
    code, _, err = run([command, *bad, *extra, "--out", str(out), "--no-plots"], capsys)
    assert code == 2 and "error" in err
    assert not out.exists()
    # a folder that held something before keeps it, and only what the command made goes
    keep = tmp_path / "keep"
    keep.mkdir()
    (keep / "notes.txt").write_text("mine")
    code, _, _ = run([command, *bad, *extra, "--out", str(keep), "--no-plots"], capsys)
    assert code == 2 and sorted(p.name for p in keep.iterdir()) == ["notes.txt"]
