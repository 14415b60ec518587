"""Reading a TOML file of the package's (a scenario, with its optional ``[sweep]`` table).

One reader for :func:`~sqp_tan.campaign.scenario.load_scenario` and
``sqp-tan sweep``: UTF-8 with or without a byte-order mark, every failure a
:class:`~sqp_tan.errors.ParameterError` that names the file. The writer,
:meth:`~sqp_tan.campaign.scenario.Scenario.to_toml`, writes its values with
:func:`toml_value`, which quotes strings with :func:`toml_string`.

The package writes TOML itself rather than through ``tomli-w``: a scenario file
is flat (keys, numbers, strings, arrays) and meant to be edited, and ``tomli-w``
writes every array one element per line (the 6x6 ``P0`` alone would take 49
lines); the one subtle part, escaping strings, is :func:`toml_string`, tested
against the reader for arbitrary text.
"""

from __future__ import annotations

import math
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ParameterError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = ["read_toml", "toml_string", "tomllib", "toml_value", "terrain_for_toml",
           "resolve_relative_paths"]


def read_toml(path: str | os.PathLike[str], what: str = "scenario file") -> dict[str, Any]:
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


#: the escapes of a TOML basic string with a short form (TOML 1.0, "String")
_TOML_ESCAPES = {'"': '\\"', "\\": "\\\\", "\b": "\\b", "\t": "\\t", "\n": "\\n",
                 "\f": "\\f", "\r": "\\r"}


def toml_string(text: str) -> str:
    r"""``text`` as a TOML basic string: quotes, backslashes and every control
    character (U+0000 to U+001F, U+007F) escaped, as the TOML 1.0 specification
    requires; any other character as it is (the file is UTF-8).

    Parameters
    ----------
    text : str

    Returns
    -------
    str

    Raises
    ------
    ParameterError
        ``text`` holds a lone surrogate (not a Unicode scalar value: TOML cannot
        hold it, e.g. an undecodable file name).

    Examples
    --------
    >>> print(toml_string('a "b"\tc\\d'))
    "a \"b\"\tc\\d"
    """
    out = []
    for ch in text:
        if ch in _TOML_ESCAPES:
            out.append(_TOML_ESCAPES[ch])
        elif ch < " " or ch == "\x7f":
            out.append(f"\\u{ord(ch):04X}")
        elif "\ud800" <= ch <= "\udfff":
            raise ParameterError(f"cannot write {text!r} to TOML: it holds the lone surrogate "
                                 f"U+{ord(ch):04X} (not a Unicode character)")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def toml_value(v: object) -> str:
    """``v`` as a TOML value: a bool, an integer (NumPy's too), a finite float, a string
    (:func:`toml_string`) or a list or tuple of these (an array).

    Raises
    ------
    ParameterError
        Any other type, or a non-finite float.

    Examples
    --------
    >>> print(toml_value([1, 2.5, "a", True]))
    [1, 2.5, "a", true]
    """
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ParameterError(f"cannot write non-finite {v} to TOML")
        return repr(v)
    if isinstance(v, str):
        return toml_string(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    raise ParameterError(f"cannot write {type(v).__name__} to TOML")


def terrain_for_toml(terrain: str, path: str | os.PathLike[str] | None) -> str:
    """``terrain`` as a TOML at ``path`` should name it (see :func:`load_scenario`)."""
    from ..world import terrain_io  # noqa: F401 - registers the file-based named maps
    from ..world.terrain import terrain_names

    if terrain in terrain_names():
        return terrain
    full = os.path.abspath(os.path.expanduser(terrain))
    if path is None:
        return full
    return os.path.relpath(full, os.path.dirname(os.path.abspath(os.fspath(path))))


def resolve_relative_paths(data: dict[str, Any], folder: Path) -> None:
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
