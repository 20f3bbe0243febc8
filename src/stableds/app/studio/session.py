"""What the studio does, without the web layer: one :class:`Studio` per server.

:class:`Studio` ties the pieces together, each in its own module: request parsing
(:mod:`~stableds.app.studio.payloads`), the job store (:mod:`~stableds.app.studio.jobs`), the fitted
model store (:mod:`~stableds.app.studio.models`), fitting in a worker
(:mod:`~stableds.app.studio.fitting`), JSON views of a model (:mod:`~stableds.app.studio.views`) and
datasets / uploads (:mod:`~stableds.app.studio.datasets`). Everything is a thin layer over the
public API (:func:`stableds.methods.make_model`, :func:`stableds.rollout.rollout`,
:func:`stableds.metrics.evaluate`, :func:`stableds.io.model_to_json`,
:func:`stableds.formats.lpvds_yaml_text`); no algorithm is implemented twice — in particular
every path the page shows (reproductions, the robot's rollouts) is integrated by
:func:`stableds.rollout.rollout`. The Flask routes in :mod:`stableds.app.studio.server` only
translate HTTP to its methods.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
import uuid
import warnings
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

import numpy as np

from ...demos import Demonstrations
from ...ds.base import DynamicalSystem
from ...exceptions import SolverError
from .errors import ConflictError, RequestError, UnknownIdError
from .fitting import fit_with_progress, single_threaded_blas
from .jobs import Job, JobCancelled, JobStore
from .models import MAX_MODELS, FittedModel, ModelStore
from .payloads import (
    default_box,
    floats,
    parse_box,
    parse_components,
    parse_demos,
    require,
    shown,
)
from .views import (
    field_on_grid,
    is_exportable,
    lyapunov_matrix,
    metrics_payload,
    path_payload,
    result_payload,
    rollout_settings,
)

__all__ = ["Studio", "MAX_PENDING_JOBS"]

#: Most fits queued or running at once (more are refused with HTTP 429, not queued). One
#: worker fits them in turn; a studio fit takes about 0.1-10 s, so 8 is a minute or so of work.
MAX_PENDING_JOBS = 8


class Studio:
    """The state of one studio server: fitted models and the fitting jobs.

    Parameters
    ----------
    workers : int
        Fits run in a thread pool of this size (default 1: fits queue, the server stays
        responsive because requests are served by other threads).
    max_models : int
        Fitted models kept in memory; the oldest is forgotten first. The last
        ``4 * max_models`` finished jobs are kept too; queued and running jobs always are.
    max_pending : int
        Most fits queued or running at once (:data:`MAX_PENDING_JOBS`; a cancelled fit counts
        until the worker has let go of it, see :mod:`stableds.app.studio.jobs`).
    """

    def __init__(self, *, workers: int = 1, max_models: int = MAX_MODELS,
                 max_pending: int = MAX_PENDING_JOBS) -> None:
        self._executor = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="studio-fit")
        self._jobs = JobStore(max_finished=4 * max_models, max_pending=max_pending)
        self._models = ModelStore(max_models=max_models)
        self._futures: dict[str, Future[None]] = {}
        self._futures_lock = threading.Lock()

    def close(self) -> None:
        """Stop accepting fits, cancel the queued and running ones and wait for the worker."""
        for job_id in list(self._futures):
            with contextlib.suppress(ConflictError, UnknownIdError):
                self.cancel(job_id)
        self._executor.shutdown(wait=True, cancel_futures=True)

    # -- fitting -------------------------------------------------------------------------------
    def submit_fit(self, payload: Any) -> Job:
        """Validate a fit request now (errors are raised here) and fit in the worker.

        Payload: the demonstrations (:mod:`stableds.app.studio.payloads`) plus ``method`` (a
        :data:`stableds.methods.METHODS` name), ``k`` (see
        :func:`~stableds.app.studio.payloads.parse_components`), ``box`` (optional
        ``[[xmin, ymin], [xmax, ymax]]``: the region shown, where the field is evaluated;
        default :func:`~stableds.app.studio.payloads.default_box`) and ``seed`` (optional int).

        Raises
        ------
        RequestError, DataError, ValueError
            Bad request, unusable demonstrations, unknown method, K given to a method that
            infers it.
        BusyError
            ``max_pending`` fits are queued or running already.
        """
        from ...methods import make_model

        method = require(payload, "method", str, "a method name")
        k = parse_components(payload.get("k"))
        seed = payload.get("seed", 0)
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise RequestError(f"'seed' must be an integer; got {shown(seed)}.")
        demos = parse_demos(payload)
        box = parse_box(payload["box"]) if payload.get("box") is not None \
            else default_box(demos)
        model = make_model(method, n_components=k, random_state=seed)
        job = Job(id=uuid.uuid4().hex[:12], method=method)
        self._jobs.add(job)
        with self._futures_lock:
            self._futures[job.id] = self._executor.submit(self._run_fit, job, method, model,
                                                          demos, box)
        return job

    def cancel(self, job_id: str) -> Job:
        """Cancel a queued or running fit (``DELETE /api/job/<id>``).

        The job reads ``"cancelled"`` at once; a queued fit never starts, a running one stops
        at the worker's next checkpoint (see :mod:`stableds.app.studio.jobs`) and keeps
        nothing it computed.

        Raises
        ------
        UnknownIdError
            Unknown id.
        ConflictError
            The job has ended already (done, failed or cancelled).
        """
        job = self._jobs.get(job_id)
        if not job.cancel():
            raise ConflictError(f"fit job {shown(job_id)} has ended already ({job.state}); "
                                "there is nothing to cancel.")
        with self._futures_lock:
            future = self._futures.pop(job_id, None)
        if future is not None and future.cancel():  # it had not started: it never will
            self._jobs.prune()
        return job

    def job(self, job_id: str) -> Job:
        """The job with this id.

        Raises
        ------
        UnknownIdError
            Unknown id.
        """
        return self._jobs.get(job_id)

    def _run_fit(self, job: Job, method: str, model: DynamicalSystem, demos: Demonstrations,
                 box: tuple[np.ndarray, np.ndarray]) -> None:
        job.set_busy(True)
        try:
            job.raise_if_cancelled()
            job.update(state="fitting", started=time.perf_counter())
            with single_threaded_blas(), warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                t0 = time.perf_counter()
                fit_with_progress(model, demos, job)
                fit_time = time.perf_counter() - t0
                job.raise_if_cancelled()
                entry = self._models.add(method, model, demos, rollout_settings(demos))
                result = result_payload(entry, fit_time, box)
                result["warnings"] = sorted({str(w.message) for w in caught})
                job.update(state="evaluating", fit_time=fit_time, result=result)
                job.raise_if_cancelled()
                metrics = metrics_payload(entry)
            job.update(state="done", result={**result, "metrics": metrics})
        except JobCancelled:
            pass  # the job says "cancelled" since cancel(); nothing more to record
        except (ValueError, SolverError) as exc:
            job.update(state="failed", error=f"the fit failed: {exc}", error_status=422)
        except Exception as exc:  # noqa: BLE001 - any other failure is reported, not raised
            logging.getLogger("stableds.app.studio").exception("fit job %s failed", job.id)
            job.update(state="failed", error_status=500,
                       error=f"internal error while fitting ({type(exc).__name__}); see the "
                             "server log.")
        finally:
            job.set_busy(False)
            with self._futures_lock:
                self._futures.pop(job.id, None)
            self._jobs.prune()

    def model(self, model_id: str) -> FittedModel:
        """A fitted model by id.

        Raises
        ------
        UnknownIdError
            Unknown (or forgotten) id.
        """
        return self._models.get(model_id)

    # -- queries -------------------------------------------------------------------------------
    def run_rollout(self, payload: Any) -> dict[str, Any]:
        """A rollout of a fitted model from one start, optionally with the target moved.

        Payload: ``model`` (id), ``start`` ``[x, y]``, ``target_offset`` ``[dx, dy]``
        (optional: the target is moved by δ from t = 0, i.e. the field f(x − δ), not refitted),
        ``duration`` (optional, seconds: only the first part of the path, which the page asks
        for while the target is dragged and the next answer replaces it; the status is then
        ``max_steps`` unless the target was reached first).

        Returns
        -------
        dict
            ``times``, ``points``, ``status``, ``target`` (where it ended), ``dt``.

        Raises
        ------
        RequestError
            Missing fields.
        UnknownIdError
            Unknown model id.
        DataError, ValueError
            A start or offset that is not two finite numbers.
        """
        from ...rollout import MovingTarget, rollout

        entry = self.model(require(payload, "model", str, "a model id"))
        start = floats(require(payload, "start", list, "[x, y]"), "start", ndim=1)
        offset = payload.get("target_offset")
        perturbations = []
        if offset is not None:
            delta = floats(offset, "target_offset", ndim=1)
            if np.any(delta != 0):
                perturbations.append(MovingTarget(start=0.0, duration=0.0, offset=delta))
        settings = dict(entry.rollout)
        duration = payload.get("duration")
        if duration is not None:
            if isinstance(duration, bool) or not isinstance(duration, (int, float)) \
                    or not 0 < duration < math.inf:
                raise RequestError(f"'duration' must be a positive number of seconds; got "
                                   f"{shown(duration)}.")
            steps = math.ceil(duration / settings["dt"])
            settings["max_steps"] = max(1, min(int(settings["max_steps"]), steps))
        res = rollout(entry.model, start, method="rk4", perturbations=perturbations, **settings)
        traj = res.single()
        return {**path_payload(traj.times, traj.positions, traj.status),
                "target": res.target.tolist(), "dt": entry.rollout["dt"]}

    def field(self, model_id: str, box: Any) -> dict[str, Any]:
        """The field of a fitted model on another box (after the view changed)."""
        entry = self.model(model_id)
        lower, upper = parse_box(box)
        P, with_v = lyapunov_matrix(entry.model)
        return field_on_grid(entry.model, lower, upper, lyapunov_P=P, with_lyapunov=with_v)

    def model_json(self, model_id: str) -> str:
        """The project's model file text (:func:`stableds.io.model_to_json`)."""
        from ...io import model_to_json

        return model_to_json(self.model(model_id).model)

    def model_yaml(self, model_id: str) -> str:
        """The lpvDS-lib YAML text of an LPV-DS model.

        Raises
        ------
        RequestError
            The model is neither an LPV-DS nor a SEDS model.
        """
        from ...formats import lpvds_yaml_text

        entry = self.model(model_id)
        if not is_exportable(entry.model):
            raise RequestError("the lpvDS YAML export is for LPV-DS and SEDS models; this one "
                               f"is a {type(entry.model).__name__} ({entry.method}). Download the "
                               "JSON model instead.")
        return lpvds_yaml_text(entry.model, name=entry.demos.name or "stableds studio",
                               x0_all=entry.demos.starts, dt=entry.demos.dt)
