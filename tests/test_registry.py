"""One registry shape for every kind of named variant, and the CLI's choices from it."""

from __future__ import annotations

import argparse

import pytest

from sqp_tan.cli import build_parser
from sqp_tan.compare.methods import METHODS
from sqp_tan.errors import UnknownNameError
from sqp_tan.estimation.estimators import ESTIMATORS
from sqp_tan.estimation.planning_set import PLANNING_SETS
from sqp_tan.estimation.resampling import RESAMPLERS
from sqp_tan.planning.fisher_models import FISHER_MODELS
from sqp_tan.planning.policies import POLICIES
from sqp_tan.planning.problem import FISHER_COSTS
from sqp_tan.planning.solvers import SOLVERS, Solver, check_solver, get_solver, solver_defaults
from sqp_tan.registry import Registry
from sqp_tan.world.dynamics import DYNAMICS
from sqp_tan.world.terrain import TERRAINS

ALL = {"terrain": TERRAINS, "dynamics": DYNAMICS, "policy": POLICIES,
       "Fisher cost": FISHER_COSTS, "fisher_model": FISHER_MODELS,
       "resampling scheme": RESAMPLERS, "planning_set": PLANNING_SETS,
       "estimator": ESTIMATORS, "solver": SOLVERS, "comparison method": METHODS}


@pytest.mark.parametrize("kind", sorted(ALL))
def test_every_registry_has_one_shape_and_one_wording(kind):
    reg = ALL[kind]
    assert isinstance(reg, Registry)
    assert reg.kind == kind
    assert len(reg) == len(reg.names()) > 0
    with pytest.raises(UnknownNameError) as info:
        reg.get("no-such-name")
    msg = str(info.value)
    assert msg.startswith(f"unknown {kind} 'no-such-name'; valid: {', '.join(reg.names())}")


def test_register_get_unregister_roundtrip():
    reg = Registry("widget", hint="(or a file)")
    reg.register("b", 2)

    @reg.register("a")
    def a():
        return 1

    assert reg.names() == ["a", "b"] and reg["a"] is a and "b" in reg and [] not in reg
    with pytest.raises(UnknownNameError, match=r"unknown widget 'c'; valid: a, b \(or a file\)"):
        reg["c"]
    del reg["b"]
    assert reg.names() == ["a"]
    with pytest.raises(TypeError, match="non-empty string"):
        reg.register("", 3)
    ordered = Registry("step", ordered=True)
    ordered.register("z", 0)
    ordered.register("a", 1)
    assert ordered.names() == ["z", "a"]


def _choices(parser: argparse.ArgumentParser, command: str, dest: str):
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return next(a.choices for a in sub.choices[command]._actions if a.dest == dest)


def test_cli_choices_come_from_the_registries():
    parser = build_parser()
    assert list(_choices(parser, "run", "solver")) == SOLVERS.names()
    assert list(_choices(parser, "run", "fisher_model")) == FISHER_MODELS.names()
    assert list(_choices(parser, "run", "estimator")) == ["auto", *ESTIMATORS.names()]
    assert list(_choices(parser, "run", "policy")) == [*POLICIES.names(), "both"]


def test_solver_registry_knows_the_subproblem_classes():
    assert not get_solver("osqp-raw").via_cvxpy and get_solver("OSQP").via_cvxpy
    assert get_solver("clarabel").qp_only is False
    with pytest.raises(Exception, match="'inv-pos' is an SOCP and solver 'osqp' solves QPs"):
        check_solver("osqp", socp=True, model="inv-pos")
    assert check_solver("clarabel", socp=True).name == "clarabel"
    with pytest.raises(UnknownNameError, match="solver 'gurobi-x' is not installed"):
        get_solver("gurobi-x")
    d = solver_defaults("osqp")
    d["eps_abs"] = 1.0  # a fresh copy: the registered defaults are not changed
    assert solver_defaults("osqp")["eps_abs"] == 1e-9
    assert solver_defaults("scs") == {}
    with pytest.raises(TypeError):
        get_solver("osqp").defaults["eps_abs"] = 1.0  # read-only mapping
    assert isinstance(get_solver("osqp"), Solver)
