"""Output files and folders (internal).

- :func:`atomic_write`: a reader never sees a half-written file.
- Temporary files are named ``.tmp_<pid>_<host>_<random><suffix>``, so that a
  process can tell its own and those of a dead writer on this host
  (:func:`clean_stale_temps`) from those of a live one, which it never touches.
- :class:`OutputLock`: one writer per output folder at a time; a second one gets
  :class:`~sqp_tan.errors.OutputLockedError` naming the holder. The lock is a
  kernel advisory lock (``flock``; ``msvcrt.locking`` on Windows) on
  ``<out>/.sqp_tan.lock``, released by the kernel when its process dies, so a
  killed campaign never leaves a stale lock behind.
- :func:`check_output_dir`: create the folder and prove it writable before any work.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import re
import socket
import tempfile
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import IO, Any

from .errors import OutputDirError, OutputLockedError

LOCK_NAME = ".sqp_tan.lock"
_HOST = hashlib.sha1(socket.gethostname().encode()).hexdigest()[:8]
#: the exact name of a temporary file of this package: ``tempfile.mkstemp`` with
#: :func:`temp_prefix` adds 8 characters of ``[a-z0-9_]``, then one of :data:`TEMP_SUFFIXES`
_TMP_RE = re.compile(r"^\.tmp_(\d+)_([0-9a-f]{8})_[a-z0-9_]{8}(\.[a-z0-9]+)$")
#: the suffixes of the package's temporary files (the files it writes atomically)
TEMP_SUFFIXES = frozenset({".json", ".npz", ".probe", ".png", ".nc", ".csv", ".asc", ".tif",
                           ".txt", ".toml", ".geojson", ".pdf", ".svg", ".tmp"})


def temp_prefix() -> str:
    """Prefix of this process's temporary files: ``.tmp_<pid>_<host>_``."""
    return f".tmp_{os.getpid()}_{_HOST}_"


def atomic_write(path: str | os.PathLike[str], write: Callable[[IO[Any]], object], *,
                 binary: bool, suffix: str) -> Path:
    """Write ``path`` through ``write(fh)`` into a temporary file in the same
    directory, flush and fsync it, :func:`os.replace` it onto ``path``, then fsync
    the directory so the rename itself is durable. On any error (including
    ``KeyboardInterrupt``) the temporary file is removed and nothing appears under
    ``path``."""
    def save(tmp: str) -> None:
        with open(tmp, "wb" if binary else "w") as fh:
            write(fh)

    return atomic_save(path, save, suffix=suffix)


def atomic_save(path: str | os.PathLike[str], save: Callable[[str], object], *,
                suffix: str | None = None) -> Path:
    """Like :func:`atomic_write` for a writer that needs a file name: ``save(tmp)``
    writes the temporary file ``tmp`` (same folder, same suffix as ``path`` unless
    ``suffix`` is given), which is then renamed onto ``path``. On any error the
    temporary file is removed and an existing ``path`` is left as it was."""
    path = Path(path)
    d = path.parent.resolve()
    d.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=temp_prefix(), suffix=suffix or path.suffix or ".tmp",
                               dir=d)
    os.close(fd)
    try:
        if hasattr(os, "chmod"):
            os.chmod(tmp, 0o666 & ~_umask())
        save(tmp)
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    _fsync_dir(d)
    return path


def _umask() -> int:
    """The process's umask, read without changing it where possible (Linux)."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    return 0o022


def _fsync_dir(d: str | os.PathLike[str]) -> None:
    """Make a rename in directory ``d`` durable (POSIX; a no-op where unsupported)."""
    try:
        fd = os.open(d, os.O_RDONLY)
    except OSError:  # pragma: no cover - e.g. Windows
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover
        pass
    finally:
        os.close(fd)


def pid_alive(pid: int) -> bool:
    """Whether process ``pid`` exists on this host (``True`` when unsure)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):  # exists but is not ours, or cannot tell
        return True
    return True


def clean_stale_temps(d: str | os.PathLike[str]) -> list[Path]:
    """Remove the temporary files of dead writers in folder ``d``; return them.

    Only a file named exactly as the package names its temporaries
    (``.tmp_<pid>_<host>_<8 of [a-z0-9_]><suffix>``, ``suffix`` one of
    :data:`TEMP_SUFFIXES`) is considered. It is removed when it is this process's own
    (a write of ours that was interrupted) or when ``pid`` is dead on this host; a
    live writer's file, one from another host, and any other name (a user's
    ``.tmp_notes.txt``, the pid-less names of versions before 0.2) are left alone.
    Call this only while holding the folder's :class:`OutputLock`.
    """
    removed: list[Path] = []
    d = Path(d)
    if not d.is_dir():
        return removed
    for p in d.glob(".tmp_*"):
        if not is_own_temp(p.name) or p.is_symlink() or not p.is_file():
            continue
        m = _TMP_RE.match(p.name)
        assert m is not None  # is_own_temp matched the same pattern
        pid, host = int(m.group(1)), m.group(2)
        if host != _HOST:
            continue
        if pid != os.getpid() and pid_alive(pid):
            continue
        try:
            p.unlink()
            removed.append(p)
        except FileNotFoundError:  # pragma: no cover - a race with another cleaner
            pass
    return removed


def is_own_temp(name: str) -> bool:
    """Whether ``name`` is exactly the name of a temporary file of this package."""
    m = _TMP_RE.match(name)
    return m is not None and m.group(3) in TEMP_SUFFIXES


def _describe_os_error(exc: OSError) -> str:
    if exc.errno == errno.ENAMETOOLONG:
        return "the path (or one of its names) is too long"
    if exc.errno == errno.ELOOP:
        return "it goes through a symbolic-link loop"
    if exc.errno in (errno.EACCES, errno.EPERM):
        return "permission denied"
    if exc.errno == errno.EROFS:
        return "the file system is read-only"
    if exc.errno == errno.ENOSPC:
        return "no space left on the device"
    if exc.errno == errno.ENOTDIR:
        return "a part of the path is a file, not a folder"
    return exc.strerror or str(exc)


def check_output_dir(out: str | os.PathLike[str], subdirs: Iterable[str] = ("runs",)) -> Path:
    """Create ``out`` (and ``out/<subdir>``) and prove each writable; return ``out``.

    Raises
    ------
    OutputDirError
        ``out`` is a file or a device, a path that cannot be created (too long, a
        symbolic-link loop, no permission), or a folder where a file cannot be
        created. The message names the folder and the reason.
    """
    out = Path(out)
    for d in (out, *(out / s for s in subdirs)):
        try:
            _check_one_dir(d)
        except OSError as exc:
            if isinstance(exc, OutputDirError):
                raise
            raise OutputDirError(
                f"output folder {_shown(d)} is not usable: {_describe_os_error(exc)}"
            ) from None
    return out


def _shown(d: Path) -> str:
    text = str(d)
    return repr(text if len(text) <= 100 else text[:60] + "..." + text[-30:])


def _check_one_dir(d: Path) -> None:
    if d.is_symlink() and not d.exists():
        raise OutputDirError(
            f"output folder {_shown(d)} is a broken symbolic link (or a link loop)")
    if d.exists() and not d.is_dir():
        raise OutputDirError(f"output folder {_shown(d)} exists and is not a folder")
    try:
        d.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=temp_prefix(), suffix=".probe", dir=d)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise OutputDirError(
            f"output folder {_shown(d)} is not writable: {_describe_os_error(exc)}"
        ) from None


class OutputLock:
    """Exclusive lock of an output folder, as a context manager.

    Parameters
    ----------
    out : path-like
        The folder (it must exist).
    what : str
        Recorded for a contender's message (e.g. the command line).

    Raises
    ------
    OutputLockedError
        On entry, when another live process holds the lock; the message names
        its pid, host, start time and command.
    """

    def __init__(self, out: str | os.PathLike[str], what: str = "") -> None:
        self.path = Path(out) / LOCK_NAME
        self.what = what
        self._fd: int | None = None

    def __enter__(self) -> OutputLock:
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise OutputDirError(
                f"cannot create the lock file {str(self.path)!r}: {_describe_os_error(exc)}"
            ) from None
        if not _try_lock(fd):
            holder = _read_holder(fd)
            os.close(fd)
            raise OutputLockedError(
                f"output folder {str(self.path.parent)!r} is in use by another campaign "
                f"({holder}); wait for it to finish or choose another --out")
        info = {"pid": os.getpid(), "host": socket.gethostname(),
                "started": time.strftime("%Y-%m-%d %H:%M:%S"), "command": self.what}
        os.ftruncate(fd, 0)
        os.lseek(fd, 0, os.SEEK_SET)
        os.write(fd, json.dumps(info).encode())
        self._fd = fd
        return self

    def __exit__(self, *exc: object) -> None:
        if self._fd is not None:
            try:
                os.ftruncate(self._fd, 0)
            except OSError:  # pragma: no cover
                pass
            _unlock(self._fd)
            os.close(self._fd)
            self._fd = None


def _read_holder(fd: int) -> str:
    try:
        os.lseek(fd, 0, os.SEEK_SET)
        info = json.loads(os.read(fd, 4096).decode() or "{}")
    except (OSError, ValueError):
        info = {}
    if not info:
        return "holder unknown"
    text = f"pid {info.get('pid')} on {info.get('host')}, since {info.get('started')}"
    if info.get("command"):
        text += f": {str(info['command'])[:120]}"
    return text


try:
    import fcntl

    def _try_lock(fd: int) -> bool:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return False
        return True

    def _unlock(fd: int) -> None:
        fcntl.flock(fd, fcntl.LOCK_UN)

except ImportError:  # pragma: no cover - Windows
    import msvcrt

    def _try_lock(fd: int) -> bool:
        try:
            os.lseek(fd, 0, os.SEEK_SET)
            msvcrt.locking(fd, msvcrt.LK_NBLCK, 1)  # type: ignore[attr-defined,unused-ignore]
        except OSError:
            return False
        return True

    def _unlock(fd: int) -> None:
        os.lseek(fd, 0, os.SEEK_SET)
        msvcrt.locking(fd, msvcrt.LK_UNLCK, 1)  # type: ignore[attr-defined,unused-ignore]
