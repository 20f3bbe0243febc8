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
#: How a K-sweep starts each K's EM runs: its restarts plus one run from the previous K's fit
#: with a component split ("split"), or its restarts alone ("independent").
SWEEP_INITS = ("split", "independent")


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
            patience: int | None = 3, groups: Any = None, sweep_init: str = "split",
            random_state: Any = 0) -> MixtureParams:
    """Fit a full-covariance GMM by EM, with a fixed K or K chosen by a criterion.

    One EM (:func:`em_gmm`: k-means++ seeding and Lloyd steps, then EM in log space through
    Cholesky factors, covariances regularized) serves every case. Restart ``r`` of K starts from
    a generator seeded by ``(random_state, K, r)`` alone. A fixed K runs restarts
    ``0 … n_init − 1`` and keeps the one of highest likelihood.

    In a sweep, every K runs the same restarts; with ``sweep_init="split"`` (the default) each
    K after the first also runs EM from the previous K's kept fit with one component split in
    two along its principal axis (:func:`split_start`; the split of Ueda, Nakano, Ghahramani &
    Hinton 2000, "SMEM algorithm for mixture models", Neural Computation, as a nested start),
    and keeps the likeliest of those ``n_init + 1`` runs. Why: restarts from k-means land in local
    optima that differ from seed to seed by more than BIC separates neighbouring K, so a K
    scored by its restarts alone made the criterion's curve, and the K it picked, depend on the
    seed (benchmarks/k_spread.py). With the split run, a good optimum that one restart found at
    some K is carried on to the larger K instead of being lost, so the criterion's curve no
    longer jumps between the seeds' local optima. The contract: a swept K's fit is at least as
    likely as ``fit_gmm(X, K, n_init=n_init, random_state=random_state)`` and is exactly that
    fit when its split run does not beat the restarts; fitting a fixed K is unchanged.
    ``sweep_init="independent"`` scores every K by its restarts alone, so that a sweep returns
    exactly the model that fitting its K directly returns.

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
    sweep_init : {"split", "independent"}
        Whether a sweep's K also runs EM from the previous K's fit with a component split.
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
    sweep_init = check_option(sweep_init, "sweep_init", SWEEP_INITS)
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

    def best_of_restarts(k: int, smaller: EMResult | None = None) -> EMResult:
        """The likeliest of K's restarts and, given the previous K's fit, its split run."""
        runs = (em_gmm(X, k, reg_covar=reg, max_iter=max_iter, tol=tol,
                       rng=np.random.default_rng([root, k, r])) for r in range(n_init))
        best = None
        for run in runs:
            if best is None or run.mean_log_likelihood > best.mean_log_likelihood:
                best = run
        if smaller is not None and sweep_init == "split":
            run = em_gmm(X, k, reg_covar=reg, max_iter=max_iter, tol=tol,
                         init=split_start(smaller))
            if run.mean_log_likelihood > best.mean_log_likelihood:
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


def _sweep(candidates: list[int], patience: int | None,
           screen: Callable[[int, EMResult | None], EMResult],
           score: Callable[[EMResult], float]) -> tuple[EMResult, dict]:
    """Score each K's screening run (smaller is better); return the best run and every score.

    ``screen(k, previous)`` gets the previous candidate's run (None for the first). The sweep
    stops once ``patience`` consecutive K have not improved on the best score so far (the
    criterion's own stopping rule), or at the last candidate.
    """
    best, best_score, scores = None, np.inf, {}
    stale, fit = 0, None
    for k in candidates:
        fit = screen(k, fit)
        scores[k] = value = float(score(fit))
        if value < best_score:
            best, best_score, stale = fit, value, 0
        else:
            stale += 1
        if patience is not None and stale >= patience:
            break
    return best, scores


def split_component(weights: np.ndarray, means: np.ndarray, covariances: np.ndarray, j: int
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Replace component ``j`` by the two halves of it cut at its mean across its principal axis.

    Each half gets weight π_j / 2, the mean μ_j ± √(2λ/π)·v and the covariance
    Σ_j − (2/π)·λ·v vᵀ (λ, v: the largest eigenvalue of Σ_j and its unit eigenvector): the first
    two moments of a Gaussian's halves. The pair therefore has component ``j``'s weight, mean
    and covariance, and each half stays positive definite (its variance along v is
    (1 − 2/π)·λ > 0). Splitting along the principal axis is the split of Ueda et al. (2000),
    "SMEM algorithm for mixture models", with the random offset replaced by the halves'
    moments so that the split is deterministic.

    Parameters
    ----------
    weights : ndarray (K,)
    means : ndarray (K, D)
    covariances : ndarray (K, D, D)
    j : int
        The component to split.

    Returns
    -------
    weights (K + 1,), means (K + 1, D), covariances (K + 1, D, D)
        The halves at positions ``j`` and ``j + 1``, the other components unchanged.
    """
    lam, vecs = np.linalg.eigh(covariances[j])
    axis = np.sqrt(2.0 * lam[-1] / np.pi) * vecs[:, -1]
    half = covariances[j] - np.outer(axis, axis)
    pair = (np.full(2, weights[j] / 2.0), np.stack([means[j] + axis, means[j] - axis]),
            np.stack([half, half]))
    return tuple(np.concatenate([a[:j], b, a[j + 1:]])
                 for a, b in zip((weights, means, covariances), pair, strict=True))


def split_start(fit: EMResult) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The K + 1 start of a sweep's split run: ``fit`` with its widest-spread component split.

    The component split (:func:`split_component`) is the one of largest π_k·λ_k (λ_k the
    largest eigenvalue of Σ_k): cutting a component into the halves along its principal axis
    removes (2/π)·π_k·λ_k from the mixture's mean within-component squared distance, so this
    is the split that lowers the k-means objective most, as bisecting k-means splits the
    cluster of largest spread (Steinbach, Karypis & Kumar 2000, "A comparison of document
    clustering techniques"); the restarts are seeded by the same objective (:func:`kmeans_init`).
    The split that raises the likelihood most (Ueda et al. 2000, "SMEM algorithm for mixture
    models") is not used: on trajectories that converge to a target the data are densest at
    the target, the likelihood gains most there, and a sweep that splits there spends its
    components on the target while one wide component covers the motion, a more likely
    mixture that schedules a linear-parameter-varying system poorly (benchmarks/README.md).

    Parameters
    ----------
    fit : EMResult
        The K-component fit to grow.

    Returns
    -------
    weights (K + 1,), means (K + 1, D), covariances (K + 1, D, D)
    """
    spread = fit.weights * np.linalg.eigvalsh(fit.covariances)[:, -1]
    return split_component(fit.weights, fit.means, fit.covariances, int(np.argmax(spread)))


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
