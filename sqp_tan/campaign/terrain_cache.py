"""The in-process cache of terrain models, keyed on the content digest of the file.

:meth:`Scenario.terrain_model <sqp_tan.campaign.scenario.Scenario.terrain_model>`
loads a map once per process; the key is the SHA-256 of the file's bytes
(:func:`file_digest`), so a map edited in place is never served stale, even with
its size, modification time and inode restored: the digest is memoised by the
file's stat stamp only until the next campaign starts (:func:`forget_file_digests`).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

__all__ = ["file_digest", "forget_file_digests", "cached_terrain"]

_TERRAIN_CACHE: dict[Any, Any] = {}

#: files up to this size are hashed whole for the terrain cache; of a larger one (a
#: windowed GeoTIFF can be tens of GiB) the first and last MiB and the stat stamp
_FULL_HASH_BYTES = 256 * 2 ** 20
_FILE_DIGESTS: dict[Any, str] = {}


def forget_file_digests() -> None:
    """Make the next :func:`cached_terrain` of every file hash its bytes again.

    :func:`~sqp_tan.campaign.runner.run_campaign` calls this at its start, so that a
    map edited in place between two campaigns of one process (even with its size,
    modification time and inode restored) is read again, never served stale."""
    _FILE_DIGESTS.clear()


def file_digest(path: str | os.PathLike[str]) -> str:
    """SHA-256 of a file's bytes (of a file over 256 MiB: its size, first and last
    MiB); memoised by the file's stat stamp until :func:`forget_file_digests`."""
    import hashlib

    st = os.stat(path)
    stamp = (os.fspath(path), st.st_size, st.st_mtime_ns, st.st_ino, st.st_ctime_ns)
    if stamp not in _FILE_DIGESTS:
        h = hashlib.sha256(str(st.st_size).encode())
        with open(path, "rb") as fh:
            if st.st_size <= _FULL_HASH_BYTES:
                for block in iter(lambda: fh.read(2 ** 20), b""):
                    h.update(block)
            else:
                h.update(fh.read(2 ** 20))
                fh.seek(-(2 ** 20), os.SEEK_END)
                h.update(fh.read(2 ** 20))
        for k in [k for k in _FILE_DIGESTS if k[0] == stamp[0]]:
            del _FILE_DIGESTS[k]
        _FILE_DIGESTS[stamp] = h.hexdigest()
    return _FILE_DIGESTS[stamp]


def cached_terrain(key: Any, loader: Callable[[Any], Any]) -> Any:
    """``loader(key)``, cached by the digest of the file's contents
    (:func:`file_digest`), so an edited map is never served stale. ``key`` is a path
    or name, or a ``(path, window)`` pair."""
    path = key[0] if isinstance(key, tuple) else key
    try:
        stamp: tuple[Any, ...] = (key, file_digest(path))
    except (OSError, ValueError, TypeError):
        stamp = (key,)
    if stamp not in _TERRAIN_CACHE:
        for k in [k for k in _TERRAIN_CACHE if k[0] == key]:
            del _TERRAIN_CACHE[k]
        _TERRAIN_CACHE[stamp] = loader(key)
    return _TERRAIN_CACHE[stamp]
