"""Closed loop (Algorithm 1): records, faults, pairing, PCRB against the Kalman filter."""

from __future__ import annotations

import numpy as np
import pytest

from sqp_tan.campaign.scenario import Scenario
from sqp_tan.errors import ParameterError, SolverWarning, UnknownNameError
from sqp_tan.estimation.kalman import kalman_filter
from sqp_tan.loop.closed_loop import run_closed_loop
from sqp_tan.loop.options import ClosedLoopOptions
from sqp_tan.loop.parts import EVENT_NAMES
from sqp_tan.loop.record import RunResult
from sqp_tan.loop.streams import draw_truth, run_streams
from sqp_tan.planning.policies import Plan, make_planner, policy_names
from sqp_tan.world.dynamics import double_integrator_matrices
from sqp_tan.world.terrain import PlanarTerrain, register_terrain

SLOPE = (0.04, -0.03)
H0 = 80.0
register_terrain("test-slope")(lambda: PlanarTerrain(slope=SLOPE, h0=H0))


def tiny(**kw) -> Scenario:
    base = dict(T=5, N=300, Ns=10, runs=2, seed=3)
    base.update(kw)
    return Scenario.default(**base)


class Guidance:
    """Test-only planner: minimum-effort guidance of the weighted mean to the target."""

    name = "guidance"
    supports_seeding = False

    def __init__(self, sc):
        self.sc = sc
        self.requests = []

    def __call__(self, req):
        self.requests.append(req)
        sc, n = self.sc, req.noise.shape[0]
        F, B = double_integrator_matrices(sc.dt)
        m = req.weights @ req.particles
        G = np.hstack([np.linalg.matrix_power(F, n - 1 - k) @ B for k in range(n)])
        u = np.linalg.lstsq(G, sc.target - np.linalg.matrix_power(F, n) @ m, rcond=None)[0]
        u = np.clip(u.reshape(n, 3), -sc.u_max, sc.u_max)
        return Plan(u=u, success=True, status="converged", nit=1, cost=0.0, nominal=u)


class Broken(Guidance):
    """Fails at chosen steps in a chosen way."""

    def __init__(self, sc, mode, steps):
        super().__init__(sc)
        self.mode, self.steps = mode, set(steps)

    def __call__(self, req):
        good = super().__call__(req)
        if req.step not in self.steps:
            return good
        if self.mode == "nan":
            return Plan(u=np.full_like(good.u, np.nan), success=True, status="converged",
                        nominal=good.u)
        if self.mode == "fail":
            return Plan(u=good.u + 1.0, success=False, status="solver_failed",
                        nominal=good.u)
        if self.mode == "nan-nominal":
            return Plan(u=np.full_like(good.u, np.nan), success=False, status="solver_failed",
                        nominal=np.full_like(good.u, np.inf))
        raise RuntimeError("planner exploded")


def test_record_shapes_and_roundtrip(tmp_path):
    sc = tiny()
    pl = Guidance(sc)
    r = run_closed_loop(sc, pl, rng=np.random.SeedSequence(1))
    T = sc.T
    assert r.x_true.shape == r.x_est.shape == (T + 1, 6)
    assert r.P.shape == r.J.shape == (T + 1, 6, 6)
    assert r.u.shape == (T, 3) and np.all(np.isfinite(r.u))
    for a in (r.ess, r.ess_final, r.nees, r.z, r.resampled, r.tempering_stages):
        assert a.shape == (T + 1,)
    for a in (r.scp_nit, r.scp_success, r.scp_status, r.step_time, r.fallback):
        assert a.shape == (T,)
    assert set(r.events) == set(EVENT_NAMES)
    assert np.all((r.ess >= 1) & (r.ess <= sc.N + 1e-9))
    # the planner saw Ns renormalised particles, a shrinking horizon, P = the cloud covariance
    assert [q.noise.shape for q in pl.requests] == [(T - l, sc.Ns, 6) for l in range(T)]
    for q in pl.requests:
        np.testing.assert_allclose(q.weights.sum(), 1.0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(pl.requests[0].P, r.P[0], rtol=1e-12, atol=0)
    # the NEES is the normalised horizontal error of the record
    e = r.error[:, :2]
    nees = np.einsum("ki,kij,kj->k", e, np.linalg.inv(r.P[:, :2, :2]), e) / 2
    np.testing.assert_allclose(r.nees, nees, rtol=1e-9)
    # the true trajectory follows the model with the applied controls and the true noise
    dyn = sc.dynamics_model()
    for k in range(T):
        np.testing.assert_allclose(r.x_true[k + 1],
                                   dyn.step(r.x_true[k], r.u[k], r.process_noise[k]),
                                   rtol=1e-12, atol=1e-9)
    # snapshots at 0 and T
    assert r.snapshot_steps[0] == 0 and r.snapshot_steps[-1] == T
    r2 = RunResult.load(r.save(tmp_path / "r.npz"))
    for f in ("x_true", "x_est", "P", "J", "u", "scp_status", "snapshot_particles"):
        np.testing.assert_array_equal(getattr(r2, f), getattr(r, f))
    assert r2.events == r.events and r2.policy == "guidance"
    assert not list(tmp_path.glob(".tmp_*"))


def test_target_miss_is_the_true_final_distance():
    sc = tiny()
    r = run_closed_loop(sc, Guidance(sc), rng=5)
    np.testing.assert_allclose(r.target_miss, np.linalg.norm(r.x_true[-1, :3] - sc.target[:3]),
                               rtol=1e-12)
    np.testing.assert_allclose(r.target_miss_horizontal,
                               np.linalg.norm(r.x_true[-1, :2] - sc.target[:2]), rtol=1e-12)


@pytest.mark.parametrize("mode, steps, expect", [
    ("nan", {0}, {"fallback_straight": 1, "scp_nonfinite": 1}),
    ("nan", {2}, {"fallback_previous": 1, "scp_nonfinite": 1}),
    ("fail", {0, 3}, {"fallback_straight": 1, "fallback_previous": 1, "scp_not_success": 2}),
    ("nan-nominal", {0}, {"fallback_zero": 1}),
    ("raise", {1}, {"scp_exception": 1, "fallback_previous": 1}),
])
def test_faults_fall_back_and_are_counted(mode, steps, expect):
    sc = tiny()
    if mode == "raise":
        with pytest.warns(SolverWarning, match="planner exploded"):
            r = run_closed_loop(sc, Broken(sc, mode, steps), rng=2)
        assert r.scp_status[1] == "exception" and "exploded" in r.scp_message[1]
    else:
        r = run_closed_loop(sc, Broken(sc, mode, steps), rng=2)
    assert np.all(np.isfinite(r.u))
    assert np.all(np.abs(r.u) <= sc.u_max)
    for k, v in expect.items():
        assert r.events[k] == v, (k, r.events)
    assert int(np.count_nonzero(r.fallback)) == len(steps)
    if mode == "nan-nominal":
        np.testing.assert_array_equal(r.u[0], 0.0)


def test_fallback_uses_previous_plan():
    sc = tiny()
    good = run_closed_loop(sc, Guidance(sc), rng=2)
    pl = Broken(sc, "nan", {2})
    bad = run_closed_loop(sc, pl, rng=2)
    np.testing.assert_array_equal(bad.u[:2], good.u[:2])
    # the applied control at l=2 is the l=1 plan's next control
    np.testing.assert_array_equal(bad.u[2], pl.requests[2].warm_start[0])
    assert bad.fallback.tolist() == [0, 0, 1, 0, 0]


def test_paired_streams_and_truth():
    sc = tiny()
    t1, f1, c1 = run_streams(np.random.SeedSequence(7))
    t2, f2, c2 = run_streams(np.random.SeedSequence(7))
    a, b = draw_truth(sc, t1), draw_truth(sc, t2)
    np.testing.assert_array_equal(a.x0, b.x0)
    assert a.process_noise.shape == (sc.T, 6) and a.measurement_noise.shape == (sc.T + 1,)
    assert f1.random() == f2.random() and c1.random() == c2.random()
    assert not np.array_equal(a.x0, draw_truth(sc, run_streams(8)[0]).x0)


def test_policies_share_the_world():
    sc = tiny(T=4, N=200)
    runs = {p: run_closed_loop(sc, p, rng=np.random.SeedSequence(11)) for p in policy_names()}
    f, s = runs["fisher"], runs["straight"]
    np.testing.assert_array_equal(f.x_true[0], s.x_true[0])
    np.testing.assert_array_equal(f.process_noise, s.process_noise)
    np.testing.assert_array_equal(f.measurement_noise, s.measurement_noise)
    np.testing.assert_array_equal(f.P[0], s.P[0])     # same initial cloud and Z_0 update
    assert not np.allclose(f.u, s.u)                   # but different controls
    assert s.scp_nit.max() <= 3                        # beta = 0: a convex QP
    assert f.seeded[0] and not s.seeded.any()


def test_planar_pcrb_equals_kalman_information():
    sc = tiny(T=6, N=1000, terrain="test-slope", R=25.0)
    r = run_closed_loop(sc, "straight", rng=4)
    F, B = double_integrator_matrices(sc.dt)
    H = np.array([-SLOPE[0], -SLOPE[1], 1.0, 0, 0, 0])
    kf = kalman_filter(F, B, sc.Q, H, -H0, sc.R, sc.m0, sc.P0, r.u, r.z)
    np.testing.assert_allclose(r.J, kf.info, rtol=1e-8, atol=1e-14)
    # and the particle filter's mean is within a fraction of the exact posterior's spread
    sd = np.sqrt(np.diagonal(kf.cov, axis1=1, axis2=2))
    np.testing.assert_array_less(np.abs(r.x_est - kf.mean) / sd, 0.6)


def test_registry_and_options():
    assert policy_names() == ["fisher", "straight"]
    with pytest.raises(UnknownNameError, match="valid: fisher, straight"):
        make_planner("zigzag", tiny())
    with pytest.raises(ParameterError, match="seeding"):
        ClosedLoopOptions(seeding="sometimes")
    with pytest.raises(ParameterError, match="flat_slope"):
        ClosedLoopOptions(flat_slope=-1.0)


def test_strict_fallback_option():
    sc = tiny()

    class Capped(Guidance):
        def __call__(self, req):
            p = super().__call__(req)
            return Plan(u=p.u, success=False, status="iteration_limit", nominal=p.u)

    lax = run_closed_loop(sc, Capped(sc), rng=1)
    strict = run_closed_loop(sc, Capped(sc), rng=1,
                             options=ClosedLoopOptions(accept_unconverged=False))
    assert lax.fallback.tolist() == [0] * sc.T
    assert strict.fallback.tolist() == [2] + [1] * (sc.T - 1)
    assert lax.events["scp_not_success"] == strict.events["scp_not_success"] == sc.T


class SeedProbe(Guidance):
    """Records which steps were asked for seeded starts."""

    supports_seeding = True


@pytest.mark.parametrize("seeding, expect", [
    ("initial", lambda T: [0]),
    ("always", lambda T: list(range(T))),
    ("never", lambda T: []),
])
def test_seeding_modes(seeding, expect):
    sc = tiny(terrain="flat")
    planner = SeedProbe(sc)
    run_closed_loop(sc, planner, rng=0, options=ClosedLoopOptions(seeding=seeding))
    assert [r.step for r in planner.requests if r.seeded] == expect(sc.T)


def test_auto_seeding_reseeds_over_flat_ground():
    sc = tiny(terrain="flat")                 # everything is flat: every step is seeded
    planner = SeedProbe(sc)
    run_closed_loop(sc, planner, rng=0, options=ClosedLoopOptions(seeding="auto"))
    assert [r.step for r in planner.requests if r.seeded] == list(range(sc.T))


def test_closed_loop_steps_give_the_run():
    """Stepping a ClosedLoop by hand flies exactly the run of run_closed_loop."""
    from sqp_tan.errors import ParameterError
    from sqp_tan.loop.closed_loop import ClosedLoop, LoopStep

    sc = Scenario.default(T=3, N=150, Ns=6)
    whole = run_closed_loop(sc, "fisher", rng=11)
    loop = ClosedLoop(sc, "fisher", rng=11)
    with pytest.raises(ParameterError, match="0 of 3 steps"):
        loop.result()
    steps = list(loop)
    assert [s.l for s in steps] == [0, 1, 2] and all(isinstance(s, LoopStep) for s in steps)
    assert len(repr(loop)) < 200 and len(repr(steps[0])) < 200
    res = loop.result()
    np.testing.assert_array_equal(res.u, whole.u)
    np.testing.assert_array_equal(res.x_est, whole.x_est)
    np.testing.assert_array_equal(np.stack([s.u for s in steps]), whole.u)
    np.testing.assert_array_equal(np.stack([s.x_true for s in steps]), whole.x_true[1:])
    np.testing.assert_array_equal(np.stack([s.mean for s in steps]), whole.x_est[1:])
    with pytest.raises(StopIteration):
        next(loop)


def test_result_reprs_are_short():
    sc = Scenario.default(T=3, N=150, Ns=6)
    res = run_closed_loop(sc, "straight", rng=2)
    assert len(repr(res).splitlines()) <= 6 and len(repr(res)) < 600


def test_rng_takes_a_seed_a_generator_or_none():
    sc = Scenario.default(T=2, N=100, Ns=5)
    a = run_closed_loop(sc, "straight", rng=np.random.default_rng(7))
    b = run_closed_loop(sc, "straight", rng=np.random.default_rng(7))
    np.testing.assert_array_equal(a.x_true, b.x_true)        # reproducible from its state
    c = run_closed_loop(sc, "straight", rng=7)
    assert not np.array_equal(a.x_true, c.x_true)             # a Generator is not its seed
    d = run_closed_loop(sc, "straight")                       # fresh entropy
    assert d.x_true.shape == a.x_true.shape
