"""Terrain paths that survive a move: how ``summary.json`` records a terrain file,
and how a scenario is read back from a ``summary.json``.

A campaign on a terrain file records, in ``summary.json``'s ``scenario``, the
entry ``terrain_paths``: the path as given, the path relative to the summary
file, the resolved absolute path and the digest of the map's contents
(:func:`~sqp_tan.loop.provenance.terrain_digest`). :func:`summary_scenario` reads
the scenario of a ``summary.json`` and finds its terrain relative to the summary
file first (the campaign folder and its map moved together), then by the
absolute path (the campaign folder moved alone), then as given; the map found
must have the recorded digest.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from ..errors import ParameterError, TerrainFileError

__all__ = ["terrain_paths", "summary_scenario", "TERRAIN_PATHS_KEY"]

#: the ``scenario`` entry of summary.json that records a terrain file's paths
TERRAIN_PATHS_KEY = "terrain_paths"


def terrain_paths(terrain: str, summary_dir: str | os.PathLike[str],
                  digest: str) -> dict[str, str | None] | None:
    """The ``terrain_paths`` record of a terrain file (None for a named map).

    Parameters
    ----------
    terrain : str
        The scenario's ``terrain`` (a registered name or a file path).
    summary_dir : path-like
        The folder ``summary.json`` is written in.
    digest : str
        The map's content digest.

    Returns
    -------
    dict or None
        ``given``, ``relative_to_summary``, ``absolute`` and ``digest``.
    """
    from ..world.terrain import terrain_names

    if terrain in terrain_names():
        return None
    absolute = Path(terrain).resolve()
    try:
        rel = os.path.relpath(absolute, Path(summary_dir).resolve())
    except ValueError:  # pragma: no cover - another drive on Windows
        rel = None
    return {"given": str(terrain), "relative_to_summary": rel, "absolute": str(absolute),
            "digest": digest}


def summary_scenario(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The scenario of a ``summary.json`` as ``load_scenario`` keys, its terrain found.

    Parameters
    ----------
    path : path-like
        A ``summary.json``.

    Returns
    -------
    dict
        The scenario's keys, ``terrain`` replaced by the path of the map found; the
        recorded digest under the private key ``_terrain_digest`` (checked by
        ``load_scenario`` once the map is loaded).

    Raises
    ------
    ParameterError
        Not a summary with a ``scenario``.
    TerrainFileError
        The terrain file is at none of its recorded paths.
    """
    p = Path(path)
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise ParameterError(f"{str(p)!r} is not a readable summary.json: {exc}") from exc
    if not isinstance(doc, dict) or not isinstance(doc.get("scenario"), dict):
        raise ParameterError(f"{str(p)!r} is JSON but not a campaign summary (no 'scenario')")
    data = dict(doc["scenario"])
    rec = data.pop(TERRAIN_PATHS_KEY, None)
    if not isinstance(rec, dict):
        return data
    candidates = []
    if rec.get("relative_to_summary"):
        candidates.append(p.parent / rec["relative_to_summary"])
    candidates += [Path(rec[k]) for k in ("absolute", "given") if rec.get(k)]
    found = next((c for c in candidates if c.is_file()), None)
    if found is None:
        raise TerrainFileError(
            f"the terrain of {str(p)!r} is at none of its recorded paths: "
            + ", ".join(repr(str(c)) for c in candidates))
    data["terrain"] = os.path.normpath(str(found))
    data["_terrain_digest"] = rec.get("digest")
    return data
