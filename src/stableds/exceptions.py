"""Exceptions raised by stableds.

Every error about user input derives from :class:`ValueError` or :class:`TypeError` so that
callers can catch the standard types; the command line turns them into one-line messages.
"""

from __future__ import annotations

from sklearn.exceptions import NotFittedError as _SklearnNotFittedError

__all__ = [
    "StableDSError",
    "DataError",
    "NotFittedError",
    "SolverError",
    "ModelFileError",
    "LimitError",
    "WriteError",
    "CostError",
    "ConvergenceWarning",
    "StepSizeWarning",
]


class StableDSError(Exception):
    """Base class of every error raised on purpose by stableds."""


class DataError(StableDSError, ValueError):
    """Demonstrations or arrays that cannot be used (wrong shape, NaN, too short, ...)."""


class NotFittedError(StableDSError, _SklearnNotFittedError):
    """A query was made on a model before :meth:`fit` was called.

    A subclass of scikit-learn's ``NotFittedError`` (hence of ``ValueError`` and
    ``AttributeError``), so code written for scikit-learn estimators catches it too.
    """


class SolverError(StableDSError, RuntimeError):
    """An optimizer ended with a status that is not optimal.

    Attributes
    ----------
    status : str
        The solver's own status string (e.g. ``"infeasible"``).
    solver : str
        Name of the solver that produced the status.
    """

    def __init__(self, message: str, *, status: str, solver: str = "") -> None:
        super().__init__(message)
        self.status = status
        self.solver = solver


class ModelFileError(StableDSError, ValueError):
    """A model file is missing a field, has an unknown schema version or is corrupted."""


class LimitError(DataError, ModelFileError):
    """A file or array larger than a :class:`stableds.io.Limits` cap (size, elements, inflated
    size, JSON depth or number range, components, dimensions); refused before it is built.

    Both a :class:`DataError` and a :class:`ModelFileError`, as data files and model files
    share the limits."""


class WriteError(StableDSError, OSError):
    """A file could not be written (a full disk, a read-only file system, no permission); the
    message names the file and the reason. Nothing partial is left behind."""


class CostError(StableDSError, ValueError):
    """A computation whose estimated cost, known from the problem size before it starts, is
    above its budget; the message gives the estimate and the setting that changes it."""


class ConvergenceWarning(UserWarning):
    """An iterative procedure stopped before meeting its convergence criterion."""


class StepSizeWarning(UserWarning):
    """An integrator's step is outside the range where it is stable and useful for the model
    (too large for its stability region, or too small for the horizon to show any motion)."""
