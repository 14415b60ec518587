"""Reading a TOML file of the package's (a scenario, with its optional ``[sweep]`` table).

One reader for :func:`~sqp_tan.campaign.scenario.load_scenario` and
``sqp-tan sweep``: UTF-8 with or without a byte-order mark, every failure a
:class:`~sqp_tan.errors.ParameterError` that names the file.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any

from ..errors import ParameterError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = ["read_toml", "tomllib"]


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
