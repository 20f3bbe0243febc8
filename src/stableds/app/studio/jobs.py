"""Fit jobs and the store that keeps them.

A job goes ``"queued"`` → ``"fitting"`` → ``"evaluating"`` → ``"done"`` (or ``"failed"``),
or is ``"cancelled"`` (``DELETE /api/job/<id>``) at any point before it ends.
:class:`JobStore` never forgets a job that is still queued or running (a page polling it would
get a 404 for a fit that is still coming); it keeps at most ``max_finished`` finished ones,
forgetting the oldest first.

Cancellation is cooperative, because the learners cannot be interrupted from outside (a
thread cannot be stopped, and a process per fit would copy the model and the data both ways
and re-import the library on every fit). :meth:`Job.cancel` marks the job ``"cancelled"`` at
once (nothing it computes afterwards is kept) and sets its flag; the worker checks the flag
with :meth:`Job.raise_if_cancelled` before the fit starts, after every clustering sweep of
PC-GMM / DAMM (the sweep records, :mod:`stableds.app.studio.fitting`), after the fit and
before the metrics, and stops there. A stage that reports nothing (an EM, an SDP solve) runs
to its end first; until the worker lets go, the cancelled job still counts against the
store's ``max_pending`` bound, so the bound is the work really in progress.
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any

from .errors import BusyError, UnknownIdError
from .payloads import shown

__all__ = ["Job", "JobStore", "JobCancelled", "FINISHED_STATES"]

#: States after which a job changes no more.
FINISHED_STATES = ("done", "failed", "cancelled")


class JobCancelled(Exception):
    """Raised in the worker at a checkpoint of a job that was cancelled (it stops there)."""


@dataclass
class Job:
    """One fit running in the worker: its state, progress and (partial) result.

    ``state`` goes ``"queued"`` → ``"fitting"`` → ``"evaluating"`` (the fitted model, its
    field and reproductions are in ``result``; metrics are being computed) → ``"done"``, or
    ends in ``"failed"`` with ``error`` and the HTTP status that fits it (422 for data the
    method cannot fit, 500 for an internal error), or in ``"cancelled"`` (:meth:`cancel`).
    ``busy`` is true while the worker runs the job (a cancelled job may still be busy).
    """

    id: str
    method: str
    state: str = "queued"
    submitted: float = field(default_factory=time.perf_counter)
    started: float | None = None
    fit_time: float | None = None
    progress: dict[str, Any] = field(default_factory=dict)
    result: dict[str, Any] | None = None
    error: str | None = None
    error_status: int = 0
    busy: bool = False
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False)
    cancelled: threading.Event = field(default_factory=threading.Event, repr=False)

    def snapshot(self) -> dict[str, Any]:
        """The job as JSON: id, state, elapsed seconds, progress, result / error."""
        with self.lock:
            now = time.perf_counter()
            out: dict[str, Any] = {
                "job": self.id, "method": self.method, "state": self.state,
                "elapsed": now - (self.started or self.submitted),
                "progress": dict(self.progress),
            }
            if self.result is not None:
                out["result"] = self.result
            if self.error is not None:
                out["error"] = self.error
        return out

    @property
    def finished(self) -> bool:
        """Whether the job is done or failed (it changes no more)."""
        with self.lock:
            return self.state in FINISHED_STATES

    @property
    def active(self) -> bool:
        """Whether the job takes a place in the queue: not finished, or still in the worker."""
        with self.lock:
            return self.busy or self.state not in FINISHED_STATES

    def update(self, **changes: Any) -> bool:
        """Set fields of the job under its lock; nothing changes once it is cancelled.

        Returns
        -------
        bool
            Whether the changes were made.
        """
        with self.lock:
            if self.state == "cancelled":
                return False
            for key, value in changes.items():
                setattr(self, key, value)
            return True

    def set_busy(self, busy: bool) -> None:
        """Mark whether the worker is running the job (also after it was cancelled)."""
        with self.lock:
            self.busy = busy

    def cancel(self) -> bool:
        """Mark the job ``"cancelled"`` and ask the worker to stop at its next checkpoint.

        Returns
        -------
        bool
            False if the job had ended already (done, failed or cancelled): nothing changed.
        """
        with self.lock:
            if self.state in FINISHED_STATES:
                return False
            stage = self.state
            self.state, self.result = "cancelled", None
            self.error = f"the fit was cancelled (while {stage})."
            self.progress = {**self.progress, "stage": "cancelled"}
            self.cancelled.set()
            return True

    def raise_if_cancelled(self) -> None:
        """A checkpoint of the worker.

        Raises
        ------
        JobCancelled
            The job was cancelled.
        """
        if self.cancelled.is_set():
            raise JobCancelled(self.id)


class JobStore:
    """Jobs by id: every queued or running job, and the last ``max_finished`` finished ones.

    Parameters
    ----------
    max_finished : int
        Finished jobs kept (the oldest finished job is forgotten first).
    max_pending : int
        Most jobs queued or running at once (cancelled jobs the worker has not let go of
        count); :meth:`add` refuses more.
    """

    def __init__(self, *, max_finished: int, max_pending: int) -> None:
        self._jobs: OrderedDict[str, Job] = OrderedDict()
        self._max_finished = max_finished
        self._max_pending = max_pending
        self._lock = threading.Lock()

    def __len__(self) -> int:
        with self._lock:
            return len(self._jobs)

    def add(self, job: Job) -> None:
        """Keep ``job`` (and forget finished jobs beyond the bound).

        Raises
        ------
        BusyError
            ``max_pending`` jobs are queued or running already.
        """
        with self._lock:
            pending = sum(j.active for j in self._jobs.values())
            if pending >= self._max_pending:
                raise BusyError(f"{pending} fits are waiting already (the studio queues at "
                                f"most {self._max_pending}); wait for one to finish or cancel "
                                "one, then press Fit again.")
            self._jobs[job.id] = job
            self._prune()

    def prune(self) -> None:
        """Forget the oldest finished jobs beyond ``max_finished`` (call when a job ends)."""
        with self._lock:
            self._prune()

    def _prune(self) -> None:
        finished = [job_id for job_id, job in self._jobs.items() if not job.active]
        for job_id in finished[:max(0, len(finished) - self._max_finished)]:
            del self._jobs[job_id]

    def get(self, job_id: str) -> Job:
        """The job with this id.

        Raises
        ------
        UnknownIdError
            Unknown id (or a finished job forgotten since).
        """
        with self._lock:
            if job_id not in self._jobs:
                raise UnknownIdError(f"no fit job {shown(job_id)}; press Fit again.")
            return self._jobs[job_id]
