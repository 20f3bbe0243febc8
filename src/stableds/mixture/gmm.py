"""Gaussian mixtures by one EM, with a fixed number of components or one chosen by BIC / AIC or
by the likelihood of held-out demonstrations."""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from scipy.special import logsumexp

from .._validation import (
    as_float_array,
    check_option,
    check_positive_int,
    check_random_state,
)
from ..exceptions import ConvergenceWarning, DataError
from ..math.gaussian import gaussian_log_pdf, log_responsibilities
from ..math.spd import regularize_covariances, scaled_reg_covar

#: Criteria computed from the points alone.
POINT_CRITERIA = ("bic", "aic")
#: Criteria that need ``groups`` (one label per point: its demonstration).
GROUPED_CRITERIA = ("heldout",)
CRITERIA = POINT_CRITERIA + GROUPED_CRITERIA


@dataclass(frozen=True)
class MixtureParams:
    """Parameters of a fitted Gaussian mixture.

    Attributes
    ----------
    weights : ndarray (K,)
    means : ndarray (K, D)
    covariances : ndarray (K, D, D)
    labels : ndarray (N,) or None
        Hard assignment of each training point.
    scores : dict
        Criterion value per tried K (empty when K was fixed).
    """

    weights: np.ndarray
    means: np.ndarray
    covariances: np.ndarray
    labels: np.ndarray | None = None
    scores: dict | None = None

    @property
    def n_components(self) -> int:
        return int(len(self.weights))


def fit_gmm(X: Any, n_components: int | str = "bic", *, k_max: int = 10, k_min: int = 1,
            reg_covar: float = 1e-6, n_init: int = 3, max_iter: int = 300, tol: float = 1e-3,
            patience: int | None = 3, groups: Any = None, random_state: Any = 0
            ) -> MixtureParams:
    """Fit a full-covariance GMM by EM, with a fixed K or K chosen by a criterion.

    One EM (:func:`em_gmm`: k-means++ seeding and Lloyd steps, then EM in log space through
    Cholesky factors, covariances regularized) serves every case. Restart ``r`` of K starts from
    a generator seeded by ``(random_state, K, r)`` alone, so a sweep that picks K returns
    exactly the model that fitting that K directly returns. Every K (fixed, or tried by the
    sweep) runs restarts ``0 … n_init − 1`` and keeps the one of highest likelihood: scoring
    a K by one restart made the criterion's curve as noisy as EM's local optima, and K depended
    on the seed (benchmarks/k_spread.py).

    K selection scores K = k_min, k_min + 1, … and stops once ``patience`` consecutive K have
    not improved on the best score (the criterion's own stopping rule), or at ``k_max``, the
    cap. The criteria:

    - ``"bic"`` / ``"aic"``: Schwarz (1978) / Akaike (1974) on the N points, which assume them
      independent. Densely sampled trajectories are not: consecutive samples repeat each
      other, BIC's penalty is too weak, and on LASA shapes BIC keeps improving well past 25
      components, so there the cap decides K.
    - ``"heldout"``: the cross-validated likelihood of Smyth (2000), "Model selection for
      probabilistic clustering using cross-validated likelihood" (Statistics and Computing),
      with whole demonstrations as the folds: :func:`heldout_log_likelihood` refits the
      mixture of each K without one demonstration (EM started from the K's fit on all of
      them) and scores that demonstration's points; the score is the mean over the held-out
      demonstrations of their mean log-density per point, and K maximizes it. A demonstration
      the others do not explain stops rewarding components that only fit the others' samples
      more tightly, so the criterion has a maximum of its own. Needs ``groups`` with at least 2
      demonstrations.

    ``scores`` holds the criterion of every K scored (smaller is better: −2 × the held-out
    score for ``"heldout"``).

    Parameters
    ----------
    X : array-like (N, D)
        Data (positions, or joint ``[x, ẋ]``).
    n_components : int or {"bic", "aic", "heldout"}
        A fixed K, or the criterion used to pick K in ``[k_min, k_max]``.
    k_max, k_min : int
        Range of K tried by the criterion (capped at N / (D + 1)); ``k_max`` is the cap.
    reg_covar : float
        Added to each covariance diagonal, relative to the data's variance scale.
    n_init : int
        EM restarts of every K scored (the best by likelihood is kept).
    max_iter, tol : int, float
        EM stops when the mean log-likelihood per point changes by less than ``tol``.
    patience : int or None
        Stop the sweep after this many consecutive K that do not improve on the best
        criterion so far; None scores every K up to ``k_max``.
    groups : array-like (N,), optional
        The demonstration of each point (any labels), for ``"heldout"``.
    random_state : None, int or numpy Generator
        Root seed of the restarts (a Generator gives one draw that becomes the root).

    Raises
    ------
    DataError
        Fewer points than K components need (K·(D + 1)).
    ValueError
        ``"heldout"`` without ``groups`` of N labels naming at least 2 demonstrations.
    """
    X = as_float_array(X, "X", ndim=2)
    n, D = X.shape
    n_init = check_positive_int(n_init, "n_init")
    if patience is not None:
        patience = check_positive_int(patience, "patience")
    if isinstance(n_components, str):
        criterion = check_option(n_components, "n_components", CRITERIA)
        k_max = check_positive_int(k_max, "k_max")
        k_min = check_positive_int(k_min, "k_min")
        candidates = list(range(k_min, min(k_max, max(n // (D + 1), 1)) + 1))
        if not candidates:
            raise DataError(f"k_min={k_min} exceeds what {n} points support; lower k_min.")
        folds = _folds(groups, n) if criterion in GROUPED_CRITERIA else None
    else:
        criterion = None
        k = check_positive_int(n_components, "n_components")
        if n < k * (D + 1):
            raise DataError(
                f"n_components={k} needs at least {k * (D + 1)} points in {D}-D ({D + 1} per "
                f"component); got {n}. Use fewer components or more data."
            )
        candidates = [k]
    # Regularization relative to the data scale keeps the default meaningful in any unit.
    reg = scaled_reg_covar(X, reg_covar)
    root = _seed_root(random_state)

    def best_of_restarts(k: int) -> EMResult:
        best = None
        for r in range(n_init):
            run = em_gmm(X, k, reg_covar=reg, max_iter=max_iter, tol=tol,
                         rng=np.random.default_rng([root, k, r]))
            if best is None or run.mean_log_likelihood > best.mean_log_likelihood:
                best = run
        return best

    def score(fit: EMResult) -> float:
        k = fit.n_components
        if criterion == "heldout":
            return -2.0 * heldout_log_likelihood(X, folds, fit, reg_covar=reg,
                                                 max_iter=max_iter, tol=tol)
        n_params = k - 1 + k * D + k * D * (D + 1) // 2
        penalty = n_params * np.log(n) if criterion == "bic" else 2.0 * n_params
        return float(-2.0 * fit.mean_log_likelihood * n + penalty)

    from threadpoolctl import threadpool_limits

    # The matrices are tiny: BLAS threads only add overhead (10-20x under load).
    with threadpool_limits(1):
        scores: dict = {}
        if criterion is None:
            fit = best_of_restarts(candidates[0])
        else:
            fit, scores = _sweep(candidates, patience, best_of_restarts, score)
        weights, means, cov = fit.weights, fit.means, regularize_covariances(fit.covariances, 0.0)
        labels = np.argmax(log_responsibilities(X, weights, means, cov), axis=1)
    if not fit.converged:
        warnings.warn(f"EM with K={len(weights)} did not converge in {max_iter} iterations.",
                      ConvergenceWarning, stacklevel=2)
    return MixtureParams(weights=np.array(weights), means=np.array(means), covariances=cov,
                         labels=labels, scores=scores)


def _folds(groups: Any, n: int) -> list[np.ndarray]:
    """One boolean mask (N,) per demonstration of ``groups``."""
    if groups is None:
        raise ValueError("n_components='heldout' scores K on held-out demonstrations and needs "
                         "groups (the demonstration of each point); pass groups=, or use 'bic'.")
    groups = np.asarray(groups).ravel()
    if groups.shape != (n,):
        raise ValueError(f"groups must hold one label per point ({n}); got {groups.shape[0]}.")
    labels = np.unique(groups)
    if len(labels) < 2:
        raise ValueError("n_components='heldout' needs at least 2 demonstrations in groups; got "
                         f"{len(labels)}. Use n_components='bic' for a single demonstration.")
    return [groups == g for g in labels]


def heldout_log_likelihood(X: np.ndarray, folds: list[np.ndarray], fit: EMResult, *,
                           reg_covar: float, max_iter: int = 300, tol: float = 1e-3) -> float:
    """Mean over the folds of the held-out points' mean log-density per point.

    For each fold (a boolean mask (N,), one demonstration), the mixture is refitted by EM on
    the other points, started from ``fit`` (the same K fitted on all points), and the held-out
    points are scored under it. Starting from ``fit`` makes the score a deterministic function
    of that fit (no restarts per fold); EM then moves the components away from the held-out
    demonstration and shrinks them to the data that remain.

    Parameters
    ----------
    X : ndarray (N, D)
    folds : list of ndarray (N,) of bool
    fit : EMResult
        The mixture fitted on all of X.
    reg_covar : float
        Absolute regularization added to every covariance diagonal.

    Returns
    -------
    float
        Mean log-density per held-out point, averaged over the folds (each fold counts once).
    """
    total = 0.0
    for held in folds:
        run = em_gmm(X[~held], fit.n_components, reg_covar=reg_covar, max_iter=max_iter,
                     tol=tol, init=(fit.weights, fit.means, fit.covariances))
        total += float(_log_joint(X[held], run.weights, run.means, run.covariances)[1].mean())
    return total / len(folds)


def _seed_root(random_state: Any) -> int:
    """The root entropy from which every restart's generator is seeded."""
    if isinstance(random_state, np.random.Generator):
        return int(random_state.integers(2 ** 63))
    check_random_state(random_state)  # the type and sign errors of every other estimator
    return int(np.random.SeedSequence(random_state).entropy)


def _sweep(candidates: list[int], patience: int | None, screen: Callable[[int], EMResult],
           score: Callable[[EMResult], float]) -> tuple[EMResult, dict]:
    """Score each K's screening run (smaller is better); return the best run and every score.

    The sweep stops once ``patience`` consecutive K have not improved on the best score so
    far (the criterion's own stopping rule), or at the last candidate.
    """
    best, best_score, scores = None, np.inf, {}
    stale = 0
    for k in candidates:
        fit = screen(k)
        scores[k] = value = float(score(fit))
        if value < best_score:
            best, best_score, stale = fit, value, 0
        else:
            stale += 1
        if patience is not None and stale >= patience:
            break
    return best, scores


def kmeans_init(X: np.ndarray, k: int, rng: np.random.Generator, n_lloyd: int = 300
                ) -> np.ndarray:
    """Hard labels (N,) from k-means++ seeding followed by Lloyd steps (at most ``n_lloyd``)."""
    n = len(X)
    centers = np.empty((k, X.shape[1]))
    centers[0] = X[rng.integers(n)]
    d2 = np.sum((X - centers[0]) ** 2, axis=1)
    trials = 2 + int(np.log(k))  # greedy k-means++: the best of a few candidates
    for j in range(1, k):
        total = d2.sum()
        if total <= 0:
            idx = np.array([rng.integers(n)])
        else:
            idx = np.minimum(np.searchsorted(np.cumsum(d2), rng.random(trials) * total), n - 1)
        cand = np.minimum(d2[None], np.sum((X[None] - X[idx][:, None]) ** 2, axis=2))
        best = int(np.argmin(cand.sum(axis=1)))
        centers[j] = X[idx[best]]
        d2 = cand[best]
    labels = np.full(n, -1)
    sq = np.sum(X * X, axis=1)[:, None]
    for _ in range(n_lloyd):
        new = np.argmin(sq - 2.0 * X @ centers.T + np.sum(centers ** 2, axis=1)[None], axis=1)
        if np.array_equal(new, labels):
            break
        labels = new
        cnt = np.bincount(labels, minlength=k)
        ok = cnt > 0
        centers[ok] = (np.stack([np.bincount(labels, weights=X[:, j], minlength=k)
                                 for j in range(X.shape[1])], axis=1)[ok] / cnt[ok, None])
    return labels


def _m_step(X: np.ndarray, R: np.ndarray, reg: float
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    nk = R.sum(axis=0) + 10.0 * np.finfo(float).eps
    means = (R.T @ X) / nk[:, None]
    Xc = (X[None, :, :] - means[:, None, :])  # (K, N, D)
    covs = np.matmul(np.swapaxes(Xc * R.T[:, :, None], 1, 2), Xc) / nk[:, None, None]
    covs[:, np.arange(X.shape[1]), np.arange(X.shape[1])] += reg
    return nk / len(X), means, covs


class EMResult(NamedTuple):
    """One EM run: parameters, the mean log-likelihood per point they reach, convergence."""

    weights: np.ndarray
    means: np.ndarray
    covariances: np.ndarray
    mean_log_likelihood: float
    converged: bool

    @property
    def n_components(self) -> int:
        return int(len(self.weights))


def _log_joint(X: np.ndarray, weights: np.ndarray, means: np.ndarray, covs: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
    """log π_k N(x_n | μ_k, Σ_k) (N, K) and its log-sum over components (N,)."""
    log_joint = gaussian_log_pdf(X, means, covs) + np.log(weights)[None, :]
    return log_joint, logsumexp(log_joint, axis=1)


def em_gmm(X: np.ndarray, k: int, *, reg_covar: float, max_iter: int = 300, tol: float = 1e-3,
           rng: np.random.Generator | None = None,
           init: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> EMResult:
    """Full-covariance EM from a k-means initialisation or given parameters (vectorized).

    Iterates until the mean log-likelihood per point changes by less than ``tol``; EM never
    decreases it. ``reg_covar`` (absolute) is added to every covariance diagonal.

    Parameters
    ----------
    X : ndarray (N, D)
    k : int
    rng : numpy Generator, optional
        Source of the k-means++ seeding (required without ``init``).
    init : (weights (K,), means (K, D), covariances (K, D, D)), optional
        Start from these parameters (the first step is an E-step) instead of k-means.

    Returns
    -------
    EMResult
        weights (K,), means (K, D), covariances (K, D, D), mean log-likelihood of the returned
        parameters, converged flag.

    References
    ----------
    Dempster, Laird & Rubin (1977), "Maximum likelihood from incomplete data via the EM
    algorithm". Arthur & Vassilvitskii (2007), "k-means++: the advantages of careful seeding".
    """
    if init is None:
        if rng is None:
            raise ValueError("em_gmm needs rng (for the k-means seeding) or init; got neither.")
        weights, means, covs = _m_step(X, np.eye(k)[kmeans_init(X, k, rng)], reg_covar)
    else:
        weights, means, covs = (np.asarray(a, dtype=float) for a in init)
    prev, converged = -np.inf, False
    for _ in range(max_iter):
        log_joint, lse = _log_joint(X, weights, means, covs)
        mean_ll = float(lse.mean())
        R = np.exp(log_joint - lse[:, None])
        weights, means, covs = _m_step(X, R, reg_covar)
        if abs(mean_ll - prev) < tol:
            converged = True
            break
        prev = mean_ll
    # Report the likelihood of the returned parameters.
    mean_ll = float(_log_joint(X, weights, means, covs)[1].mean())
    return EMResult(weights, means, covs, mean_ll, converged)
