"""Campaigns: paired seeds, atomic resumable run files, deterministic summaries."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from sqp_tan.campaign.runner import run_campaign, run_file_name, run_seed
from sqp_tan.campaign.scenario import Scenario
from sqp_tan.campaign.summary import summarize
from sqp_tan.estimation.kalman import kalman_filter
from sqp_tan.loop.record import RunResult
from sqp_tan.world.dynamics import double_integrator_matrices
from sqp_tan.world.terrain import PlanarTerrain, register_terrain

SLOPE = (0.05, 0.02)
H0 = 40.0
register_terrain("test-plane-exp")(lambda: PlanarTerrain(slope=SLOPE, h0=H0))


def tiny(**kw) -> Scenario:
    base = dict(T=4, N=200, Ns=10, runs=2, seed=5)
    base.update(kw)
    return Scenario.default(**base)


def strip_time(summary: dict) -> dict:
    s = json.loads(json.dumps(summary))
    for p in s["policies"].values():
        p.pop("time_s")
    return s


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    out = tmp_path_factory.mktemp("camp")
    return run_campaign(tiny(), out=out, progress=False)


def test_seeds_do_not_depend_on_the_number_of_runs():
    sc = tiny()
    for r in range(3):
        a = run_seed(sc, r).generate_state(4)
        b = np.random.SeedSequence(sc.seed).spawn(5)[r].generate_state(4)
        np.testing.assert_array_equal(a, b)


def test_summary_contract_and_recomputation(campaign):
    sc = tiny()
    out = campaign.out
    summary = json.loads((out / "summary.json").read_text())
    assert summary == campaign.summary
    assert summary["scenario"]["seed"] == sc.seed and summary["scenario"]["T"] == sc.T
    assert summary["scenario"]["terrain"] == "default" and "terrain_source" in summary["scenario"]
    assert set(summary["policies"]) == {"fisher", "straight"}
    files = sorted((out / "runs").glob("*.npz"))
    assert [f.name for f in files] == [run_file_name(p, r) for p in ("fisher", "straight")
                                       for r in range(sc.runs)]
    for name, p in summary["policies"].items():
        assert p["runs"] == sc.runs
        for key in ("x1", "x2", "horizontal"):
            assert len(p["rmse"][key]) == sc.T + 1
        for key in ("x1", "x2"):
            assert len(p["pcrb_std"][key]) == sc.T + 1
        assert set(p["target_miss_m"]) >= {"mean", "median"}
        assert set(p["scp_iterations"]) >= {"median", "max"}
        assert set(p["time_s"]) >= {"total", "step_median"}
        # recompute from the raw arrays of the run files
        data = [np.load(out / "runs" / run_file_name(name, r)) for r in range(sc.runs)]
        err = np.stack([d["x_est"] - d["x_true"] for d in data])
        np.testing.assert_allclose(p["rmse"]["x1"], np.sqrt(np.mean(err[..., 0] ** 2, 0)),
                                   rtol=1e-12)
        np.testing.assert_allclose(p["rmse"]["x2"], np.sqrt(np.mean(err[..., 1] ** 2, 0)),
                                   rtol=1e-12)
        pc = np.mean([np.sqrt(np.linalg.inv(d["J"])[:, 0, 0]) for d in data], axis=0)
        np.testing.assert_allclose(p["pcrb_std"]["x1"], pc, rtol=1e-12)
        miss = [np.linalg.norm(d["x_true"][-1, :3] - d["target"][:3]) for d in data]
        np.testing.assert_allclose(p["target_miss_m"]["mean"], np.mean(miss), rtol=1e-12)
        np.testing.assert_allclose(p["target_miss_m"]["median"], np.median(miss), rtol=1e-12)
        nit = np.concatenate([d["scp_nit"] for d in data])
        assert p["scp_iterations"]["max"] == nit.max()
        np.testing.assert_allclose(p["nees"]["mean"], np.mean([d["nees"] for d in data], 0),
                                   rtol=1e-12)
        assert len(p["nees"]["run_median"]) == sc.runs
        np.testing.assert_allclose(p["rmse_horizontal_final"], p["rmse"]["horizontal"][-1],
                                   rtol=1e-12)
    assert "comparison" in summary
    np.testing.assert_allclose(
        summary["comparison"]["rmse_horizontal_final"],
        summary["policies"]["fisher"]["rmse_horizontal_final"]
        / summary["policies"]["straight"]["rmse_horizontal_final"], rtol=1e-12)
    assert summarize(files) == summary


def test_runs_are_paired(campaign):
    for r in range(2):
        f = RunResult.load(campaign.run_files["fisher"][r])
        s = RunResult.load(campaign.run_files["straight"][r])
        np.testing.assert_array_equal(f.x_true[0], s.x_true[0])
        np.testing.assert_array_equal(f.process_noise, s.process_noise)
        np.testing.assert_array_equal(f.measurement_noise, s.measurement_noise)
    a = RunResult.load(campaign.run_files["fisher"][0])
    b = RunResult.load(campaign.run_files["fisher"][1])
    assert not np.array_equal(a.x_true[0], b.x_true[0])


def test_resume_redoes_only_missing_or_broken_runs(campaign, tmp_path):
    import shutil

    out = tmp_path / "copy"
    shutil.copytree(campaign.out, out)
    runs = out / "runs"
    keep = runs / run_file_name("fisher", 0)
    mtime = keep.stat().st_mtime_ns
    (runs / run_file_name("straight", 1)).unlink()                 # interrupted before it
    (runs / run_file_name("fisher", 1)).write_bytes(b"PK\x03\x04 half-written")  # torn write
    from sqp_tan._io import _HOST

    # a leftover temp file of this process's own interrupted write (the package's name)
    (runs / f".tmp_{os.getpid()}_{_HOST}_abcd1234.npz").write_bytes(b"junk")
    with pytest.warns(UserWarning, match="incomplete or unreadable"):
        res = run_campaign(tiny(), out=out, progress=False)
    assert (res.computed, res.reused) == (2, 2)
    assert keep.stat().st_mtime_ns == mtime
    assert not list(runs.glob(".tmp_*"))
    assert strip_time(res.summary) == strip_time(campaign.summary)
    # nothing left to do
    again = run_campaign(tiny(), out=out, progress=False)
    assert (again.computed, again.reused) == (0, 4)
    # a different scenario never reuses these files
    with pytest.warns(UserWarning, match="from another scenario"):
        other = run_campaign(tiny(alpha=20.0), policies=("straight",), out=out,
                             progress=False)
    assert other.computed == 2
    # more runs extend the campaign without redoing the first ones
    more = run_campaign(tiny(runs=3), policies=("straight",), out=tmp_path / "x",
                        progress=False)
    ext = run_campaign(tiny(runs=4), policies=("straight",), out=tmp_path / "x",
                       progress=False)
    assert (more.computed, ext.computed, ext.reused) == (3, 1, 3)


def test_same_seed_same_summary_different_seed_differs(campaign, tmp_path):
    again = run_campaign(tiny(), out=tmp_path / "a", progress=False)
    assert strip_time(again.summary) == strip_time(campaign.summary)
    other = run_campaign(tiny(seed=6), policies=("straight",), out=tmp_path / "b",
                         progress=False)
    assert other.summary["policies"]["straight"]["rmse"]["x1"] != \
        campaign.summary["policies"]["straight"]["rmse"]["x1"]


#: per-run arrays that hold wall-clock times (the only ones allowed to differ)
_TIMING_ARRAYS = {"wall_time", "step_time", "scp_time", "solver_time", "cvxpy_time",
                  "linearize_time"}


def test_parallel_jobs_give_the_same_summary(campaign, tmp_path):
    par = run_campaign(tiny(), out=tmp_path / "par", jobs=2, progress=False)
    assert strip_time(par.summary) == strip_time(campaign.summary)
    # bit-identical on disk too: summary.json (timing excepted) and every run file
    on_disk = [json.loads((d / "summary.json").read_text())
               for d in (campaign.out, tmp_path / "par")]
    assert strip_time(on_disk[0]) == strip_time(on_disk[1])
    assert [sorted(p["time_s"]) for p in on_disk[0]["policies"].values()] == \
        [sorted(p["time_s"]) for p in on_disk[1]["policies"].values()]
    for p in ("fisher", "straight"):
        for f1, f2 in zip(campaign.run_files[p], par.run_files[p], strict=True):
            with np.load(f1) as a, np.load(f2) as b:
                assert a.files == b.files
                for k in set(a.files) - _TIMING_ARRAYS:
                    np.testing.assert_array_equal(a[k], b[k], err_msg=f"{f1.name}: {k}")


@pytest.mark.dask
def test_dask_cluster_gives_the_same_summary(campaign, tmp_path):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster:
        res = run_campaign(tiny(), out=tmp_path / "dask",
                           dask_address=cluster.scheduler_address, progress=False)
    assert res.computed == 4
    assert strip_time(res.summary) == strip_time(campaign.summary)


def test_planar_map_pcrb_matches_the_kalman_covariance(tmp_path):
    sc = tiny(terrain="test-plane-exp", runs=3, R=36.0)
    res = run_campaign(sc, policies=("straight",), out=tmp_path, progress=False)
    F, B = double_integrator_matrices(sc.dt)
    H = np.array([-SLOPE[0], -SLOPE[1], 1.0, 0, 0, 0])
    stds = []
    for f in res.run_files["straight"]:
        r = RunResult.load(f)
        kf = kalman_filter(F, B, sc.Q, H, -H0, sc.R, sc.m0, sc.P0, r.u, r.z)
        stds.append(np.sqrt(np.diagonal(kf.cov, axis1=1, axis2=2)))
    kf_std = np.mean(stds, axis=0)
    p = res.summary["policies"]["straight"]
    np.testing.assert_allclose(p["pcrb_std"]["x1"], kf_std[:, 0], rtol=1e-8)
    np.testing.assert_allclose(p["pcrb_std"]["x2"], kf_std[:, 1], rtol=1e-8)


def test_bad_campaign_arguments(tmp_path):
    from sqp_tan.errors import ParameterError, UnknownNameError

    with pytest.raises(UnknownNameError, match="unknown policy .*; valid: fisher, straight"):
        run_campaign(tiny(), policies=("zigzag",), out=tmp_path)
    with pytest.raises(ParameterError, match="jobs"):
        run_campaign(tiny(), out=tmp_path, jobs=0)
    with pytest.raises(ValueError, match="at least one run file"):
        summarize([])


def test_summary_is_strict_json(campaign):
    text = (campaign.out / "summary.json").read_text()
    json.loads(text, parse_constant=lambda c: pytest.fail(f"non-standard JSON {c}"))
    assert os.path.getsize(campaign.out / "summary.json") > 100
