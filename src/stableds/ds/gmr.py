"""Gaussian Mixture Regression of ẋ given x: the unconstrained baseline."""

from __future__ import annotations

import numpy as np

from .._validation import check_is_fitted, check_option, check_positive_float
from ..demos import Demonstrations
from ..math.gaussian import gmr_linear_parameters
from ..math.lyapunov import StabilityCertificate, no_certificate
from ..mixture.gmm import POINT_CRITERIA, fit_gmm
from .base import LinearMixtureDS, check_temperature, scheduling_temperature


class GMRDS(LinearMixtureDS):
    """ẋ = E[ẋ | x] under a GMM fitted by EM on the joint data ``[x, ẋ]``.

    GMR reproduces the demonstrations' velocities but carries no stability guarantee: its
    trajectories can stop at spurious attractors or miss the target (Khansari-Zadeh & Billard
    2011, "Learning Stable Nonlinear Dynamical Systems With Gaussian Mixture Models", IEEE
    T-RO; Billard, Mirrazavi & Figueroa 2022, "Learning for Adaptive and Reactive Robot
    Control: A Dynamical Systems Approach", MIT Press).

    Parameters
    ----------
    n_components : int or {"bic", "aic"}, default "bic"
        Number of Gaussians, or the criterion that picks it in ``[1, k_max]``.
    k_max : int, default 10
        Largest K tried by the criterion.
    reg_covar : float, default 1e-6
        Covariance regularization relative to the data's variance.
    n_init : int, default 3
        EM restarts per K.
    temperature : float ≥ 1 or "auto", default 1.0
        τ of the regression weights γ_k ∝ (π_k N(x | k))^(1/τ) (see
        :class:`~stableds.ds.lpvds.LPVDS`); 1 is GMR's posterior.
    random_state : int, default 0
        Seed of EM's initialization.
    """

    def __init__(self, *, n_components: int | str = "bic", k_max: int = 10,
                 reg_covar: float = 1e-6, n_init: int = 3, temperature: float | str = 1.0,
                 random_state: int | None = 0) -> None:
        self.n_components = n_components
        self.k_max = k_max
        self.reg_covar = reg_covar
        self.n_init = n_init
        self.temperature = temperature
        self.random_state = random_state

    def _fit(self, X: np.ndarray, X_dot: np.ndarray, attractor: np.ndarray,
             demos: Demonstrations | None) -> None:
        if isinstance(self.n_components, str):
            check_option(self.n_components, "n_components", POINT_CRITERIA)
        check_positive_float(self.reg_covar, "reg_covar")
        check_temperature(self.temperature)
        d = X.shape[1]
        gmm = fit_gmm(np.hstack([X, X_dot]), self.n_components, k_max=self.k_max,
                      reg_covar=self.reg_covar, n_init=self.n_init,
                      random_state=self.random_state)
        mu_x, cov_x, A, b = gmr_linear_parameters(gmm.means, gmm.covariances, d)
        self.bic_scores_ = gmm.scores
        tau = scheduling_temperature(self.temperature, X, X_dot, attractor, demos,
                                     gmm.weights, mu_x, cov_x, A, b)
        self._set_mixture(gmm.weights, mu_x, cov_x, A, b, attractor, temperature=tau)

    def stability_certificate(self) -> StabilityCertificate:
        """GMR has no stability certificate; the result says so."""
        check_is_fitted(self, self._state_attributes)
        return no_certificate(
            "GMR is unconstrained: no Lyapunov function is enforced, so convergence to the "
            "attractor is not guaranteed. Use SEDS or LPVDS for a certified model.")

