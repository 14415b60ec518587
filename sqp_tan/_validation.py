"""Input checks shared by the public constructors (internal)."""

from __future__ import annotations

from collections.abc import Collection, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from .errors import ParameterError, ShapeError

#: largest plausible |position| (m), |velocity| (m/s) and standard deviation (m)
MAX_POSITION = 1e8
MAX_SPEED = 1e5
MAX_STD = 1e8
#: plausible terrain heights (m): below the deepest trench, above the highest peak
HEIGHT_RANGE = (-12_000.0, 10_000.0)

#: longest repr of a value quoted in an error message
MAX_REPR = 80
#: appended to a terrain message that names a keyword of ``load_terrain``: those
#: keywords have no ``sqp-tan`` flag, so the command line needs the file fixed
CLI_GEOREF_HINT = ("(keywords of sqp_tan.load_terrain in Python; sqp-tan has no such flag: "
                   "georeference the file instead, e.g. gdal_translate -a_srs EPSG:XXXX "
                   "-a_ullr ULX ULY LRX LRY in.tif out.tif, or add a .prj / world file)")


def short(value: object, limit: int = MAX_REPR) -> str:
    """``repr(value)`` cut to ``limit`` characters (a huge value must not make a huge
    message); arrays are summarised by shape and dtype."""
    if isinstance(value, np.ndarray) and value.size > 8:
        return f"<array of shape {value.shape}, dtype {value.dtype}>"
    if isinstance(value, (list, tuple, dict, set)) and len(value) > 8:
        return f"<{type(value).__name__} of {len(value)} items>"
    try:
        text = repr(value)
    except Exception:  # noqa: BLE001 - a repr that fails must not hide the real error
        text = f"<{type(value).__name__}>"
    return text if len(text) <= limit else text[: limit - 3] + "..."


def compact_repr(obj: Any, fields: Sequence[str] | None = None, *, width: int = 96) -> str:
    """A few lines that describe a result object: its class and its fields, each value
    cut by :func:`short` (arrays by shape and dtype), wrapped at ``width``.

    ``fields`` default to the dataclass fields of ``obj`` that have ``repr=True``.
    """
    import dataclasses

    if fields is None:
        fields = [f.name for f in dataclasses.fields(obj) if f.repr]
    parts = [f"{name}={short(getattr(obj, name, None), 48)}" for name in fields]
    lines: list[str] = []
    line = f"{type(obj).__name__}("
    for i, part in enumerate(parts):
        piece = part + (", " if i < len(parts) - 1 else ")")
        if len(line) + len(piece) > width and line.strip():
            lines.append(line.rstrip())
            line = "    "
        line += piece
    lines.append(line if parts else line + ")")
    return "\n".join(lines)


def _is_bool(value: object) -> bool:
    return isinstance(value, (bool, np.bool_)) or (
        isinstance(value, np.ndarray) and value.dtype == np.bool_)


def as_array(name: str, value: Any, shape: Sequence[int | None] | None = None, *,
             finite: bool = True) -> npt.NDArray[np.float64]:
    """Return ``value`` as a new float64 array, checking its shape and finiteness.

    ``shape`` entries of ``None`` accept any length on that axis.
    """
    if _is_bool(value) or (isinstance(value, (list, tuple)) and value
                           and all(isinstance(v, (bool, np.bool_)) for v in value)):
        raise ShapeError(f"{name} must be numeric, not true/false; got {short(value)}")
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ShapeError(f"{name} must be numeric array-like; got {short(value)}") from exc
    if shape is not None:
        ok = arr.ndim == len(shape) and all(
            s is None or s == n for s, n in zip(shape, arr.shape, strict=False))
        if not ok:
            want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
            raise ShapeError(f"{name} must have shape {want}; got shape {arr.shape}")
    if finite and not np.all(np.isfinite(arr)):
        raise ShapeError(f"{name} must be finite; it holds NaN or inf")
    return arr


def positive(name: str, value: Any, *, allow_zero: bool = False) -> float:
    """Check a positive (or non-negative) finite scalar and return it as float."""
    v = number(name, value)
    if not np.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        rng = ">= 0" if allow_zero else "> 0"
        raise ParameterError(f"{name} must be finite and {rng}; got {short(value)}")
    return v


def number(name: str, value: Any) -> float:
    """``float(value)`` for a real number; a bool, a string or an array is refused."""
    if _is_bool(value):
        raise ParameterError(f"{name} must be a number, not true/false; got {value!r}")
    if isinstance(value, str) or not np.isscalar(value) and np.ndim(value) != 0:
        raise ParameterError(f"{name} must be a number; got {short(value)}")
    try:
        return float(value)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ParameterError(f"{name} must be a number; got {short(value)}") from exc


def in_range(name: str, value: Any, lo: float, hi: float, unit: str = "") -> float:
    """A finite number in ``[lo, hi]`` (physically plausible), as float.

    The message names the parameter, the range with its unit and the value.
    """
    v = number(name, value)
    if not (lo <= v <= hi):
        u = f" {unit}" if unit else ""
        raise ParameterError(f"{name} must be between {lo:g} and {hi:g}{u}; got {short(value)}")
    return v


def positive_int(name: str, value: Any, *, minimum: int = 1) -> int:
    """Check an integer >= ``minimum`` and return it."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        else:
            raise ParameterError(
                f"{name} must be an integer >= {minimum}; got {short(value)}")
    if value < minimum:
        raise ParameterError(f"{name} must be an integer >= {minimum}; got {short(value)}")
    return int(value)


def covariance(name: str, value: Any, n: int, *,
               allow_singular: bool = True) -> npt.NDArray[np.float64]:
    """Check a symmetric positive (semi-)definite ``n x n`` matrix."""
    arr = as_array(name, value, (n, n))
    if not np.allclose(arr, arr.T, rtol=1e-10, atol=1e-12 * max(1.0, np.abs(arr).max())):
        raise ParameterError(f"{name} must be symmetric")
    arr = 0.5 * (arr + arr.T)
    try:
        eig = np.linalg.eigvalsh(arr)
    except np.linalg.LinAlgError:
        raise ParameterError(f"{name}: its eigenvalues cannot be computed (entries of "
                             f"magnitude up to {np.abs(arr).max():.3g})") from None
    scale = max(1.0, float(np.abs(eig).max()))
    if eig.min() < -1e-10 * scale:
        raise ParameterError(
            f"{name} must be positive semi-definite; its smallest eigenvalue is {eig.min():.3g}")
    if not allow_singular and eig.min() <= 1e-14 * scale:
        raise ParameterError(
            f"{name} must be positive definite; its smallest eigenvalue is {eig.min():.3g}")
    return arr


def as_generator(rng: object) -> np.random.Generator:
    """A :class:`numpy.random.Generator` from a Generator (used as it is), an int seed,
    a :class:`numpy.random.SeedSequence` or ``None`` (a fresh generator seeded from the
    operating system: not reproducible), as SPEC 7 asks.

    The global random state is never used.
    """
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None:
        return np.random.default_rng()
    if isinstance(rng, (int, np.integer)) and not isinstance(rng, bool):
        return np.random.default_rng(int(rng))
    if isinstance(rng, np.random.SeedSequence):
        return np.random.default_rng(rng)
    raise ParameterError(
        f"rng must be a numpy.random.Generator, an int seed, a SeedSequence or None; got "
        f"{type(rng).__name__}")


# --------------------------------------------------------------------- option parts
# Helpers of the frozen, validated parts of a scenario (WorldModel, Costs, Campaign).

def frozen_array(a: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """A read-only float64 copy of ``a``."""
    a = np.array(a, dtype=np.float64)
    a.flags.writeable = False
    return a


def available_memory() -> int | None:
    """The memory this process can still use (bytes): ``MemAvailable`` on Linux, else
    the physical memory; ``None`` when it cannot be told."""
    import os

    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (AttributeError, OSError, ValueError):  # pragma: no cover - not POSIX
        return None


def check_memory(need: float, what: str, fix: str, available: float | None = None) -> None:
    """Refuse, before the work, ``what`` when its ``need`` (bytes) exceeds the memory
    available: the one up-front check of every size (particles, grids, kernels).

    Raises
    ------
    ParameterError
        ``"<what> needs about X GB of memory, more than the Y GB available; <fix>"``.
    """
    avail = available_memory() if available is None else available
    if avail is not None and need > avail:
        raise ParameterError(f"{what} needs about {need / 1e9:.3g} GB of memory, more than "
                             f"the {avail / 1e9:.3g} GB available; {fix}")


def limited(name: str, value: Any, limits: dict[str, tuple[float, float, str]]) -> float:
    """``value`` checked against ``limits[name] = (low, high, unit)`` (positive, and
    zero allowed when ``low`` is 0)."""
    lo, hi, unit = limits[name]
    v = positive(name, value, allow_zero=lo == 0.0)
    return in_range(name, v, lo, hi, unit)


def state_vector(name: str, value: Any,
                 units: Sequence[str] | None = None) -> npt.NDArray[np.float64]:
    """A state of plausible magnitude: by default a 6-state (position m, velocity m/s);
    with ``units`` (one per component) of that size, the components in ``"m"`` checked
    as positions, those in ``"m/s"`` as velocities, the others not."""
    if units is None:
        x = as_array(name, value, (6,))
        pos, vel = x[:3], x[3:]
    else:
        x = as_array(name, value, (len(units),))
        u = np.asarray(units)
        pos, vel = x[u == "m"], x[u == "m/s"]
    if np.any(np.abs(pos) > MAX_POSITION) or np.any(np.abs(vel) > MAX_SPEED):
        raise ParameterError(
            f"{name} must have |position| <= {MAX_POSITION:g} m and |velocity| <= "
            f"{MAX_SPEED:g} m/s; got {short(x.tolist())}")
    return x


def plausible_states(name: str, X: npt.NDArray[np.float64],
                     units: Sequence[str] | None = None) -> npt.NDArray[np.float64]:
    """Refuse states ``X (..., n)`` beyond the plausible positions and speeds (they overflow
    the costs): by default a 6-state's first 3 and last 3 components, with ``units`` (one
    per component) those in ``"m"`` and in ``"m/s"``."""
    if units is None:
        pos, vel = X[..., :3], X[..., 3:]
    else:
        u = np.asarray(units)
        pos, vel = X[..., u == "m"], X[..., u == "m/s"]
    big_p = float(np.abs(pos).max()) if pos.size else 0.0
    big_v = float(np.abs(vel).max()) if vel.size else 0.0
    if X.size and (big_p > MAX_POSITION or big_v > MAX_SPEED):
        raise ParameterError(
            f"{name} must have |position| <= {MAX_POSITION:g} m and |velocity| <= "
            f"{MAX_SPEED:g} m/s; the largest entries are {big_p:.3g} m and {big_v:.3g} m/s")
    return X


def position_xy(name: str, value: Any) -> tuple[float, float]:
    """A horizontal position ``(x, y)`` (m) of plausible magnitude."""
    xy = as_array(name, value, (2,))
    if np.any(np.abs(xy) > MAX_POSITION):
        raise ParameterError(f"{name} must be within {MAX_POSITION:g} m of the origin in x "
                             f"and y; got {short(xy.tolist())}")
    return float(xy[0]), float(xy[1])


def state_cov(name: str, value: Any, *, allow_singular: bool = True,
              n: int = 6) -> npt.NDArray[np.float64]:
    """An ``n x n`` covariance (6 x 6 by default) with entries of plausible magnitude."""
    P = as_array(name, value, (n, n))
    if np.abs(P).max() > MAX_STD ** 2:
        raise ParameterError(f"{name} must have entries <= {MAX_STD ** 2:g} (a standard "
                             f"deviation of {MAX_STD:g}); its largest is "
                             f"{np.abs(P).max():.3g}")
    return covariance(name, P, n, allow_singular=allow_singular)


def flag(name: str, value: object) -> bool:
    """A true/false value (a bool or numpy bool)."""
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    raise ParameterError(f"{name} must be true or false; got {short(value)}")


def one_of(name: str, value: object, allowed: Collection[str]) -> str:
    """``value`` if it is one of the names ``allowed``."""
    from .errors import UnknownNameError

    if not isinstance(value, str) or value not in allowed:
        raise UnknownNameError(
            f"{name} must be one of {', '.join(allowed)}; got {short(value)}")
    return value


def fields_equal(a: Any, b: Any) -> bool:
    """Whether two dataclass instances of one type hold equal fields (arrays compared
    by value), for the ``__eq__`` of frozen parts holding arrays."""
    import dataclasses

    if type(a) is not type(b):
        return NotImplemented
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            if not np.array_equal(x, y):
                return False
        elif x != y:
            return False
    return True
