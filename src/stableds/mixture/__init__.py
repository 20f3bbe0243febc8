"""Mixture models used to build dynamical systems.

``fit_clustering`` is the one entry point LPV-DS uses: a name (``"gmm"``, ``"pcgmm"``,
``"damm"``, ``"dpgmm"``) or any object with ``fit(X, X_dot)`` that then exposes
``weights_``, ``means_``, ``covariances_`` (and optionally ``labels_``).
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

from .._progress import report
from .damm import DAMM
from .dpgmm import DPGMM
from .gmm import MixtureParams, fit_gmm
from .pcgmm import PCGMM

CLUSTERING_NAMES = ("gmm", "pcgmm", "damm", "dpgmm")

__all__ = ["MixtureParams", "fit_gmm", "fit_clustering", "CLUSTERING_NAMES", "PCGMM", "DAMM",
           "DPGMM"]


_LOG = logging.getLogger("stableds.mixture")


def _log_sweep(name: str):
    """A sampler callback that reports each sweep as a :class:`stableds._progress.Progress`
    (stage ``"<NAME> sampler"``, to the fit's ``progress`` callback) and as a log record
    (level INFO) on the logger ``stableds.mixture``, which carries ``iteration``, ``n_iter``
    and ``n_components``."""
    def sweep(iteration: int, n_iter: int, n_components: int) -> None:
        report(f"{name} sampler", iteration, n_iter, f"K = {n_components}")
        _LOG.info("%s sweep %d/%d: K = %d", name, iteration, n_iter, n_components,
                  extra={"iteration": iteration, "n_iter": n_iter,
                         "n_components": n_components})
    return sweep


def _clustering_object(name: str, random_state: Any) -> Any:
    if name == "dpgmm":
        return DPGMM(random_state=random_state)
    cls = PCGMM if name == "pcgmm" else DAMM
    return cls(random_state=random_state, callback=_log_sweep(name.upper()))


def fit_clustering(clustering: Any, X: np.ndarray, X_dot: np.ndarray, *,
                   random_state: Any = 0, **gmm_options: Any) -> MixtureParams:
    """Fit the position mixture that schedules an LPV-DS.

    Parameters
    ----------
    clustering : {"gmm", "pcgmm", "damm", "dpgmm"} or object with ``fit(X, X_dot)``
        EM + BIC (:func:`fit_gmm`), :class:`PCGMM`, :class:`DAMM`, or the position-only
        Dirichlet-process baseline :class:`DPGMM`.
    X, X_dot : ndarray (N, d)
    gmm_options : passed to :func:`fit_gmm` for ``"gmm"``.
    """
    if isinstance(clustering, str):
        if clustering not in CLUSTERING_NAMES:
            raise ValueError(
                f"clustering must be one of {', '.join(map(repr, CLUSTERING_NAMES))} or an object "
                f"with fit(X, X_dot); got {clustering!r}."
            )
        if clustering == "gmm":
            return fit_gmm(X, random_state=random_state, **gmm_options)
        clustering = _clustering_object(clustering, random_state)
    if not hasattr(clustering, "fit"):
        raise TypeError(
            "clustering must be a name or an object with fit(X, X_dot); got "
            f"{type(clustering).__name__}."
        )
    est = clustering.fit(X, X_dot)
    est = clustering if est is None else est
    return MixtureParams(weights=np.asarray(est.weights_, dtype=float),
                         means=np.asarray(est.means_, dtype=float),
                         covariances=np.asarray(est.covariances_, dtype=float),
                         labels=getattr(est, "labels_", None), scores={})
