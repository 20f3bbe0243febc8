"""Multivariate Gaussians and Gaussian mixtures, in log space and through Cholesky factors.

All densities are evaluated from the upper-triangular precision factor ``U`` with
``Σ⁻¹ = U Uᵀ`` so that no covariance is ever inverted explicitly.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import solve_triangular
from scipy.special import logsumexp

LOG_2PI = float(np.log(2.0 * np.pi))


def precision_cholesky(covariances: np.ndarray) -> np.ndarray:
    """Factors ``U_k`` (K, d, d) with ``Σ_k⁻¹ = U_k U_kᵀ``.

    Raises
    ------
    numpy.linalg.LinAlgError
        If a covariance is not positive definite.
    """
    cov = np.asarray(covariances, dtype=float)
    d = cov.shape[-1]
    L = np.linalg.cholesky(cov)  # Σ = L Lᵀ
    eye = np.eye(d)
    # Σ⁻¹ = L⁻ᵀ L⁻¹, so U = L⁻ᵀ is upper triangular.
    return np.stack([solve_triangular(Lk, eye, lower=True).T for Lk in L])


def gaussian_log_pdf(X: np.ndarray, means: np.ndarray, covariances: np.ndarray,
                     prec_chol: np.ndarray | None = None) -> np.ndarray:
    """log N(x_n | μ_k, Σ_k) for every point and component, shape (N, K).

    The one Gaussian log-density of the package: z = Uᵀ(x − μ) with the precision factor
    ``U`` (Σ⁻¹ = U Uᵀ) for all components in one matrix product, and
    log N = −½(d log 2π + ‖z‖²) + Σ log diag U. The layout variants
    :func:`gaussian_log_pdf_columns` and :func:`gaussian_log_pdf_quadratic` are tested against it.

    Parameters
    ----------
    X : ndarray (N, d)
    means : ndarray (K, d)
    covariances : ndarray (K, d, d)
    prec_chol : ndarray (K, d, d), optional
        Precomputed :func:`precision_cholesky` of ``covariances``.

    Raises
    ------
    numpy.linalg.LinAlgError
        If a covariance is not positive definite (and ``prec_chol`` is not given).
    """
    U = precision_cholesky(covariances) if prec_chol is None else prec_chol
    K, d = means.shape
    z = (X @ np.swapaxes(U, 0, 1).reshape(d, K * d)).reshape(len(X), K, d)
    z -= np.matmul(means[:, None, :], U)[:, 0][None]
    log_det = np.sum(np.log(np.diagonal(U, axis1=1, axis2=2)), axis=1)  # log |Σ|^(-1/2)
    return -0.5 * (d * LOG_2PI + np.einsum("nkd,nkd->nk", z, z)) + log_det[None, :]


def gaussian_log_pdf_columns(R: np.ndarray, chol: np.ndarray
                             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`gaussian_log_pdf` of per-component residuals laid out coordinates-first.

    The layout of the SEDS objective: residuals ``r_kn = x_n − μ_k`` (or any per-component
    residual) as (K, d, N) with the N points contiguous, so that every product is a
    (d, d) @ (d, N) matrix product over long rows; it also returns what the gradient needs.

    Parameters
    ----------
    R : ndarray (K, d, N)
        Residuals.
    chol : ndarray (K, d, d)
        Lower Cholesky factors L_k of the covariances (Σ_k = L_k L_kᵀ).

    Returns
    -------
    log_pdf : ndarray (K, N)
        log N(r_kn | 0, Σ_k).
    prec_residuals : ndarray (K, d, N)
        Σ_k⁻¹ r_kn.
    precisions : ndarray (K, d, d)
        Σ_k⁻¹.
    """
    d = R.shape[1]
    Linv = np.linalg.inv(chol)                  # lower-triangular, Σ⁻¹ = L⁻ᵀ L⁻¹
    LinvT = np.swapaxes(Linv, 1, 2)
    u = Linv @ R
    z = LinvT @ u
    logdet = np.sum(np.log(np.diagonal(chol, axis1=1, axis2=2)), axis=1)
    log_pdf = -0.5 * np.einsum("kdn,kdn->kn", u, u) - (logdet + 0.5 * d * LOG_2PI)[:, None]
    return log_pdf, z, LinvT @ Linv


def gaussian_log_pdf_quadratic(means: np.ndarray, covariances: np.ndarray, center: np.ndarray
                               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`gaussian_log_pdf` as coefficients of a quadratic polynomial in y = x − c.

    The layout of fast prediction: log N(x | μ_k, Σ_k) = w0_k + w1_kᵀ y + w2_kᵀ q(y), with
    q(y) the monomials y_i y_j for i ≤ j in ``numpy.triu_indices(d)`` order, so that all
    components are one product of a (K, n_features) matrix with the monomials. Σ_k⁻¹ comes from
    the precision Cholesky factor, never from an explicit inverse; a center ``c`` near the
    means keeps the numbers small.

    Parameters
    ----------
    means : ndarray (K, d)
    covariances : ndarray (K, d, d)
    center : ndarray (d,)

    Returns
    -------
    w2 : ndarray (K, d(d+1)/2)
    w1 : ndarray (K, d)
    w0 : ndarray (K,)
    """
    d = means.shape[1]
    U = precision_cholesky(covariances)
    prec = U @ np.swapaxes(U, 1, 2)
    m = means - center
    iu, ju = np.triu_indices(d)
    off_diag = np.where(iu == ju, 1.0, 2.0)
    w2 = -0.5 * prec[:, iu, ju] * off_diag
    w1 = np.einsum("kij,kj->ki", prec, m)
    w0 = (-0.5 * d * LOG_2PI + np.sum(np.log(np.diagonal(U, axis1=1, axis2=2)), axis=1)
          - 0.5 * np.einsum("ki,kij,kj->k", m, prec, m))
    return w2, w1, w0


def log_responsibilities(X: np.ndarray, weights: np.ndarray, means: np.ndarray,
                         covariances: np.ndarray, prec_chol: np.ndarray | None = None, *,
                         temperature: float = 1.0) -> np.ndarray:
    """log γ_k(x_n), shape (N, K): the mixture's posterior, tempered by ``temperature`` τ.

    γ_k(x) = (π_k N(x|k))^(1/τ) / Σ_j (π_j N(x|j))^(1/τ); τ = 1 is the posterior
    log π_k N(x_n|k) − log Σ_j π_j N(x_n|j), τ > 1 flattens it (the tempered posteriors of
    annealed EM, Ueda & Nakano 1998, "Deterministic annealing EM algorithm", Neural Networks).
    """
    log_joint = gaussian_log_pdf(X, means, covariances, prec_chol) + np.log(weights)[None, :]
    log_joint /= float(temperature)
    return log_joint - logsumexp(log_joint, axis=1, keepdims=True)


def tempered_mixture(weights: np.ndarray, covariances: np.ndarray, temperature: float
                     ) -> tuple[np.ndarray, np.ndarray]:
    """The plain mixture whose posterior is the tempered one: (π'_k, τ Σ_k).

    (π_k N(x | μ_k, Σ_k))^(1/τ) = c · π'_k N(x | μ_k, τΣ_k) with c the same for every k and
    π'_k ∝ π_k^(1/τ) |Σ_k|^((1 − 1/τ)/2), so :func:`log_responsibilities` with ``temperature``
    τ equals it with these weights and covariances at τ = 1 (for runtimes without a
    temperature, e.g. lpvDS-lib).

    Returns
    -------
    weights : ndarray (K,)
        Summing to 1.
    covariances : ndarray (K, d, d)
    """
    tau = float(temperature)
    if tau == 1.0:
        return np.asarray(weights, dtype=float), np.asarray(covariances, dtype=float)
    logdet = 2.0 * np.sum(np.log(np.diagonal(np.linalg.cholesky(covariances), axis1=1,
                                                 axis2=2)), axis=1)
    log_w = np.log(weights) / tau + 0.5 * (1.0 - 1.0 / tau) * logdet
    return np.exp(log_w - logsumexp(log_w)), tau * np.asarray(covariances, dtype=float)


def gmm_log_likelihood(X: np.ndarray, weights: np.ndarray, means: np.ndarray,
                       covariances: np.ndarray) -> np.ndarray:
    """log p(x_n) under the mixture, shape (N,)."""
    log_joint = gaussian_log_pdf(X, means, covariances) + np.log(weights)[None, :]
    return logsumexp(log_joint, axis=1)


def gmr_linear_parameters(means: np.ndarray, covariances: np.ndarray, n_in: int
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Condition a joint Gaussian mixture on its first ``n_in`` dimensions.

    For each component with mean ``[μ_x; μ_y]`` and covariance ``[[Σ_x, Σ_xy], [Σ_yx, Σ_y]]``
    the conditional mean of y given x is ``A_k x + b_k`` with
    ``A_k = Σ_yx Σ_x⁻¹`` and ``b_k = μ_y − A_k μ_x`` (solved through Cholesky, not inverted).

    Returns
    -------
    means_x : ndarray (K, n_in)
    covs_x : ndarray (K, n_in, n_in)
    A : ndarray (K, n_out, n_in)
    b : ndarray (K, n_out)
    """
    mu_x, mu_y = means[:, :n_in], means[:, n_in:]
    cov_x = covariances[:, :n_in, :n_in]
    cov_yx = covariances[:, n_in:, :n_in]
    A = np.stack([_solve_spd(cx, cyx.T).T for cx, cyx in zip(cov_x, cov_yx, strict=True)])
    b = mu_y - np.einsum("kij,kj->ki", A, mu_x)
    return mu_x.copy(), cov_x.copy(), A, b


def _solve_spd(S: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Solve S X = B for SPD S by Cholesky."""
    L = np.linalg.cholesky(S)
    return solve_triangular(L.T, solve_triangular(L, B, lower=True), lower=False)
