"""Fitting in the studio's worker: which methods the page offers, BLAS limits, progress.

A fit is :func:`stableds.methods.make_model` then ``model.fit`` — nothing of the method is
reimplemented; the samplers' sweep records (``stableds.mixture`` logger) become job progress.
"""

from __future__ import annotations

import contextlib
import logging
import threading
from typing import Any

from ...demos import Demonstrations
from ...ds.base import DynamicalSystem
from .jobs import Job

__all__ = ["method_catalog", "single_threaded_blas", "fit_with_progress"]


def method_catalog() -> list[dict[str, Any]]:
    """Every method name with its description and whether it accepts a number of components.

    Whether K is accepted is asked of :func:`stableds.methods.make_model` itself (it refuses
    ``n_components`` for methods that infer K), so the page and the library cannot disagree.
    """
    from ...methods import METHODS, POSE_METHODS, make_model

    out = []
    for name, (_, description) in METHODS.items():
        if name in POSE_METHODS:  # the page draws 2-D positions
            continue
        try:
            make_model(name, n_components=2)
            takes_k = True
        except ValueError:
            takes_k = False
        out.append({"name": name, "description": description, "takes_k": takes_k})
    return out



def single_threaded_blas() -> Any:
    """Limit BLAS/OpenMP to one thread while fitting.

    The studio's problems are small (hundreds of points, 2-D): multi-threaded BLAS only adds
    synchronisation, and on a busy machine its oversubscription made an EM+BIC fit 10-20x
    slower (measured 43 s vs 2.2 s for LPV-DS on builtin:sshape2d with load ~10 on 2 cores).
    """
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # threadpoolctl comes with scikit-learn; without it, change nothing
        return contextlib.nullcontext()
    return threadpool_limits(limits=1)


def fit_with_progress(model: DynamicalSystem, demos: Demonstrations, job: Job) -> None:
    """``model.fit(demos)``, reporting the clustering sweeps of PC-GMM / DAMM to the job.

    The samplers report each sweep as a record on the ``stableds.mixture`` logger (see
    :func:`stableds.mixture.fit_clustering`); a handler that keeps only this thread's records
    turns them into job progress, so the model's settings are never touched. Each record is
    also a cancellation checkpoint: the handler raises
    :class:`~stableds.app.studio.jobs.JobCancelled` (which ends ``model.fit``) once the job
    is cancelled.

    Raises
    ------
    JobCancelled
        The job was cancelled during a clustering sweep.
    """
    job.update(progress={"stage": "fitting"})
    handler = _SweepHandler(job, threading.get_ident())
    logger = logging.getLogger("stableds.mixture")
    previous_level = logger.level
    logger.addHandler(handler)
    if logger.getEffectiveLevel() > logging.INFO:
        logger.setLevel(logging.INFO)
    try:
        model.fit(demos)
    finally:
        logger.removeHandler(handler)
        logger.setLevel(previous_level)


class _SweepHandler(logging.Handler):
    def __init__(self, job: Job, thread: int) -> None:
        super().__init__(level=logging.INFO)
        self.job, self.thread = job, thread

    def emit(self, record: logging.LogRecord) -> None:
        if record.thread == self.thread and hasattr(record, "iteration"):
            self.job.update(progress={"stage": "clustering", "iteration": int(record.iteration),
                                      "n_iter": int(record.n_iter),
                                      "k": int(record.n_components)})
            self.job.raise_if_cancelled()  # logging.Handler.handle lets it reach the sampler
