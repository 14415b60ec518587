"""Faults injected into the closed loop: every one is survived, fallen back from and counted.

Each test injects one fault (monkeypatching the SCP subproblem solver, ``solve_scp``,
the truth's measurement noise, the altimeter, the terrain) and checks that

- the run finishes with finite applied controls and finite true states,
- the documented fallback is used (:mod:`sqp_tan.loop.closed_loop` docstring),
- the fault is counted in ``RunResult.events`` and, for campaigns, in
  ``summary.json`` (``policies.<name>.events``).
"""

from __future__ import annotations

import dataclasses
import json
import warnings

import numpy as np
import pytest

import sqp_tan.loop.closed_loop as cl
import sqp_tan.planning._qp_osqp as qp_osqp
import sqp_tan.planning.scp as scp
import sqp_tan.planning.subproblem as subproblem
from sqp_tan.campaign.runner import run_campaign
from sqp_tan.campaign.scenario import Scenario
from sqp_tan.errors import SolverWarning
from sqp_tan.loop.closed_loop import run_closed_loop
from sqp_tan.loop.options import ClosedLoopOptions
from sqp_tan.loop.parts import EVENT_NAMES
from sqp_tan.loop.record import RunResult
from sqp_tan.loop.streams import draw_truth, run_streams
from sqp_tan.world.grid_files import save_terrain_npz
from sqp_tan.world.measurement import Altimeter

POLICIES = ("fisher", "straight")
#: the subproblem classes behind the solver names: CVXPY (DPP problem) and raw OSQP
BACKENDS = {"osqp": subproblem.ConvexSubproblem, "osqp-raw": qp_osqp.RawOSQPSubproblem}
SCP_CASES = [(p, b) for b in BACKENDS for p in POLICIES]


def tiny(**kw) -> Scenario:
    base = dict(T=3, N=100, Ns=5, runs=2, seed=1)
    base.update(kw)
    return Scenario.default(**base)


def assert_survived(r, sc):
    """The run went to the end and never applied (or produced) anything non-finite."""
    assert r.u.shape == (sc.T, 3)
    assert np.all(np.isfinite(r.u)), r.u
    assert np.all(np.abs(r.u) <= sc.u_max)
    assert np.all(np.isfinite(r.x_true)), r.x_true
    assert np.all(np.isfinite(r.x_est)), r.x_est
    assert np.all(np.isfinite(r.P)) and np.all(np.isfinite(r.J))
    assert set(r.events) == set(EVENT_NAMES)
    assert all(isinstance(v, int) and v >= 0 for v in r.events.values())


def fly(sc, policy, *, truth=None, seed=1, options=None):
    t_rng, f_rng, c_rng = run_streams(seed)
    truth = truth if truth is not None else draw_truth(sc, t_rng)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")   # the faults are reported by warnings too
        return run_closed_loop(sc, policy, truth=truth, filter_rng=f_rng,
                               controller_rng=c_rng, options=options)


def with_noise(sc, seed, steps, value):
    truth = draw_truth(sc, run_streams(seed)[0])
    eta = truth.measurement_noise.copy()
    eta[list(steps)] = value
    return dataclasses.replace(truth, measurement_noise=eta)


# ----------------------------------------------------------------------------- SCP faults
@pytest.mark.parametrize("policy, solver", SCP_CASES)
def test_subproblem_solver_error_falls_back(policy, solver, monkeypatch):
    calls = []

    def failing(self, values, solver, options):
        calls.append(solver)
        return None, "solver_error", 0.0, 0.0

    monkeypatch.setattr(BACKENDS[solver], "solve", failing)
    sc = tiny(solver=solver)
    r = fly(sc, policy)
    assert_survived(r, sc)
    assert calls, "the fault was never exercised"
    ev = r.events
    failed = r.scp_status == "solver_failed"
    # a step either needed no subproblem (its start was already stationary) or failed
    assert np.all(failed | ((r.scp_nit == 0) & r.scp_success))
    assert ev["scp_not_success"] == failed.sum() >= 1
    # counted over the reported (winning) start; the seeded starts of the fisher
    # policy also called the solver
    assert 0 < ev["solver_errors"] <= len(calls)
    if policy == "straight":
        assert ev["solver_errors"] == len(calls)
    # documented fallback: straight guidance at l = 0, then the previous plan
    assert np.all(r.fallback[~failed] == 0)
    assert np.all(r.fallback[failed] == np.where(np.flatnonzero(failed) == 0, 2, 1))
    assert ev["fallback_straight"] + ev["fallback_previous"] == failed.sum()


@pytest.mark.parametrize("policy, solver", SCP_CASES)
def test_inaccurate_subproblem_solutions_are_warned_and_counted(policy, solver, monkeypatch):
    real = BACKENDS[solver].solve
    n = [0]

    def inaccurate(self, values, solver, options):
        d, status, a, b = real(self, values, solver, options)
        n[0] += 1
        return d, "optimal_inaccurate", a, b

    monkeypatch.setattr(BACKENDS[solver], "solve", inaccurate)
    sc = tiny(solver=solver)
    t_rng, f_rng, c_rng = run_streams(1)
    with pytest.warns(SolverWarning, match="optimal_inaccurate"):
        r = run_closed_loop(sc, policy, truth=draw_truth(sc, t_rng), filter_rng=f_rng,
                            controller_rng=c_rng)
    assert_survived(r, sc)
    assert n[0] > 0
    assert 0 < r.events["solver_inaccurate"] <= n[0]     # over the winning start
    if policy == "straight":
        assert r.events["solver_inaccurate"] == n[0]
    assert r.events["solver_errors"] == 0


@pytest.mark.parametrize("policy, solver", SCP_CASES)
def test_nan_subproblem_solution_is_never_applied(policy, solver, monkeypatch):
    n = [0]

    def nan_solution(self, values, solver, options):
        n[0] += 1
        return np.full(self.p, np.nan), "optimal", 0.0, 0.0

    monkeypatch.setattr(BACKENDS[solver], "solve", nan_solution)
    sc = tiny(solver=solver)
    r = fly(sc, policy)
    assert_survived(r, sc)
    assert n[0] > 0
    assert 0 < r.events["solver_nonfinite"] <= n[0]      # over the winning start
    if policy == "straight":
        assert r.events["solver_nonfinite"] == n[0]


def test_nan_subproblem_solution_is_not_reported_as_converged(monkeypatch):
    monkeypatch.setattr(subproblem.ConvexSubproblem, "solve",
                        lambda self, v, s, o: (np.full(self.p, np.nan), "optimal", 0.0, 0.0))
    sc = tiny(solver="osqp")
    r = fly(sc, "straight")
    assert not r.scp_success.any()


@pytest.mark.parametrize("policy", POLICIES)
def test_solve_scp_raising_falls_back(policy, monkeypatch):
    def boom(*a, **k):
        raise RuntimeError("injected SCP crash")

    monkeypatch.setattr(scp, "solve_scp", boom)
    sc = tiny()
    t_rng, f_rng, c_rng = run_streams(1)
    with pytest.warns(SolverWarning, match="injected SCP crash"):
        r = run_closed_loop(sc, policy, truth=draw_truth(sc, t_rng), filter_rng=f_rng,
                            controller_rng=c_rng)
    assert_survived(r, sc)
    assert r.events["scp_exception"] == sc.T
    assert (r.scp_status == "exception").all()
    assert all("injected SCP crash" in m for m in r.scp_message)
    # no nominal from a planner that raised: zero acceleration first, then the previous plan
    assert r.fallback.tolist() == [3] + [1] * (sc.T - 1)
    np.testing.assert_array_equal(r.u, 0.0)


# ----------------------------------------------------------------------------- filter faults
@pytest.mark.parametrize("policy", POLICIES)
def test_nan_measurement_noise_is_skipped(policy):
    sc = tiny()
    r = fly(sc, policy, truth=with_noise(sc, 1, [0, 2], np.nan))
    assert_survived(r, sc)
    assert np.isnan(r.z[[0, 2]]).all() and np.isfinite(r.z[[1, 3]]).all()
    assert r.events["measurement_skipped"] == 2


def test_nan_altimeter_reading_is_skipped(monkeypatch):
    real = Altimeter.predict

    def dropout(self, x):
        x = np.asarray(x, dtype=float)
        h = real(self, x)
        if x.ndim == 1 and abs(x[0] - dropout.x_at_1) < 1e-9:   # the truth at k = 1 only
            return np.float64(np.nan)
        return h

    sc = tiny()
    clean = fly(sc, "straight")
    dropout.x_at_1 = clean.x_true[1, 0]
    monkeypatch.setattr(Altimeter, "predict", dropout)
    r = fly(sc, "straight")
    assert_survived(r, sc)
    assert np.isnan(r.z[1]) and r.events["measurement_skipped"] == 1


@pytest.mark.parametrize("policy", POLICIES)
def test_outlier_measurement_is_gated_like_a_dropout(policy):
    """A 1e6 m reading is rejected; the run equals one where that reading was missing."""
    sc = tiny()
    r = fly(sc, policy, truth=with_noise(sc, 1, [2], 1e6))
    assert_survived(r, sc)
    assert r.events["measurement_outlier"] == 1
    assert r.events["filter_collapse_detected"] == 0
    assert r.events["filter_reinitialized"] == 0
    missing = fly(sc, policy, truth=with_noise(sc, 1, [2], np.nan))
    np.testing.assert_array_equal(r.x_est, missing.x_est)
    np.testing.assert_array_equal(r.u, missing.u)


def test_outlier_without_the_gate_collapses_and_is_counted():
    sc = tiny()
    r = fly(sc, "straight", truth=with_noise(sc, 1, [2], 1e6),
            options=ClosedLoopOptions(outlier_sigma=np.inf))
    assert_survived(r, sc)
    assert r.events["measurement_outlier"] == 0
    assert r.events["filter_collapse_detected"] >= 1
    assert r.ess[2] < 2.0


@pytest.mark.parametrize("policy", POLICIES)
def test_collapse_error_is_survived_and_the_cloud_reinitialised(policy):
    """z = 1e200: the likelihood underflows to 0 for every particle (FilterCollapseError)."""
    sc = tiny()
    opts = ClosedLoopOptions(outlier_sigma=np.inf)
    once = fly(sc, policy, truth=with_noise(sc, 1, [1], 1e200), options=opts)
    assert_survived(once, sc)
    assert once.events["filter_collapse_error"] == 1
    assert once.events["filter_reinitialized"] == 0      # a single bad reading: skipped
    twice = fly(sc, policy, truth=with_noise(sc, 1, [1, 2], 1e200), options=opts)
    assert_survived(twice, sc)
    assert twice.events["filter_collapse_error"] == 2
    assert twice.events["filter_reinitialized"] == 1     # lost track: re-initialised
    # the re-initialised cloud is wider than the one it replaced (inflated + prior share)
    assert np.trace(twice.P[2][:2, :2]) > np.trace(once.P[2][:2, :2])


def test_repeated_outliers_reinitialise_with_the_gate():
    sc = tiny()
    r = fly(sc, "straight", truth=with_noise(sc, 1, [1, 2], 1e6))
    assert_survived(r, sc)
    assert r.events["measurement_outlier"] == 2
    assert r.events["filter_reinitialized"] == 1


@pytest.mark.parametrize("off_map", ["clamp"])
def test_particles_and_truth_leaving_a_small_grid_map(tmp_path, off_map):
    x = np.arange(0.0, 2001.0, 100.0)
    y = np.arange(0.0, 2001.0, 100.0)
    X, Y = np.meshgrid(x, y)
    z = 300.0 + 80.0 * np.sin(X / 300.0) * np.cos(Y / 400.0)
    path = tmp_path / "small.npz"
    save_terrain_npz(path, x, y, z)
    # start 100 m from the west edge with a 300 m prior spread, target beyond the east edge
    sc = tiny(terrain=str(path), start=(100.0, 1000.0), target_xy=(3500.0, 1000.0),
              m0=(100.0, 1000.0, 900.0, 110.0, 0.0, 0.0),
              target=(3500.0, 1000.0, 900.0, 110.0, 0.0, 0.0))
    ter = cl.scenario_terrain(sc)
    assert ter.off_map == off_map
    for policy in POLICIES:
        r = fly(sc, policy)
        assert_survived(r, sc)
        assert not ter.inside(r.x_true[-1, :2])          # the drone did leave the map
        off = ~ter.inside(r.snapshot_particles[0][:, :2])
        assert off.any()                                  # and so did particles


# ----------------------------------------------------------------------------- campaigns
def test_campaign_survives_faults_and_summary_counts_them(tmp_path, monkeypatch):
    """Faults in every run of a campaign: all runs finish, summary.json has the counts."""
    def failing(self, values, solver, options):
        return None, "solver_error", 0.0, 0.0

    real_draw = cl.draw_truth

    def nan_at_1(sc, rng):
        t = real_draw(sc, rng)
        eta = t.measurement_noise.copy()
        eta[1] = np.nan
        return dataclasses.replace(t, measurement_noise=eta)

    monkeypatch.setattr(subproblem.ConvexSubproblem, "solve", failing)
    monkeypatch.setattr(cl, "draw_truth", nan_at_1)
    sc = tiny(runs=2, solver="osqp")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = run_campaign(sc, out=tmp_path, jobs=1, progress=False)
    assert res.computed == 4
    summary = json.loads((tmp_path / "summary.json").read_text())
    for p in POLICIES:
        ev = summary["policies"][p]["events"]
        assert set(ev) >= set(EVENT_NAMES)
        runs = [RunResult.load(f) for f in res.run_files[p]]
        for r in runs:
            assert_survived(r, sc)
        for k in EVENT_NAMES:
            assert ev[k] == sum(r.events[k] for r in runs), k
        failed = sum(int((r.scp_status == "solver_failed").sum()) for r in runs)
        assert ev["scp_not_success"] == failed >= sc.runs
        assert ev["solver_errors"] > 0
        assert ev["measurement_skipped"] == sc.runs
        assert ev["fallback_straight"] + ev["fallback_previous"] == failed
