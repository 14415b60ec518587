"""Fisher models as strategies: the registry, a user's model, and the SOCP guard."""

from __future__ import annotations

import numpy as np
import pytest

from sqp_tan.campaign.scenario import Scenario
from sqp_tan.errors import ParameterError, UnknownNameError
from sqp_tan.planning.fisher_models import (
    FISHER_MODELS,
    GaussNewton,
    fisher_model_names,
    get_fisher_model,
    register_fisher_model,
    resolve_fisher_model,
)
from sqp_tan.planning.options import SCPOptions
from sqp_tan.planning.scp import solve_scp


def test_registry_names_and_errors():
    assert fisher_model_names() == ["auto", "bfgs", "exact", "exact-abs", "gauss-newton",
                                    "hessian", "inv-pos", "linear"]
    with pytest.raises(UnknownNameError, match="unknown fisher_model 'newton'; valid: auto, "):
        SCPOptions(fisher_model="newton")
    with pytest.raises(UnknownNameError, match="unknown fisher_model 'newton'; valid: auto, bfgs"):
        Scenario(fisher_model="newton")  # validated once, by the scenario's SCPOptions
    with pytest.raises(ParameterError, match="'inv-pos' is an SOCP"):
        SCPOptions(fisher_model="inv-pos", solver="osqp")
    with pytest.raises(TypeError, match="named FisherModel subclass"):
        register_fisher_model(int)


def test_a_registered_model_is_usable_by_name_everywhere(make_ocp):
    @register_fisher_model
    class Copy(GaussNewton):
        name = "gn-copy"

    try:
        assert "gn-copy" in FISHER_MODELS and get_fisher_model("gn-copy").name == "gn-copy"
        Scenario(fisher_model="gn-copy")                       # validated by the registry
        ocp = make_ocp(beta=2e-3)
        a = solve_scp(ocp, fisher_model="gn-copy", seeded_starts=False)
        b = solve_scp(ocp, fisher_model="gauss-newton", seeded_starts=False)
        np.testing.assert_array_equal(a.u, b.u)                # the same strategy
        assert a.nit == b.nit
    finally:
        FISHER_MODELS.unregister("gn-copy")
    assert "gn-copy" not in fisher_model_names()


@pytest.mark.parametrize("kw, expected", [
    (dict(), "exact-abs"),                                      # default map, trace cost
    (dict(dynamics="drag", drag=3e-4), "hessian"),              # nonlinear dynamics
    (dict(fisher_cost="logdet"), "hessian"),                    # s not linear in J
])
def test_auto_uses_the_exact_hessian_exactly_where_it_exists(make_ocp, kw, expected):
    ocp = make_ocp(beta=2e-3, T=5, ns=8, **kw)
    assert resolve_fisher_model("auto", ocp).name == expected
    assert resolve_fisher_model("hessian", ocp).name == "hessian"   # others stand for themselves
    a = solve_scp(ocp, fisher_model="auto", max_iter=12)
    b = solve_scp(ocp, fisher_model=expected, max_iter=12)
    assert a.fisher_model == expected
    np.testing.assert_array_equal(a.u, b.u)                     # the same iterates
    assert a.nit == b.nit and a.cost == b.cost


def test_auto_falls_back_on_a_terrain_without_third_derivatives(make_ocp):
    from sqp_tan.world.terrain import Terrain

    class Bowl(Terrain):        # height, gradient and Hessian only
        def _evaluate(self, x, y, order):
            H = np.zeros(x.shape + (2, 2))
            H[..., 0, 0] = H[..., 1, 1] = 2e-5
            return 100.0 + 1e-5 * (x**2 + y**2), np.stack([2e-5 * x, 2e-5 * y], -1), H

    ocp = make_ocp(beta=2e-3, T=5, ns=8)
    ocp.measurement.terrain = Bowl()
    assert not ocp.supports_exact_hessian
    assert resolve_fisher_model("auto", ocp).name == "hessian"


@pytest.mark.parametrize("name", ["linear", "gauss-newton", "hessian", "exact", "exact-abs",
                                  "bfgs", "auto"])
def test_each_model_builds_a_convex_model_whose_gradient_is_the_true_one(make_ocp, name):
    ocp = make_ocp(beta=2e-3, T=5, ns=8)
    u = ocp.straight_guidance()
    ev = ocp.evaluate(u)
    model = get_fisher_model(name)
    m = model.build(ocp, ev, model.start(ocp, u, ev))
    # d value / d d at 0, unscaled to u: c0 / sig * (2 P^T q + c) = true gradient
    g_model = m.c0 / m.sig * (2 * m.P.T @ m.q + m.c)
    if name == "linear" or name == "gauss-newton" or name == "bfgs":
        np.testing.assert_allclose(g_model, ev.grad, rtol=1e-8, atol=1e-10 * np.abs(ev.grad).max())
    else:   # the total-Hessian form keeps the true gradient in c
        np.testing.assert_allclose(m.c * m.c0 / m.sig, ev.grad, rtol=1e-12)
    H = 2 * m.P.T @ m.P
    assert np.linalg.eigvalsh(H).min() >= -1e-10 * np.abs(H).max()   # convex
