"""The state layout of a dynamics model: its components' names and units, and which
of them the altimeter reads.

A model's state is a vector of ``n_x`` components. The altimeter measures the height
above the terrain, ``z = x[height] - h_map(x[horizontal]) (+ x[bias])``, so the Fisher
information of a measurement touches only the horizontal position, the height and
(when the model carries one) an altimeter bias; the rest (velocities, airspeed,
heading, ...) is informed through the dynamics. A :class:`StateLayout` says which
component is which, and gives every component a name and a unit for the run files,
:func:`~sqp_tan.campaign.analysis.open_campaign` and the figures.

The built-in models share :data:`POSITION_VELOCITY_LAYOUT`
(``x1, x2, x3, v1, v2, v3``: east, north, height and their velocities); a model
declares its own as the attribute ``layout`` (with ``n_x`` and ``n_u``), and
:func:`state_layout` reads it, giving a model that declares none (a user's model
written before layouts existed) the 6-state default.

>>> lay = StateLayout(("x1", "x2", "x3", "v1", "v2", "v3", "b"),
...                   ("m", "m", "m", "m/s", "m/s", "m/s", "m"), bias=6)
>>> lay.n_x, lay.measured, lay.position
(7, (0, 1, 2, 6), (0, 1, 2))
>>> lay.fisher_weights().tolist()
[1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ..errors import ParameterError, ShapeError

__all__ = ["StateLayout", "POSITION_VELOCITY_LAYOUT", "state_layout", "state_size",
           "measured_blocks", "check_state_control"]


def check_state_control(x: ArrayLike, u: ArrayLike, n_x: int, n_u: int
                        ) -> tuple[np.ndarray, np.ndarray]:
    """``x`` and ``u`` as float arrays of shapes ``(..., n_x)`` and ``(..., n_u)``: what a
    dynamics model's ``step`` and Jacobians check (:class:`~sqp_tan.errors.ShapeError`
    otherwise)."""
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    if x.shape[-1:] != (n_x,):
        raise ShapeError(f"x must have shape (..., {n_x}); got {x.shape}")
    if u.shape[-1:] != (n_u,):
        raise ShapeError(f"u must have shape (..., {n_u}); got {u.shape}")
    return x, u


def _names(field: str, value: object, n: int | None) -> tuple[str, ...]:
    if isinstance(value, str) or not isinstance(value, (tuple, list)):
        raise ParameterError(f"StateLayout.{field} must be a tuple of strings; got {value!r}")
    out = tuple(value)
    if not all(isinstance(v, str) for v in out):
        raise ParameterError(f"StateLayout.{field} must hold strings; got {value!r}")
    if n is not None and len(out) != n:
        raise ParameterError(
            f"StateLayout.{field} must have one entry per component ({n}); got {len(out)}")
    return out


@dataclass(frozen=True)
class StateLayout:
    """Names, units and roles of a model's state components (frozen, validated).

    Parameters
    ----------
    names : tuple of str
        Short names, one per component, distinct and non-empty (``"x1"``, ``"v1"``, ...);
        ``n_x = len(names)``.
    units : tuple of str
        SI unit of each component (``"m"``, ``"m/s"``, ``"rad"``, ...).
    long_names : tuple of str or None
        Descriptions for the figures and the run files; ``None``: the names.
    horizontal : (int, int)
        Indices of the horizontal position (east, north; metres), where the map is read.
    height : int
        Index of the height (m) the altimeter measures above the terrain.
    bias : int or None
        Index of an additive altimeter bias (m): the altimeter reads
        ``x[height] - h_map + x[bias]``; ``None``: no bias.
    """

    names: tuple[str, ...]
    units: tuple[str, ...]
    long_names: tuple[str, ...] | None = None
    horizontal: tuple[int, int] = (0, 1)
    height: int = 2
    bias: int | None = None

    def __post_init__(self) -> None:
        s = object.__setattr__
        names = _names("names", self.names, None)
        if not names or any(not v for v in names) or len(set(names)) != len(names):
            raise ParameterError(
                f"StateLayout.names must be distinct non-empty strings; got {names!r}")
        n = len(names)
        s(self, "names", names)
        s(self, "units", _names("units", self.units, n))
        if self.long_names is not None:
            s(self, "long_names", _names("long_names", self.long_names, n))
        try:
            hor = tuple(int(i) for i in self.horizontal)
        except (TypeError, ValueError):
            raise ParameterError(
                f"StateLayout.horizontal must be two indices; got {self.horizontal!r}") from None
        s(self, "horizontal", hor)
        roles = {"horizontal": hor, "height": (self.height,)}
        if self.bias is not None:
            roles["bias"] = (self.bias,)
        for role, idx in roles.items():
            if len(idx) != (2 if role == "horizontal" else 1) or not all(
                    isinstance(i, (int, np.integer)) and not isinstance(i, bool)
                    and 0 <= i < n for i in idx):
                raise ParameterError(f"StateLayout.{role} must be index(es) in [0, {n}); "
                                     f"got {getattr(self, role)!r}")
        s(self, "height", int(self.height))
        if self.bias is not None:
            s(self, "bias", int(self.bias))
        if len(set(self.measured)) != len(self.measured):
            raise ParameterError("StateLayout: horizontal, height and bias must be distinct "
                                 f"components; got {self.measured}")

    @property
    def n_x(self) -> int:
        """Number of state components."""
        return len(self.names)

    @property
    def measured(self) -> tuple[int, ...]:
        """The components the altimeter reads, in the order ``horizontal, height[, bias]``:
        its Jacobian is ``(-grad h_map, 1[, 1])`` on them and zero elsewhere."""
        return self.horizontal + (self.height,) + (() if self.bias is None else (self.bias,))

    @property
    def position(self) -> tuple[int, int, int]:
        """The horizontal position and the height (3-D position, metres)."""
        return self.horizontal + (self.height,)

    @property
    def horizontal_index(self) -> slice | list[int]:
        """Index of the horizontal position in a ``(..., n_x)`` array: a slice when the two
        components are adjacent (a view), else a list."""
        a, b = self.horizontal
        return slice(a, a + 2) if b == a + 1 else [a, b]

    @property
    def labels(self) -> tuple[str, ...]:
        """``long_names`` when given, else ``names``."""
        return self.long_names if self.long_names is not None else self.names

    def fisher_weights(self) -> np.ndarray:
        """The default Fisher weights ``w`` of ``tr(diag(w) J)``: 1 on the horizontal
        position, 0 elsewhere (the paper's choice for the 6-state model)."""
        w = np.zeros(self.n_x)
        w[list(self.horizontal)] = 1.0
        return w

    def to_dict(self) -> dict[str, Any]:
        """Plain values (JSON): what a run file records."""
        return {"names": list(self.names), "units": list(self.units),
                "long_names": None if self.long_names is None else list(self.long_names),
                "horizontal": list(self.horizontal), "height": self.height,
                "bias": self.bias}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> StateLayout:
        """The inverse of :meth:`to_dict`."""
        lng = d.get("long_names")
        return cls(tuple(d["names"]), tuple(d["units"]),
                   None if lng is None else tuple(lng), tuple(d.get("horizontal", (0, 1))),
                   int(d.get("height", 2)), d.get("bias"))

    def is_default(self) -> bool:
        """Whether this is :data:`POSITION_VELOCITY_LAYOUT` (what a run file without a
        state record means)."""
        return self == POSITION_VELOCITY_LAYOUT


#: the layout of the built-in 6-state models (and of every model that declares none)
POSITION_VELOCITY_LAYOUT = StateLayout(
    ("x1", "x2", "x3", "v1", "v2", "v3"), ("m", "m", "m", "m/s", "m/s", "m/s"),
    ("east position", "north position", "height", "east velocity", "north velocity",
     "vertical velocity"))


def measured_blocks(midx: tuple[int, ...] | list[int] | np.ndarray
                    ) -> tuple[tuple[Any, Any], tuple[Any, Any], tuple[Any, Any]]:
    """Indexers of the blocks of a ``(..., n_x, n_x)`` array on the measured components
    ``midx`` (:attr:`StateLayout.measured`; the first two the horizontal position):
    ``(measured x measured, measured x horizontal, horizontal x measured)``, slices
    for the 6-state models' ``(0, 1, 2)`` (views), else broadcasting index arrays.
    Use as ``A[(..., *block)]``.

    >>> import numpy as np
    >>> mm, mh, hm = measured_blocks((0, 1, 2, 6))
    >>> np.zeros((5, 7, 7))[(slice(None), *mh)].shape
    (5, 4, 2)
    """
    midx = np.asarray(midx)
    if midx.tolist() == [0, 1, 2]:
        return ((slice(0, 3), slice(0, 3)), (slice(0, 3), slice(0, 2)),
                (slice(0, 2), slice(0, 3)))
    r, h = midx[:, None], midx[None, :2]
    return (r, midx[None, :]), (r, h), (h.T, midx[None, :])


def state_layout(model: object) -> StateLayout:
    """The :class:`StateLayout` a dynamics model declares (attribute ``layout``), or
    :data:`POSITION_VELOCITY_LAYOUT` for a model without one (a 6-state user model).

    Raises
    ------
    ParameterError
        ``layout`` is not a :class:`StateLayout`, or disagrees with the model's ``n_x``
        (or ``nx``).
    """
    lay = getattr(model, "layout", None)
    if lay is None:
        lay = POSITION_VELOCITY_LAYOUT
    elif not isinstance(lay, StateLayout):
        raise ParameterError(f"{type(model).__name__}.layout must be a StateLayout; "
                             f"got {type(lay).__name__}")
    for attr in ("n_x", "nx"):
        n = getattr(model, attr, None)
        if n is not None and int(n) != lay.n_x:
            raise ParameterError(f"{type(model).__name__}.{attr} = {n} but its layout has "
                                 f"{lay.n_x} components {lay.names}")
    return lay


def state_size(model: object) -> int:
    """``n_x`` of a dynamics model (:func:`state_layout`)."""
    return state_layout(model).n_x
