"""Progress of a long fit, reported to a callback instead of printed.

The library never prints; a caller that wants to show progress (the command line draws one
tqdm bar) passes ``progress=callable`` to :meth:`~stableds.ds.base.DynamicalSystem.fit`. The
callable receives :class:`Progress` records from every iterative step run inside that fit,
nested ones included (the SEDS L-BFGS-B iterations, the PC-GMM / DAMM sampler sweeps of an
LPV-DS, the parts of a pose model), because the callback is held in a context variable for
the duration of the fit rather than passed down through every signature. A new learner gets
this for free: code that iterates calls :func:`report`, which does nothing when no callback is
installed.
"""

from __future__ import annotations

import contextlib
import contextvars
from collections.abc import Callable, Iterator
from dataclasses import dataclass

__all__ = ["Progress", "ProgressCallback", "report", "reporting"]


@dataclass(frozen=True)
class Progress:
    """One step of an iterative stage of a fit.

    Attributes
    ----------
    stage : str
        What runs, e.g. ``"SEDS K=4"`` or ``"DAMM sampler"``; a new stage starts a new count.
    done : int
        Steps finished in this stage (iterations, sweeps), 1 after the first.
    total : int
        Steps the stage runs at most (an iteration cap: a stage may stop before it).
    detail : str
        A short status, e.g. ``"K = 5"``; may be empty.
    """

    stage: str
    done: int
    total: int
    detail: str = ""


ProgressCallback = Callable[[Progress], object]

_CURRENT: contextvars.ContextVar[ProgressCallback | None] = contextvars.ContextVar(
    "stableds_progress", default=None)


@contextlib.contextmanager
def reporting(callback: ProgressCallback | None) -> Iterator[None]:
    """Send :func:`report` calls made inside the block to ``callback``.

    ``None`` keeps the callback already installed (an outer fit's), so nested fits report to
    the outermost caller.

    Raises
    ------
    TypeError
        ``callback`` is neither None nor callable.
    """
    if callback is None:
        yield
        return
    if not callable(callback):
        raise TypeError(f"progress must be a callable taking a stableds.Progress, or None; got "
                        f"{type(callback).__name__}.")
    token = _CURRENT.set(callback)
    try:
        yield
    finally:
        _CURRENT.reset(token)


def report(stage: str, done: int, total: int, detail: str = "") -> None:
    """Pass one :class:`Progress` record to the installed callback, if any."""
    callback = _CURRENT.get()
    if callback is not None:
        callback(Progress(stage, int(done), int(total), detail))
