"""Helpers for symmetric positive-definite (SPD) matrices."""

from __future__ import annotations

import numpy as np


def symmetrize(M: np.ndarray) -> np.ndarray:
    """(M + Mᵀ)/2 over the last two axes."""
    return 0.5 * (M + np.swapaxes(M, -1, -2))


def is_spd(M: np.ndarray, *, tol: float = 0.0) -> bool:
    """True when every matrix in ``M`` (…, d, d) is symmetric with eigenvalues > ``tol``."""
    M = np.asarray(M, dtype=float)
    if not np.allclose(M, np.swapaxes(M, -1, -2), rtol=1e-10, atol=1e-12):
        return False
    return bool(np.all(np.linalg.eigvalsh(M) > tol))


def nearest_spd(M: np.ndarray, *, min_eig: float = 1e-9) -> np.ndarray:
    """Project symmetric matrices onto {eigenvalues >= min_eig} (eigenvalue clipping)."""
    w, V = np.linalg.eigh(symmetrize(np.asarray(M, dtype=float)))
    w = np.maximum(w, min_eig)
    return symmetrize((V * w[..., None, :]) @ np.swapaxes(V, -1, -2))


def scaled_reg_covar(X: np.ndarray, reg_covar: float) -> float:
    """``reg_covar`` × the mean per-coordinate variance of ``X`` (N, d) (1 if X is constant):
    a covariance regularization relative to the data's scale, so a default means the same in
    any unit."""
    return reg_covar * (float(np.mean(np.var(X, axis=0))) or 1.0)


def regularize_covariances(covariances: np.ndarray, reg: float) -> np.ndarray:
    """Symmetrize and add ``reg`` to the diagonal of each (K, d, d) covariance."""
    cov = symmetrize(np.asarray(covariances, dtype=float))
    return cov + reg * np.eye(cov.shape[-1])


def shrink_to_isotropic(covariances: np.ndarray, shrinkage: float) -> np.ndarray:
    """(1 − s) Σ_k + s (tr Σ_k / d) I for every (K, d, d) covariance.

    The shrinkage target of Ledoit & Wolf (2004), "A well-conditioned estimator for
    large-dimensional covariance matrices": each matrix keeps its trace (total variance) and
    its eigenvectors while its eigenvalues move a fraction ``shrinkage`` = s ∈ [0, 1] of the
    way to their mean (s = 0: unchanged; s = 1: the sphere of the same trace). SPD in, SPD out.
    """
    cov = symmetrize(np.asarray(covariances, dtype=float))
    d = cov.shape[-1]
    iso = np.trace(cov, axis1=-2, axis2=-1)[..., None, None] / d * np.eye(d)
    return (1.0 - shrinkage) * cov + shrinkage * iso
