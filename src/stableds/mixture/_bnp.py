"""Base of the Bayesian non-parametric mixtures (PC-GMM, DAMM): shared settings and output.

Both cluster positions ``X`` using velocities ``X_dot`` under a Normal-inverse-Wishart prior on
each component's position Gaussian (:mod:`stableds.mixture._niw`), dissolve tiny components, and
return a regularized position mixture whose ``predict`` is the responsibility argmax.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._validation import as_points, check_is_fitted, check_positive_float, check_random_state
from ..math.gaussian import log_responsibilities
from ..math.spd import regularize_covariances, scaled_reg_covar
from ._niw import NIWPrior, default_niw_prior
from .consistency import check_trajectory_data, direction_spread


@dataclass(frozen=True)
class _Checked:
    """The validated inputs and settings every sampler starts from."""

    X: np.ndarray
    V: np.ndarray
    alpha: float
    min_weight: float
    rng: np.random.Generator


class BayesianMixture:
    """Settings, validation and output shared by :class:`PCGMM` and :class:`DAMM`.

    Parameters
    ----------
    alpha : float
        Concentration of the non-parametric prior (larger → more components).
    kappa0, nu0, psi_fraction : float
        NIW prior on positions: μ0 = data mean, κ0, ν0 (default d + 2), prior mean covariance
        ``psi_fraction²`` × the data covariance.
    min_weight : float
        Components with fewer than max(d + 1, ``min_weight`` · n) points are dissolved.
    reg_covar : float
        Added to each covariance diagonal, relative to the mean data variance.
    random_state : None, int or numpy Generator
    callback : callable, optional
        ``callback(iteration, n_iter, n_components)`` after every sampler iteration.
    """

    def __init__(self, *, alpha: float, kappa0: float, nu0: float | None, psi_fraction: float,
                 min_weight: float, reg_covar: float, random_state: Any,
                 callback: Callable[[int, int, int], Any] | None) -> None:
        self.alpha = alpha
        self.kappa0 = kappa0
        self.nu0 = nu0
        self.psi_fraction = psi_fraction
        self.min_weight = min_weight
        self.reg_covar = reg_covar
        self.random_state = random_state
        self.callback = callback

    def _check(self, X: Any, X_dot: Any) -> _Checked:
        """Validate the data and the shared settings; the seeded generator of this fit.

        Raises
        ------
        DataError
            NaN / infinite values, mismatched shapes, fewer than d + 1 points, or no point with
            a nonzero velocity.
        ValueError
            A setting out of range (named in the message).
        """
        X, V = check_trajectory_data(X, X_dot)
        alpha = check_positive_float(self.alpha, "alpha")
        min_weight = check_positive_float(self.min_weight, "min_weight", allow_zero=True)
        check_positive_float(self.kappa0, "kappa0")
        check_positive_float(self.psi_fraction, "psi_fraction")
        return _Checked(X, V, alpha, min_weight, check_random_state(self.random_state))

    def _niw_prior(self, X: np.ndarray) -> NIWPrior:
        return default_niw_prior(X, kappa0=float(self.kappa0), nu0=self.nu0,
                                 psi_fraction=float(self.psi_fraction))

    def _regularized(self, X: np.ndarray, covariances: np.ndarray) -> np.ndarray:
        """``reg_covar`` × the mean variance of X added to every covariance diagonal."""
        return regularize_covariances(covariances, scaled_reg_covar(X, self.reg_covar))

    def _set_mixture(self, V: np.ndarray, weights: np.ndarray, means: np.ndarray,
                     covariances: np.ndarray, labels: np.ndarray, *, n_iter: int,
                     log_posterior: float) -> None:
        """Store the learned mixture (covariances already :meth:`_regularized`)."""
        self.weights_ = weights
        self.means_ = means
        self.covariances_ = covariances
        self.labels_ = labels
        self.n_components_ = int(len(weights))
        self.n_iter_ = n_iter
        self.log_posterior_ = log_posterior
        self.direction_spread_ = direction_spread(V, labels)

    def predict(self, X: Any) -> np.ndarray:
        """Component of highest position responsibility for positions ``X`` (M, d)."""
        check_is_fitted(self, ("means_",))
        P, _ = as_points(X, "X", self.means_.shape[1])
        return np.argmax(log_responsibilities(P, self.weights_, self.means_, self.covariances_),
                         axis=1)
