"""What a campaign says about its estimator: the planning-set rule it pairs with,
its record in the run files and ``summary.json``, and the converged-filter yardstick
(``converged_n``) with its line in the RMSE figure."""

from __future__ import annotations

import json

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pytest

from sqp_tan import cli, run_campaign
from sqp_tan.campaign.plots import plot_rmse
from sqp_tan.campaign.runner import run_seed
from sqp_tan.campaign.scenario import Scenario, load_scenario
from sqp_tan.errors import ParameterError, UnknownNameError
from sqp_tan.estimation.estimators import ESTIMATORS, planning_set_rule, register_estimator
from sqp_tan.loop.closed_loop import run_closed_loop
from sqp_tan.loop.fixed_flight import converged_errors, converged_stream
from sqp_tan.loop.provenance import scenario_hash
from sqp_tan.loop.record import RunResult

SC = Scenario.default(T=3, N=200, Ns=8, runs=2)


# ---------------------------------------------------------------- the pairing
@pytest.mark.parametrize("estimator, planning_set, rule", [
    ("pf", "auto", "most_likely"),
    ("mpf", "auto", "systematic"),
    ("pf", "systematic", "systematic"),
    ("mpf", "most_likely", "most_likely"),
])
def test_planning_set_rule_resolves_auto_to_the_estimators_own(estimator, planning_set, rule):
    sc = SC.replace(estimator=estimator, planning_set=planning_set)
    assert planning_set_rule(sc) == rule


def test_auto_is_the_default_and_hashes_as_the_rule_it_means():
    assert SC.planning_set == "auto" and SC.estimator == "auto"
    # the "auto" estimator of linear dynamics is the mpf, and hashes as it
    assert scenario_hash(SC) == scenario_hash(SC.replace(estimator="mpf"))
    assert scenario_hash(SC) == scenario_hash(SC.replace(planning_set="systematic"))
    pf = SC.replace(estimator="pf")
    assert scenario_hash(pf) == scenario_hash(pf.replace(planning_set="most_likely"))
    mpf = SC.replace(estimator="mpf")
    assert scenario_hash(mpf) == scenario_hash(mpf.replace(planning_set="systematic"))
    assert scenario_hash(mpf) != scenario_hash(mpf.replace(planning_set="most_likely"))


def test_planning_set_validation_names_auto():
    with pytest.raises(UnknownNameError,
                       match=r"valid: most_likely, most_likely_resampled, systematic \(or 'auto'"):
        Scenario(planning_set="best")
    with pytest.raises(UnknownNameError, match="unknown planning_set 'best'"):
        register_estimator("bad-rule", planning_set="best")
    assert "bad-rule" not in ESTIMATORS


def test_auto_survives_the_toml_round_trip(tmp_path):
    path = tmp_path / "s.toml"
    SC.replace(estimator="mpf").to_toml(path)
    assert 'planning_set = "auto"' in path.read_text()
    assert load_scenario(path).planning_set == "auto"


def test_the_closed_loop_plans_with_the_resolved_rule():
    # an mpf run with "auto" is the run with "systematic", not the one with "most_likely"
    mpf = SC.replace(estimator="mpf")
    auto = run_closed_loop(mpf, "fisher", rng=run_seed(mpf, 0))
    sys_ = run_closed_loop(mpf.replace(planning_set="systematic"), "fisher",
                           rng=run_seed(mpf, 0))
    ml = run_closed_loop(mpf.replace(planning_set="most_likely"), "fisher",
                         rng=run_seed(mpf, 0))
    np.testing.assert_array_equal(auto.u, sys_.u)
    assert not np.array_equal(auto.u, ml.u)
    assert auto.scenario["planning_set"] == "systematic"


# ---------------------------------------------------------------- the records
@pytest.mark.parametrize("name, cls", [("pf", "ParticleFilter"),
                                       ("mpf", "MarginalizedParticleFilter")])
def test_run_file_records_the_estimator(tmp_path, name, cls):
    sc = SC.replace(estimator=name)
    run = run_closed_loop(sc, "straight", rng=run_seed(sc, 1), run_index=1)
    back = RunResult.load(run.save(tmp_path / "r.npz"))
    rec = back.estimator
    assert rec == run.estimator
    assert (rec["name"], rec["class"], rec["n_particles"]) == (name, cls, sc.N)
    assert rec["planning_set"] == planning_set_rule(sc)
    assert rec["options"]["ess_threshold"] == sc.ess_threshold
    assert rec["diagnostics"]["updates"] == int(run.measured.sum())
    assert rec["diagnostics"]["resamples"] >= int(run.resampled.sum())
    if name == "mpf":
        P = np.asarray(rec["extra"]["linear_cov"])
        np.testing.assert_allclose(rec["extra"]["linear_std"], np.sqrt(np.diag(P)), rtol=1e-12)
    else:
        assert "extra" not in rec


def test_a_run_file_without_an_estimator_record_loads(tmp_path):
    run = run_closed_loop(SC, "straight", rng=3)
    path = run.save(tmp_path / "r.npz")
    with np.load(path) as f:
        arrays = {k: f[k] for k in f.files if k != "estimator_json"}
    np.savez(path, **arrays)
    assert RunResult.load(path).estimator == {}


@pytest.fixture(scope="module")
def mpf_campaign(tmp_path_factory):
    """A tiny mpf campaign with the converged yardstick at a tiny N."""
    out = tmp_path_factory.mktemp("conv") / "out"
    sc = SC.replace(estimator="mpf", converged_n=300)
    res = run_campaign(sc, ("fisher", "straight"), out, progress=False)
    return sc, res


def test_summary_records_the_estimator(mpf_campaign):
    sc, res = mpf_campaign
    s = json.loads((res.out / "summary.json").read_text())
    assert s["scenario"]["planning_set"] == "systematic"
    for policy, files in res.run_files.items():
        runs = [RunResult.load(f) for f in files]
        e = s["policies"][policy]["estimator"]
        assert (e["name"], e["class"], e["n_particles"]) == ("mpf",
                                                             "MarginalizedParticleFilter", sc.N)
        assert e["planning_set"] == "systematic"
        assert e["diagnostics"]["updates"] == sum(int(r.measured.sum()) for r in runs)
        assert e["resampled_steps"] == sum(int(r.resampled.sum()) for r in runs)
        ess = np.concatenate([r.ess for r in runs])
        assert e["ess_after_update"]["min"] == pytest.approx(ess.min(), rel=1e-12)
        assert e["ess_after_update"]["median"] == pytest.approx(np.median(ess), rel=1e-12)
        stds = np.median([r.estimator["extra"]["linear_std"] for r in runs], axis=0)
        np.testing.assert_allclose(e["linear_std_final_median"], stds, rtol=1e-12)


# ---------------------------------------------------------------- the yardstick
def test_converged_yardstick_is_the_rerun_on_each_flight(mpf_campaign):
    sc, res = mpf_campaign
    s = res.summary
    for policy, files in res.run_files.items():
        conv = s["policies"][policy]["converged"]
        assert (conv["n_particles"], conv["estimator"], conv["runs"]) == (300, "mpf", 2)
        E = np.stack([converged_errors(sc, RunResult.load(f), 300) for f in files])
        rmse_h = np.sqrt(np.mean(E[..., 0] ** 2 + E[..., 1] ** 2, axis=0))
        np.testing.assert_allclose(conv["rmse"]["horizontal"], rmse_h, rtol=1e-12)
        np.testing.assert_allclose(conv["rmse"]["x1"], np.sqrt(np.mean(E[..., 0] ** 2, 0)),
                                   rtol=1e-12)
        assert conv["rmse_horizontal_final"] == pytest.approx(rmse_h[-1], rel=1e-12)
        # a re-run, not the run's own estimate
        assert not np.allclose(conv["rmse"]["horizontal"], s["policies"][policy]["rmse"]
                               ["horizontal"], rtol=1e-6)


def test_converged_stream_is_its_own():
    ss = run_seed(SC, 2)
    run_draws = [np.random.default_rng(c).standard_normal(3) for c in ss.spawn(3)]
    own = converged_stream(SC.seed, 2).standard_normal(3)
    assert all(not np.array_equal(own, d) for d in run_draws)
    np.testing.assert_array_equal(own, converged_stream(SC.seed, 2).standard_normal(3))


def test_converged_n_does_not_touch_the_runs(mpf_campaign, tmp_path):
    sc, res = mpf_campaign
    assert scenario_hash(sc) == scenario_hash(sc.replace(converged_n=None))
    assert "converged_n" not in sc.replace(converged_n=None).to_dict()
    # off: no converged entry; the run files are reused
    again = run_campaign(sc.replace(converged_n=None), ("fisher", "straight"), res.out,
                         progress=False)
    assert again.reused == 4 and again.computed == 0
    assert all("converged" not in p for p in again.summary["policies"].values())


@pytest.mark.parametrize("bad", [0, -5, 2.5, "many", True])
def test_converged_n_is_validated(bad):
    with pytest.raises(ParameterError, match="converged_n"):
        SC.replace(converged_n=bad)


def test_rmse_figure_draws_the_converged_line(mpf_campaign):
    _, res = mpf_campaign
    fig = plot_rmse(res.summary)
    labels = [t.get_text() for t in fig.axes[1].get_legend().get_texts()]
    assert "fisher converged filter (N=300)" in labels
    assert "straight converged filter (N=300)" in labels
    line = next(ln for ln in fig.axes[0].get_lines()
                if ln.get_label() == "fisher converged filter (N=300)")
    np.testing.assert_allclose(line.get_ydata(),
                               res.summary["policies"]["fisher"]["converged"]["rmse"]["x1"])
    without = {k: {kk: vv for kk, vv in v.items() if kk != "converged"}
               for k, v in res.summary["policies"].items()}
    fig2 = plot_rmse({**res.summary, "policies": without})
    assert not any("converged" in t.get_text()
                   for t in fig2.axes[1].get_legend().get_texts())


def test_cli_converged_n_flag():
    args = cli.build_parser().parse_args(["run", "--converged-n", "500"])
    from sqp_tan.cli.commands import _scenario

    sc, _ = _scenario(args)
    assert sc.converged_n == 500
    assert cli.build_parser().parse_args(["run"]).converged_n is None
