"""SCP models of the Fisher term, as strategy objects in a registry.

At each SCP iteration the true cost is replaced by a convex model around the
nominal point. The control and terminal terms are quadratic and kept exactly; the
Fisher term ``beta sum_k psi(s_k(u))`` is modelled by a :class:`FisherModel`:

- ``linear``: first order, ``beta psi'(s) g^T du`` (a QP);
- ``gauss-newton``: plus the convex curvature ``beta psi''(s) (g^T du)^2 / 2``;
- ``hessian`` (default): the true gradient and a symmetric rank-one (SR1)
  estimate of the Fisher Hessian (started at Gauss-Newton, updated at every trial
  point), the whole model Hessian projected onto the PSD cone;
- ``exact``: as ``hessian`` with the exact Fisher Hessian
  (:meth:`~sqp_tan.planning.problem.ParticleOCP.fisher_hessian`) at every accepted point;
- ``exact-abs``: as ``exact``, the negative eigenvalues of the total Hessian
  flipped (``|lambda|``, a modified Newton step) instead of clipped to zero;
- ``auto``: ``exact-abs`` where the problem has the exact Hessian
  (:attr:`~sqp_tan.planning.problem.ParticleOCP.supports_exact_hessian`: linear dynamics,
  the ``trace`` cost, a terrain with third derivatives), else ``hessian``;
- ``bfgs``: Gauss-Newton start, damped BFGS updates at accepted points;
- ``inv-pos``: ``beta inv_pos(s_bar + g^T du)`` for ``psi = 1/s`` (an SOCP).

A model is one class with three methods, ``start`` (its state at the first
point), ``after_trial`` (learn from a trial point) and ``build`` (the
:class:`ConvexModel` at the nominal point), registered with
:data:`FISHER_MODELS`. Tutorial 5 shows how to add one.

>>> fisher_model_names()
['auto', 'bfgs', 'exact', 'exact-abs', 'gauss-newton', 'hessian', 'inv-pos', 'linear']
>>> from sqp_tan import Scenario, ParticleOCP
>>> sc = Scenario.default(Ns=4, T=3)
>>> ocp = ParticleOCP(sc, np.tile(sc.m0, (4, 1)), np.full(4, 0.25), np.zeros((3, 4, 6)), sc.P0)
>>> resolve_fisher_model("auto", ocp).name       # the default map has third derivatives
'exact-abs'
>>> get_fisher_model("inv-pos").socp
True
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from .._typing import FloatArray
from ..errors import ParameterError
from ..registry import Registry

if TYPE_CHECKING:
    from .problem import OCPEvaluation, ParticleOCP

    #: a point of the SCP: the controls and the evaluation there
    Point = tuple[FloatArray, OCPEvaluation]

__all__ = [
    "ConvexModel",
    "FisherModel",
    "FISHER_MODELS",
    "register_fisher_model",
    "get_fisher_model",
    "resolve_fisher_model",
    "fisher_model_names",
    "psd_factor",
    "sr1_update",
    "bfgs_update",
    "gauss_newton_matrix",
    "fisher_gradient",
]


# ---------------------------------------------------------------------------- the model
class ConvexModel:
    """The convex model of the true cost at one nominal point, in ``d = du / u_max``.

    ``value(d) = |P d + q|^2 + c^T d [+ sum 1 / (a + G d)]``, scaled by ``1 / c0``
    (``c0`` = the true cost at the nominal point). On construction it holds the
    exact control and terminal terms; a :class:`FisherModel` adds its Fisher term
    with :meth:`add_linear`, :meth:`append_rows`, :meth:`set_inv_pos` or
    :meth:`use_total_hessian`.

    Parameters
    ----------
    ocp : ParticleOCP
        The problem.
    ev : OCPEvaluation
        The true cost, its terms and derivatives at the nominal point.
    """

    def __init__(self, ocp: ParticleOCP, ev: OCPEvaluation) -> None:
        sig = ocp.u_max
        c0 = max(abs(ev.cost), 1e-12)
        self.c0, self.sig = c0, sig
        p = 3 * ocp.n
        rows = [np.sqrt(ocp.alpha / c0) * sig * np.eye(p)]
        qs = [np.sqrt(ocp.alpha / c0) * ev.u.ravel()]
        if ocp.linear:
            r = ocp.weights @ ev.terminal_residual
            rows.append(np.sqrt(ocp.gamma / c0) * sig * ev.terminal_jac)
            qs.append(np.sqrt(ocp.gamma / c0) * r)
        else:
            sw = np.sqrt(ocp.gamma * ocp.weights / c0)
            rows.append((sw[:, None, None] * sig * ev.terminal_jac).reshape(-1, p))  # type: ignore[operator]
            qs.append((sw[:, None] * ev.terminal_residual).ravel())
        self._rows, self._qs = rows, qs
        self.c = np.zeros(p)
        self.a = self.G = None
        self._P: np.ndarray | None = None
        self._q: np.ndarray | None = None

    # -- pieces a Fisher model adds
    def add_linear(self, beta: float, v: np.ndarray) -> None:
        """Add the linear term ``beta v^T du`` (``v`` in ``u.ravel()``)."""
        self.c = (beta / self.c0) * self.sig * v

    def append_rows(self, rows: np.ndarray) -> None:
        """Add ``|rows d|^2`` (rows already in the scaled variable ``d`` and divided
        by ``sqrt(c0)``)."""
        self._rows.append(rows)
        self._qs.append(np.zeros(rows.shape[0]))

    def set_inv_pos(self, s: np.ndarray, ds: np.ndarray, beta: float) -> None:
        """The ``inv_pos`` term ``beta sum 1 / (s + ds du)``."""
        k = self.c0 / beta
        self.a = k * s
        self.G = k * self.sig * ds

    def use_total_hessian(self, B: np.ndarray, grad: np.ndarray,
                          absolute: bool = False) -> None:
        """Replace the model by ``g^T du + du^T (H_q + B) du / 2`` with the exact
        quadratic curvature ``H_q`` of the control and terminal terms, the Fisher
        Hessian estimate ``B`` (possibly indefinite) and the true gradient, the
        total Hessian projected onto the PSD cone (``absolute``: its eigenvalues
        replaced by their absolute values)."""
        P = np.vstack(self._rows)
        sig, c0 = self.sig, self.c0
        Hq = 2.0 * (P.T @ P) / sig**2 * c0
        H = Hq + B
        self._P = psd_factor(H, floor=1e-9 * max(np.abs(np.diag(Hq)).max(), 1e-300),
                             absolute=absolute) * sig / np.sqrt(2 * c0)
        self._q = np.zeros(self._P.shape[0])
        self.c = sig * grad / c0

    # -- the data
    @property
    def P(self) -> np.ndarray:
        """Rows of the squared term."""
        return self._P if self._P is not None else np.vstack(self._rows)

    @property
    def q(self) -> np.ndarray:
        """Offsets of the squared term."""
        return self._q if self._q is not None else np.concatenate(self._qs)

    def value(self, d: np.ndarray) -> float:
        """Model cost (scaled by ``1/c0``) at the scaled step ``d``, constants dropped."""
        r = self.P @ d + self.q
        v = float(r @ r + self.c @ d)
        if self.a is not None:
            t = self.a + self.G @ d
            v += float(np.sum(1.0 / t)) if np.all(t > 0) else np.inf
        return v


# ---------------------------------------------------------------------------- helpers
def psd_factor(B: np.ndarray, floor: float | None = None,
               absolute: bool = False) -> np.ndarray:
    """``R`` with ``R^T R = B``, or, with ``floor``, of the PSD projection of ``B``
    with eigenvalues clipped at ``floor`` (Cholesky when ``B`` is PD and no floor
    is given); ``absolute`` uses ``max(|lambda|, floor)`` instead (the negative
    curvature flipped, not dropped)."""
    import scipy.linalg

    if floor is None:
        try:
            return np.linalg.cholesky(B).T
        except np.linalg.LinAlgError:
            floor = 0.0
    # scipy's LAPACK driver: numpy.linalg.eigh was measured 100x slower (30 ms vs
    # 0.3 ms) on these graded 60 x 60 matrices on this machine
    lam, V = scipy.linalg.eigh(0.5 * (B + B.T), driver="evr", check_finite=False)
    lam = np.abs(lam) if absolute else lam
    return (V * np.sqrt(np.clip(lam, floor, None))).T


def sr1_update(B: FloatArray, s: FloatArray, y: FloatArray) -> FloatArray:
    """Symmetric rank-one update (Nocedal & Wright eq. 6.24), skipped when unstable (6.26)."""
    r = y - B @ s
    den = float(r @ s)
    if abs(den) < 1e-8 * np.linalg.norm(s) * np.linalg.norm(r) or den == 0.0:
        return B
    return B + np.outer(r, r) / den


def bfgs_update(B: FloatArray, s: FloatArray, y: FloatArray) -> FloatArray:
    """Damped BFGS update (Powell 1978; Nocedal & Wright, Procedure 18.2)."""
    Bs = B @ s
    sBs = float(s @ Bs)
    if sBs <= 0:
        return B
    sy = float(s @ y)
    if sy < 0.2 * sBs:
        theta = 0.8 * sBs / (sBs - sy)
        y = theta * y + (1 - theta) * Bs
        sy = float(s @ y)
    if sy <= 1e-300:
        return B
    B = B - np.outer(Bs, Bs) / sBs + np.outer(y, y) / sy
    return 0.5 * (B + B.T)


def gauss_newton_matrix(ocp: ParticleOCP, ev: OCPEvaluation) -> FloatArray:
    """The Gauss-Newton (convex) part of the Fisher Hessian, ``ds^T beta psi'' ds``,
    slightly regularised."""
    w2 = np.clip(ocp.beta * ocp.fisher_cost.d2psi(ev.s), 0.0, None)
    B = (ev.ds.T * w2) @ ev.ds  # type: ignore[union-attr]
    scale = max(np.trace(B) / B.shape[0], 1e-12 * ocp.alpha)
    return B + 1e-8 * scale * np.eye(B.shape[0])


def fisher_gradient(ocp: ParticleOCP, ev: OCPEvaluation) -> FloatArray:
    """Gradient of the Fisher term in ``u.ravel()``."""
    return ocp.beta * (ocp.fisher_cost.dpsi(ev.s) @ ev.ds)


# ---------------------------------------------------------------------------- strategies
class FisherModel:
    """How the SCP models the Fisher term (subclass and register to add one).

    Attributes
    ----------
    name : str
    socp : bool
        The model needs a conic solver (not OSQP).
    """

    name = ""
    socp = False

    def start(self, ocp: ParticleOCP, u: FloatArray, ev: OCPEvaluation) -> Any:
        """The model's state at the first nominal point (``None``: stateless)."""
        return None

    def after_trial(self, state: Any, ocp: ParticleOCP, old: Point, new: Point,
                    accepted: bool) -> Any:
        """The state after a trial point with a finite cost; ``old`` and ``new`` are
        ``(u, ev)`` pairs (nominal and trial)."""
        return state

    def build(self, ocp: ParticleOCP, ev: OCPEvaluation, state: Any) -> ConvexModel:
        """The convex model at the nominal point ``ev``."""
        raise NotImplementedError


#: the registry of Fisher models (``SCPOptions.fisher_model``, scenario key ``fisher_model``)
FISHER_MODELS = Registry("fisher_model")


def register_fisher_model(cls: type) -> type:
    """Class decorator registering a :class:`FisherModel` under ``cls.name``."""
    if not (isinstance(cls, type) and issubclass(cls, FisherModel)) or not cls.name:
        raise TypeError("register_fisher_model expects a named FisherModel subclass")
    FISHER_MODELS.register(cls.name, cls())
    return cls


def get_fisher_model(name: str) -> FisherModel:
    """The registered model ``name``; unknown names list the valid ones."""
    return FISHER_MODELS.get(name)


def resolve_fisher_model(name: str, ocp: ParticleOCP) -> FisherModel:
    """The model that ``name`` stands for on ``ocp``.

    A model with a ``resolve(ocp)`` method (``auto``) chooses another registered
    model for the problem; any other registered model stands for itself.

    Parameters
    ----------
    name : str
        A registered model name.
    ocp : ParticleOCP
        The problem the model will be used on.

    Returns
    -------
    FisherModel
    """
    model = get_fisher_model(name)
    resolve = getattr(model, "resolve", None)
    return model if resolve is None else resolve(ocp)


def fisher_model_names() -> list[str]:
    """Sorted names of the registered Fisher models."""
    return FISHER_MODELS.names()


@register_fisher_model
class Linear(FisherModel):
    """First order: ``beta psi'(s) g^T du``."""

    name = "linear"

    def build(self, ocp: ParticleOCP, ev: OCPEvaluation, state: Any) -> ConvexModel:
        m = ConvexModel(ocp, ev)
        if ocp.beta > 0:
            m.add_linear(ocp.beta, ocp.fisher_cost.dpsi(ev.s) @ ev.ds)
        return m


@register_fisher_model
class GaussNewton(Linear):
    """First order plus the convex curvature ``beta psi''(s) (g^T du)^2 / 2``."""

    name = "gauss-newton"

    def build(self, ocp: ParticleOCP, ev: OCPEvaluation, state: Any) -> ConvexModel:
        m = super().build(ocp, ev, state)
        if ocp.beta > 0:
            w2 = np.clip(ocp.beta * ocp.fisher_cost.d2psi(ev.s), 0.0, None)
            m.append_rows(np.sqrt(w2 / (2 * m.c0))[:, None] * m.sig * ev.ds)
        return m


@register_fisher_model
class Hessian(FisherModel):
    """True gradient, SR1 estimate of the Fisher Hessian from every trial point."""

    name = "hessian"
    absolute = False   # flip (True) or clip (False) the negative eigenvalues

    def start(self, ocp: ParticleOCP, u: FloatArray, ev: OCPEvaluation) -> Any:
        return gauss_newton_matrix(ocp, ev)

    def after_trial(self, state: Any, ocp: ParticleOCP, old: Point, new: Point,
                    accepted: bool) -> Any:
        (u, ev), (u_new, ev_new) = old, new
        return sr1_update(state, u_new.ravel() - u.ravel(),
                          fisher_gradient(ocp, ev_new) - fisher_gradient(ocp, ev))

    def build(self, ocp: ParticleOCP, ev: OCPEvaluation, state: Any) -> ConvexModel:
        m = ConvexModel(ocp, ev)
        m.use_total_hessian(state, ev.grad, absolute=self.absolute)  # type: ignore[arg-type]
        return m


@register_fisher_model
class Exact(Hessian):
    """The exact Fisher Hessian at every accepted point."""

    name = "exact"

    def start(self, ocp: ParticleOCP, u: FloatArray, ev: OCPEvaluation) -> Any:
        return ocp.fisher_hessian(u)

    def after_trial(self, state: Any, ocp: ParticleOCP, old: Point, new: Point,
                    accepted: bool) -> Any:
        return ocp.fisher_hessian(new[0]) if accepted else state


@register_fisher_model
class ExactAbs(Exact):
    """The exact Fisher Hessian, the total Hessian's eigenvalues made ``|lambda|``."""

    name = "exact-abs"
    absolute = True


@register_fisher_model
class Auto(FisherModel):
    """``exact-abs`` where :attr:`~sqp_tan.planning.problem.ParticleOCP.supports_exact_hessian`
    holds (linear dynamics, the ``trace`` cost, a terrain with third derivatives),
    else ``hessian``; :func:`resolve_fisher_model` makes the choice once per problem."""

    name = "auto"

    def resolve(self, ocp: ParticleOCP) -> FisherModel:
        """The model used on ``ocp``: ``exact-abs`` or ``hessian``."""
        exact = bool(getattr(ocp, "supports_exact_hessian", False))
        return get_fisher_model("exact-abs" if exact else "hessian")

    def start(self, ocp: ParticleOCP, u: FloatArray, ev: OCPEvaluation) -> Any:
        model = self.resolve(ocp)
        return model, model.start(ocp, u, ev)

    def after_trial(self, state: Any, ocp: ParticleOCP, old: Point, new: Point,
                    accepted: bool) -> Any:
        model, inner = state
        new_inner = model.after_trial(inner, ocp, old, new, accepted)
        return state if new_inner is inner else (model, new_inner)

    def build(self, ocp: ParticleOCP, ev: OCPEvaluation, state: Any) -> ConvexModel:
        model, inner = state
        return model.build(ocp, ev, inner)


@register_fisher_model
class BFGS(FisherModel):
    """Gauss-Newton start, damped BFGS updates at accepted points."""

    name = "bfgs"

    def start(self, ocp: ParticleOCP, u: FloatArray, ev: OCPEvaluation) -> Any:
        return gauss_newton_matrix(ocp, ev)

    def after_trial(self, state: Any, ocp: ParticleOCP, old: Point, new: Point,
                    accepted: bool) -> Any:
        if not accepted:
            return state
        (u, ev), (u_new, ev_new) = old, new
        return bfgs_update(state, u_new.ravel() - u.ravel(),
                           fisher_gradient(ocp, ev_new) - fisher_gradient(ocp, ev))

    def build(self, ocp: ParticleOCP, ev: OCPEvaluation, state: Any) -> ConvexModel:
        m = ConvexModel(ocp, ev)
        m.add_linear(ocp.beta, ocp.fisher_cost.dpsi(ev.s) @ ev.ds)
        m.append_rows(psd_factor(state) * m.sig / np.sqrt(2 * m.c0))
        return m


@register_fisher_model
class InvPos(FisherModel):
    """``beta inv_pos(s_bar + g^T du)`` for ``psi = 1/s`` (an SOCP)."""

    name = "inv-pos"
    socp = True

    def build(self, ocp: ParticleOCP, ev: OCPEvaluation, state: Any) -> ConvexModel:
        if not ocp.fisher_cost.inv_pos:
            raise ParameterError(f"fisher_model 'inv-pos' needs psi(s) = 1/s; cost "
                                 f"{ocp.fisher_cost.name!r} is not")
        m = ConvexModel(ocp, ev)
        m.set_inv_pos(ev.s, ev.ds, ocp.beta)  # type: ignore[arg-type]
        return m
