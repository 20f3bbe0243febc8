"""A plain Dirichlet-process GMM on positions: the baseline of the direction-aware mixtures.

Variational inference of a truncated stick-breaking Dirichlet-process mixture of full-covariance
Gaussians (Blei & Jordan 2006, "Variational inference for Dirichlet process mixtures",
Bayesian Analysis), by scikit-learn's ``BayesianGaussianMixture`` with
``weight_concentration_prior_type="dirichlet_process"``. It sees the positions only: comparing
it with PC-GMM and DAMM shows what their use of the velocities adds. Components whose weight is
negligible after inference are pruned, so K is what the data supports up to the truncation.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .._validation import check_positive_float, check_positive_int, check_random_state
from ..math.gaussian import log_responsibilities
from ..math.spd import regularize_covariances, scaled_reg_covar
from .consistency import check_trajectory_data, direction_spread

__all__ = ["DPGMM"]


class DPGMM:
    """Dirichlet-process Gaussian mixture of the positions (velocities unused).

    Parameters
    ----------
    n_components : int, default 20
        Truncation level of the stick-breaking prior (the most components K can reach).
    weight_concentration_prior : float or None, default None
        DP concentration α; None uses scikit-learn's default 1 / n_components.
    min_weight : float, default 0.01
        After inference, components of weight below ``min_weight`` (or explaining fewer than
        d + 1 points by hard assignment) are pruned and the weights renormalized.
    reg_covar : float, default 1e-6
        Added to each covariance diagonal, relative to the mean data variance.
    max_iter : int, default 1500
        Variational iterations. Densely sampled trajectories make the bound creep for long
        after the partition has settled; the default lets every LASA shape converge
        (``benchmarks/README.md``, "Dirichlet-process GMM baseline"), so the baseline's
        happy path carries no ConvergenceWarning.
    n_init : int, default 1
        Variational restarts (the best lower bound is kept).
    random_state : None, int or numpy Generator, default 0

    Attributes
    ----------
    weights_, means_, covariances_ : ndarray (K,), (K, d), (K, d, d)
    labels_ : ndarray (N,)
        Component of highest responsibility of each training point.
    n_components_ : int
    converged_ : bool
    direction_spread_ : float
        :func:`~stableds.mixture.consistency.direction_spread` of the labels.
    """

    def __init__(self, *, n_components: int = 20, weight_concentration_prior: float | None = None,
                 min_weight: float = 0.01, reg_covar: float = 1e-6, max_iter: int = 1500,
                 n_init: int = 1, random_state: Any = 0) -> None:
        self.n_components = n_components
        self.weight_concentration_prior = weight_concentration_prior
        self.min_weight = min_weight
        self.reg_covar = reg_covar
        self.max_iter = max_iter
        self.n_init = n_init
        self.random_state = random_state

    def fit(self, X: Any, X_dot: Any) -> DPGMM:
        """Fit the mixture of positions ``X`` (N, d); ``X_dot`` (N, d) is validated, not used.

        Raises
        ------
        DataError
            NaN / infinite values, mismatched shapes or fewer than d + 1 points.
        ValueError
            A setting out of range (named in the message).
        """
        from sklearn.mixture import BayesianGaussianMixture

        X, V = check_trajectory_data(X, X_dot)
        n, d = X.shape
        k = min(check_positive_int(self.n_components, "n_components"), max(1, n // (d + 1)))
        alpha = self.weight_concentration_prior
        if alpha is not None:
            alpha = check_positive_float(alpha, "weight_concentration_prior")
        min_weight = check_positive_float(self.min_weight, "min_weight", allow_zero=True)
        reg = scaled_reg_covar(X, check_positive_float(self.reg_covar, "reg_covar"))
        rng = check_random_state(self.random_state)
        est = BayesianGaussianMixture(
            n_components=k, covariance_type="full",
            weight_concentration_prior_type="dirichlet_process",
            weight_concentration_prior=alpha, reg_covar=reg,
            max_iter=check_positive_int(self.max_iter, "max_iter"),
            n_init=check_positive_int(self.n_init, "n_init"),
            random_state=int(rng.integers(2 ** 31 - 1)))
        est.fit(X)
        weights, means = est.weights_, est.means_
        covs = regularize_covariances(est.covariances_, 0.0)
        counts = np.bincount(np.argmax(log_responsibilities(X, weights, means, covs), axis=1),
                             minlength=len(weights))
        keep = (weights >= min_weight) & (counts >= d + 1)
        if not keep.any():
            keep = weights == weights.max()
        weights = weights[keep] / weights[keep].sum()
        means, covs = means[keep], covs[keep]
        labels = np.argmax(log_responsibilities(X, weights, means, covs), axis=1)
        self.weights_, self.means_, self.covariances_ = weights, means, covs
        self.labels_ = labels
        self.n_components_ = int(len(weights))
        self.converged_ = bool(est.converged_)
        self.direction_spread_ = direction_spread(V, labels)
        return self
