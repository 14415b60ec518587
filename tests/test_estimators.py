"""The estimator registry, the scenario/CLI selection, and the contract of
``sqp_tan.estimate`` (shapes, errors, dropouts, and the same results as the closed loop)."""

from __future__ import annotations

import json

import numpy as np
import pytest

import sqp_tan
from sqp_tan import cli
from sqp_tan.campaign.scenario import Scenario, load_scenario
from sqp_tan.errors import ParameterError, ShapeError, UnknownNameError
from sqp_tan.estimation.estimators import (
    Estimator,
    estimator_name,
    estimator_names,
    get_estimator,
    make_estimator,
)
from sqp_tan.estimation.filter import ParticleFilter
from sqp_tan.estimation.mpf import MarginalizedParticleFilter
from sqp_tan.loop.closed_loop import run_closed_loop
from sqp_tan.loop.fixed_flight import ESTIMATE_EVENTS, estimate
from sqp_tan.world.measurement import Altimeter

SC = Scenario.default(T=4, N=300, Ns=10)


# ---------------------------------------------------------------- registry
def test_registry_names_and_classes():
    assert {"pf", "mpf"} <= set(estimator_names())
    dyn = SC.dynamics_model()
    meas = Altimeter(SC.terrain_model(), SC.R)
    pf = make_estimator(SC.replace(estimator="pf"), dyn, meas, np.random.default_rng(0))
    mpf = make_estimator(SC.replace(estimator="mpf"), dyn, meas, np.random.default_rng(0))
    assert type(pf) is ParticleFilter and pf.n_particles == SC.N
    assert type(mpf) is MarginalizedParticleFilter
    # "auto" (the default): the mpf for linear dynamics, the pf for the others
    assert type(make_estimator(SC, dyn, meas, 0)) is MarginalizedParticleFilter
    drag = SC.replace(dynamics="drag")
    assert type(make_estimator(drag, drag.dynamics_model(), meas, 0)) is ParticleFilter
    mpf.initialize(SC.m0, SC.P0)  # (python 3.11 isinstance reads the properties)
    assert isinstance(mpf, Estimator)
    assert make_estimator(SC, dyn, meas, 0, name="mpf", n_particles=17).n_particles == 17


def test_auto_picks_the_pf_for_a_linear_model_of_another_state_layout():
    """The mpf splits the 6-state position-velocity layout only: ``"auto"`` flies the pf
    for the linear 7-state ``biased-altimeter`` (which refuses ``"mpf"``)."""
    kw = dict(dynamics="biased-altimeter", m0=(0.0, 0.0, 1500.0, 50.0, 0.0, 0.0, 2.0),
              P0=np.diag([300.0, 300, 20, 2, 2, 0.5, 10]) ** 2,
              target=(10000.0, 0.0, 1500.0, 50.0, 0.0, 0.0, 0.0),
              fisher_weights=(1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0), T=3, N=200, Ns=8)
    sc = Scenario(**kw)
    dyn = sc.dynamics_model()
    assert dyn.is_linear and not sc.layout.is_default()
    assert sc.estimator == "auto" and estimator_name(sc) == "pf"
    meas = Altimeter(sc.terrain_model(), sc.R, sc.layout)
    assert type(make_estimator(sc, dyn, meas, 0)) is ParticleFilter
    assert estimator_name(SC) == "mpf"                   # linear, the 6-state layout
    assert estimator_name(SC.replace(dynamics="drag")) == "pf"
    with pytest.raises(ParameterError, match="6-state position-velocity layout"):
        Scenario(**kw, estimator="mpf")


def test_unknown_estimator_lists_the_names():
    with pytest.raises(UnknownNameError, match="valid: mpf, pf"):
        get_estimator("kalman")
    with pytest.raises(UnknownNameError, match="mpf, pf"):
        Scenario.default(estimator="kalman")


def test_scenario_refuses_mpf_with_nonlinear_dynamics():
    with pytest.raises(ParameterError, match="linear dynamics"):
        Scenario.default(estimator="mpf", dynamics="drag")


def test_estimator_key_round_trips_through_toml(tmp_path):
    sc = SC.replace(estimator="mpf")
    p = tmp_path / "s.toml"
    sc.to_toml(p)
    assert 'estimator = "mpf"' in p.read_text()
    assert load_scenario(p).estimator == "mpf"
    assert load_scenario(**sc.to_dict()).estimator == "mpf"


# ---------------------------------------------------------------- estimate
def _flight(sc, seed=0):
    """A straight flight's true readings: (controls, readings after each control, z0)."""
    rs = np.random.default_rng(seed)
    dyn = sc.dynamics_model()
    meas = Altimeter(sc.terrain_model(), sc.R)
    x = sc.m0 + np.linalg.cholesky(sc.P0) @ rs.standard_normal(6)
    u = 0.05 * rs.standard_normal((sc.T, 3))
    z0 = float(meas.sample(x, rs))
    zs = []
    for k in range(sc.T):
        x = dyn.step(x, u[k], dyn.sample_noise(rs, ()))
        zs.append(float(meas.sample(x, rs)))
    return u, np.array(zs), z0


@pytest.mark.parametrize("name", ["pf", "mpf"])
def test_estimate_result_contract(name):
    u, zs, z0 = _flight(SC)
    zs[1] = np.nan  # a dropout
    res = estimate(SC, u, zs, estimator=name, n_particles=200, rng=np.random.default_rng(1),
                   z0=z0)
    T = SC.T
    assert res.mean.shape == (T + 1, 6) and res.cov.shape == (T + 1, 6, 6)
    assert res.ess.shape == (T + 1,) and res.step_time.shape == (T + 1,)
    assert np.all(np.isfinite(res.mean)) and np.all(res.step_time > 0)
    np.testing.assert_allclose(res.cov, np.swapaxes(res.cov, 1, 2), rtol=0, atol=1e-9)
    assert np.all(np.linalg.eigvalsh(res.cov[:, :2, :2]) > 0)
    assert set(res.events) == set(ESTIMATE_EVENTS)
    assert res.events["measurement_skipped"] == 1
    assert (res.estimator, res.n_particles) == (name, 200)
    assert res.diagnostics["skipped"] == 1 and res.diagnostics["updates"] == T
    assert np.all((res.ess > 0) & (res.ess <= 200 + 1e-9))
    # same generator seed, same result; without z0 step 0 is the prior (no update)
    again = estimate(SC, u, zs, estimator=name, n_particles=200,
                     rng=np.random.default_rng(1), z0=z0)
    np.testing.assert_array_equal(res.mean, again.mean)
    prior = estimate(SC, u, zs, estimator=name, n_particles=200, rng=np.random.default_rng(1))
    assert prior.diagnostics["updates"] == T - 1
    np.testing.assert_allclose(prior.ess[0], 200, rtol=1e-9)


def test_estimate_default_estimator_is_the_scenarios():
    u, zs, _ = _flight(SC)
    assert estimate(SC, u, zs, rng=0).estimator == "mpf"  # "auto", linear dynamics
    assert estimate(SC.replace(estimator="pf"), u, zs, rng=0).estimator == "pf"


@pytest.mark.parametrize("policy, name", [("straight", "pf"), ("straight", "mpf")])
def test_estimate_reproduces_the_closed_loop(policy, name):
    # the same seed -> the run's filter stream, the same gate: identical estimates
    sc = SC.replace(estimator=name)
    run = run_closed_loop(sc, policy, rng=5)
    res = estimate(sc, run.u, run.z[1:], z0=run.z[0], rng=5)
    np.testing.assert_array_equal(res.mean, run.x_est)
    np.testing.assert_array_equal(res.cov, run.P)
    np.testing.assert_array_equal(res.ess, run.ess)
    for key in ESTIMATE_EVENTS:
        assert res.events[key] == run.events[key], key
    assert run.scenario["estimator"] == name


def test_estimate_gate_rejects_outliers_and_reinitialises():
    u, zs, z0 = _flight(SC)
    zs[1] = zs[2] = zs[1] + 1e4  # two readings no particle explains
    res = estimate(SC, u, zs, estimator="mpf", rng=0, z0=z0)
    assert res.events["measurement_outlier"] == 2
    assert res.events["filter_reinitialized"] == 1
    assert np.all(np.isfinite(res.mean))


@pytest.mark.parametrize("kw, exc, match", [
    (dict(controls=np.zeros((4, 2))), ShapeError, r"controls must have shape \(\*, 3\)"),
    (dict(controls=np.zeros(3)), ShapeError, "controls must have shape"),
    (dict(controls=np.zeros((0, 3)), measurements=np.zeros(0)), ShapeError, "at least one"),
    (dict(controls=np.full((4, 3), np.nan)), ShapeError, "controls must be finite"),
    (dict(measurements=np.zeros(5)), ShapeError, r"measurements must have shape \(T,\) = \(4,\)"),
    (dict(measurements=np.zeros((4, 1))), ShapeError, "measurements must have shape"),
    (dict(z0=[1.0, 2.0]), ShapeError, "z0"),
    (dict(estimator="ukf"), UnknownNameError, "valid: mpf, pf"),
    (dict(rng="0"), ParameterError, "rng must be a numpy.random.Generator"),
    (dict(n_particles=0), ParameterError, "n_particles"),
])
def test_estimate_bad_input(kw, exc, match):
    args = dict(controls=np.zeros((4, 3)), measurements=np.full(4, 1400.0), rng=0)
    args.update(kw)
    with pytest.raises(exc, match=match):
        estimate(SC, args.pop("controls"), args.pop("measurements"), **args)


def test_estimate_refuses_mpf_for_drag_dynamics():
    sc = SC.replace(dynamics="drag")
    with pytest.raises(ParameterError, match="is_linear"):
        estimate(sc, np.zeros((4, 3)), np.full(4, 1400.0), estimator="mpf", rng=0)


def test_package_face():
    assert sqp_tan.estimate is estimate
    assert sqp_tan.MarginalizedParticleFilter is MarginalizedParticleFilter


# ---------------------------------------------------------------- CLI
def test_cli_estimator_is_recorded(tmp_path, capsys):
    out = tmp_path / "o"
    code = cli.main(["run", "--T", "3", "--particles", "200", "--ns", "8", "--runs", "1",
                     "--estimator", "mpf", "--out", str(out), "--quiet", "--no-plots"])
    capsys.readouterr()
    assert code == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["scenario"]["estimator"] == "mpf"


def test_cli_rejects_unknown_estimator(capsys):
    assert cli.main(["run", "--estimator", "kalman"]) == 2
    assert "invalid choice: 'kalman'" in capsys.readouterr().err


def test_rng_takes_a_generator_a_seed_or_none():
    # SPEC 7: a Generator is used as it is, a seed reproduces, None draws fresh entropy
    from sqp_tan._validation import as_generator

    g = np.random.default_rng(5)
    assert as_generator(g) is g
    assert as_generator(7).integers(1 << 62) == np.random.default_rng(7).integers(1 << 62)
    a, b = as_generator(None), as_generator(None)
    assert isinstance(a, np.random.Generator) and a.integers(1 << 62) != b.integers(1 << 62)
    u, zs, _ = _flight(SC)
    assert np.all(np.isfinite(estimate(SC, u, zs, rng=None, n_particles=100).mean))
