"""Exception and warning types of :mod:`sqp_tan`.

Every exception also subclasses the matching built-in, so ``except ValueError``
keeps working in user code (the convention of python-control's
``ControlDimension(ValueError)``). Messages say what was expected, what was
received, and what to try next.
"""

from __future__ import annotations

__all__ = [
    "SqpTanError",
    "ParameterError",
    "ShapeError",
    "TerrainError",
    "TerrainFileError",
    "OffMapError",
    "UnknownNameError",
    "FilterCollapseError",
    "SolverFailure",
    "OutputDirError",
    "OutputLockedError",
    "CasadiUnavailable",
    "SqpTanWarning",
    "MeasurementWarning",
    "FilterWarning",
    "SolverWarning",
]


class SqpTanError(Exception):
    """Base class of every exception raised on purpose by :mod:`sqp_tan`."""


class ParameterError(SqpTanError, ValueError):
    """A parameter has a value outside its allowed range."""


class ShapeError(SqpTanError, ValueError):
    """An array has the wrong shape (or is not finite where it must be)."""


class TerrainError(SqpTanError, ValueError):
    """A terrain model cannot be built from what was given."""


class TerrainFileError(TerrainError):
    """A terrain file is missing, malformed, or holds invalid heights."""


class OffMapError(TerrainError):
    """A point lies outside a gridded terrain whose off-map policy is ``"raise"``."""


class RunFileError(SqpTanError, ValueError):
    """A run file cannot be read as a complete run record (truncated, damaged, foreign)."""


class UnknownNameError(SqpTanError, ValueError):
    """A name looked up in a registry (resampler, Fisher model, solver, ...) is unknown."""


class FilterCollapseError(SqpTanError, RuntimeError):
    """The likelihood of a measurement is zero (or not finite) for every particle."""


class SolverFailure(SqpTanError, RuntimeError):
    """A convex solver failed in a way the caller asked to be raised."""


class SqpTanWarning(UserWarning):
    """Base class of the warnings issued by :mod:`sqp_tan`."""


class MeasurementWarning(SqpTanWarning):
    """A measurement was missing or not finite and was skipped."""


class FilterWarning(SqpTanWarning):
    """The particle filter detected degeneracy and applied a remedy."""


class SolverWarning(SqpTanWarning):
    """A convex solver returned an inaccurate solution or recovered from a failure."""


class OutputDirError(SqpTanError, OSError):
    """An output folder cannot be used: not a folder, not writable, or locked."""


class OutputLockedError(OutputDirError):
    """Another live process is writing into the same output folder."""


class CasadiUnavailable(ImportError):
    """CasADi is not installed (``pip install .[compare]``) or cannot express the problem."""
