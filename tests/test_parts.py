"""Scenario as composed frozen parts: flat keys, one source of defaults, round trips."""

from __future__ import annotations

import dataclasses
import json
import pickle

import numpy as np
import pytest

from sqp_tan.campaign import Campaign
from sqp_tan.campaign.scenario import KEYS, PARTS, RECORDED_KEYS, Scenario, load_scenario
from sqp_tan.errors import ParameterError, UnknownNameError
from sqp_tan.estimation.filter import FilterOptions
from sqp_tan.loop.provenance import run_provenance, scenario_hash
from sqp_tan.planning.options import SCPOptions
from sqp_tan.planning.policies import PlanRequest, SCPPlanner
from sqp_tan.planning.problem import Costs, ParticleOCP
from sqp_tan.planning.scp import solve_scp
from sqp_tan.world import WorldModel
from sqp_tan.world.dynamics import DYNAMICS, DoubleIntegrator, register_dynamics
from sqp_tan.world.measurement import Altimeter

#: a value other than the default for every key, grouped by nothing: each lands in its part
NON_DEFAULT = dict(dt=5.0, T=7, N=300, Ns=12, alpha=2.0, beta=1e-3, gamma=3e-2, seed=4,
                   runs=2, R=49.0, sigma_a=0.05, u_max=2.0, start=(100.0, -50.0),
                   target_xy=(4000.0, 20.0), fisher_weights=(1.0, 1.0, 1.0, 0.0, 0.0, 0.0),
                   fisher_cost="logdet", fisher_model="gauss-newton", solver="clarabel",
                   horizon=3, receding_window=5, planning_set="systematic", dynamics="drag",
                   drag=2e-4, resampling="stratified", ess_threshold=0.25, regularize=False,
                   scp_max_iter=9, seeded_starts=False)


def test_every_key_lands_in_its_part_and_reads_flat():
    sc = Scenario(**NON_DEFAULT)
    for key, value in NON_DEFAULT.items():
        part, name = KEYS[key]
        assert isinstance(getattr(sc, part), PARTS[part])
        got = getattr(getattr(sc, part), name)
        assert np.array_equal(getattr(sc, key), got), key
        if key not in ("start", "target_xy"):
            assert np.array_equal(np.asarray(got), np.asarray(value)), key
    assert sc.scp.max_iter == sc.scp_max_iter == 9
    assert tuple(sc.m0[:2]) == (100.0, -50.0)                  # start places the world's m0
    assert tuple(sc.costs.target[:2]) == (4000.0, 20.0)        # target_xy the costs' target
    with pytest.raises(dataclasses.FrozenInstanceError):
        sc.beta = 0.5
    with pytest.raises(AttributeError, match="no attribute 'betta'"):
        sc.betta  # noqa: B018


def test_the_defaults_are_the_parts_defaults():
    sc = Scenario.default()
    assert sc.world == WorldModel() and sc.costs == Costs() and sc.campaign == Campaign()
    assert sc.filter == FilterOptions() and sc.scp == SCPOptions()
    # the closed loop's SCP choices are SCPOptions' own defaults
    assert (SCPOptions().solver, SCPOptions().seeded_starts, SCPOptions().max_iter) == (
        sc.solver, sc.seeded_starts, sc.scp_max_iter)


@pytest.mark.parametrize("key, value, part", [
    ("ess_threshold", 0.0, lambda: FilterOptions(ess_threshold=0.0)),
    ("ess_threshold", True, lambda: FilterOptions(ess_threshold=True)),
    ("resampling", "magic", lambda: FilterOptions(resampling="magic")),
    ("regularize", 1, lambda: FilterOptions(regularize=1)),
    ("solver", "gurobi", lambda: SCPOptions(solver="gurobi")),
    ("fisher_model", "newton", lambda: SCPOptions(fisher_model="newton")),
    ("scp_max_iter", 0, lambda: SCPOptions(max_iter=0)),
    ("seeded_starts", "yes", lambda: SCPOptions(seeded_starts="yes")),
    ("dt", -1.0, lambda: WorldModel(dt=-1.0)),
    ("beta", -1.0, lambda: Costs(beta=-1.0)),
    ("Ns", 10**6, lambda: Campaign(Ns=10**6)),
])
def test_each_rule_is_the_parts_own(key, value, part):
    # a scenario refuses a bad key with exactly the message of the part that owns it
    with pytest.raises((ParameterError, UnknownNameError)) as from_part:
        part()
    with pytest.raises(type(from_part.value)) as from_scenario:
        Scenario(**{key: value})
    assert str(from_scenario.value) == str(from_part.value)


def test_parts_and_keys_compose():
    w = WorldModel(dt=5.0, sigma_a=0.1)
    sc = Scenario(world=w, T=3, dt=4.0)                     # a key wins over its part
    assert sc.dt == 4.0 and sc.sigma_a == 0.1 and sc.T == 3
    assert sc.replace(beta=0.5).world is sc.world           # untouched parts are shared
    sc2 = sc.replace(costs=Costs(alpha=3.0), N=100, Ns=10)
    assert (sc2.alpha, sc2.N, sc2.dt) == (3.0, 100, 4.0)
    with pytest.raises(ParameterError, match="world must be a WorldModel; got dict"):
        Scenario(world={"dt": 5.0})
    with pytest.raises(TypeError, match="speed"):
        Scenario(speed=3)


@pytest.mark.parametrize("part", [
    dict(filter=FilterOptions(tempering=False)),
    dict(scp=SCPOptions(tol_grad=1e-3)),
])
def test_a_part_option_the_scenario_cannot_record_is_refused(part):
    (name, value), = part.items()
    changed = next(f.name for f in dataclasses.fields(value)
                   if getattr(value, f.name) != getattr(type(value)(), f.name))
    with pytest.raises(ParameterError, match=f"records only .* {name} part.*{changed}"):
        Scenario(**part)


def test_equal_scenarios_compare_equal_and_pickle():
    sc = Scenario(**NON_DEFAULT)
    assert sc == Scenario(**NON_DEFAULT) and hash(sc) == hash(Scenario(**NON_DEFAULT))
    assert sc != sc.replace(beta=2e-3)
    back = pickle.loads(pickle.dumps(sc))
    assert back == sc and back.to_dict() == sc.to_dict() and back.beta == sc.beta


def test_toml_round_trip_gives_an_equal_scenario(tmp_path):
    (tmp_path / "a.toml").write_text(Scenario(**NON_DEFAULT).to_toml())
    first = load_scenario(tmp_path / "a.toml")
    first.to_toml(tmp_path / "b.toml")
    second = load_scenario(tmp_path / "b.toml")
    assert second == first and second.to_dict() == first.to_dict()
    # Q given explicitly (not derived from sigma_a) is written and read back too
    q = first.replace(Q=np.diag([1.0, 1.0, 1.0, 0.01, 0.01, 0.01]))
    q.to_toml(tmp_path / "q.toml")
    assert load_scenario(tmp_path / "q.toml") == q


def test_summary_scenario_round_trips(tmp_path):
    from sqp_tan.campaign.runner import run_campaign

    sc = Scenario.default(T=3, dt=20.0, N=200, Ns=8, runs=1, seed=3, beta=0.0)
    run_campaign(sc, ("straight",), tmp_path / "out", progress=False)
    scen = json.loads((tmp_path / "out" / "summary.json").read_text())["scenario"]
    assert {"terrain_source", "scenario_hash"} <= set(scen)
    back = load_scenario(**scen)
    # the summary records what "auto" resolved to: the estimator of linear dynamics, the
    # mpf, and its own planning-set rule
    assert scen["estimator"] == "mpf" and sc.estimator == "auto"
    assert scen["planning_set"] == "systematic" and sc.planning_set == "auto"
    assert back == sc.replace(estimator="mpf", planning_set="systematic")
    assert scenario_hash(back) == scenario_hash(sc)
    assert back.to_dict() == {k: v for k, v in scen.items() if k not in RECORDED_KEYS}
    assert scenario_hash(back) == scen["scenario_hash"]
    with pytest.raises(ParameterError, match="unknown scenario key"):
        load_scenario(**scen, terrain_sauce="x")


def test_the_run_digests_are_those_of_the_flat_scenario():
    # computed with the flat Scenario of the previous release (commit 487254f):
    # run_provenance(Scenario.default(T=6, N=1500, Ns=20, runs=3, seed=5)), whose SCP cap
    # was 30; so run files written before the parts existed keep their hash and a
    # campaign with that cap resumes them
    # (the estimator named: the flat release's default, "auto" is the mpf now)
    small = dict(T=6, N=1500, Ns=20, runs=3, seed=5, estimator="pf")
    p = run_provenance(Scenario.default(**small, scp_max_iter=30))
    assert (p["scenario"], p["options"]) == ("d408e43dc27a8222", "2d307aaea2f10b2c")
    # the default cap is now 50: a changed setting, so a changed scenario digest
    now = run_provenance(Scenario.default(**small))
    assert now["scenario"] != p["scenario"] and now["options"] == p["options"]
    # the options digest does not move with the defaults of the keyed SCP fields
    assert run_provenance(Scenario.default(seeded_starts=False))["options"] == p["options"]


def _ocp_inputs(sc, rng):
    parts = sc.m0 + rng.normal(size=(sc.Ns, 6)) * np.sqrt(np.diag(sc.P0))
    noise = sc.dynamics_model().sample_noise(rng, (sc.T, sc.Ns))
    return parts, np.full(sc.Ns, 1 / sc.Ns), noise, sc.P0


def test_ocp_and_planner_take_parts_and_a_scenario_alike():
    sc = Scenario.default(T=4, Ns=6, beta=2e-3)
    parts, w, noise, P = _ocp_inputs(sc, np.random.default_rng(7))
    dyn, meas = sc.dynamics_model(), Altimeter(sc.terrain_model(), sc.R)
    a = ParticleOCP(sc, parts, w, noise, P)
    b = ParticleOCP(sc.costs, parts, w, noise, P, dynamics=dyn, measurement=meas)
    u = a.straight_guidance()
    assert a.cost(u) == b.cost(u) and a.scenario is sc and b.scenario is None
    with pytest.raises(ParameterError, match="needs dynamics= and measurement="):
        ParticleOCP(sc.costs, parts, w, noise, P)
    # solve_scp with no options solves as the closed loop's planner does
    req = PlanRequest(step=0, particles=parts, weights=w, noise=noise, P=P,
                      warm_start=None, seeded=True)
    plan = SCPPlanner(sc)(req)
    res = solve_scp(a, u)
    assert np.array_equal(plan.u, res.u) and plan.nit == res.nit
    mine = SCPPlanner(sc.costs, sc.scp, dynamics=dyn, measurement=meas,
                      fisher_steps=sc.campaign.fisher_steps)(req)
    assert np.array_equal(mine.u, plan.u)


def test_a_dynamics_factory_gets_the_world():
    seen = []

    @register_dynamics("recording-integrator")
    def _rec(world):
        seen.append(world)
        return DoubleIntegrator(world.dt, world.Q)

    try:
        sc = Scenario.default(dynamics="recording-integrator", dt=4.0)
        assert sc.dynamics_model().dt == 4.0
        assert seen and all(isinstance(x, WorldModel) for x in seen) and seen[-1] is sc.world
    finally:
        del DYNAMICS["recording-integrator"]
