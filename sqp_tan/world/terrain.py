"""Terrain models ``h_map(x1, x2)`` with exact first and second derivatives.

A :class:`Terrain` maps horizontal positions (metres) of shape ``(..., 2)`` to
heights ``(...)``, gradients ``(..., 2)`` and Hessians ``(..., 2, 2)``. The
height measurement of the drone is ``z = x3 - h_map(x1, x2) + eta``
(:mod:`sqp_tan.measurement`), so the gradient is what carries information about
the horizontal position and the Hessian enters the Fisher-information
derivatives.

Analytic maps live here; gridded elevation models (DEM) with a smooth bicubic
interpolant are in :mod:`sqp_tan.dem`, file loaders in :mod:`sqp_tan.terrain_io`.

>>> import numpy as np
>>> ter = DefaultTerrain()
>>> xy = np.array([[0.0, 0.0], [5000.0, 3500.0]])
>>> h, g, H = ter.evaluate(xy, order=2)
>>> h.shape, g.shape, H.shape
((2,), (2, 2), (2, 2, 2))
>>> bool(np.linalg.norm(g[1]) > 10 * np.linalg.norm(g[0]))  # hills vs flat land
True
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .._validation import as_array, positive
from ..errors import ShapeError
from ..registry import Registry

#: ``(h, g, H)`` of an evaluation (``g``, ``H`` are None below the order asked)
_Eval = tuple[np.ndarray, Any, Any]

__all__ = [
    "Terrain",
    "PlanarTerrain",
    "QuadraticTerrain",
    "DefaultTerrain",
    "TERRAINS",
    "register_terrain",
    "terrain_names",
    "named_terrain",
]


class Terrain(ABC):
    """Base class of terrain models.

    Subclasses implement :meth:`_evaluate` on flat coordinate arrays; the public
    methods check shapes and reshape. ``extent`` is ``(xmin, xmax, ymin, ymax)``
    in metres, or ``None`` for a map defined everywhere.
    """

    extent: tuple[float, float, float, float] | None = None
    source: str = "analytic"

    def evaluate(self, xy: ArrayLike, order: int = 2) -> tuple[np.ndarray, ...]:
        """Height and derivatives at ``xy`` (..., 2).

        Parameters
        ----------
        xy : array_like (..., 2)
            Horizontal positions (m).
        order : {0, 1, 2}
            Highest derivative returned.

        Returns
        -------
        tuple
            ``(h,)``, ``(h, grad)`` or ``(h, grad, hess)`` with shapes ``(...)``,
            ``(..., 2)``, ``(..., 2, 2)``.
        """
        try:
            xy = np.asarray(xy, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ShapeError(f"xy must be numeric array-like (..., 2); got {xy!r}") from exc
        if xy.ndim == 0 or xy.shape[-1] != 2:
            raise ShapeError(f"xy must have shape (..., 2); got {np.shape(xy)}")
        if order not in (0, 1, 2):
            raise ShapeError(f"order must be 0, 1 or 2; got {order!r}")
        lead = xy.shape[:-1]
        flat = xy.reshape(-1, 2)
        out = self._evaluate(flat[:, 0], flat[:, 1], order)
        res = [out[0].reshape(lead)]
        if order >= 1:
            res.append(out[1].reshape(lead + (2,)))
        if order >= 2:
            res.append(out[2].reshape(lead + (2, 2)))
        return tuple(res)

    def height(self, xy: ArrayLike) -> np.ndarray:
        """Terrain height (m) at ``xy`` (..., 2); returns shape ``(...)``."""
        return self.evaluate(xy, 0)[0]

    def gradient(self, xy: ArrayLike) -> np.ndarray:
        """Gradient ``(dh/dx1, dh/dx2)`` at ``xy``; returns shape ``(..., 2)``."""
        return self.evaluate(xy, 1)[1]

    def hessian(self, xy: ArrayLike) -> np.ndarray:
        """Hessian of the height at ``xy``; returns shape ``(..., 2, 2)``."""
        return self.evaluate(xy, 2)[2]

    def third_derivatives(self, xy: ArrayLike) -> np.ndarray:
        """Third derivatives ``d^3 h / dx_a dx_b dx_c`` at ``xy`` (..., 2), shape (..., 2, 2, 2).

        Optional: terrains that do not provide them raise ``NotImplementedError``
        (the exact Fisher Hessian, :func:`sqp_tan.fisher.fisher_hessian`, needs them).
        """
        xy = np.asarray(xy, dtype=np.float64)
        if xy.ndim == 0 or xy.shape[-1] != 2:
            raise ShapeError(f"xy must have shape (..., 2); got {np.shape(xy)}")
        flat = xy.reshape(-1, 2)
        return self._third(flat[:, 0], flat[:, 1]).reshape(xy.shape[:-1] + (2, 2, 2))

    @property
    def has_third_derivatives(self) -> bool:
        """Whether :meth:`third_derivatives` is available."""
        return type(self)._third is not Terrain._third

    def _third(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        raise NotImplementedError(
            f"{type(self).__name__} does not provide third derivatives")

    @abstractmethod
    def _evaluate(self, x: np.ndarray, y: np.ndarray, order: int) -> _Eval:
        """Return ``(h, g, H)`` for flat arrays (``g``/``H`` may be None below ``order``)."""

    def __repr__(self) -> str:
        return f"{type(self).__name__}(source={self.source!r})"


class PlanarTerrain(Terrain):
    """A plane ``h = h0 + a x1 + b x2``: the measurement is then linear-Gaussian.

    With a linear model and Gaussian noise the Kalman filter is exact, which the
    tests use to check the particle filter and the PCRB.

    Parameters
    ----------
    slope : (float, float)
        ``(a, b)``, the constant gradient.
    h0 : float
        Height at the origin (m).
    """

    def __init__(self, slope: ArrayLike = (0.1, -0.05), h0: float = 0.0) -> None:
        self.slope = as_array("slope", slope, (2,))
        self.h0 = float(h0)
        self.source = f"planar(slope={tuple(self.slope)}, h0={self.h0})"

    def _evaluate(self, x: np.ndarray, y: np.ndarray, order: int) -> _Eval:
        h = self.h0 + self.slope[0] * x + self.slope[1] * y
        g = np.broadcast_to(self.slope, (x.size, 2)).copy() if order >= 1 else None
        H = np.zeros((x.size, 2, 2)) if order >= 2 else None
        return h, g, H

    def _third(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.zeros((x.size, 2, 2, 2))


class QuadraticTerrain(Terrain):
    """``h = h0 + b^T p + 0.5 p^T A p`` with ``p = (x1, x2)``: exact test surface.

    Parameters
    ----------
    A : array_like (2, 2)
        Hessian (symmetrised).
    b : array_like (2,)
        Gradient at the origin.
    h0 : float
        Height at the origin (m).
    """

    def __init__(self, A: ArrayLike, b: ArrayLike = (0.0, 0.0), h0: float = 0.0) -> None:
        A = as_array("A", A, (2, 2))
        self.A = 0.5 * (A + A.T)
        self.b = as_array("b", b, (2,))
        self.h0 = float(h0)
        self.source = "quadratic"

    def _evaluate(self, x: np.ndarray, y: np.ndarray, order: int) -> _Eval:
        p = np.stack([x, y], axis=-1)
        Ap = p @ self.A
        h = self.h0 + p @ self.b + 0.5 * np.einsum("ni,ni->n", p, Ap)
        g = Ap + self.b if order >= 1 else None
        H = np.broadcast_to(self.A, (x.size, 2, 2)).copy() if order >= 2 else None
        return h, g, H

    def _third(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.zeros((x.size, 2, 2, 2))


class DefaultTerrain(Terrain):
    """The embedded artificial map: gentle flat land with a region of rough hills.

    ``h = h0 + b(p) + E(p) S(p)`` where

    * ``b`` is a low, long-wave undulation (slopes below 0.01: "flat land"),
    * ``S = sum_m a_m cos(k_m . p + phi_m)`` superposes five plane waves of
      incommensurate wave vectors (wavelengths 700-1300 m) so the hills are
      rough but not periodic,
    * ``E = exp(-q^2 / 2)``, ``q = |p - c|^2 / r^2``, is a flat-topped envelope of
      radius ``r`` centred at ``c``.

    With the defaults the hills (RMS slope about 0.3) sit at ``c = (5000, 3500)``
    m, a detour of about 2-3.5 km off the straight line from the default start
    ``(0, 0)`` to the default target ``(10000, 0)``, as in the paper's
    artificial map.

    Parameters
    ----------
    centre : (float, float)
        Centre ``c`` of the hill region (m).
    radius : float
        Radius ``r`` of the hill region (m).
    amplitude : float
        Scale of the wave amplitudes ``a_m`` (m).
    h0 : float
        Mean ground height (m).
    """

    # (wavelength m, direction deg, relative amplitude, phase rad); fixed numbers,
    # chosen once so that no two wave vectors are commensurate.
    _WAVES = (
        (1300.0, 17.0, 1.00, 0.3),
        (1010.0, 79.0, 0.85, 1.9),
        (870.0, 133.0, 0.75, 4.1),
        (760.0, 211.0, 0.60, 2.6),
        (690.0, 287.0, 0.50, 5.3),
    )

    def __init__(self, centre: ArrayLike = (5000.0, 3500.0), radius: float = 2000.0,
                 amplitude: float = 40.0, h0: float = 100.0) -> None:
        self.centre = as_array("centre", centre, (2,))
        self.radius = positive("radius", radius)
        self.amplitude = positive("amplitude", amplitude, allow_zero=True)
        self.h0 = float(h0)
        lam = np.array([w[0] for w in self._WAVES])
        ang = np.deg2rad([w[1] for w in self._WAVES])
        self._k = (2 * np.pi / lam)[:, None] * np.stack([np.cos(ang), np.sin(ang)], axis=1)
        self._a = self.amplitude * np.array([w[2] for w in self._WAVES])
        self._phi = np.array([w[3] for w in self._WAVES])
        self._kk = np.einsum("mi,mj->mij", self._k, self._k).reshape(-1, 4)
        self._kkk = np.einsum("mi,mj,ml->mijl", self._k, self._k, self._k).reshape(-1, 8)
        self.source = "default"

    # long-wave background: 12 m amplitude, 16 km x 22 km wavelengths
    _BG_A = 12.0
    _BG_K = (2 * np.pi / 16000.0, 2 * np.pi / 22000.0)

    @property
    def formula(self) -> dict:
        """The map as numbers, for code that writes the same function in another form.

        ``h(x, y) = h0 + background_amplitude sin(kx x) cos(ky y)
        + exp(-q^2 / 2) sum_m amplitudes[m] cos(wave_vectors[m] . (x, y) + phases[m])``
        with ``(kx, ky) = background_wavenumbers`` and ``q = |(x, y) - centre|^2 /
        radius^2``. The NumPy evaluation here and the CasADi model of the comparison
        (:mod:`sqp_tan.compare.casadi_model`) both read these arrays.

        Returns
        -------
        dict
            ``h0``, ``background_amplitude``, ``background_wavenumbers`` (2,),
            ``wave_vectors`` (M, 2) in rad/m, ``amplitudes`` (M,), ``phases`` (M,),
            ``centre`` (2,), ``radius``; arrays are copies.
        """
        return {"h0": self.h0, "background_amplitude": self._BG_A,
                "background_wavenumbers": np.array(self._BG_K),
                "wave_vectors": self._k.copy(), "amplitudes": self._a.copy(),
                "phases": self._phi.copy(), "centre": self.centre.copy(),
                "radius": self.radius}

    def _evaluate(self, x: np.ndarray, y: np.ndarray, order: int) -> _Eval:
        n = x.size
        # background b = A sin(kx x) cos(ky y)
        kx, ky = self._BG_K
        sx, cx = np.sin(kx * x), np.cos(kx * x)
        sy, cy = np.sin(ky * y), np.cos(ky * y)
        A = self._BG_A
        h = self.h0 + A * sx * cy
        # waves S = sum a cos(k.p + phi)
        phase = np.stack([x, y], axis=1) @ self._k.T
        phase += self._phi
        if order == 0:
            S = np.cos(phase, out=phase) @ self._a
        else:
            cph = np.cos(phase)
            S = cph @ self._a
        # envelope E
        dx, dy = x - self.centre[0], y - self.centre[1]
        r2 = self.radius**2
        q = (dx * dx + dy * dy) / r2
        E = np.exp(-0.5 * q * q)
        h = h + E * S
        if order == 0:
            return h, None, None
        sph = np.sin(phase)
        aS = sph * self._a  # (n, M)
        Sg = -aS @ self._k  # (n, 2)
        qg = np.stack([2 * dx / r2, 2 * dy / r2], axis=1)
        Eg = (-E * q)[:, None] * qg
        bg = np.stack([A * kx * cx * cy, -A * ky * sx * sy], axis=1)
        g = bg + Eg * S[:, None] + E[:, None] * Sg
        if order == 1:
            return h, g, None
        SH = -((cph * self._a) @ self._kk).reshape(n, 2, 2)
        qq = qg[:, :, None] * qg[:, None, :]
        EH = ((E * q * q - E)[:, None, None] * qq
              - (E * q)[:, None, None] * (2.0 / r2) * np.eye(2))
        bH = np.empty((n, 2, 2))
        bH[:, 0, 0] = -A * kx * kx * sx * cy
        bH[:, 1, 1] = -A * ky * ky * sx * cy
        bH[:, 0, 1] = bH[:, 1, 0] = -A * kx * ky * cx * sy
        cross = Eg[:, :, None] * Sg[:, None, :]
        H = bH + EH * S[:, None, None] + cross + np.swapaxes(cross, 1, 2) \
            + E[:, None, None] * SH
        return h, g, H


def _sym3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a_ij b_k + a_ik b_j + a_jk b_i`` for stacks ``a (n,2,2)``, ``b (n,2)``."""
    return (a[:, :, :, None] * b[:, None, None, :] + a[:, :, None, :] * b[:, None, :, None]
            + a[:, None, :, :] * b[:, :, None, None])


def _default_third(self: DefaultTerrain, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Third derivatives of :class:`DefaultTerrain` (product and chain rules)."""
    n = x.size
    kx, ky = self._BG_K
    A = self._BG_A
    sx, cx = np.sin(kx * x), np.cos(kx * x)
    sy, cy = np.sin(ky * y), np.cos(ky * y)
    T = np.empty((n, 2, 2, 2))
    T[:, 0, 0, 0] = -A * kx**3 * cx * cy
    T[:, 1, 1, 1] = A * ky**3 * sx * sy
    T[:, 0, 0, 1] = T[:, 0, 1, 0] = T[:, 1, 0, 0] = A * kx**2 * ky * sx * sy
    T[:, 0, 1, 1] = T[:, 1, 0, 1] = T[:, 1, 1, 0] = -A * kx * ky**2 * cx * cy
    phase = np.stack([x, y], axis=1) @ self._k.T + self._phi
    cph, sph = np.cos(phase), np.sin(phase)
    k = self._k
    S = cph @ self._a
    S1 = -(sph * self._a) @ k
    S2 = -((cph * self._a) @ self._kk).reshape(n, 2, 2)
    S3 = ((sph * self._a) @ self._kkk).reshape(n, 2, 2, 2)
    dx, dy = x - self.centre[0], y - self.centre[1]
    r2 = self.radius**2
    q = (dx * dx + dy * dy) / r2
    f = np.exp(-0.5 * q * q)
    f1, f2, f3 = -q * f, (q * q - 1) * f, (3 * q - q**3) * f
    q1 = np.stack([2 * dx / r2, 2 * dy / r2], axis=1)
    q2 = np.broadcast_to(2.0 / r2 * np.eye(2), (n, 2, 2))
    E1 = f1[:, None] * q1
    E2 = f2[:, None, None] * q1[:, :, None] * q1[:, None, :] + f1[:, None, None] * q2
    E3 = (f3[:, None, None, None] * q1[:, :, None, None] * q1[:, None, :, None]
          * q1[:, None, None, :] + f2[:, None, None, None] * _sym3(q2, q1))
    T += (E3 * S[:, None, None, None] + _sym3(E2, S1) + _sym3(S2, E1)
          + f[:, None, None, None] * S3)
    return T


DefaultTerrain._third = _default_third  # type: ignore[method-assign,assignment]

#: Registry ``name -> zero-argument factory`` of the named maps (``--terrain NAME``).
TERRAINS = Registry("terrain", hint="(or give a path to a .npz, .asc or .tif file)")


def register_terrain(name: str) -> Callable[[Callable[[], Terrain]], Callable[[], Terrain]]:
    """Decorator registering a zero-argument factory under a terrain ``name``.

    Parameters
    ----------
    name : str
        The name given as ``Scenario(terrain=name)`` or ``--terrain name``.

    Returns
    -------
    callable
        The decorator; it returns the factory unchanged.
    """
    return TERRAINS.register(name)


def terrain_names() -> list[str]:
    """Names accepted by :func:`named_terrain` (and ``--terrain``)."""
    return TERRAINS.names()


def named_terrain(name: str) -> Terrain:
    """Build the registered terrain ``name``; unknown names list the valid ones."""
    return TERRAINS.get(name)()


register_terrain("default")(DefaultTerrain)
register_terrain("flat")(lambda: PlanarTerrain(slope=(0.0, 0.0), h0=100.0))
