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


# ----------------------------------------------------------------------------- gridded maps
def _cropped_jacksboro(tmp_path, ny=70, nx=85):
    """A real DEM small enough for a quick CasADi build: the Jacksboro map's
    south-west corner (about 6 km x 5 km at 74 m spacing), as a ``.npz``."""
    from sqp_tan.world.grid_files import save_terrain_npz
    from sqp_tan.world.terrain_io import load_terrain

    full = load_terrain("jacksboro")
    path = tmp_path / "jacksboro_sw.npz"
    save_terrain_npz(path, full.x[:nx], full.y[:ny], full.z[:ny, :nx])
    return path


@pytest.mark.casadi
class TestCasadiGrid:
    @pytest.fixture(autouse=True)
    def _casadi(self):
        pytest.importorskip("casadi")

    @pytest.fixture(scope="class")
    def dem_ocp(self, tmp_path_factory):
        path = _cropped_jacksboro(tmp_path_factory.mktemp("dem"))
        return small_instance(beta=1e-2, seed=3, terrain=str(path))

    def test_grid_interpolant_is_the_terrain(self):
        import casadi as ca

        from sqp_tan.compare.casadi_model import casadi_height, grid_interpolant
        from sqp_tan.world.dem import GridTerrain

        rng = np.random.default_rng(7)
        x, y = np.linspace(0.0, 1500.0, 16), np.linspace(-400.0, 600.0, 11)
        ter = GridTerrain(x, y, 100.0 + 30.0 * rng.standard_normal((y.size, x.size)))
        pts = np.column_stack([rng.uniform(x[0], x[-1], 300), rng.uniform(y[0], y[-1], 300)])
        xy = ca.SX.sym("xy", 2)
        for fun in (grid_interpolant(ter),
                    # CasADi's own fit of the nodes: the same not-a-knot spline
                    ca.interpolant("fit", "bspline", [x, y], ter.z.ravel(order="C"))):
            hs = fun(xy)
            f = ca.Function("f", [xy], [hs, ca.gradient(hs, xy), ca.hessian(hs, xy)[0]])
            h, g, H = (np.asarray(v) for v in f.map(pts.shape[0])(pts.T))
            h0, g0, H0 = ter.evaluate(pts, order=2)
            np.testing.assert_allclose(h.ravel(), h0, rtol=1e-10)
            np.testing.assert_allclose(g.T, g0, rtol=0, atol=1e-10 * np.abs(g0).max())
            np.testing.assert_allclose(H.T.reshape(-1, 2, 2), H0, rtol=0,
                                       atol=1e-10 * np.abs(H0).max())
        # off the map the model clamps, as GridTerrain's default policy does
        off = np.array([[-300.0, 100.0], [800.0, 900.0], [2000.0, -1000.0]])
        clamp = ca.Function("c", [xy], [casadi_height(ter, xy[0], xy[1])])
        np.testing.assert_allclose(np.asarray(clamp.map(3)(off.T)).ravel(),
                                   ter.evaluate(off, order=0)[0], rtol=1e-12)

    def test_dem_instance_ipopt_agrees_with_scp(self, dem_ocp):
        from sqp_tan.world.dem import GridTerrain

        assert isinstance(dem_ocp.measurement.terrain, GridTerrain)
        prob = compare.build_casadi_problem(dem_ocp, "condensed", "exact")
        u = np.random.default_rng(0).uniform(-dem_ocp.u_max, dem_ocp.u_max, dem_ocp.shape)
        np.testing.assert_allclose(prob.cost(dem_ocp, u), dem_ocp.cost(u), rtol=1e-10)
        rows = run_comparison([dem_ocp], methods=["scp-osqp-hessian", "ipopt-condensed-exact"],
                              repeats=1, progress=False)
        by = {r["method"]: r for r in rows}
        assert all(r["success"] for r in rows), rows
        np.testing.assert_allclose(by["scp-osqp-hessian"]["cost"],
                                   by["ipopt-condensed-exact"]["cost"], rtol=1e-6)

    def test_polish_keeps_the_better_answer(self, dem_ocp):
        from sqp_tan.planning.scp import solve_scp

        plain = solve_scp(dem_ocp)
        assert plain.polish is None
        # a stopped-early SCP leaves room for IPOPT, which must then win
        short = solve_scp(dem_ocp, max_iter=1, polish="ipopt")
        p = short.polish
        assert p["kept"] == "ipopt" and p["ipopt_success"]
        assert p["ipopt_cost"] < p["scp_cost"] and short.cost == p["ipopt_cost"]
        np.testing.assert_allclose(short.cost, plain.cost, rtol=1e-6)
        assert short.timings["polish_s"] > 0 and short.nit == 1
        # from a converged SCP the kept answer is the lower of the two, exactly
        full = solve_scp(dem_ocp, polish="ipopt")
        q = full.polish
        assert full.cost == min(q["scp_cost"], q["ipopt_cost"])
        assert q["scp_cost"] == plain.cost


def test_polish_option_is_validated():
    from sqp_tan.errors import ParameterError
    from sqp_tan.planning.options import SCPOptions

    with pytest.raises(ParameterError, match="polish must be None or one of 'ipopt'"):
        SCPOptions(polish="snopt")
    assert SCPOptions().polish is None


def test_polish_without_casadi_names_the_extra(monkeypatch):
    import importlib.util

    from sqp_tan.planning.options import SCPOptions

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "casadi" else real(name, *a))
    with pytest.raises(ImportError, match=r"compare extra.*pip install sqp_tan\[compare\]"):
        SCPOptions(polish="ipopt")
