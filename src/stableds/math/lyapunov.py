"""Quadratic Lyapunov functions and stability certificates of mixtures of linear systems.

For f(x) = Σ_k γ_k(x)(A_k x + b_k) with γ_k ≥ 0, Σ γ_k = 1, and V(x) = (x − x*)ᵀP(x − x*),
global asymptotic stability at x* follows when (Khansari-Zadeh & Billard 2011; Figueroa &
Billard 2018)

* b_k = −A_k x*  for every k (x* is an equilibrium of every local system), and
* A_kᵀP + P A_k ≺ 0 for every k, with P = Pᵀ ≻ 0,

because then V̇(x) = Σ_k γ_k(x) (x − x*)ᵀ(A_kᵀP + P A_k)(x − x*) < 0 for x ≠ x*. QLF is the
special case P = I.

The same conditions give an exponential *rate*. With P = L Lᵀ and μ_k the largest eigenvalue of
L⁻¹(A_kᵀP + P A_k)L⁻ᵀ (the generalized eigenvalue of the pair (A_kᵀP + P A_k, P)),
eᵀ(A_kᵀP + P A_k)e ≤ μ_k eᵀPe for every e, so V̇ ≤ (max_k μ_k) V whatever the weights γ_k(x):
V decays at least as fast as exp(−λt) with λ = −max_k μ_k. Since λ_min(P)‖e‖² ≤ V, a start e₀
is within ``tol`` of x* after at most t = ln(V(e₀) / (λ_min(P) tol²)) / λ (Khalil
2002, *Nonlinear Systems*, 3rd ed., Thm. 4.10). The bound is tight for one linear system
along its slowest direction.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .spd import symmetrize


@dataclass(frozen=True)
class StabilityCertificate:
    """Evidence that a model is (or is not) globally asymptotically stable at its attractor.

    Attributes
    ----------
    kind : str
        ``"none"`` (no certificate exists, e.g. GMR), ``"qlf"`` (P = I), ``"pqlf"`` or
        ``"diffeo"`` (V(x) = ‖φ(x) − φ(x*)‖² through a diffeomorphism φ, see
        :mod:`stableds.math.diffeo`).
    holds : bool
        True when every condition is met within the tolerances.
    lyapunov : str
        The Lyapunov function, in words.
    P : ndarray (d, d) or None
    min_eig_P : float
        Smallest eigenvalue of P (NaN when there is no P); for a non-quadratic V (``value``
        given), the constant c > 0 with V(x) ≥ c‖x − x*‖² everywhere.
    max_eigs : ndarray (K,)
        Largest eigenvalue of the symmetric part A_kᵀP + P A_k per component.
    margin : float
        Required margin ε: every ``max_eigs`` must be ≤ −ε.
    attractor_residual : float
        max_k ‖b_k + A_k x*‖.
    message : str
        A sentence explaining the outcome.
    details : dict
        Method-specific extra facts (e.g. the latent space of a pose certificate).
    rate : float
        Guaranteed exponential rate λ (1/s) of V: V̇ ≤ −λ V everywhere (NaN when there is no
        certificate; ≤ 0 when the conditions fail).
    attractor : ndarray (d,) or None
        The equilibrium the certificate is about.
    value : callable or None
        V(X) for points (n, d) when V is not the quadratic (x − x*)ᵀP(x − x*) (then ``P`` is
        None); used by :meth:`time_to_reach`.
    """

    kind: str
    holds: bool
    lyapunov: str
    P: np.ndarray | None
    min_eig_P: float
    max_eigs: np.ndarray
    margin: float
    attractor_residual: float
    message: str
    details: dict = field(default_factory=dict)
    rate: float = float("nan")
    attractor: np.ndarray | None = None
    value: Callable[[np.ndarray], np.ndarray] | None = field(default=None, compare=False,
                                                             repr=False)

    def time_to_reach(self, starts: np.ndarray, tol: float) -> np.ndarray:
        """Guaranteed time for trajectories from ``starts`` to come within ``tol`` of x*.

        From V̇ ≤ −λ V and λ_min(P)‖x − x*‖² ≤ V: t ≤ ln(V(x₀) / (λ_min(P) tol²)) / λ,
        and 0 for starts already within the tolerance (for a non-quadratic V, ``value`` gives
        V(x₀) and ``min_eig_P`` the constant c of V ≥ c‖x − x*‖²).

        Parameters
        ----------
        starts : ndarray (n_starts, d) or (d,)
        tol : float
            Tolerance: distance to the attractor, in the data's units (> 0), as
            :func:`stableds.rollout.rollout`'s ``tol``.

        Returns
        -------
        ndarray (n_starts,)
            Upper bounds in seconds; ``inf`` where the certificate gives no rate.

        Raises
        ------
        ValueError
            ``tol`` is not a positive finite number, or ``starts`` has the wrong width.
        """
        tol = float(tol)
        if not (np.isfinite(tol) and tol > 0):
            raise ValueError(f"tol must be a positive finite distance; got {tol!r}.")
        X = np.atleast_2d(np.asarray(starts, dtype=float))
        if self.attractor is None or (self.P is None and self.value is None):
            return np.full(X.shape[0], np.inf)
        d = len(self.attractor)
        if X.shape[1] != d:
            raise ValueError(f"starts must have {d} columns (the model's dimension); got "
                             f"{X.shape[1]}.")
        V0 = (lyapunov_value(X, self.attractor, self.P) if self.value is None
              else np.asarray(self.value(X), dtype=float))
        return time_to_tolerance_bound(V0,
                                       rate=self.rate, min_eig_P=self.min_eig_P,
                                       tol=tol,
                                       distance=np.linalg.norm(X - self.attractor, axis=1))

    def to_dict(self) -> dict:
        """A JSON-ready summary."""
        return {
            "kind": self.kind,
            "holds": bool(self.holds),
            "lyapunov": self.lyapunov,
            "P": None if self.P is None else np.asarray(self.P).tolist(),
            "min_eig_P": float(self.min_eig_P),
            "max_eigs": np.asarray(self.max_eigs).tolist(),
            "margin": float(self.margin),
            "attractor_residual": float(self.attractor_residual),
            "rate": float(self.rate),
            "message": self.message,
        }


def no_certificate(reason: str) -> StabilityCertificate:
    """The certificate of a model that has no stability guarantee."""
    return StabilityCertificate(
        kind="none", holds=False, lyapunov="none", P=None, min_eig_P=float("nan"),
        max_eigs=np.array([]), margin=float("nan"), attractor_residual=float("nan"),
        message=reason, rate=float("nan"),
    )


def exponential_rate(A: np.ndarray, P: np.ndarray | None = None) -> float:
    """Largest λ with V̇ ≤ −λ V for every convex combination of the systems A_k.

    λ = −max_k μ_k, with μ_k the largest generalized eigenvalue of (A_kᵀP + P A_k, P); see the
    module notes for why this holds whatever the state-dependent weights.

    Parameters
    ----------
    A : ndarray (K, d, d)
    P : ndarray (d, d), optional
        Symmetric positive definite Lyapunov matrix; ``None`` means the identity.

    Returns
    -------
    float
        The rate in 1/s (positive when every A_kᵀP + P A_k is negative definite; NaN when P is
        not positive definite).
    """
    A = np.asarray(A, dtype=float)
    d = A.shape[-1]
    P_ = np.eye(d) if P is None else symmetrize(np.asarray(P, dtype=float))
    try:
        L = np.linalg.cholesky(P_)
    except np.linalg.LinAlgError:
        return float("nan")
    Q = symmetrize(np.swapaxes(A, -1, -2) @ P_ + P_ @ A)
    # L⁻¹ Q L⁻ᵀ for every k, by two triangular solves.
    M = np.linalg.solve(L, Q)
    M = np.linalg.solve(L, np.swapaxes(M, -1, -2))
    return float(-np.linalg.eigvalsh(symmetrize(M)).max())


def time_to_tolerance_bound(V0: np.ndarray, *, rate: float, min_eig_P: float, tol: float,
                            distance: np.ndarray | None = None) -> np.ndarray:
    """t ≤ ln(V₀ / (λ_min(P) tol²)) / λ: when V̇ ≤ −λV is certain to bring ‖e‖ ≤ tol.

    Parameters
    ----------
    V0 : ndarray (n,)
        Lyapunov values at the starts.
    rate : float
        λ (1/s); a rate that is not positive gives ``inf``.
    min_eig_P : float
        λ_min(P) > 0.
    tol : float
        The tolerance (distance to x*).
    distance : ndarray (n,), optional
        ‖x₀ − x*‖; starts already within the tolerance get 0.

    Returns
    -------
    ndarray (n,)
    """
    V0 = np.asarray(V0, dtype=float)
    if not (np.isfinite(rate) and rate > 0 and min_eig_P > 0):
        return np.full(V0.shape, np.inf)
    with np.errstate(divide="ignore"):
        t = np.log(V0 / (min_eig_P * tol ** 2)) / rate
    t = np.maximum(t, 0.0)
    if distance is not None:
        t = np.where(np.asarray(distance) <= tol, 0.0, t)
    return t


def certify_linear_mixture(A: np.ndarray, b: np.ndarray, attractor: np.ndarray, *,
                           P: np.ndarray | None = None, margin: float = 0.0,
                           residual_tol: float = 1e-8) -> StabilityCertificate:
    """Check the QLF / P-QLF conditions from the stored parameters alone.

    Parameters
    ----------
    A : ndarray (K, d, d)
    b : ndarray (K, d)
    attractor : ndarray (d,)
    P : ndarray (d, d), optional
        Lyapunov matrix; ``None`` means the identity (QLF).
    margin : float
        ε ≥ 0; the certificate holds when max eig(A_kᵀP + P A_k) ≤ −ε for all k
        (with ε = 0 the inequality must be strict).
    residual_tol : float
        Tolerance on ‖b_k + A_k x*‖ relative to max(1, ‖A_k‖‖x*‖).
    """
    A = np.asarray(A, dtype=float)
    d = A.shape[-1]
    kind = "qlf" if P is None else "pqlf"
    P_ = np.eye(d) if P is None else np.asarray(P, dtype=float)
    sym_ok = np.allclose(P_, P_.T, atol=1e-12 * max(1.0, np.abs(P_).max()))
    min_eig_P = float(np.linalg.eigvalsh(symmetrize(P_)).min())
    Q = symmetrize(np.swapaxes(A, -1, -2) @ P_ + P_ @ A)
    max_eigs = np.linalg.eigvalsh(Q).max(axis=1)
    residuals = np.linalg.norm(np.asarray(b) + A @ np.asarray(attractor), axis=1)
    scale = np.maximum(1.0, np.linalg.norm(A, axis=(1, 2)) * np.linalg.norm(attractor))
    residual = float(np.max(residuals)) if len(residuals) else 0.0
    eig_ok = bool(np.all(max_eigs <= -margin)) and bool(np.all(max_eigs < 0))
    res_ok = bool(np.all(residuals <= residual_tol * scale))
    holds = sym_ok and min_eig_P > 0 and eig_ok and res_ok
    lyap = "V(x) = (x - x*)ᵀ(x - x*)" if P is None else "V(x) = (x - x*)ᵀ P (x - x*)"
    if holds:
        # One precision for both sides: a model at its margin shows two equal numbers.
        msg = (f"{lyap} decreases along every trajectory: max eig(AᵀP+PA) = "
               f"{max_eigs.max():.6g} ≤ -ε = {-margin:.6g}.")
    else:
        why = []
        if not (sym_ok and min_eig_P > 0):
            why.append(f"P is not symmetric positive definite (min eig {min_eig_P:.3g})")
        if not eig_ok:
            bad = np.flatnonzero(~((max_eigs <= -margin) & (max_eigs < 0))).tolist()
            why.append(f"components {bad} violate AᵀP+PA ≺ -{margin:g}I "
                       f"(max eig {max_eigs.max():.3g})")
        if not res_ok:
            why.append(f"b_k + A_k x* is not zero (residual {residual:.3g})")
        msg = "Certificate fails: " + "; ".join(why) + "."
    rate = exponential_rate(A, P_) if sym_ok and min_eig_P > 0 else float("nan")
    if holds:
        msg = msg[:-1] + f"; V decays at rate ≥ {rate:.4g} 1/s."
    return StabilityCertificate(kind=kind, holds=holds, lyapunov=lyap, P=P_, min_eig_P=min_eig_P,
                                max_eigs=max_eigs, margin=float(margin),
                                attractor_residual=residual, message=msg, rate=rate,
                                attractor=np.asarray(attractor, dtype=float).copy())


def lyapunov_value(X: np.ndarray, attractor: np.ndarray, P: np.ndarray | None = None
                   ) -> np.ndarray:
    """V(x) = (x − x*)ᵀP(x − x*) for points (N, d)."""
    e = np.asarray(X, dtype=float) - attractor
    P_ = np.eye(e.shape[1]) if P is None else P
    return np.einsum("ni,ij,nj->n", e, P_, e)


def lyapunov_derivative(X: np.ndarray, X_dot: np.ndarray, attractor: np.ndarray,
                        P: np.ndarray | None = None) -> np.ndarray:
    """V̇(x) = 2 (x − x*)ᵀ P ẋ for points (N, d) and velocities (N, d)."""
    e = np.asarray(X, dtype=float) - attractor
    P_ = np.eye(e.shape[1]) if P is None else P
    return 2.0 * np.einsum("ni,ij,nj->n", e, P_, np.asarray(X_dot, dtype=float))
