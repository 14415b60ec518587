"""Reading a TOML file of the package's (a scenario, with its optional ``[sweep]`` table).

One reader for :func:`~sqp_tan.campaign.scenario.load_scenario` and
``sqp-tan sweep``: UTF-8 with or without a byte-order mark, every failure a
:class:`~sqp_tan.errors.ParameterError` that names the file.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from ..errors import ParameterError

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = ["read_toml", "tomllib", "toml_value", "terrain_for_toml", "resolve_relative_paths"]


def read_toml(path, what: str = "scenario file") -> dict:
    """The table of the TOML file ``path``.

    Parameters
    ----------
    path : path-like
    what : str
        How messages name the file.

    Returns
    -------
    dict

    Raises
    ------
    ParameterError
        The file cannot be read or is not valid TOML.
    """
    p = Path(path)
    try:
        return tomllib.loads(p.read_text(encoding="utf-8-sig"))  # a BOM is not TOML
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ParameterError(f"{what} {str(p)!r} is not valid TOML: {exc}") from exc
    except OSError as exc:
        raise ParameterError(f"{what} {str(p)!r} cannot be read: {exc}") from exc


def toml_value(v) -> str:
    """``v`` (bool, int, float, str or a list of them) as a TOML value."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ParameterError(f"cannot write non-finite {v} to TOML")
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    raise ParameterError(f"cannot write {type(v).__name__} to TOML")


def terrain_for_toml(terrain: str, path) -> str:
    """``terrain`` as a TOML at ``path`` should name it (see :func:`load_scenario`)."""
    from ..world import terrain_io  # noqa: F401 - registers the file-based named maps
    from ..world.terrain import terrain_names

    if terrain in terrain_names():
        return terrain
    full = os.path.abspath(os.path.expanduser(terrain))
    if path is None:
        return full
    return os.path.relpath(full, os.path.dirname(os.path.abspath(os.fspath(path))))


def resolve_relative_paths(data: dict, folder: Path) -> None:
    """Make a relative terrain file in a TOML relative to the TOML's folder (in place).

    A registered map name (``"default"``, ``"jacksboro"``, ...) is left as it is.
    """
    from ..world import terrain_io  # noqa: F401 - registers the file-based named maps
    from ..world.terrain import terrain_names

    ter = data.get("terrain")
    if isinstance(ter, str) and ter not in terrain_names():
        tp = Path(ter).expanduser()
        if not tp.is_absolute():
            data["terrain"] = str(folder / tp)
