"""Directionality-aware mixture model (DAMM) with a parallel sub-cluster sampler.

Model (after Sun, Gao, Li & Figueroa, RA-L 2024). Component k has a position Gaussian
N(x | μ_k, Σ_k) with a Normal-inverse-Wishart prior, a mean direction m_k on the unit sphere and
a directional variance σ_k² with an inverse-gamma prior IG(a0, b0). The unit velocity
u = ẋ/‖ẋ‖ of a moving point is mapped to the tangent space at m_k by the Riemannian log map,
Log_{m_k}(u) = θ (u − cos θ m_k)/‖u − cos θ m_k‖ with θ = arccos(m_kᵀu), and modelled there as
N(0, σ_k² I_{d−1}), so that only ‖Log_{m_k}(u)‖² = θ² enters:

    log p(x, u | k) = log N(x | μ_k, Σ_k) − (d−1)/2 log(2π σ_k²) − θ²/(2σ_k²).

Points whose velocity is zero carry no direction and contribute their position term only.
A Dirichlet process (concentration α) is the prior on the mixing weights.

Inference follows the parallel restricted sampler with sub-clusters of Chang & Fisher (2013):
given the component parameters, all labels are drawn at once (vectorized over points); every
component keeps two sub-clusters whose labels are drawn the same way; a component is split
into its sub-clusters, or two components merged, by a Metropolis-Hastings test
(:func:`subcluster_log_ratio`) on the ratio of collapsed partition posteriors
α^K Π_k Γ(n_k) f(data_k), where f is the NIW marginal of the positions times the
inverse-gamma marginal of the tangent vectors (the mean direction of a group is its normalized
resultant, a plug-in estimate rather than a sampled parameter).

The exact ratio in the augmented space. Chang & Fisher (2013) keep the sub-cluster labels
z̄ as auxiliary variables whose conditional is the posterior of a two-component model of the
component's own data, p(z̄_k | x_k) = DM(z̄_k; α/2, α/2) f(x_kl) f(x_kr) / Z_k (DM: the
Dirichlet-multinomial of the sub-cluster weights, Z_k its sum over all 2^{n_k} sub-labellings).
Splitting k along z̄_k, with the children's new sub-labels drawn from their own conditional,
and its reverse, the merge that makes the two children the sub-clusters of the merged
component, then have

    log H_split = log α + Σ_c [log Γ(n_c) + log f(x_c)] − log Γ(n_k) − log f(x_k)
                  − log p({z̄_k} | x_k),
    log H_merge = −(log H_split of the merged component along z̄ = the two old components),

where {z̄_k} is the unordered sub-partition (p of both labellings: the merge's orientation of
the two old components is arbitrary), so the pair is symmetric. Chang & Fisher's published
split ratio is the first line without the last term (exact when the sub-cluster posterior is
a point mass on the current z̄_k); the merge test of DPMMSubClusters.jl (Dinari et al.'s
implementation) puts log DM(z̄) in its place, which is not the reverse of its split test.
Here the term is computed exactly, by enumeration, for components of at most
:data:`EXACT_SUBLABEL_POINTS` points (whose children's sub-labels are then also drawn
exactly), and taken as 0 (Chang & Fisher's approximation, Z_k being a sum over 2^{n_k}
terms) above. The term is ≥ 0, so the approximation errs towards fewer components. Not in
the ratio: the selection of the moves (every component is proposed for a split at once,
merges pair nearest neighbours) and the sweeps, which sample the untempered model while
split / merge test the tempered one; the chain as a whole is therefore a search, and the
returned partition is the best one visited.

To keep the number of components from growing with the sheer number of samples along smooth
trajectories, the split / merge tests (and the partition score used to pick the returned sample)
weigh every point by τ = min(1, n_eff / N), i.e. they score the partition as if only
``effective_points`` samples had been seen (in the spirit of the coarsened posterior of Miller &
Dunson 2019); labels and parameters are sampled with the full likelihood. The returned
partition is the visited one of highest score; tiny components are then dissolved
(``min_weight``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from scipy.special import gammaln, logsumexp

from .._validation import check_positive_float, check_positive_int
from ..math.gaussian import gaussian_log_pdf
from ..math.spd import shrink_to_isotropic
from ._bnp import BayesianMixture
from ._niw import (
    NIWPrior,
    ig_log_marginal,
    niw_log_marginal,
    niw_posterior_covariance,
    sample_niw,
    sufficient_statistics,
)
from .consistency import unit_directions

__all__ = ["DAMM", "mean_directions", "geodesic_sq", "merge_straight", "subcluster_log_ratio",
           "EXACT_SUBLABEL_POINTS"]

#: Components up to this size get the exact sub-label term of the split / merge ratio.
EXACT_SUBLABEL_POINTS = 12


def _normalize_rows(R: np.ndarray) -> np.ndarray:
    """Rows of R scaled to unit length; (near-)zero rows become the first basis vector."""
    norm = np.linalg.norm(R, axis=1)
    M = np.zeros_like(R)
    M[:, 0] = 1.0
    ok = norm > 1e-12
    M[ok] = R[ok] / norm[ok, None]
    return M


def mean_directions(U: np.ndarray, weights: np.ndarray, labels: np.ndarray, n_groups: int
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Normalized resultant direction per group (G, d) and the resultant lengths (G,).

    ``weights`` is 1 for moving points and 0 for points without a direction. A group with no
    moving point gets the first basis vector.
    """
    d = U.shape[1]
    R = np.stack([np.bincount(labels, weights=weights * U[:, j], minlength=n_groups)
                  for j in range(d)], axis=1)
    return _normalize_rows(R), np.linalg.norm(R, axis=1)


def geodesic_sq(U: np.ndarray, M: np.ndarray) -> np.ndarray:
    """Squared geodesic angle θ² = ‖Log_m(u)‖² between unit rows of U (N, d) and M (G, d)."""
    return np.arccos(np.clip(U @ M.T, -1.0, 1.0)) ** 2


def subcluster_log_ratio(log_alpha: float, tau: float, n: np.ndarray, L: np.ndarray,
                         n_sub: np.ndarray, L_sub: np.ndarray,
                         sub_log_prob: np.ndarray | float = 0.0) -> np.ndarray:
    """log Metropolis–Hastings ratio of splitting components into their two sub-clusters.

    Chang & Fisher (2013), "Parallel sampling of DP mixture models using sub-cluster splits",
    in the augmented space of the sub-cluster labels (see the module doc)::

        log α + Σ_c [log Γ(τ n_c) + L_c] − log Γ(τ n) − L − log p(z̄ | x)

    The reverse merge of the two sub-clusters has ratio −(this value). With τ < 1 the counts
    are tempered like the marginals.

    Parameters
    ----------
    log_alpha, tau : float
        log DP concentration and the tempering weight.
    n, L : ndarray (G,)
        Size and (tempered) log marginal of each component.
    n_sub, L_sub : ndarray (G, 2)
        The same for its two sub-clusters (both non-empty).
    sub_log_prob : ndarray (G,) or float
        log p(z̄ | x) of the sub-labels under their own conditional (≤ 0); 0 is Chang &
        Fisher's approximation.

    Returns
    -------
    ndarray (G,)
    """
    n_sub = np.asarray(n_sub, dtype=float)
    return (log_alpha + np.sum(gammaln(tau * n_sub) + L_sub, axis=-1)
            - gammaln(tau * np.asarray(n, dtype=float)) - L - sub_log_prob)


def merge_straight(X: np.ndarray, U: np.ndarray, w: np.ndarray, labels: np.ndarray,
                   prior: NIWPrior, *, max_angle: float, tolerance: float) -> np.ndarray:
    """Greedily merge adjacent components that continue each other in direction.

    A pair (k, j) qualifies when the angle between their mean directions is ≤ ``max_angle``
    (radians), their means are within 4 Mahalanobis units of (Σ_k + Σ_j)/2 (adjacent pieces
    of a uniform segment are √12 apart), and the mean
    log-likelihood of their points under the merged Gaussian (NIW posterior mean) is at most
    ``tolerance`` nats below that under their own. The qualifying pair of closest means is
    merged, and the search repeats until no pair qualifies.

    Parameters
    ----------
    X : ndarray (N, d)
    U, w : ndarray (N, d), (N,)
        Unit velocities and 1 / 0 weights (moving / not).
    labels : ndarray (N,)
    prior : NIWPrior
    max_angle, tolerance : float

    Returns
    -------
    ndarray (N,)
        Labels 0..K'−1.
    """
    _, z = np.unique(labels, return_inverse=True)
    while True:
        K = int(z.max()) + 1
        if K < 2:
            return z
        cnt, s1, s2 = sufficient_statistics(X, z, K)
        mu, cov = niw_posterior_covariance(cnt, s1, s2, prior)
        M, _ = mean_directions(U, w, z, K)
        own = gaussian_log_pdf(X, mu, cov)[np.arange(len(z)), z]
        best = None
        for k in range(K):
            for j in range(k + 1, K):
                if np.arccos(np.clip(M[k] @ M[j], -1.0, 1.0)) > max_angle:
                    continue
                diff = mu[k] - mu[j]
                maha = float(diff @ np.linalg.solve(0.5 * (cov[k] + cov[j]), diff))
                if maha > 16.0 or (best is not None and maha >= best[0]):
                    continue
                both = (z == k) | (z == j)
                m_mu, m_cov = niw_posterior_covariance(cnt[[k]] + cnt[[j]], s1[[k]] + s1[[j]],
                                                       s2[[k]] + s2[[j]], prior)
                loss = float(np.mean(own[both] - gaussian_log_pdf(X[both], m_mu, m_cov)[:, 0]))
                if loss <= tolerance:
                    best = (maha, k, j)
        if best is None:
            return z
        z = np.where(z == best[2], best[1], z)
        _, z = np.unique(z, return_inverse=True)


class DAMM(BayesianMixture):
    """Directionality-aware Dirichlet-process mixture fitted by parallel sub-cluster sampling.

    Parameters
    ----------
    alpha : float
        DP concentration.
    n_iter : int
        Sampler iterations.
    effective_points : int or None
        Temper the likelihood to this many points (see module doc); None uses every point at
        full weight.
    kappa0, nu0, psi_fraction : float
        NIW prior on positions: μ0 = data mean, κ0, ν0 (default d + 2), prior mean covariance
        ``psi_fraction²`` × the data covariance.
    direction_std : float
        Prior mean of σ_k (radians); with ``direction_strength`` pseudo-observations.
    direction_strength : float
        Shape a0 of the inverse-gamma prior on σ_k² (b0 = a0 · direction_std²).
    n_init_components : int
        Components of the initial labelling (nearest of that many random seed points in the
        joint scaled-position / direction space); splits and merges then adapt K.
    split_burn_in : int
        Iterations a component's sub-clusters run before it may be split or merged.
    min_weight : float
        After sampling, components with fewer than max(d + 1, ``min_weight`` · N) points are
        dissolved and their points moved to the kept component of highest joint (position and
        direction) likelihood.
    merge_angle : float or None
        After sampling, merge pairs of adjacent components (means within 4 Mahalanobis units
        of their average covariance) whose mean directions are within this angle (degrees)
        and whose merged position Gaussian loses at most ``merge_tolerance`` nats per point
        of log-likelihood, closest pair first (:func:`merge_straight`); None: no merge step.
    merge_tolerance : float
        Per-point log-likelihood loss allowed by the merge step.
    covariance_shrinkage : float
        Fraction s ∈ [0, 1] by which the returned position covariances are shrunk towards the
        sphere of the same trace, (1 − s) Σ_k + s (tr Σ_k / d) I
        (:func:`stableds.math.spd.shrink_to_isotropic`); 0 keeps the posterior covariances.
        The sampler's labels are unchanged: the shrinkage shapes only the position-only
        responsibilities γ_k(x) that schedule an LPV-DS. DAMM's labels come from positions
        *and* directions, so a component can be long and thin along a stroke; its tails then
        fall off so fast across the stroke that a point beside the demonstrations (a new
        demonstration, a perturbed start) is owned by whichever component is roundest there,
        often a small one whose A_k only a few points determine (see the DAMM section of
        ``benchmarks/README.md``). A small component is wide because its NIW posterior
        covariance leans on the prior. The default 0.5 keeps the training-demo accuracy. One
        version of Sun et al.'s own ``damm`` applies a similar fixed shrink (0.7, with a 1.5×
        inflation) to its output covariances.
    reg_covar : float
        Added to each covariance diagonal, relative to the mean data variance.
    random_state : None, int or numpy Generator
    callback : callable, optional
        ``callback(iteration, n_iter, n_components)`` after every iteration.

    Attributes
    ----------
    weights_, means_, covariances_ : ndarray (K,), (K, d), (K, d, d)
        Position mixture (posterior means; posterior covariances, regularized and shrunk by
        ``covariance_shrinkage``; SPD).
    directions_ : ndarray (K, d)
        Mean unit direction of each component.
    direction_variances_ : ndarray (K,)
        Posterior mean of σ_k².
    labels_ : ndarray (N,)
    n_components_, n_iter_ : int
    direction_spread_ : float
    log_posterior_ : float
        Collapsed log posterior (up to a constant) of the returned partition.
    """

    def __init__(self, *, alpha: float = 1.0, n_iter: int = 40,
                 effective_points: int | None = 5000, kappa0: float = 0.01,
                 nu0: float | None = None, psi_fraction: float = 1.0,
                 direction_std: float = 0.2, direction_strength: float = 2.0,
                 n_init_components: int = 8, split_burn_in: int = 3, min_weight: float = 0.01,
                 merge_angle: float | None = None, merge_tolerance: float = 1.0,
                 covariance_shrinkage: float = 0.5, reg_covar: float = 1e-6,
                 random_state: Any = 0,
                 callback: Callable[[int, int, int], Any] | None = None) -> None:
        super().__init__(alpha=alpha, kappa0=kappa0, nu0=nu0, psi_fraction=psi_fraction,
                         min_weight=min_weight, reg_covar=reg_covar, random_state=random_state,
                         callback=callback)
        self.n_iter = n_iter
        self.effective_points = effective_points
        self.direction_std = direction_std
        self.direction_strength = direction_strength
        self.n_init_components = n_init_components
        self.split_burn_in = split_burn_in
        self.merge_angle = merge_angle
        self.merge_tolerance = merge_tolerance
        self.covariance_shrinkage = covariance_shrinkage

    def fit(self, X: Any, X_dot: Any) -> DAMM:
        """Cluster positions ``X`` (N, d) jointly with the directions of ``X_dot`` (N, d).

        Raises
        ------
        DataError
            NaN / infinite values, mismatched shapes, fewer than d + 1 points, or no point with
            a nonzero velocity.
        ValueError
            A setting out of range (named in the message).
        """
        c = self._check(X, X_dot)
        X, V, rng = c.X, c.V, c.rng
        n_iter = check_positive_int(self.n_iter, "n_iter")
        burn = check_positive_int(self.split_burn_in, "split_burn_in", minimum=0)
        tau = 1.0
        if self.effective_points is not None:
            tau = min(1.0, check_positive_int(self.effective_points, "effective_points") / len(X))
        s0 = check_positive_float(self.direction_std, "direction_std")
        a0 = check_positive_float(self.direction_strength, "direction_strength")
        k0 = check_positive_int(self.n_init_components, "n_init_components")
        shrink = check_positive_float(self.covariance_shrinkage, "covariance_shrinkage",
                                      allow_zero=True)
        if shrink > 1.0:
            raise ValueError(f"covariance_shrinkage must be in [0, 1]; got {shrink!r}. Use 0 "
                             "to keep the posterior covariances, 1 for spheres.")
        sampler = _Sampler(X, V, alpha=c.alpha, tau=tau, a0=a0, b0=a0 * s0 ** 2,
                           prior=self._niw_prior(X), min_weight=c.min_weight)
        z, log_post = sampler.run(k0, n_iter, burn, rng, self.callback)
        z = sampler._dissolve_small(z)
        if self.merge_angle is not None:
            angle = check_positive_float(self.merge_angle, "merge_angle")
            tol = check_positive_float(self.merge_tolerance, "merge_tolerance", allow_zero=True)
            z = merge_straight(X, sampler.U, sampler.w, z, sampler.prior,
                               max_angle=np.deg2rad(angle), tolerance=tol)
        K = int(z.max()) + 1
        cnt, s1, s2 = sampler._stats(z, K)
        means, covs = niw_posterior_covariance(cnt, s1, s2, sampler.prior)
        M, _, m, ssq = sampler._dir_stats(z, K)
        raw = np.bincount(z, minlength=K).astype(float)
        covs = shrink_to_isotropic(self._regularized(X, covs), shrink)
        self._set_mixture(V, raw / raw.sum(), means, covs, z,
                          n_iter=n_iter, log_posterior=log_post)
        self.directions_ = M
        self.direction_variances_ = sampler.posterior_sigma2(m, ssq)
        return self


class _Sampler:
    """Working state of one DAMM fit: the data's derived arrays, the priors and the tempering.

    Lives inside :meth:`DAMM.fit` only; the estimator keeps nothing but the learned state.
    """

    def __init__(self, X: np.ndarray, V: np.ndarray, *, alpha: float, tau: float, a0: float,
                 b0: float, prior: NIWPrior, min_weight: float) -> None:
        n, d = X.shape
        self.alpha, self.tau, self.a0, self.b0 = alpha, tau, a0, b0
        self.prior, self.min_weight = prior, min_weight
        U, moving = unit_directions(V)
        self.X, self.U = X, U
        self.w = moving.astype(float)
        self.wU = self.w[:, None] * U
        self.outer = (X[:, :, None] * X[:, None, :]).reshape(n, d * d)
        self.feats = np.hstack([(X - X.mean(0)) / (np.sqrt(np.mean(np.var(X, 0))) or 1.0), U])

    def run(self, k0: int, n_iter: int, burn: int, rng: np.random.Generator,
            callback: Callable[[int, int, int], Any] | None) -> tuple[np.ndarray, float]:
        """Labels (N,) of the visited partition of highest score, and that score."""
        n = len(self.X)
        z = self._init_labels(k0, rng)
        sub = np.zeros(n, dtype=int)
        for k in range(int(z.max()) + 1):
            sub = np.where(z == k, self._init_sub(z == k, rng), sub)
        age = np.zeros(int(z.max()) + 1, dtype=int)
        best = (-np.inf, z)
        for it in range(1, n_iter + 1):
            st = self._groups(z, sub)
            if it > burn:
                z, sub, age, changed = self._split(z, sub, age, st, burn, rng)
                if changed:
                    st = self._groups(z, sub)
                z, sub, age, changed = self._merge(z, sub, age, st, burn, rng)
                if changed:
                    st = self._groups(z, sub)
            lp = self._log_posterior(st)
            if lp > best[0]:
                best = (lp, z.copy())
            z, sub, age = self._sweep(z, sub, age, st, rng)
            if callback is not None:
                callback(it, n_iter, int(z.max()) + 1)
        lp = self._log_posterior(self._groups(z, sub))
        if lp > best[0]:
            best = (lp, z)
        return best[1], best[0]

    def posterior_sigma2(self, m: np.ndarray, ssq: np.ndarray) -> np.ndarray:
        """Posterior mean of σ² under IG(a0 + m/2, b0 + Σθ²/2)."""
        return (self.b0 + 0.5 * ssq) / (self.a0 + 0.5 * m - 1.0)

    def _init_labels(self, k0: int, rng: np.random.Generator) -> np.ndarray:
        """Nearest of ``k0`` random seed points in the joint (scaled position, direction) space."""
        n = len(self.feats)
        seeds = self.feats[rng.choice(n, min(k0, n), replace=False)]
        d2 = (np.sum(self.feats ** 2, axis=1)[:, None] - 2.0 * self.feats @ seeds.T
              + np.sum(seeds ** 2, axis=1)[None, :])
        _, z = np.unique(np.argmin(d2, axis=1), return_inverse=True)
        return z

    def _init_sub(self, members: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Sub-cluster labels 0/1 of ``members`` by a random hyper-plane through their median."""
        out = np.zeros(len(members), dtype=int)
        f = self.feats[members] @ rng.standard_normal(self.feats.shape[1])
        out[members] = (f > np.median(f)).astype(int)
        return out

    def _stats(self, labels: np.ndarray, G: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return sufficient_statistics(self.X, labels, G, outer=self.outer)

    def _log_marginal(self, cnt: np.ndarray, s1: np.ndarray, s2: np.ndarray, m: np.ndarray,
                      ssq: np.ndarray) -> np.ndarray:
        """Tempered log f(data_g): NIW of positions × IG of tangent vectors, statistics × τ."""
        t = self.tau
        return (niw_log_marginal(t * cnt, t * s1, t * s2, self.prior)
                + ig_log_marginal(t * m, t * ssq, self.a0, self.b0))

    def _dir_stats(self, labels: np.ndarray, G: int
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Mean directions (G, d), resultants (G, d), m = n_moving (d − 1) and Σθ² per group."""
        d = self.U.shape[1]
        R = np.stack([np.bincount(labels, weights=self.wU[:, j], minlength=G)
                      for j in range(d)], axis=1)
        M = _normalize_rows(R)
        th2 = np.arccos(np.clip(np.sum(self.U * M[labels], axis=1), -1.0, 1.0)) ** 2
        m = (d - 1) * np.bincount(labels, weights=self.w, minlength=G)
        ssq = np.bincount(labels, weights=self.w * th2, minlength=G)
        return M, R, m, ssq

    def _masked_log_marginal(self, idx: np.ndarray, B: np.ndarray) -> np.ndarray:
        """Tempered log f of the groups B (G, n) ⊂ the points ``idx`` (n,), 0/1 memberships."""
        d = self.X.shape[1]
        B = B.astype(float)
        R = B @ self.wU[idx]
        M = _normalize_rows(R)
        th2 = np.arccos(np.clip(M @ self.U[idx].T, -1.0, 1.0)) ** 2
        return self._log_marginal(B.sum(axis=1), B @ self.X[idx],
                                  (B @ self.outer[idx]).reshape(len(B), d, d),
                                  (d - 1) * (B @ self.w[idx]),
                                  np.sum(B * self.w[idx] * th2, axis=1))

    def _sub_label_scores(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Every sub-labelling (2^n, n) of the points ``idx`` and its unnormalized log
        p(z̄ | x) = log DM(z̄; α/2, α/2) + log f(x_l) + log f(x_r) (tempered counts)."""
        n, t, a = len(idx), self.tau, self.alpha
        B = (np.arange(2 ** n)[:, None] >> np.arange(n)[None, :]) & 1
        n1 = t * B.sum(axis=1)
        dm = (gammaln(a) - 2.0 * gammaln(0.5 * a) + gammaln(t * n - n1 + 0.5 * a)
              + gammaln(n1 + 0.5 * a) - gammaln(t * n + a))
        return B, dm + self._masked_log_marginal(idx, 1 - B) + self._masked_log_marginal(idx, B)

    def _sub_label_log_prob(self, idx: np.ndarray, side: np.ndarray) -> float:
        """Exact log p({z̄ = ``side``} | x_idx) of the unordered sub-partition (both labellings
        ``side`` and 1 − ``side``: the split ignores which side is which) for at most
        :data:`EXACT_SUBLABEL_POINTS` points, else 0 (Chang & Fisher's approximation)."""
        if len(idx) > EXACT_SUBLABEL_POINTS:
            return 0.0
        _, score = self._sub_label_scores(idx)
        code = int(np.sum(np.asarray(side, dtype=int) << np.arange(len(idx))))
        return float(np.logaddexp(score[code], score[2 ** len(idx) - 1 - code])
                     - logsumexp(score))

    def _draw_sub_labels(self, idx: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Sub-labels (n,) of the points ``idx`` drawn from their exact conditional."""
        B, score = self._sub_label_scores(idx)
        return B[np.argmax(score + rng.gumbel(size=len(score)))]

    def _groups(self, z: np.ndarray, sub: np.ndarray) -> dict:
        """Cached statistics and log marginals of the components and of their sub-clusters."""
        K = int(z.max()) + 1
        out = {}
        for key, lab, G in (("", z, K), ("s", 2 * z + sub, 2 * K)):
            cnt, s1, s2 = self._stats(lab, G)
            M, R, m, ssq = self._dir_stats(lab, G)
            L = self._log_marginal(cnt, s1, s2, m, ssq)
            out.update({key + "cnt": cnt, key + "s1": s1, key + "s2": s2, key + "M": M,
                        key + "R": R, key + "m": m, key + "ssq": ssq, key + "L": L})
        return out

    def _sample_sigma2(self, m: np.ndarray, ssq: np.ndarray, rng: np.random.Generator
                       ) -> np.ndarray:
        """σ² ~ IG(a0 + m/2, b0 + Σθ²/2)."""
        return (self.b0 + 0.5 * ssq) / rng.gamma(self.a0 + 0.5 * m)

    def _dir_loglik(self, th2: np.ndarray, sig2: np.ndarray) -> np.ndarray:
        d = self.X.shape[1]
        return self.w[:, None] * (-0.5 * (d - 1) * np.log(2 * np.pi * sig2)
                                   - 0.5 * th2 / sig2)

    def _sweep(self, z: np.ndarray, sub: np.ndarray, age: np.ndarray, st: dict,
               rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Restricted Gibbs step: parameters | labels, then all labels and sub-labels at once."""
        K = len(st["cnt"])
        a = self.alpha
        logpi = np.log(rng.dirichlet(st["cnt"] + 1e-3))
        mu, cov = sample_niw(st["cnt"], st["s1"], st["s2"], self.prior, rng)
        sig2 = self._sample_sigma2(st["m"], st["ssq"], rng)
        smu, scov = sample_niw(st["scnt"], st["ss1"], st["ss2"], self.prior, rng)
        ssig2 = self._sample_sigma2(st["sm"], st["sssq"], rng)
        g = rng.gamma(st["scnt"].reshape(K, 2) + 0.5 * a)
        slogpi = np.log(g / g.sum(axis=1, keepdims=True)).ravel()

        logp = (gaussian_log_pdf(self.X, mu, cov)
                + self._dir_loglik(geodesic_sq(self.U, st["M"]), sig2[None, :]))
        z = np.argmax(logp + logpi[None, :] + rng.gumbel(size=logp.shape), axis=1)
        # Sub-cluster labels given the new labels: only the two sub-clusters of z_i compete.
        sll = np.empty((len(z), 2))
        L = np.linalg.cholesky(scov)
        logdet = np.sum(np.log(np.diagonal(L, axis1=1, axis2=2)), axis=1)
        d = self.X.shape[1]
        for s in range(2):
            c = 2 * z + s
            y = _batched_lower_solve(L[c], self.X - smu[c])
            cosang = np.clip(np.sum(self.U * st["sM"][c], axis=1), -1.0, 1.0)
            dir_ll = self._dir_loglik(np.arccos(cosang)[:, None] ** 2, ssig2[c][:, None])[:, 0]
            sll[:, s] = (-0.5 * (d * np.log(2 * np.pi) + np.sum(y * y, axis=1))
                         - logdet[c] + dir_ll + slogpi[c])
        sub = np.argmax(sll + rng.gumbel(size=sll.shape), axis=1)
        return self._compact(z, sub, age, rng)

    def _compact(self, z: np.ndarray, sub: np.ndarray, age: np.ndarray,
                 rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Drop empty components and re-seed sub-clusters that collapsed to one side."""
        used, z = np.unique(z, return_inverse=True)
        age = age[used] + 1
        K = len(used)
        counts = np.bincount(2 * z + sub, minlength=2 * K).reshape(K, 2)
        for k in np.flatnonzero(counts.min(axis=1) == 0):
            members = z == k
            if members.sum() >= 2:
                sub = np.where(members, self._init_sub(members, rng), sub)
                age[k] = 0
        return z, sub, age

    # ------------------------------------------------------------ split / merge
    def _split(self, z: np.ndarray, sub: np.ndarray, age: np.ndarray, st: dict, burn: int,
               rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
        """Split each component into its two sub-clusters with MH probability min(1, H)."""
        K = len(st["cnt"])
        t = self.tau
        scnt, sL = st["scnt"].reshape(K, 2), st["sL"].reshape(K, 2)
        ok = (scnt.min(axis=1) > 0) & (age >= burn)
        sub_lp = np.zeros(K)
        for k in np.flatnonzero(ok & (st["cnt"] <= EXACT_SUBLABEL_POINTS)):
            idx = np.flatnonzero(z == k)
            sub_lp[k] = self._sub_label_log_prob(idx, sub[idx])
        log_h = subcluster_log_ratio(np.log(self.alpha), t, st["cnt"], st["L"],
                                     np.where(ok[:, None], scnt, 1.0), sL, sub_lp)
        accept = ok & (np.log(rng.random(K)) < log_h)
        if not accept.any():
            return z, sub, age, False
        z = z.copy()
        new_age = list(age)
        for k in np.flatnonzero(accept):
            moved = (z == k) & (sub == 1)
            z[moved] = len(new_age)
            new_age[k] = 0
            new_age.append(0)
        age = np.asarray(new_age)
        for k in np.r_[np.flatnonzero(accept), np.arange(K, len(age))]:
            members = z == k
            if members.sum() <= EXACT_SUBLABEL_POINTS:  # the ratio's exact reverse move
                idx = np.flatnonzero(members)
                sub[idx] = self._draw_sub_labels(idx, rng)
            else:
                sub = np.where(members, self._init_sub(members, rng), sub)
        return z, sub, age, True

    def _merge(self, z: np.ndarray, sub: np.ndarray, age: np.ndarray, st: dict, burn: int,
               rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
        """Propose merging each component with its nearest neighbour (by mean position)."""
        K = len(st["cnt"])
        if K < 2:
            return z, sub, age, False
        cnt = st["cnt"]
        mu = st["s1"] / np.maximum(cnt, 1e-300)[:, None]
        dist = np.sum((mu[:, None] - mu[None]) ** 2, axis=2)
        np.fill_diagonal(dist, np.inf)
        taken = np.zeros(K, dtype=bool)
        z, changed = z.copy(), False
        for k in rng.permutation(K):
            if taken[k]:
                continue
            j = int(np.argmin(np.where(taken, np.inf, dist[k])))
            if not np.isfinite(dist[k, j]) or min(age[k], age[j]) < burn:
                continue
            log_u = np.log(rng.random())
            # Screen with Σθ²_merged ≈≥ Σθ²_k + Σθ²_j (each group's resultant direction nearly
            # minimizes its own Σθ²), which bounds the merged marginal from above (and the
            # sub-label term log p ≤ 0 only lowers the ratio).
            if self._merge_log_ratio(st, k, j, self._merged_log_marginal(z, st, k, j, bound=True)
                                     ) < log_u:
                continue
            sub_lp = 0.0
            if cnt[k] + cnt[j] <= EXACT_SUBLABEL_POINTS:
                idx = np.flatnonzero((z == k) | (z == j))
                sub_lp = self._sub_label_log_prob(idx, z[idx] == j)
            if log_u < self._merge_log_ratio(st, k, j, self._merged_log_marginal(z, st, k, j),
                                             sub_lp):
                # The two old components become the sub-clusters of the merged one.
                sub = np.where(z == k, 0, np.where(z == j, 1, sub))
                z = np.where(z == j, k, z)
                taken[k] = taken[j] = True
                age[k] = 0
                changed = True
        if not changed:
            return z, sub, age, False
        used, z = np.unique(z, return_inverse=True)
        return z, sub, age[used], True

    def _merge_log_ratio(self, st: dict, k: int, j: int, merged_L: float,
                         sub_lp: float = 0.0) -> float:
        """log MH ratio of merging k and j: −(that of splitting k ∪ j back into k and j)."""
        cnt, L = st["cnt"], st["L"]
        return -float(subcluster_log_ratio(
            np.log(self.alpha), self.tau, cnt[k] + cnt[j], merged_L,
            np.array([cnt[k], cnt[j]]), np.array([L[k], L[j]]), sub_lp))

    def _merged_log_marginal(self, z: np.ndarray, st: dict, k: int, j: int, *,
                             bound: bool = False) -> float:
        """Tempered log f of components k ∪ j (``bound``: with Σθ²_k + Σθ²_j, no point pass)."""
        if bound:
            ssq = st["ssq"][k] + st["ssq"][j]
        else:
            mean_dir = _normalize_rows((st["R"][k] + st["R"][j])[None])[0]
            idx = np.flatnonzero((z == k) | (z == j))
            th2 = np.arccos(np.clip(self.U[idx] @ mean_dir, -1.0, 1.0)) ** 2
            ssq = np.sum(self.w[idx] * th2)
        return float(self._log_marginal(
            np.array([st["cnt"][k] + st["cnt"][j]]), (st["s1"][k] + st["s1"][j])[None],
            (st["s2"][k] + st["s2"][j])[None], np.array([st["m"][k] + st["m"][j]]),
            np.array([ssq]))[0])

    def _log_posterior(self, st: dict) -> float:
        """log α^K Π Γ(n_k) f(data_k) of the partition (tempered counts)."""
        cnt = self.tau * st["cnt"]
        return float(np.sum(np.log(self.alpha) + gammaln(np.maximum(cnt, 1e-300)) + st["L"]))

    # ------------------------------------------------------------------ output
    def _dissolve_small(self, z: np.ndarray) -> np.ndarray:
        """Relabel points of components below ``min_weight`` to their most likely kept one."""
        _, z = np.unique(z, return_inverse=True)
        K = int(z.max()) + 1
        raw = np.bincount(z, minlength=K)
        min_size = max(self.X.shape[1] + 1, int(np.ceil(self.min_weight * len(z))))
        keep = np.flatnonzero(raw >= min_size)
        if len(keep) == K or len(keep) == 0:
            return z
        cnt, s1, s2 = self._stats(z, K)
        means, covs = niw_posterior_covariance(cnt, s1, s2, self.prior)
        M, _, m, ssq = self._dir_stats(z, K)
        sig2 = self.posterior_sigma2(m, ssq)
        pts = np.flatnonzero(~np.isin(z, keep))
        ll = gaussian_log_pdf(self.X[pts], means[keep], covs[keep]) + (
            self._dir_loglik(geodesic_sq(self.U, M[keep]), sig2[keep][None, :])[pts])
        z = z.copy()
        z[pts] = keep[np.argmax(ll, axis=1)]
        _, z = np.unique(z, return_inverse=True)
        return z


def _batched_lower_solve(L: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve L_i y_i = b_i for lower-triangular L (N, d, d) by forward substitution."""
    y = np.empty_like(b)
    for r in range(b.shape[1]):
        y[:, r] = (b[:, r] - np.sum(L[:, r, :r] * y[:, :r], axis=1)) / L[:, r, r]
    return y

