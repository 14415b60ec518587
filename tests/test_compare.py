"""Tests of the solver comparison (sqp_tan.compare) on the small instance."""

import argparse

import numpy as np
import pytest

from sqp_tan import compare
from sqp_tan.compare import (
    load_instances,
    run_comparison,
    save_instances,
    small_instance,
    summarize_goals,
)

BASE = ["scp-osqp-hessian", "scp-clarabel-hessian", "slsqp"]


@pytest.fixture(scope="module")
def ocp():
    return small_instance(beta=1e-2, seed=3)


def test_small_instance_shape(ocp):
    assert ocp.n == 5 and ocp.particles.shape == (10, 6)
    np.testing.assert_allclose(ocp.weights.sum(), 1.0, rtol=0, atol=1e-12)
    assert ocp.beta == 1e-2


def test_end_to_end_scp_and_scipy(ocp, tmp_path):
    rows = run_comparison([ocp], methods=BASE, repeats=2, out_dir=tmp_path, progress=False)
    assert [r["method"] for r in rows] == BASE
    for r in rows:
        assert np.isfinite(r["cost"]) and r["success"], r
        assert r["time_s"] > 0 and r["repeats"] == 2
        # every method improves on the straight start, and the ratios are to the best
        assert r["cost"] <= ocp.cost(ocp.straight_guidance()) * (1 + 1e-12)
        np.testing.assert_allclose(r["ratio"] * r["best_cost"], r["cost"], rtol=1e-12)
    # SCP reaches the best cost of the group closely
    scp = [r for r in rows if r["family"] == "scp"]
    assert max(r["rel_gap"] for r in scp) < 1e-6
    for ext in ("csv", "md", "png"):
        assert (tmp_path / f"compare.{ext}").stat().st_size > 0
    text = (tmp_path / "compare.md").read_text()
    assert "scp-osqp-hessian" in text and "Goal" in text
    back = compare.read_rows(tmp_path / "compare.csv")
    np.testing.assert_array_equal([r["cost"] for r in back], [r["cost"] for r in rows])
    assert [r["success"] for r in back] == [r["success"] for r in rows]


def test_unknown_method_lists_valid(ocp):
    with pytest.raises(ValueError, match="valid: .*scp-osqp-hessian"):
        run_comparison([ocp], methods=["nope"], progress=False)


def test_save_load_roundtrip(ocp, tmp_path):
    p = save_instances(tmp_path / "inst.npz", [ocp])
    (back,) = load_instances(p)
    assert back.name == ocp.name and back.beta == ocp.beta
    np.testing.assert_array_equal(back.noise, ocp.noise)
    u = ocp.straight_guidance() + 0.1
    np.testing.assert_allclose(back.cost(u), ocp.cost(u), rtol=1e-13)


def test_cli_parser_registration():
    p = argparse.ArgumentParser()
    sub = p.add_subparsers(dest="command")
    compare.add_compare_parser(sub)
    args = p.parse_args(["compare", "--beta", "1e-3,1e-2", "--steps", "0,5", "--small-only"])
    assert args.beta == [1e-3, 1e-2] and args.steps == [0, 5] and args.small_only
    assert args.func is compare.compare_command


@pytest.mark.casadi
class TestCasadi:
    @pytest.fixture(autouse=True)
    def _casadi(self):
        pytest.importorskip("casadi")

    @pytest.mark.parametrize("formulation", ["condensed", "lifted"])
    def test_symbolic_cost_matches(self, ocp, formulation):
        prob = compare.build_casadi_problem(ocp, formulation, "lbfgs")
        rng = np.random.default_rng(0)
        for _ in range(5):
            u = rng.uniform(-ocp.u_max, ocp.u_max, ocp.shape)
            np.testing.assert_allclose(prob.cost(ocp, u), ocp.cost(u), rtol=1e-9)
            # the Fisher term alone (alpha = gamma = 0), which the total could hide
            p = prob.parameters(ocp)
            for k in ("alpha", "gamma"):
                p[prob.layout[k][0]] = 0.0
            fisher = float(prob.cost_function(u.ravel(), p))
            np.testing.assert_allclose(fisher, ocp.evaluate(u).fisher, rtol=1e-9)

    def test_lifted_initial_guess_is_feasible(self, ocp):
        import casadi as ca

        prob = compare.build_casadi_problem(ocp, "lifted", "lbfgs")
        x0 = prob.initial_guess(ocp, ocp.straight_guidance())
        g = prob.solver.get_function("nlp_g")(x0, prob.parameters(ocp))
        assert float(ca.norm_inf(g)) < 1e-8

    def test_end_to_end_ipopt_agrees_with_scp(self, ocp):
        methods = ["scp-osqp-hessian", "ipopt-condensed-exact", "ipopt-condensed-exact@scp"]
        rows = run_comparison([ocp], methods=methods, repeats=1, progress=False)
        by = {r["method"]: r for r in rows}
        assert all(r["success"] for r in rows), rows
        scp, warm = by["scp-osqp-hessian"]["cost"], by["ipopt-condensed-exact@scp"]["cost"]
        np.testing.assert_allclose(scp, warm, rtol=1e-4)
        np.testing.assert_allclose(scp, by["ipopt-condensed-exact"]["cost"], rtol=1e-4)
        goals = summarize_goals(rows)
        assert goals[0]["ipopt_method"] == "ipopt-condensed-exact"
        assert by["ipopt-condensed-exact"]["build_s"] > 0
