"""Progress bars (tqdm, on stderr) and the package's log handler."""

from __future__ import annotations

import logging
import sys
from typing import Any


def progress_bar(total: int, enabled: bool | None = None, desc: str = "runs",
                 unit: str = "run") -> Any:
    """A tqdm bar on stderr counting ``total`` items, or ``None``.

    Parameters
    ----------
    total : int
        Number of items to do.
    enabled : bool or None
        ``None``: only when stderr is a terminal. No bar when ``total`` is 0.
    desc, unit : str
        The bar's label and unit.

    Returns
    -------
    tqdm.tqdm or None
        Call :func:`advance` on it after each item and ``close()`` at the end.
    """
    if enabled is None:
        enabled = sys.stderr.isatty()
    if not enabled or total == 0:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, leave=False,
                dynamic_ncols=True,
                bar_format="{desc}: {percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} done"
                           "{postfix} [{elapsed}<{remaining} ETA, {rate_fmt}]",
                postfix=f"{total} left")


def advance(bar: Any, n: int = 1) -> None:
    """Count ``n`` more items done on ``bar`` (a :func:`progress_bar`; ``None`` is ignored)."""
    if bar is None:
        return
    bar.set_postfix_str(f"{bar.total - bar.n - n} left", refresh=False)
    bar.update(n)


class TqdmHandler(logging.Handler):
    """A log handler that writes to stderr without breaking an active tqdm bar."""

    def emit(self, record: logging.LogRecord) -> None:  # noqa: D102 - logging API
        try:
            from tqdm import tqdm

            tqdm.write(self.format(record), file=sys.stderr)
        except Exception:  # noqa: BLE001 - logging must never raise
            self.handleError(record)


def configure_logging(verbosity: int = 0, quiet: bool = False) -> logging.Logger:
    """Send the ``sqp_tan`` logger to stderr (for the command line).

    Parameters
    ----------
    verbosity : int
        0: warnings and errors; 1 (``-v``): progress messages; 2 (``-vv``): debug.
    quiet : bool
        Errors only.

    Returns
    -------
    logging.Logger
        The ``sqp_tan`` logger.
    """
    logger = logging.getLogger("sqp_tan")
    level = (logging.ERROR if quiet else logging.WARNING if verbosity <= 0
             else logging.INFO if verbosity == 1 else logging.DEBUG)
    logger.setLevel(level)
    for h in list(logger.handlers):
        if isinstance(h, TqdmHandler):
            logger.removeHandler(h)
    handler = TqdmHandler()
    handler.setFormatter(logging.Formatter("sqp-tan: %(message)s"))
    logger.addHandler(handler)
    return logger
