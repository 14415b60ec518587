"""The CasADi formulation of P_CF^l for IPOPT (optional extra ``compare``)."""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass, field
from types import ModuleType
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from ..errors import CasadiUnavailable, ParameterError
from .results import MethodResult

if TYPE_CHECKING:
    from ..planning.problem import ParticleOCP
    from ..world.terrain import Terrain


# ----------------------------------------------------------------------------- CasADi
def _casadi() -> ModuleType:
    try:
        import casadi
    except ImportError as exc:
        raise CasadiUnavailable(
            "CasADi is not installed; `pip install .[compare]` (or `pip install casadi`) "
            "enables the IPOPT methods") from exc
    return casadi


def _terrain_key(terrain: Terrain) -> tuple[Any, ...]:
    from ..world.dem import GridTerrain
    from ..world.terrain import DefaultTerrain, PlanarTerrain, QuadraticTerrain

    if isinstance(terrain, DefaultTerrain):
        return ("default", tuple(terrain.centre), terrain.radius, terrain.amplitude,
                terrain.h0)
    if isinstance(terrain, PlanarTerrain):
        return ("planar", tuple(terrain.slope), terrain.h0)
    if isinstance(terrain, QuadraticTerrain):
        return ("quadratic", tuple(terrain.A.ravel()), tuple(terrain.b), terrain.h0)
    if isinstance(terrain, GridTerrain):
        digest = hashlib.sha256()
        for a in (terrain.x, terrain.y, terrain.z):
            digest.update(np.ascontiguousarray(a).tobytes())
        return ("grid", digest.hexdigest())
    raise CasadiUnavailable(
        f"no symbolic CasADi form for terrain {terrain!r}; the IPOPT methods support "
        "DefaultTerrain, PlanarTerrain, QuadraticTerrain and GridTerrain")


def grid_interpolant(terrain: Any) -> Any:
    """The interpolant of a :class:`~sqp_tan.dem.GridTerrain` as a CasADi function.

    Built with ``casadi.bspline`` from the terrain's own knots and B-spline
    coefficients (:meth:`~sqp_tan.dem.GridTerrain.bspline_form`), so it is the
    same function: heights, gradients and Hessians agree with
    ``terrain.evaluate`` to rounding. ``casadi.interpolant(..., "bspline", ...)``
    on the grid's nodes (not-a-knot end conditions, as GridTerrain's) gives the
    same function too, but fits its coefficients in about 25 s on the
    344 x 403 Jacksboro grid, where this takes 0.1 s (measured on a loaded
    machine).

    Parameters
    ----------
    terrain : GridTerrain

    Returns
    -------
    casadi.Function
        ``(2,) -> height``, callable on SX, MX and numbers (an opaque call node
        in SX graphs, with CasADi's derivatives of the B-spline). Valid on the
        map rectangle (outside it the cubics of the edge cells are extrapolated;
        :func:`casadi_height` clamps first).
    """
    ca = _casadi()
    kx, ky, coef = terrain.bspline_form()
    xy = ca.MX.sym("xy", 2)
    # casadi.bspline wants the coefficients with the first axis (x) varying fastest;
    # coef[j, i] multiplies N_i(x) M_j(y), so its row-major ravel is that order
    h = ca.bspline(xy, ca.DM(np.ravel(coef, order="C")), [list(kx), list(ky)], [3, 3], 1, {})
    return ca.Function("grid_terrain", [xy], [h], {"never_inline": True})


def casadi_height(terrain: Any, x: Any, y: Any) -> Any:
    """The terrain height as a CasADi expression of ``x``, ``y`` (SX or MX scalars).

    Written from the formulas of the terrain classes (for the default map, the
    numbers of :attr:`~sqp_tan.world.terrain.DefaultTerrain.formula`:
    background ``A sin(kx x) cos(ky y)`` plus five plane waves times the
    super-Gaussian envelope), so that its derivatives are CasADi's own. A
    :class:`~sqp_tan.dem.GridTerrain` is its :func:`grid_interpolant` at the
    point clamped to the map rectangle: the terrain's ``off_map="clamp"`` policy
    (the height of the nearest map point, zero derivatives along a clamped
    axis). Under ``"raise"`` or ``"nan"`` the model clamps too: IPOPT's
    iterates may stray off the map where :class:`~sqp_tan.problem.ParticleOCP`
    would stop, and its answer is scored by the particle problem anyway.
    """
    ca = _casadi()
    kind = _terrain_key(terrain)[0]
    if kind == "planar":
        return terrain.h0 + terrain.slope[0] * x + terrain.slope[1] * y
    if kind == "quadratic":
        A, b = terrain.A, terrain.b
        return (terrain.h0 + b[0] * x + b[1] * y
                + 0.5 * (A[0, 0] * x * x + 2 * A[0, 1] * x * y + A[1, 1] * y * y))
    if kind == "grid":
        x0, x1, y0, y1 = terrain.extent
        xc = ca.fmin(ca.fmax(x, x0), x1)
        yc = ca.fmin(ca.fmax(y, y0), y1)
        return grid_interpolant(terrain)(ca.vertcat(xc, yc))
    f = terrain.formula
    kx, ky = f["background_wavenumbers"]
    h = f["h0"] + f["background_amplitude"] * ca.sin(kx * x) * ca.cos(ky * y)
    S = 0
    k, a, phi = f["wave_vectors"], f["amplitudes"], f["phases"]
    for m in range(k.shape[0]):
        S = S + a[m] * ca.cos(k[m, 0] * x + k[m, 1] * y + phi[m])
    dx, dy = x - f["centre"][0], y - f["centre"][1]
    q = (dx * dx + dy * dy) / f["radius"] ** 2
    return h + ca.exp(-0.5 * q * q) * S


# parameter vector layout (column-major CasADi reshapes of the numpy arrays)
def _param_layout(n: int, ns: int) -> dict[str, tuple[int, int]]:
    sizes = [("X0", 6 * ns), ("w", ns), ("noise", 6 * ns * n), ("J0", 36), ("target", 6),
             ("w6", 6), ("Q", 36), ("alpha", 1), ("beta", 1), ("gamma", 1), ("R", 1),
             ("scale", 1)]
    out, i = {}, 0
    for name, s in sizes:
        out[name] = (i, i + s)
        i += s
    out["_size"] = (0, i)
    return out


@dataclass
class CasadiProblem:
    """A CasADi/IPOPT formulation of ``P_CF^l`` for one problem shape, built once.

    Attributes
    ----------
    formulation : str
        ``"condensed"`` (only ``u`` is a variable; states and ``J_k`` are
        expressions) or ``"lifted"`` (particle states and ``J_k`` are variables tied by
        equality constraints).
    hessian : str
        ``"exact"`` or ``"lbfgs"`` (``ipopt.hessian_approximation = limited-memory``).
    n, ns : int
        Horizon and number of particles.
    solver : casadi.Function
        The ``nlpsol`` object.
    cost_function : casadi.Function
        ``(u (3n,), p) -> true cost`` (unscaled): the symbolic check of the formulation.
    build_s : float
        Time to build the expressions and the ``nlpsol`` (s).
    n_vars, n_constraints : int
    """

    formulation: str
    hessian: str
    n: int
    ns: int
    solver: Any
    cost_function: Any
    build_s: float
    n_vars: int
    n_constraints: int
    dscale: np.ndarray
    xscale: np.ndarray
    layout: dict[str, Any] = field(default_factory=dict)

    def parameters(self, ocp: ParticleOCP, scale: float = 1.0) -> np.ndarray:
        """The parameter vector ``p`` of ``ocp`` (objective multiplied by ``scale``)."""
        if getattr(ocp, "fisher_steps", ocp.n) < ocp.n:
            raise ParameterError("the CasADi formulation counts the Fisher terms of every "
                                 "step; it does not model fisher_steps < n (m-MF)")
        lay = self.layout
        p = np.empty(lay["_size"][1])
        vals = dict(X0=ocp.particles.ravel(), w=ocp.weights, noise=ocp.noise.ravel(),
                    J0=ocp.J0.ravel(order="F"), target=ocp.target,
                    w6=ocp.fisher_weights, Q=np.asarray(ocp.dynamics.Q).ravel(order="F"),
                    alpha=ocp.alpha, beta=ocp.beta, gamma=ocp.gamma,
                    R=ocp.measurement.R, scale=scale)
        for k, v in vals.items():
            a, b = lay[k]
            p[a:b] = np.ravel(v)  # type: ignore[call-overload]
        return p

    def initial_guess(self, ocp: ParticleOCP, u0: np.ndarray) -> np.ndarray:
        """Decision vector for a start ``u0`` (lifted: states and ``J_k`` from ``u0``)."""
        u0 = np.asarray(u0, float).ravel()
        if self.formulation == "condensed":
            return u0
        from ..estimation.fisher import fisher_information

        info = fisher_information(ocp.dynamics, ocp.measurement, ocp.particles, ocp.weights,
                                  ocp.noise, u0.reshape(ocp.shape), ocp.J0, ocp.fisher_weights,
                                  derivatives=False, check=False)
        X = info.X[1:] / self.xscale               # (n, Ns, 6)
        iu = np.triu_indices(6)
        dd = np.outer(self.dscale, self.dscale)
        Jt = (info.J[1:] * dd)[:, iu[0], iu[1]]    # (n, 21)
        return np.concatenate([u0, X.ravel(), Jt.ravel()])

    def cost(self, ocp: ParticleOCP, u: ArrayLike) -> float:
        """True cost of ``u`` by the symbolic formulation (for the tests)."""
        return float(self.cost_function(np.asarray(u, float).ravel(),
                                        self.parameters(ocp, 1.0)))

    def solve(self, ocp: ParticleOCP, u0: np.ndarray) -> MethodResult:
        """Run IPOPT from ``u0``; returns the answer scored by ``ocp.cost``."""
        c0 = max(abs(ocp.cost(ocp.clip(u0))), 1e-12)
        p = self.parameters(ocp, 1.0 / c0)
        x0 = self.initial_guess(ocp, ocp.clip(u0))
        nu = 3 * self.n
        lbx = np.full(self.n_vars, -np.inf)
        ubx = np.full(self.n_vars, np.inf)
        lbx[:nu], ubx[:nu] = -ocp.u_max, ocp.u_max
        kw: dict[str, Any] = dict(x0=x0, p=p, lbx=lbx, ubx=ubx)
        if self.n_constraints:
            kw.update(lbg=0.0, ubg=0.0)
        t0 = time.perf_counter()
        sol = self.solver(**kw)
        wall = time.perf_counter() - t0
        st = self.solver.stats()
        u = ocp.clip(np.asarray(sol["x"]).ravel()[:nu].reshape(ocp.shape))
        return MethodResult(u=u, cost=float(ocp.cost(u)), time_s=wall,
                            nit=int(st.get("iter_count", -1)),
                            success=bool(st.get("success", False)),
                            message=str(st.get("return_status", "")), build_s=self.build_s)


def _scaled_inverse(ca: Any, A: Any, d: np.ndarray) -> Any:
    """``A^{-1}`` computed as ``D (D A D)^{-1} D`` with ``D = diag(d)`` (better balanced)."""
    dd = ca.DM(np.outer(d, d))
    return ca.inv(A * dd) * dd


def _phi(ca: Any, J: Any, F: Any, Q: Any, d: np.ndarray) -> Any:
    """``Phi(J) = (Q + F J^{-1} F^T)^{-1}``, symmetrised (fisher.py's recursion)."""
    P = _scaled_inverse(ca, J, d)
    A = Q + ca.mtimes([F, P, F.T])
    Phi = _scaled_inverse(ca, A, 1.0 / d)
    return 0.5 * (Phi + Phi.T)


def _measurement_info(ca: Any, gfun: Any, pos: Any, wR: Any) -> Any:
    """``sum_i w_i H_i^T H_i / R`` with ``H = (-g1, -g2, 1, 0, 0, 0)`` as a 6x6 SX."""
    g = gfun(pos)                     # (2, Ns)
    g1, g2 = g[0, :], g[1, :]
    s1 = ca.dot(wR, g1.T)
    s2 = ca.dot(wR, g2.T)
    s11 = ca.dot(wR, (g1 * g1).T)
    s12 = ca.dot(wR, (g1 * g2).T)
    s22 = ca.dot(wR, (g2 * g2).T)
    s0 = ca.sum1(wR)
    M = ca.SX.zeros(6, 6)
    M[0, 0], M[1, 1], M[2, 2] = s11, s22, s0
    M[0, 1] = M[1, 0] = s12
    M[0, 2] = M[2, 0] = -s1
    M[1, 2] = M[2, 1] = -s2
    return M


def _fisher_scalar(ca: Any, J: Any, w6: Any, d: np.ndarray, kind: str) -> Any:
    if kind == "trace":
        return 1.0 / ca.dot(ca.diag(J), w6)
    if kind == "inv_trace":
        return ca.dot(ca.diag(_scaled_inverse(ca, J, d)), w6)
    raise CasadiUnavailable(
        f"Fisher cost {kind!r} has no CasADi form here (supported: trace, inv_trace)")


_CASADI_CACHE: dict[tuple, CasadiProblem] = {}

# scale of the lifted formulation's state variables (positions in km, velocities in 10 m/s)
_XSCALE = (1000.0, 1000.0, 1000.0, 10.0, 10.0, 10.0)


@dataclass
class _Symbols:
    """The symbolic pieces both formulations share: parameters, dynamics, terrain, ``u``."""

    ca: Any
    par: dict[str, Any]
    F: Any
    B: Any
    gfun: Any
    step: Any     # nonlinear: the mapped step (6, Ns), u (3) -> (6, Ns); else None
    jac: Any      # nonlinear: the mapped Jacobian -> (6, 6 Ns); else None
    wR: Any
    u: Any
    ones: Any
    n: int
    ns: int
    dscale: np.ndarray
    fc: str

    def step_x(self, Xk: Any, k: int) -> Any:
        """The particle states after step ``k`` from states ``Xk`` (6, Ns)."""
        ca, u, ns = self.ca, self.u, self.ns
        noise = self.par["noise"][:, k * ns:(k + 1) * ns]
        if self.step is not None:
            return self.step(Xk, u[3 * k:3 * k + 3]) + noise
        return (ca.mtimes(self.F, Xk) + ca.mtimes(ca.mtimes(self.B, u[3 * k:3 * k + 3]),
                                                   self.ones)
                + noise)

    def mean_jacobian(self, Xk: Any, k: int) -> Any:
        """``F`` of the Fisher recursion at step ``k``: the constant ``F`` of linear
        dynamics, else ``E_w[df/dx]`` at the particle states ``Xk`` (6, Ns)."""
        if self.jac is None:
            return self.F
        ca = self.ca
        A = self.jac(Xk, self.u[3 * k:3 * k + 3])            # (6, 6 Ns): A_1 ... A_Ns
        return ca.mtimes(A, ca.kron(self.par["w"], ca.DM.eye(6)))

    def information(self, Jprev: Any, pos: Any, F: Any) -> Any:
        """``J_k`` from ``J_{k-1}``, the particle positions ``pos`` (2, Ns) at step k and
        the recursion's ``F``."""
        ca = self.ca
        return (_phi(ca, Jprev, F, self.par["Q"], self.dscale)
                + _measurement_info(ca, self.gfun, pos, self.wR))

    def fisher_term(self, J: Any) -> Any:
        """The Fisher-cost scalar of one step's ``J``."""
        return _fisher_scalar(self.ca, J, self.par["w6"], self.dscale, self.fc)


def _check_request(ocp: ParticleOCP, formulation: str, hessian: str) -> None:
    """Refuse a formulation, Hessian or dynamics that the CasADi model does not cover."""
    if formulation not in ("condensed", "lifted"):
        raise ParameterError(f"formulation must be 'condensed' or 'lifted'; got {formulation!r}")
    if hessian not in ("exact", "lbfgs"):
        raise ParameterError(f"hessian must be 'exact' or 'lbfgs'; got {hessian!r}")
    dyn = ocp.dynamics
    if not getattr(dyn, "is_linear", False) and getattr(dyn, "step_function", None) is None:
        raise CasadiUnavailable("the CasADi formulation covers linear dynamics (F, B) and "
                                "SymbolicDynamics models only")


def _problem_key(ocp: ParticleOCP, formulation: str, hessian: str,
                 ipopt_options: dict[str, Any] | None, fc: str,
                 dscale: np.ndarray) -> tuple[Any, ...]:
    """The cache key: everything that the built problem does not take as a parameter."""
    # F, B (linear) and step_function (SymbolicDynamics) are outside the Dynamics protocol
    dyn: Any = ocp.dynamics
    opts_key = tuple(sorted((ipopt_options or {}).items()))
    model = ((tuple(np.asarray(dyn.F).ravel()), tuple(np.asarray(dyn.B).ravel()))
             if getattr(dyn, "is_linear", False) else (dyn.step_function.serialize(),))
    return (formulation, hessian, ocp.n, ocp.particles.shape[0], float(dyn.dt),
            _terrain_key(ocp.measurement.terrain), fc, tuple(dscale), opts_key, *model)


def _nonlinear_step(ca: Any, dyn: Any, ns: int) -> tuple[Any, Any]:
    """The mapped step and Jacobian of a nonlinear SymbolicDynamics (``(None, None)``
    for linear dynamics)."""
    if getattr(dyn, "is_linear", False):
        return None, None
    x, u = ca.SX.sym("x", 6), ca.SX.sym("u", 3)
    y = dyn.step_function(x, u)
    step = ca.Function("step", [x, u], [y]).map(ns)
    jac = ca.Function("jac_x", [x, u], [ca.jacobian(y, x)]).map(ns)
    return step, jac


def _symbols(ca: Any, ocp: ParticleOCP, lay: dict[str, tuple[int, int]], fc: str,
             dscale: np.ndarray) -> tuple[Any, _Symbols]:
    """The parameter vector ``p`` (layout ``lay``) and the :class:`_Symbols` built on it."""
    n, ns = ocp.n, ocp.particles.shape[0]
    p = ca.SX.sym("p", lay["_size"][1])

    def par(name: str, shape: tuple[int, ...] | None = None) -> Any:
        a, b = lay[name]
        v = p[a:b]
        return v if shape is None else ca.reshape(v, *shape)

    pars = dict(X0=par("X0", (6, ns)), w=par("w"), noise=par("noise", (6, ns * n)),
                J0=par("J0", (6, 6)), target=par("target"), w6=par("w6"), Q=par("Q", (6, 6)))
    for k in ("alpha", "beta", "gamma", "R", "scale"):
        pars[k] = par(k)
    dyn: Any = ocp.dynamics  # F and B (when linear) are outside the Dynamics protocol
    step, jac = _nonlinear_step(ca, dyn, ns)
    F = None if step is not None else ca.sparsify(ca.DM(np.asarray(dyn.F)))
    B = None if step is not None else ca.sparsify(ca.DM(np.asarray(dyn.B)))
    xy = ca.SX.sym("xy", 2)
    h = casadi_height(ocp.measurement.terrain, xy[0], xy[1])
    gfun = ca.Function("terrain_grad", [xy], [ca.gradient(h, xy)]).map(ns)
    wR = pars["w"] / pars["R"]
    u = ca.SX.sym("u", 3 * n)
    return p, _Symbols(ca=ca, par=pars, F=F, B=B, gfun=gfun, step=step, jac=jac, wR=wR, u=u,
                       ones=ca.DM.ones(1, ns), n=n, ns=ns, dscale=dscale, fc=fc)


def _condensed(s: _Symbols) -> tuple[Any, Any, list[Any], list[Any]]:
    """Condensed: states and ``J_k`` are expressions of ``u``.

    Returns ``(fisher, X_n, extra variables, constraints)``.
    """
    fisher = 0
    X, J = s.par["X0"], s.par["J0"]
    for k in range(s.n):
        F = s.mean_jacobian(X, k)
        X = s.step_x(X, k)
        J = s.information(J, X[0:2, :], F)
        fisher = fisher + s.fisher_term(J)
    return fisher, X, [], []


def _lifted(s: _Symbols, xscale: np.ndarray) -> tuple[Any, Any, list[Any], list[Any]]:
    """Lifted: scaled states and ``D J_k D`` (upper triangle) are variables.

    Equality constraints tie them to the recursions. Returns
    ``(fisher, X_n, extra variables, constraints)``.
    """
    ca, ns, ones = s.ca, s.ns, s.ones
    iu = np.triu_indices(6)
    dd = np.outer(s.dscale, s.dscale)
    fisher = 0
    g_list = []
    Xv = ca.SX.sym("X", 6 * ns * s.n)    # scaled states, (n, Ns, 6) row-major
    Jv = ca.SX.sym("J", 21 * s.n)        # scaled information D J D, upper triangle
    xs = ca.DM(xscale)
    Xprev, Jprev = s.par["X0"], s.par["J0"]
    for k in range(s.n):
        Xk = ca.reshape(Xv[6 * ns * k:6 * ns * (k + 1)], 6, ns) * ca.mtimes(xs, ones)
        g_list.append(ca.vec((Xk - s.step_x(Xprev, k)) / ca.mtimes(xs, ones)))
        Jt = ca.SX.zeros(6, 6)
        jk = Jv[21 * k:21 * (k + 1)]
        for idx, (a, b) in enumerate(zip(iu[0], iu[1], strict=True)):
            Jt[a, b] = jk[idx]
            Jt[b, a] = jk[idx]
        Jk = Jt / ca.DM(dd)
        rhs = s.information(Jprev, Xk[0:2, :], s.mean_jacobian(Xprev, k))
        rt = rhs * ca.DM(dd)
        g_list.append(ca.vertcat(*[jk[i] - rt[a, b]
                                   for i, (a, b) in enumerate(zip(iu[0], iu[1],
                                                                  strict=True))]))
        fisher = fisher + s.fisher_term(Jk)
        Xprev, Jprev = Xk, Jk
    return fisher, Xprev, [Xv, Jv], g_list


def _ipopt_settings(hessian: str, ipopt_options: dict | None) -> dict:
    """The IPOPT options of a build: defaults, the L-BFGS tolerances, then the caller's."""
    ip = {"tol": 1e-10, "acceptable_tol": 1e-8, "max_iter": 3000, "print_level": 0,
          "sb": "yes", "max_wall_time": 60.0}
    if hessian == "lbfgs":
        # L-BFGS reaches the optimal cost long before a 1e-10 dual tolerance (which it
        # may never meet); stop on a tolerance it can reach
        ip.update(hessian_approximation="limited-memory", tol=1e-8, acceptable_tol=1e-6,
                  acceptable_iter=10, max_iter=1000)
    ip.update(ipopt_options or {})
    return ip


def build_casadi_problem(ocp: ParticleOCP, formulation: str = "condensed",
                         hessian: str = "exact",
                         ipopt_options: dict[str, Any] | None = None) -> CasadiProblem:
    """The CasADi/IPOPT problem for the shape of ``ocp`` (built once, then cached).

    Parameters
    ----------
    ocp : ParticleOCP
        Gives the shape ``(n, Ns)``, ``dt``, the terrain and the Fisher-cost variant;
        everything else (particles, weights, noise, ``J0``, target, ``Q``, ``R``,
        costs) is a parameter of the built problem.
    formulation : {"condensed", "lifted"}
    hessian : {"exact", "lbfgs"}
    ipopt_options : dict, optional
        Extra IPOPT options (``{"tol": 1e-10}``; keys without the ``ipopt.`` prefix).

    Returns
    -------
    CasadiProblem

    Raises
    ------
    CasadiUnavailable
        CasADi is missing, or the terrain, dynamics or Fisher cost has no symbolic form.
    """
    ca = _casadi()
    _check_request(ocp, formulation, hessian)
    fc = ocp.fisher_cost.name
    dscale = np.sqrt(np.diag(ocp.scenario.P0))
    key = _problem_key(ocp, formulation, hessian, ipopt_options, fc, dscale)
    if key in _CASADI_CACHE:
        return _CASADI_CACHE[key]
    t0 = time.perf_counter()
    n, ns = ocp.n, ocp.particles.shape[0]
    lay = _param_layout(n, ns)
    p, s = _symbols(ca, ocp, lay, fc, dscale)
    xscale = np.array(_XSCALE)
    if formulation == "condensed":
        fisher, Xn, extra, g_list = _condensed(s)
    else:
        fisher, Xn, extra, g_list = _lifted(s, xscale)
    par, u = s.par, s.u
    res = Xn - ca.mtimes(par["target"], s.ones)
    terminal = par["gamma"] * ca.dot(par["w"], ca.sum1(res * res).T)
    cost = par["alpha"] * ca.sumsqr(u) + terminal + par["beta"] * fisher
    x = ca.vertcat(u, *extra)
    g = ca.vertcat(*g_list) if g_list else ca.SX(0, 1)
    nlp = {"x": x, "p": p, "f": par["scale"] * cost, "g": g}
    solver = ca.nlpsol(f"pcf_{formulation}_{hessian}", "ipopt", nlp,
                       {"ipopt": _ipopt_settings(hessian, ipopt_options), "print_time": False,
                        "error_on_fail": False})
    if formulation == "condensed":
        cost_fun = ca.Function("cost", [u, p], [cost])
    else:
        # the true cost needs the states: evaluate the condensed expressions instead
        cost_fun = build_casadi_problem(ocp, "condensed", "lbfgs").cost_function
    build_s = time.perf_counter() - t0
    prob = CasadiProblem(formulation=formulation, hessian=hessian, n=n, ns=ns, solver=solver,
                         cost_function=cost_fun, build_s=build_s, n_vars=int(x.numel()),
                         n_constraints=int(g.numel()), dscale=dscale, xscale=xscale,
                         layout=lay)
    _CASADI_CACHE[key] = prob
    return prob
