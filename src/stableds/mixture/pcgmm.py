"""Physically-consistent Bayesian non-parametric GMM (Figueroa & Billard, CoRL 2018).

Figueroa & Billard (2018), "A Physically-Consistent Bayesian Non-Parametric Mixture Model for
Dynamical System Learning". Each point ("customer") i links to a point c_i with the
distance-dependent CRP prior of Blei & Frazier (2011)::

    p(c_i = j) ∝ Δ_ij  (j ≠ i),      p(c_i = i) ∝ α + Δ_ii,
    Δ_ij = (1 + cos∠(ẋ_i, ẋ_j)) · exp(−l ‖x_i − x_j‖)          (directionality × locality)

(the self weight α + Δ_ii is the authors' S + αI). The connected components of the link graph
are the tables (mixture components); the positions of each table are Gaussian with a
Normal-inverse-Wishart prior, integrated out. A collapsed Gibbs sweep resamples every link
given the others: removing c_i may split i's table in two, and relinking i to a point j of
another table merges them, so

    p(c_i = j | rest) ∝ Δ_ij · exp(L(A ∪ B) − L(A) − L(B))  if j's table B ≠ i's table A,
                        Δ_ij (or α + Δ_ii for j = i)         otherwise,

where L is the NIW log marginal likelihood computed from cached sufficient statistics. A pair
with a zero-velocity point has cos = 0 (directionality 1), as in the authors' code.

Settings as published (the authors' phys-gmm and ds-opt code): α = 2; NIW with μ0 = data mean,
κ0 = 1, ν0 = d, Ψ0 = diag of the data covariance; l from the mode of the pairwise distances
(:func:`default_length_scale`, sensitivity 2); 20 sweeps; the returned partition is the
visited state of highest joint probability; singleton tables dissolved. The authors' LPV-DS
demo fits on every 2nd point when there are more than 500 (``subsample="auto"``). The chain
starts from a draw of the prior instead of the authors' all-singletons state (a valid start
with far fewer tables, hence faster sweeps). No table-split move is added: the link moves
already split and merge whole subtrees.

Known property of the published model: two flows that overlap in position but run in opposite
directions are merged, because a single cross link (Δ ≈ 1 + cos 180° ≈ 0 but > 0) joins two
tables while pooling two identical position distributions gains more than that link costs;
``direction_gate=True`` (not in the paper) sets Δ_ij = 0 beyond 90° and keeps them apart.

The returned mixture's components have the NIW posterior-mean covariances (regularized, SPD).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from scipy.special import gammaln

from .._validation import check_positive_float, check_positive_int
from ..math.gaussian import log_responsibilities
from ._bnp import BayesianMixture
from ._niw import (
    LOG_PI,
    NIWPrior,
    niw_posterior_covariance,
    sufficient_statistics,
)
from .consistency import unit_directions

__all__ = ["PCGMM", "pc_similarity", "default_length_scale"]


def default_length_scale(X: np.ndarray, sensitivity: float = 2.0) -> float:
    """The authors' rule for the locality rate l of exp(−l ‖x_i − x_j‖).

    With D the histogram mode of the pairwise Euclidean distances (left edge of the fullest
    bin, bins from 0; the mean distance when that edge is 0), σ = √(D / ``sensitivity``) and
    l = 1/(2σ²) = ``sensitivity`` / (2D) (Figueroa & Billard 2018; ``l_sensitivity = 2`` in the
    authors' phys-gmm code). Over at most 10 000 points, like theirs.

    Parameters
    ----------
    X : ndarray (N, d)
    sensitivity : float
        Larger → shorter range (the authors suggest larger values for messy, nearly
        self-intersecting trajectories).
    """
    from scipy.spatial.distance import pdist

    D = pdist(X[:10000])
    if D.size == 0 or D.max() <= 0:
        return 1.0
    # Bins start at 0 (MATLAB's rounded edges do for such data), so a mode in the first bin
    # reads as 0 and falls back to the mean, as in the authors' code.
    counts, edges = np.histogram(D, bins="auto", range=(0.0, float(D.max())))
    mode = float(edges[int(np.argmax(counts))])
    if mode <= 0:
        mode = float(D.mean())
    return sensitivity / (2.0 * mode)


def pc_similarity(X: np.ndarray, X_dot: np.ndarray, length_rate: float, *,
                  direction_gate: bool = False) -> np.ndarray:
    """Δ_ij = (1 + cos∠(ẋ_i, ẋ_j)) · exp(−l ‖x_i − x_j‖), shape (N, N), diagonal included.

    A pair involving a zero-velocity point has cos = 0 (the authors' NaN rule), so its
    directionality factor is 1. ``direction_gate``: pairs more than 90° apart get Δ = 0.
    """
    U, moving = unit_directions(X_dot)
    cos = np.clip(U @ U.T, -1.0, 1.0)
    cos[~(moving[:, None] & moving[None, :])] = 0.0
    direc = 1.0 + cos
    if direction_gate:
        direc[cos <= 0.0] = 0.0
    from scipy.spatial.distance import cdist

    return direc * np.exp(-length_rate * cdist(X, X))


class _SmallNIW:
    """NIW log marginal for integer counts 0..N with the count-only terms tabulated.

    Equal to :func:`~stableds.mixture._niw.niw_log_marginal` (tested); ``log|Ψ_n|`` is written
    out for d ≤ 3 so that one call on a few tables costs a handful of numpy operations.
    """

    def __init__(self, prior: NIWPrior, n_max: int) -> None:
        d = prior.dim
        n = np.arange(n_max + 1, dtype=float)
        vn = prior.nu0 + n
        self.half_vn = 0.5 * vn
        self.kn = prior.kappa0 + n
        lgam = np.sum(gammaln(0.5 * vn[:, None] - prior.half_j), axis=1)
        self.base = (-0.5 * n * d * LOG_PI + lgam - 0.5 * d * np.log(self.kn) + prior.log_const)
        self.b0 = prior.kappa0 * prior.mu0
        self.psi_plus = prior.psi_plus
        self.d = d

    def __call__(self, cnt: np.ndarray, s1: np.ndarray, s2: np.ndarray) -> np.ndarray:
        c = cnt.astype(np.intp)
        b = self.b0 + s1
        if self.d == 2:  # the three entries of the symmetric Ψ_n only
            P, ik = self.psi_plus, 1.0 / self.kn[c]
            b0, b1 = b[:, 0], b[:, 1]
            m00 = P[0, 0] + s2[:, 0, 0] - b0 * b0 * ik
            m11 = P[1, 1] + s2[:, 1, 1] - b1 * b1 * ik
            m01 = P[0, 1] + s2[:, 0, 1] - b0 * b1 * ik
            return self.base[c] - self.half_vn[c] * np.log(m00 * m11 - m01 * m01)
        M = self.psi_plus + s2 - (b[:, :, None] * b[:, None, :]) / self.kn[c][:, None, None]
        if self.d == 1:
            det = M[:, 0, 0]
        elif self.d == 3:
            det = (M[:, 0, 0] * (M[:, 1, 1] * M[:, 2, 2] - M[:, 1, 2] * M[:, 2, 1])
                   - M[:, 0, 1] * (M[:, 1, 0] * M[:, 2, 2] - M[:, 1, 2] * M[:, 2, 0])
                   + M[:, 0, 2] * (M[:, 1, 0] * M[:, 2, 1] - M[:, 1, 1] * M[:, 2, 0]))
        else:
            return self.base[c] - self.half_vn[c] * np.linalg.slogdet(M)[1]
        return self.base[c] - self.half_vn[c] * np.log(det)


class _Tables:
    """Tables of a dd-CRP link state with cached NIW statistics and log marginals.

    ``table[i]`` is i's table slot; slot t holds n_t, Σx, Σxxᵀ and L(t) (all 0 for a free
    slot, so that a merge gain with a free slot is 0). Slots are reused lowest first, so the
    ``top`` used slots stay few. ``indeg`` counts the customers linking to each customer, so
    that unlinking a customer nobody links to needs no connectivity search.
    """

    def __init__(self, X: np.ndarray, prior: NIWPrior, links: np.ndarray) -> None:
        self.X, self.prior = X, prior
        n, d = X.shape
        self.L = _SmallNIW(prior, 2 * n)  # merged counts of A with itself
        self.outer = X[:, :, None] * X[:, None, :]
        self.links = links.copy()
        self.indeg = np.bincount(self.links, minlength=n) - (self.links == np.arange(n))
        self.table = _components(self.links)
        K = int(self.table.max()) + 1
        self.cnt = np.zeros(n)
        self.s1 = np.zeros((n, d))
        self.s2 = np.zeros((n, d, d))
        self.lml = np.zeros(n)
        self.active = np.zeros(n, dtype=bool)
        cnt, s1, s2 = sufficient_statistics(X, self.table, K)
        self.cnt[:K], self.s1[:K], self.s2[:K] = cnt, s1, s2
        self.lml[:K] = self.L(cnt, s1, s2)
        self.active[:K] = True
        self.top = K
        self._merged: tuple[int, np.ndarray] | None = None

    def unlink(self, i: int) -> None:
        """Set c_i = i, splitting i's table when i was not on its cycle."""
        self._merged = None
        old = int(self.links[i])
        if old == i:
            return
        self.links[i] = i
        self.indeg[old] -= 1
        t = self.table[i]
        if self.indeg[i] == 0:
            if self.cnt[t] == 1:
                return
            comp = np.array([i])
        else:
            members = np.flatnonzero(self.table == t)
            p = np.searchsorted(members, self.links[members])
            for _ in range(int(np.ceil(np.log2(len(members)))) + 1):  # p = c^(2^k)
                p = p[p]
            comp = members[p == np.searchsorted(members, i)]
            if len(comp) == self.cnt[t]:
                return  # i was on the cycle: the table stays connected
        u = int(np.argmin(self.active))
        self.top = max(self.top, u + 1)
        self.table[comp] = u
        self.cnt[u] = len(comp)
        self.s1[u] = self.X[comp].sum(axis=0)
        self.s2[u] = self.outer[comp].sum(axis=0)
        self.active[u] = True
        self.cnt[t] -= self.cnt[u]
        self.s1[t] -= self.s1[u]
        self.s2[t] -= self.s2[u]
        both = np.array([t, u])
        self.lml[both] = self.L(self.cnt[both], self.s1[both], self.s2[both])

    def merge_gains(self, own: int) -> np.ndarray:
        """L(A ∪ B) − L(A) − L(B) for the used table slots B (0 for A itself and free slots)."""
        k = self.top
        merged = self.L(self.cnt[:k] + self.cnt[own], self.s1[:k] + self.s1[own],
                        self.s2[:k] + self.s2[own])
        self._merged = (own, merged)  # L(A ∪ B), reused by the link that follows
        gains = merged - self.lml[:k] - self.lml[own]
        gains[own] = 0.0
        gains[~self.active[:k]] = 0.0
        return gains

    def link(self, i: int, j: int) -> None:
        """Set c_i = j (i is a root), merging the two tables if they differ."""
        self.links[i] = j
        if j != i:
            self.indeg[j] += 1
        a, b = self.table[i], self.table[j]
        if a == b:
            return
        self.table[self.table == a] = b
        self.cnt[b] += self.cnt[a]
        self.s1[b] += self.s1[a]
        self.s2[b] += self.s2[a]
        cached = self._merged
        if cached is not None and cached[0] == a and b < len(cached[1]):
            self.lml[b] = cached[1][b]
        else:
            self.lml[b] = self.L(self.cnt[b:b + 1], self.s1[b:b + 1], self.s2[b:b + 1])[0]
        self._merged = None
        self.active[a] = False
        self.cnt[a] = 0.0
        self.s1[a] = 0.0
        self.s2[a] = 0.0
        self.lml[a] = 0.0
        while self.top > 1 and not self.active[self.top - 1]:
            self.top -= 1

    def log_likelihood(self) -> float:
        return float(self.lml[self.active].sum())


def _components(links: np.ndarray) -> np.ndarray:
    """Table label of each customer (weakly connected components of i → c_i)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = len(links)
    graph = coo_matrix((np.ones(n), (np.arange(n), links)), shape=(n, n))
    _, lab = connected_components(graph, directed=True, connection="weak")
    return lab


def _gated_assignment(X: np.ndarray, V: np.ndarray, V_fit: np.ndarray, labels_fit: np.ndarray,
                      weights: np.ndarray, means: np.ndarray, covs: np.ndarray) -> np.ndarray:
    """argmax_k log γ_k(x) + log(1 + cos∠(ẋ, m_k)), gated at 90° like Δ (m_k: mean direction).

    Points without a velocity, or with every component gated out, fall back to γ_k(x).
    """
    K = len(weights)
    U_fit, mov_fit = unit_directions(V_fit)
    R = np.stack([np.bincount(labels_fit, weights=U_fit[:, j] * mov_fit, minlength=K)
                  for j in range(U_fit.shape[1])], axis=1)
    M = R / np.maximum(np.linalg.norm(R, axis=1, keepdims=True), 1e-300)
    U, mov = unit_directions(V)
    cos = U @ M.T
    with np.errstate(divide="ignore"):
        gate = np.where(cos > 0.0, np.log1p(np.clip(cos, -1.0, 1.0)), -np.inf)
    score = log_responsibilities(X, weights, means, covs)
    gated = score + gate
    use = mov & np.isfinite(gated).any(axis=1)
    score[use] = gated[use]
    return np.argmax(score, axis=1)


def _dissolve_small(X: np.ndarray, V: np.ndarray, labels: np.ndarray, prior: NIWPrior,
                    min_weight: float) -> np.ndarray:
    """Move points of tables below max(d + 1, min_weight · n) to the best kept component."""
    K = int(labels.max()) + 1
    cnt, s1, s2 = sufficient_statistics(X, labels, K)
    keep = np.flatnonzero(cnt >= max(X.shape[1] + 1, np.ceil(min_weight * len(X))))
    if len(keep) in (0, K):
        return labels
    means, covs = niw_posterior_covariance(cnt[keep], s1[keep], s2[keep], prior)
    pts = np.flatnonzero(~np.isin(labels, keep))
    kept = np.isin(labels, keep)
    remap = np.full(K, -1)
    remap[keep] = np.arange(len(keep))
    new = _gated_assignment(X[pts], V[pts], V[kept], remap[labels[kept]],
                            cnt[keep] / cnt[keep].sum(), means, covs)
    out = labels.copy()
    out[pts] = keep[new]
    return np.unique(out, return_inverse=True)[1]


class PCGMM(BayesianMixture):
    """Physically-consistent GMM fitted by collapsed Gibbs sampling of a dd-CRP.

    Defaults are the published ones (Figueroa & Billard 2018 and the authors' phys-gmm code):
    α = 2, κ0 = 1, ν0 = d, Ψ0 = diag of the data covariance, μ0 = data mean, the length-scale
    rule of :func:`default_length_scale` with sensitivity 2, 20 sweeps over every point.

    Parameters
    ----------
    alpha : float
        Self-link weight added to Δ_ii (p(c_i = i) ∝ α + Δ_ii, Δ_ii = 2 for a moving point, as
        the authors' S + αI); compared with Δ_ij ∈ [0, 2].
    length_scale : float or "auto"
        The rate l of the locality term exp(−l ‖x_i − x_j‖); "auto" applies the authors' rule
        (:func:`default_length_scale` with ``l_sensitivity``).
    l_sensitivity : float
        Sensitivity of the "auto" rule (the authors' default 2).
    n_iter : int
        Gibbs sweeps over all customers (one iteration = one sweep).
    subsample : int or "auto"
        Fit on every ``subsample``-th point (the authors' ``sub_sample``; 1 = every point);
        "auto" is the rule of the authors' LPV-DS demo (ds-opt ``demo_learn_lpvDS``): every
        2nd point above 500 points, else every point. The others are labelled by the fitted
        mixture's responsibility argmax weighed by direction agreement.
    direction_gate : bool
        Set Δ_ij = 0 for velocities more than 90° apart (not in the paper; off by default).
    kappa0, nu0 : float
        NIW prior: κ0 (default 1) and ν0 (default None → d, the authors' value).
    psi_fraction : float
        Ψ0 = ``psi_fraction²`` × diag of the data covariance (1: the authors' Λ0).
    min_weight : float
        Tables with fewer than max(d + 1, ``min_weight`` · n) of the n fitted points are
        dissolved (the authors drop singleton tables); their points go to the kept component
        of highest responsibility.
    reg_covar : float
        Added to each covariance diagonal, relative to the mean data variance.
    random_state : None, int or numpy Generator
    callback : callable, optional
        ``callback(iteration, n_iter, n_components)`` after every sweep.

    Attributes
    ----------
    weights_ : ndarray (K,)
    means_ : ndarray (K, d)
    covariances_ : ndarray (K, d, d)
        NIW posterior-mean position covariances (SPD).
    labels_ : ndarray (N,)
    n_components_ : int
    n_iter_ : int
        Sweeps run.
    direction_spread_ : float
        :func:`~stableds.mixture.consistency.direction_spread` of ``labels_``.
    log_posterior_ : float
        Joint log probability (up to a constant) of the returned link state.
    length_scale_ : float
        The rate l used.
    """

    def __init__(self, *, alpha: float = 2.0, length_scale: float | str = "auto",
                 l_sensitivity: float = 2.0, n_iter: int = 20, subsample: int | str = "auto",
                 direction_gate: bool = False, kappa0: float = 1.0, nu0: float | None = None,
                 psi_fraction: float = 1.0, min_weight: float = 0.0, reg_covar: float = 1e-6,
                 random_state: Any = 0, callback: Callable[[int, int, int], Any] | None = None
                 ) -> None:
        super().__init__(alpha=alpha, kappa0=kappa0, nu0=nu0, psi_fraction=psi_fraction,
                         min_weight=min_weight, reg_covar=reg_covar, random_state=random_state,
                         callback=callback)
        self.length_scale = length_scale
        self.l_sensitivity = l_sensitivity
        self.n_iter = n_iter
        self.subsample = subsample
        self.direction_gate = direction_gate

    def fit(self, X: Any, X_dot: Any) -> PCGMM:
        """Cluster positions ``X`` (N, d) using velocities ``X_dot`` (N, d).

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
        step = _subsample_step(self.subsample, len(X))
        if isinstance(self.length_scale, str):
            if self.length_scale != "auto":
                raise ValueError(f"length_scale must be a positive number or 'auto'; got "
                                 f"{self.length_scale!r}.")
            sens = check_positive_float(self.l_sensitivity, "l_sensitivity")
        else:
            rate = check_positive_float(self.length_scale, "length_scale")
        sub = np.arange(0, len(X), step) if step > 1 and len(X) > step * (X.shape[1] + 1) \
            else None
        Xs, Vs = (X, V) if sub is None else (X[sub], V[sub])
        if isinstance(self.length_scale, str):
            rate = default_length_scale(Xs, sens)
        prior = self._pc_prior(Xs)
        W = pc_similarity(Xs, Vs, rate, direction_gate=bool(self.direction_gate))
        labels_s, log_post = _gibbs(Xs, W, c.alpha, prior, n_iter, rng, self.callback)
        labels_s = _dissolve_small(Xs, Vs, labels_s, prior, c.min_weight)
        K = int(labels_s.max()) + 1
        cnt, s1, s2 = sufficient_statistics(Xs, labels_s, K)
        means, covs = niw_posterior_covariance(cnt, s1, s2, prior)
        covs = self._regularized(X, covs)
        weights = cnt / cnt.sum()
        if sub is None:
            labels = labels_s
        else:
            labels = _gated_assignment(X, V, Vs, labels_s, weights, means, covs)
            labels[sub] = labels_s
        self._set_mixture(V, weights, means, covs, labels, n_iter=n_iter,
                          log_posterior=log_post)
        self.length_scale_ = rate
        return self

    def _pc_prior(self, X: np.ndarray) -> NIWPrior:
        """μ0 = mean, κ0, ν0 (None → d), Ψ0 = psi_fraction² · diag(var) (+ a tiny floor)."""
        d = X.shape[1]
        nu0 = float(d) if self.nu0 is None else check_positive_float(self.nu0, "nu0")
        if nu0 <= d - 1:
            raise ValueError(f"nu0 must be > d − 1 = {d - 1}; got {nu0}.")
        var = np.var(X, axis=0, ddof=1) if len(X) > 1 else np.ones(d)
        floor = 1e-6 * (float(var.mean()) or 1.0)
        psi = np.diag(float(self.psi_fraction) ** 2 * var + floor)
        return NIWPrior(mu0=X.mean(axis=0), kappa0=float(self.kappa0), nu0=nu0, psi0=psi)


def _subsample_step(subsample: int | str, n: int) -> int:
    """Stride of the fitted subset: an int ≥ 1, or "auto" = the authors' LPV-DS rule (2 above
    500 points, else 1)."""
    if isinstance(subsample, str):
        if subsample != "auto":
            raise ValueError(f"subsample must be an integer >= 1 or 'auto'; got {subsample!r}.")
        return 2 if n > 500 else 1
    return check_positive_int(subsample, "subsample")


def link_log_prior(W: np.ndarray, alpha: float, links: np.ndarray) -> float:
    """Σ_i log p(c_i) of the dd-CRP with weights W (diagonal: Δ_ii) and self weight α + Δ_ii."""
    n = len(links)
    rows = np.arange(n)
    tot = W.sum(axis=1) + alpha
    w = W[rows, links] + np.where(links == rows, alpha, 0.0)
    return float(np.sum(np.log(w) - np.log(tot)))


def link_conditional(tables: _Tables, Wa: np.ndarray, i: int) -> np.ndarray:
    """Unnormalized p(c_i = j | c_−i, X) over j (N,), for i already unlinked (c_i = i).

    ``Wa[i, j]`` = Δ_ij, with α + Δ_ii on the diagonal; linking to a point of another table B
    multiplies by exp(L(A ∪ B) − L(A) − L(B)) (A: i's table), scaled by a common factor.
    """
    gains = tables.merge_gains(tables.table[i])
    eg = np.exp(gains - gains.max())
    return Wa[i] * eg[tables.table]


def _gibbs(X: np.ndarray, W: np.ndarray, alpha: float, prior: NIWPrior, n_iter: int,
           rng: np.random.Generator, callback: Callable[[int, int, int], Any] | None
           ) -> tuple[np.ndarray, float]:
    """Collapsed Gibbs over the links c_i; labels of the visited state of highest joint.

    The chain starts from a draw of the dd-CRP prior (the authors start from c_i = i; both are
    valid initial states, the prior draw starts with far fewer tables and so sweeps faster).
    """
    n = len(X)
    Wa = W.copy()
    Wa[np.diag_indices(n)] += alpha
    cum = np.cumsum(Wa, axis=1)
    links = np.array([min(int(np.searchsorted(cum[i], rng.random() * cum[i, -1], side="right")),
                          n - 1) for i in range(n)])
    del cum
    tables = _Tables(X, prior, links)
    best_lp, best_labels = -np.inf, tables.table.copy()
    for sweep in range(1, n_iter + 1):
        for i in rng.permutation(n):
            tables.unlink(i)
            cw = np.cumsum(link_conditional(tables, Wa, i))
            j = min(int(np.searchsorted(cw, rng.random() * cw[-1], side="right")), n - 1)
            tables.link(i, j)
        lp = link_log_prior(W, alpha, tables.links) + tables.log_likelihood()
        if lp > best_lp:
            best_lp, best_labels = lp, tables.table.copy()
        if callback is not None:
            callback(sweep, n_iter, int(tables.active.sum()))
    _, labels = np.unique(best_labels, return_inverse=True)
    return labels, best_lp
