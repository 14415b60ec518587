"""SymbolicDynamics: derived derivatives equal the hand-written ones; the model flies
in the filters, the SCP, the PCRB and a campaign; the fixed-wing aircraft's PCRB
matches an extended Kalman filter's information on a plane."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

casadi = pytest.importorskip("casadi")

from sqp_tan.errors import ParameterError, ShapeError  # noqa: E402
from sqp_tan.world.derivative_check import check_dynamics  # noqa: E402
from sqp_tan.world.dynamics import (  # noqa: E402
    DYNAMICS,
    DoubleIntegrator,
    DragDoubleIntegrator,
    acceleration_noise_cov,
)
from sqp_tan.world.fixed_wing import (  # noqa: E402
    FixedWing,
    fixed_wing_noise_cov,
    fixed_wing_prior,
)
from sqp_tan.world.symbolic import SymbolicDynamics  # noqa: E402

DT = 10.0
Q6 = acceleration_noise_cov(DT, 0.03)
METHODS = ("step", "jac_x", "jac_u", "jac_x_dx", "jac_x_du")


def _xdot(x, u):
    return casadi.vertcat(x[3:], u)


def _drag_step(c):
    def f(x, u):
        v = x[3:]
        acc = u - c * casadi.norm_2(v) * v
        return casadi.vertcat(x[:3] + DT * v + 0.5 * DT**2 * acc, v + DT * acc)
    return f


def _points(rng, n=40):
    X = rng.standard_normal((n, 6)) * np.array([1000, 1000, 1000, 50, 50, 50.0])
    return X, rng.standard_normal((n, 3)) * 3.0


def _rel(a, b):
    return float(np.max(np.abs(a - b)) / max(1.0, float(np.max(np.abs(b)))))


@pytest.mark.parametrize("backend", ["compiled", "casadi"])
@pytest.mark.parametrize("case", ["integrator-rk4", "integrator-discrete", "drag"])
def test_derived_equal_hand_written(case, backend):
    rng = np.random.default_rng(11)
    if case == "drag":
        sym = SymbolicDynamics(_drag_step(3e-4), 6, 3, DT, Q6, backend=backend)
        ref = DragDoubleIntegrator(DT, Q6, drag=3e-4)
    else:
        ref = DoubleIntegrator(DT, Q6)
        if case == "integrator-rk4":
            sym = SymbolicDynamics(_xdot, 6, 3, DT, Q6, time="continuous", backend=backend)
        else:
            sym = SymbolicDynamics(lambda x, u: ref.F @ x + ref.B @ u, 6, 3, DT, Q6,
                                   backend=backend)
    X, U = _points(rng)
    for u in (U, U[0]):          # per-particle and shared controls
        for name in METHODS:
            a, b = getattr(sym, name)(X, u), getattr(ref, name)(X, u)
            assert a.shape == b.shape
            assert _rel(a, b) <= 1e-12, (name, _rel(a, b))
    assert sym.is_linear == ref.is_linear
    if ref.is_linear:
        assert _rel(sym.F, ref.F) <= 1e-12 and _rel(sym.B, ref.B) <= 1e-12


def test_shapes_broadcast_and_errors():
    sym = SymbolicDynamics(_drag_step(1e-4), 6, 3, DT, Q6)
    rng = np.random.default_rng(2)
    X = rng.standard_normal((4, 5, 6)) * 50
    assert sym.jac_x_dx(X, np.zeros(3)).shape == (4, 5, 6, 6, 6)
    assert sym.jac_u(X[0, 0], np.zeros((7, 3))).shape == (7, 6, 3)
    assert sym.step(X[0, 0], np.zeros(3)).shape == (6,)
    with pytest.raises(ShapeError):
        sym.step(np.zeros(5), np.zeros(3))
    with pytest.raises(ShapeError):
        SymbolicDynamics(lambda x, u: x[:4], 6, 3, DT, Q6)
    with pytest.raises(ParameterError):
        SymbolicDynamics(_xdot, 6, 3, DT, Q6, time="hybrid")
    with pytest.raises(ParameterError):
        SymbolicDynamics(_xdot, 6, 3, DT, Q6, backend="gpu")
    # affine (a constant drift) is not linear: the linear paths would drop the drift
    drift = SymbolicDynamics(lambda x, u: casadi.vertcat(x[:3] + 1.0, x[3:] + u), 6, 3, DT, Q6)
    assert not drift.is_linear and not hasattr(drift, "F")


def test_other_state_sizes_and_pickle():
    # a 2-state pendulum with 1 control, continuous time, Euler
    def pend(x, u):
        return casadi.vertcat(x[1], -casadi.sin(x[0]) + u[0])

    sym = SymbolicDynamics(pend, 2, 1, 0.1, 1e-4 * np.eye(2), time="continuous",
                           integrator="euler", substeps=3)
    rep = check_dynamics(sym, points=4, seed=3)
    assert rep.ok, rep
    x = np.array([0.3, -0.2])
    back = pickle.loads(pickle.dumps(sym))
    assert np.array_equal(back.jac_x_dx(x, np.zeros(1)), sym.jac_x_dx(x, np.zeros(1)))
    fw = FixedWing(DT, fixed_wing_noise_cov(DT, 0.03))
    fw2 = pickle.loads(pickle.dumps(fw))
    assert type(fw2) is FixedWing and fw2.substeps == 2
    assert np.array_equal(fw2.step(fw.typical_state[0], np.ones(3)),
                          fw.step(fw.typical_state[0], np.ones(3)))


def test_fixed_wing_derivatives_and_kinematics():
    fw = FixedWing(DT, fixed_wing_noise_cov(DT, 0.03))
    assert check_dynamics(fw, points=6, seed=4).ok
    # a steady coordinated turn: psi' = u2 / V, the speed and height stay
    V, a = 50.0, 2.0
    x = np.array([0.0, 0.0, 1500.0, V, 0.0, 0.0])
    for _ in range(5):
        x = fw.step(x, np.array([0.0, a, 0.0]))
    assert x[4] == pytest.approx(5 * DT * a / V, rel=1e-12)
    assert x[3] == V and x[2] == pytest.approx(1500.0, abs=1e-9)
    # the turn's circle: radius V^2 / a about (0, V^2 / a)
    r = V**2 / a
    assert np.hypot(x[0], x[1] - r) == pytest.approx(r, rel=1e-5)
    assert "fixed-wing" in DYNAMICS.names()


def _ekf_information(dyn, H, R, P0, X, U):
    """The EKF's information ``P_k^-1`` linearised along the true states ``X``."""
    P = np.linalg.inv(np.linalg.inv(P0) + np.outer(H, H) / R)
    out = [np.linalg.inv(P)]
    for k in range(U.shape[0]):
        F = dyn.jac_x(X[k], U[k])
        P = F @ P @ F.T + dyn.Q
        S = H @ P @ H + R
        K = P @ H / S
        P = (np.eye(6) - np.outer(K, H)) @ P
        out.append(np.linalg.inv(P))
    return np.array(out)


def test_fixed_wing_pcrb_matches_ekf_on_a_plane():
    from sqp_tan.estimation.pcrb import monte_carlo_pcrb
    from sqp_tan.world.measurement import Altimeter
    from sqp_tan.world.terrain import PlanarTerrain

    rng = np.random.default_rng(5)
    fw = FixedWing(DT, fixed_wing_noise_cov(DT, 0.03))
    slope = (0.08, -0.05)
    meas = Altimeter(PlanarTerrain(slope), R=25.0)
    H = np.array([-slope[0], -slope[1], 1.0, 0, 0, 0])
    P0 = fixed_wing_prior()
    T = 12
    U = np.tile([0.2, 1.0, 0.1], (T, 1)) * np.sign(np.sin(np.arange(T)))[:, None]
    x = np.array([0.0, 0.0, 1500.0, 50.0, 0.3, 0.0])
    X = [x]
    for k in range(T):
        x = fw.step(x, U[k], fw.sample_noise(rng, ()))
        X.append(x)
    X = np.array(X)
    # one run: the PCRB's expectations are that run's values, the EKF along it exactly
    J = monte_carlo_pcrb(fw, meas, P0, X[None], U[None])
    E = _ekf_information(fw, H, meas.R, P0, X, U)
    for k in range(T + 1):
        assert _rel(J[k], E[k]) <= 1e-8, k
    # many runs close to it (the same noise, starts 1e-4 of the prior's spread apart):
    # the general recursion (Q is invertible, the Jacobians differ per run) tends to the
    # EKF's information form as the spread vanishes
    runs = 20
    Xs = np.empty((runs, T + 1, 6))
    Xs[:, 0] = X[0] + 1e-4 * rng.standard_normal((runs, 6)) @ np.linalg.cholesky(P0).T
    for k in range(T):
        Xs[:, k + 1] = fw.step(Xs[:, k], U[k], X[k + 1] - fw.step(X[k], U[k]))
    Jm = monte_carlo_pcrb(fw, meas, P0, Xs, np.broadcast_to(U, (runs, T, 3)))
    pos = slice(0, 2)
    for k in range(T + 1):
        bound = np.diag(np.linalg.inv(Jm[k]))[pos]
        ekf = np.diag(np.linalg.inv(E[k]))[pos]
        assert np.allclose(bound, ekf, rtol=1e-3), (k, bound, ekf)


def test_symbolic_linear_model_takes_the_compiled_kernel():
    from sqp_tan.campaign.scenario import Scenario
    from sqp_tan.planning.problem import ParticleOCP
    from sqp_tan.world.measurement import Altimeter

    sc = Scenario.default(Ns=6, T=4)
    rng = np.random.default_rng(6)
    parts = sc.m0 + rng.standard_normal((6, 6)) * np.sqrt(np.diag(sc.P0))
    noise = sc.dynamics_model().sample_noise(rng, (4, 6))
    meas = Altimeter(sc.terrain_model(), sc.R)
    sym = SymbolicDynamics(_xdot, 6, 3, sc.dt, sc.Q, time="continuous")
    hand = ParticleOCP(sc.costs, parts, np.full(6, 1 / 6), noise, sc.P0,
                       dynamics=sc.dynamics_model(), measurement=meas)
    derived = ParticleOCP(sc.costs, parts, np.full(6, 1 / 6), noise, sc.P0, dynamics=sym,
                          measurement=meas)
    assert derived.backend == hand.backend == "numba" and derived.supports_exact_hessian
    u = hand.straight_guidance() + 0.3
    assert derived.cost(u) == pytest.approx(hand.cost(u), rel=1e-12)
    assert _rel(derived.gradient(u), hand.gradient(u)) <= 1e-10
    assert _rel(derived.fisher_hessian(u), hand.fisher_hessian(u)) <= 1e-9


def test_symbolic_drag_ocp_equals_hand_written():
    from sqp_tan.campaign.scenario import Scenario
    from sqp_tan.planning.problem import ParticleOCP
    from sqp_tan.planning.scp import solve_scp
    from sqp_tan.world.measurement import Altimeter

    sc = Scenario.default(Ns=5, T=4, dynamics="drag")
    rng = np.random.default_rng(7)
    parts = sc.m0 + rng.standard_normal((5, 6)) * np.sqrt(np.diag(sc.P0))
    noise = sc.dynamics_model().sample_noise(rng, (4, 5))
    meas = Altimeter(sc.terrain_model(), sc.R)
    sym = SymbolicDynamics(_drag_step(sc.world.drag), 6, 3, sc.dt, sc.Q)
    ocps = [ParticleOCP(sc.costs, parts, np.full(5, 0.2), noise, sc.P0, dynamics=d,
                        measurement=meas) for d in (sc.dynamics_model(), sym)]
    u = ocps[0].straight_guidance()
    assert ocps[1].cost(u) == pytest.approx(ocps[0].cost(u), rel=1e-12)
    assert _rel(ocps[1].gradient(u), ocps[0].gradient(u)) <= 1e-10
    res = [solve_scp(o, u) for o in ocps]
    assert res[1].cost == pytest.approx(res[0].cost, rel=1e-6)


def test_registered_symbolic_model_flies_a_campaign(tmp_path):
    from sqp_tan.campaign.runner import run_campaign
    from sqp_tan.campaign.scenario import Scenario
    from sqp_tan.world.dynamics import register_dynamics

    @register_dynamics("symbolic-drag-test")
    def _factory(world):
        return SymbolicDynamics(_drag_step(world.drag), 6, 3, world.dt, world.Q)

    try:
        sc = Scenario.default(dynamics="symbolic-drag-test", T=3, N=300, Ns=5, runs=1)
        res = run_campaign(sc, ("fisher", "straight"), tmp_path, jobs=1)
        assert set(res.summary["policies"]) == {"fisher", "straight"}
    finally:
        del DYNAMICS["symbolic-drag-test"]


def test_fixed_wing_placement_and_detour():
    from sqp_tan.campaign.scenario import Scenario
    from sqp_tan.planning.problem import ParticleOCP

    sc = Scenario.default(dynamics="fixed-wing", P0=fixed_wing_prior(), T=4, Ns=5,
                          terrain="flat")
    placed = sc.replace(start=(0.0, 0.0), target_xy=(0.0, 2000.0))
    grid = Scenario.default(dynamics="fixed-wing", P0=fixed_wing_prior(), T=20,
                            terrain="jacksboro")
    grid = grid.placed_on(grid.terrain_model())
    assert grid.m0[3] == pytest.approx(np.hypot(*(grid.target[:2] - grid.m0[:2])) / 200.0)
    assert grid.m0[4] == pytest.approx(0.0, abs=1e-12) and grid.m0[5] == 0.0
    rng = np.random.default_rng(8)
    dyn = placed.dynamics_model()
    parts = placed.m0 + rng.standard_normal((5, 6)) * np.sqrt(np.diag(placed.P0))
    ocp = ParticleOCP(placed, parts, np.full(5, 0.2), dyn.sample_noise(rng, (4, 5)),
                      placed.P0)
    u = ocp.lateral_detour(+1) - ocp.straight_guidance()
    # only the turn command moves: the aircraft heads along x1, the detour is sideways
    assert np.all(u[:, [0, 2]] == 0) and np.any(u[:, 1] != 0)


@pytest.mark.parametrize("formulation", ["condensed", "lifted"])
def test_comparison_harness_takes_a_nonlinear_symbolic_model(formulation):
    from sqp_tan import compare
    from sqp_tan.planning.problem import ParticleOCP

    base = compare.small_instance(beta=1e-2, seed=3, n=4, ns=6, n_particles=300)
    fw = FixedWing(DT, fixed_wing_noise_cov(DT, 0.03))
    rng = np.random.default_rng(10)
    # the aircraft's particles: the instance's positions, its own speed and angles
    fw_parts = np.column_stack([base.particles[:, :3], 50 + 2 * rng.standard_normal(6),
                                0.05 * rng.standard_normal(6), 0.02 * rng.standard_normal(6)])
    cases = ((SymbolicDynamics(_drag_step(2e-4), 6, 3, DT, Q6), base.particles, base.noise),
             (fw, fw_parts, fw.sample_noise(rng, base.noise.shape[:2])))
    for dyn, parts, noise in cases:
        ocp = ParticleOCP(base.costs, parts, base.weights, noise, base.P_l,
                          dynamics=dyn, measurement=base.measurement)
        ocp.scenario = base.scenario
        prob = compare.build_casadi_problem(ocp, formulation, "lbfgs")
        rng = np.random.default_rng(9)
        for _ in range(3):
            u = rng.uniform(-ocp.u_max, ocp.u_max, ocp.shape)
            assert prob.cost(ocp, u) == pytest.approx(ocp.cost(u), rel=1e-9)
    rows = compare.run_comparison([ocp], methods=["scp-osqp-hessian", "ipopt-condensed-exact"],
                                  repeats=1, progress=False)
    assert all(r["success"] for r in rows), rows
    costs = [r["cost"] for r in rows]
    assert costs[1] == pytest.approx(costs[0], rel=1e-3)


def test_fixed_wing_warns_on_a_velocity_prior():
    from sqp_tan.campaign.scenario import Scenario
    from sqp_tan.errors import SqpTanWarning

    with pytest.warns(SqpTanWarning, match="fixed_wing_prior"):
        Scenario.default(dynamics="fixed-wing").dynamics_model()
    sc = Scenario.default(dynamics="fixed-wing", P0=fixed_wing_prior())
    dyn = sc.dynamics_model()
    # the world's Q (derived for the double integrator) is replaced by the aircraft's
    assert np.array_equal(dyn.Q, fixed_wing_noise_cov(sc.dt, sc.world.sigma_a, 50.0))
    given = sc.replace(Q=np.eye(6))
    assert np.array_equal(given.dynamics_model().Q, np.eye(6))


def test_fixed_wing_stays_in_its_envelope():
    # the box held for a long time: the holds keep the airspeed and the path angle bounded
    fw = FixedWing(DT, fixed_wing_noise_cov(DT, 0.03), speed=50.0)
    for u in ([3.0, 3.0, 3.0], [-3.0, -3.0, -3.0]):
        x = np.array([0.0, 0.0, 1500.0, 50.0, 0.0, 0.0])
        for _ in range(60):
            x = fw.step(x, np.array(u))
        assert 20.0 - 1e-6 <= x[3] <= 80.0 + 1e-6
        assert abs(x[5]) < 0.9


def test_fisher_models_on_a_nonlinear_symbolic_model():
    from sqp_tan.campaign.scenario import Scenario
    from sqp_tan.planning.fisher_models import resolve_fisher_model
    from sqp_tan.planning.options import SCPOptions
    from sqp_tan.planning.problem import ParticleOCP
    from sqp_tan.planning.scp import solve_scp

    sc = Scenario.default(dynamics="fixed-wing", P0=fixed_wing_prior(), T=4, Ns=5)
    dyn = sc.dynamics_model()
    rng = np.random.default_rng(12)
    parts = sc.m0 + rng.standard_normal((5, 6)) * np.sqrt(np.diag(sc.P0))
    ocp = ParticleOCP(sc, parts, np.full(5, 0.2), dyn.sample_noise(rng, (4, 5)), sc.P0)
    assert ocp.backend == "reference" and not ocp.supports_exact_hessian
    assert resolve_fisher_model("auto", ocp).name == "hessian"
    with pytest.raises(ParameterError, match="exact Fisher Hessian needs linear dynamics"):
        ocp.fisher_hessian(ocp.straight_guidance())
    u0 = ocp.straight_guidance()
    res = solve_scp(ocp, u0, options=SCPOptions(fisher_model="hessian"))
    assert res.cost <= ocp.cost(u0)
    # the gradient of the true cost through the derived tensors, against differences
    v = rng.standard_normal(u0.shape)
    fd = (ocp.cost(u0 + 1e-5 * v) - ocp.cost(u0 - 1e-5 * v)) / 2e-5
    assert np.sum(ocp.gradient(u0) * v) == pytest.approx(fd, rel=1e-5)
