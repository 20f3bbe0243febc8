"""Gaussian Mixture Regression of ẋ given x: the unconstrained baseline."""

from __future__ import annotations

from functools import partial

import numpy as np
from scipy.linalg import cho_factor, cho_solve

from .._validation import check_is_fitted, check_option, check_positive_float
from ..demos import Demonstrations
from ..math.gaussian import gmr_linear_parameters
from ..math.lyapunov import StabilityCertificate, no_certificate
from ..mixture.gmm import POINT_CRITERIA, fit_gmm
from .base import (
    LinearMixtureDS,
    check_temperature,
    mixture_cache,
    mixture_gamma,
    scheduling_temperature,
)

#: λ of :func:`tempered_systems`: how strongly the re-fitted systems are held to GMR's own.
TEMPERED_RIDGE = 1e-3


def tempered_systems(X: np.ndarray, X_dot: np.ndarray, gamma: np.ndarray, A0: np.ndarray,
                     b0: np.ndarray, means: np.ndarray, covariances: np.ndarray, *,
                     ridge: float = TEMPERED_RIDGE) -> tuple[np.ndarray, np.ndarray]:
    """The linear systems that best reproduce the demonstrations under given weights.

    With tempered weights γ (τ > 1) the blend Σ_k γ_k(x)(A_k x + b_k) of GMR's conditional
    means is no longer E[ẋ | x] and misses the data. The systems are re-fitted to the data under
    those weights (a mixture of experts with fixed gates, Jacobs, Jordan, Nowlan & Hinton 1991,
    "Adaptive Mixtures of Local Experts", Neural Computation): in the form
    f_k(x) = A_k(x − μ_k) + c_k,

        min Σ_n ‖Σ_k γ_nk f_k(x_n) − ẋ_n‖² + λ Σ_k m_k (s_k² ‖A_k − A⁰_k‖²_F + ‖c_k − c⁰_k‖²),

    m_k = Σ_n γ_nk the component's share of the data, s_k² = tr Σ_k / d its spread: a ridge
    towards GMR's systems A⁰, c⁰ = A⁰_k μ_k + b⁰_k in the velocity units of the data, which
    keeps a component the weights hardly use at GMR's solution. One linear least-squares
    problem in K(d + 1)·d unknowns, solved by Cholesky on its normal equations.

    Parameters
    ----------
    X, X_dot : ndarray (N, d)
        Training positions and velocities.
    gamma : ndarray (N, K)
        The weights on X.
    A0, b0 : ndarray (K, d, d), (K, d)
        GMR's systems (the ridge's centre).
    means, covariances : ndarray (K, d), (K, d, d)
        The position mixture.
    ridge : float, default TEMPERED_RIDGE
        λ > 0.

    Returns
    -------
    A, b : ndarray (K, d, d), (K, d)
        b_k = c_k − A_k μ_k.
    """
    N, d = X.shape
    K = gamma.shape[1]
    Z = np.concatenate([X[:, None, :] - means[None], np.ones((N, K, 1))], axis=2)  # N, K, d+1
    F = (gamma[:, :, None] * Z).reshape(N, K * (d + 1))
    c0 = np.einsum("kij,kj->ki", A0, means) + b0
    theta0 = np.concatenate([np.swapaxes(A0, 1, 2), c0[:, None, :]], axis=1)  # K, d+1, d
    spread = np.trace(covariances, axis1=1, axis2=2) / d
    mass = np.maximum(gamma.sum(axis=0), 1e-12 * N)
    scale = np.concatenate([np.repeat(spread[:, None], d, axis=1), np.ones((K, 1))], axis=1)
    penalty = (ridge * mass[:, None] * scale).ravel()
    G = F.T @ F + np.diag(penalty)
    rhs = F.T @ X_dot + penalty[:, None] * theta0.reshape(K * (d + 1), d)
    theta = cho_solve(cho_factor(G), rhs).reshape(K, d + 1, d)
    A = np.swapaxes(theta[:, :d, :], 1, 2)
    return A, theta[:, d, :] - np.einsum("kij,kj->ki", A, means)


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
    temperature : float ≥ 1 or "auto", default "auto"
        τ of the regression weights γ_k ∝ (π_k N(x | k))^(1/τ) (the rule of
        :class:`~stableds.ds.lpvds.LPVDS`, :func:`~stableds.ds.base.scheduling_temperature`);
        1 is GMR's posterior, E[ẋ | x]. For τ > 1 the systems are re-fitted to the data under
        the tempered weights (:func:`tempered_systems`), and "auto" judges each τ with its
        re-fitted systems: the first τ of 1, 1.5, 2.25, ... whose field turns by at most 20°
        per 1 mm along the demonstrations (1 % of their length when their unit is not known),
        within 5 % of τ = 1's training error. A model that passes keeps τ = 1, plain GMR.
        Files written before this default load with 1.
    random_state : int, default 0
        Seed of EM's initialization.
    """

    def __init__(self, *, n_components: int | str = "bic", k_max: int = 10,
                 reg_covar: float = 1e-6, n_init: int = 3, temperature: float | str = "auto",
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
        resolve = partial(tempered_systems, X, X_dot, A0=A, b0=b, means=mu_x,
                          covariances=cov_x)
        tau = scheduling_temperature(self.temperature, X, X_dot, attractor, demos,
                                     gmm.weights, mu_x, cov_x, A, b, resolve=resolve)
        if tau > 1.0:
            A, b = resolve(mixture_gamma(X, mixture_cache(gmm.weights, mu_x, cov_x, A, b,
                                                          temperature=tau)))
        self._set_mixture(gmm.weights, mu_x, cov_x, A, b, attractor, temperature=tau)

    def stability_certificate(self) -> StabilityCertificate:
        """GMR has no stability certificate; the result says so."""
        check_is_fitted(self, self._state_attributes)
        return no_certificate(
            "GMR is unconstrained: no Lyapunov function is enforced, so convergence to the "
            "attractor is not guaranteed. Use SEDS or LPVDS for a certified model.")

