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
starts, as the authors' does, with every customer at a table of its own (``init="singletons"``);
``init="prior"`` starts from a draw of the dd-CRP prior instead (far fewer tables: in 20 sweeps
that chain stays in a state of lower joint probability with fewer tables; figures in
benchmarks/README.md). No table-split move is added: the link moves already split and merge
whole subtrees.

Known property of the published model: two flows that overlap in position but run in opposite
directions are merged, because a single cross link (Δ ≈ 1 + cos 180° ≈ 0 but > 0) joins two
tables while pooling two identical position distributions gains more than that link costs;
``direction_gate=True`` (not in the paper) sets Δ_ij = 0 beyond 90° and keeps them apart.

The returned mixture's components have the NIW posterior-mean covariances (regularized, SPD).

Implementation (same conditional, same random stream as the plain collapsed Gibbs sweep;
tested against it written out by brute force): every table keeps flat sufficient statistics
``[n, Σx, Σxxᵀ]`` so that the merge gains of the leaving part S with all K tables are one
vectorized evaluation with tabulated count terms and a closed-form log-det (d ≤ 3); a
customer nobody links to leaves alone (its L tabulated), otherwise S is found by walking the
in-links from i; and removing c_i is only evaluated: the tables change only when the new link
changes the partition (rare once the chain has settled; figures in benchmarks/README.md);
slots are renumbered when merges leave most of them free, so a step costs O(K), not O(N), from
the all-singletons start.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
from scipy.special import gammaln

from .._validation import check_option, check_positive_float, check_positive_int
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

#: First states of the Gibbs chain (``PCGMM(init=)``).
GIBBS_STARTS = ("singletons", "prior")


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
    from scipy.spatial.distance import cdist

    U, moving = unit_directions(X_dot)
    cos = U @ U.T
    np.clip(cos, -1.0, 1.0, out=cos)
    if not moving.all():
        cos[~(moving[:, None] & moving[None, :])] = 0.0
    gate = cos <= 0.0 if direction_gate else None
    direc = np.add(cos, 1.0, out=cos)
    if gate is not None:
        direc[gate] = 0.0
    out = cdist(X, X)  # the N × N temporaries are reused in place
    np.multiply(out, -length_rate, out=out)
    np.exp(out, out=out)
    return np.multiply(direc, out, out=out)


class _SmallNIW:
    """NIW log marginal for integer counts 0..N with the count-only terms tabulated.

    Equal to :func:`~stableds.mixture._niw.niw_log_marginal` (tested). Groups are rows of
    flat statistics ``[n, Σx, upper triangle of Σxxᵀ]`` (:meth:`flat_features`), so that
    merging two groups is one addition; ``log|Ψ_n|`` is written out for d ≤ 3, and one call on
    a few tables costs a dozen numpy operations.
    """

    def __init__(self, prior: NIWPrior, n_max: int) -> None:
        d = prior.dim
        n = np.arange(n_max + 1, dtype=float)
        vn = prior.nu0 + n
        self.half_vn = 0.5 * vn
        self.kn = prior.kappa0 + n
        lgam = np.sum(gammaln(0.5 * vn[:, None] - prior.half_j), axis=1)
        self.base = (-0.5 * n * d * LOG_PI + lgam - 0.5 * d * np.log(self.kn) + prior.log_const)
        # One gather per call: [base, ν_n/2, 1/κ_n] by count.
        self.by_count = np.column_stack([self.base, self.half_vn, 1.0 / self.kn])
        self.iu = np.triu_indices(d)
        self.b0 = prior.kappa0 * prior.mu0
        self.psi_flat = prior.psi_plus[self.iu]
        self.d = d

    def flat_features(self, X: np.ndarray) -> np.ndarray:
        """Flat statistics of single points, (N, 1 + d + d(d+1)/2)."""
        i, j = self.iu
        return np.hstack([np.ones((len(X), 1)), X, X[:, i] * X[:, j]])

    def flat(self, S: np.ndarray) -> np.ndarray:
        """log marginal of each row of flat statistics S (G, 1 + d + d(d+1)/2), shape (G,)."""
        d = self.d
        t = self.by_count[S[:, 0].astype(np.intp)]
        B = S[:, 1:1 + d] + self.b0
        i, j = self.iu
        M = S[:, 1 + d:] + self.psi_flat - B[:, i] * B[:, j] * t[:, 2:3]
        if d == 1:
            logdet = np.log(M[:, 0])
        elif d == 2:  # entries 00, 01, 11
            logdet = np.log(M[:, 0] * M[:, 2] - M[:, 1] * M[:, 1])
        elif d == 3:  # entries 00, 01, 02, 11, 12, 22
            logdet = np.log(M[:, 0] * (M[:, 3] * M[:, 5] - M[:, 4] * M[:, 4])
                            - M[:, 1] * (M[:, 1] * M[:, 5] - M[:, 4] * M[:, 2])
                            + M[:, 2] * (M[:, 1] * M[:, 4] - M[:, 3] * M[:, 2]))
        else:
            full = np.zeros((len(S), d, d))
            full[:, i, j] = M
            full[:, j, i] = M
            logdet = np.linalg.slogdet(full)[1]
        return t[:, 0] - t[:, 1] * logdet

    def __call__(self, cnt: np.ndarray, s1: np.ndarray, s2: np.ndarray) -> np.ndarray:
        """log marginal of groups given as ``n`` (G,), ``Σx`` (G, d), ``Σxxᵀ`` (G, d, d)."""
        i, j = self.iu
        return self.flat(np.column_stack([cnt, s1, s2[:, i, j]]))


class _Tables:
    """Tables of a dd-CRP link state with cached NIW statistics and log marginals.

    ``table[i]`` is i's table slot; slot t holds the flat statistics ``[n_t, Σx, Σxxᵀ (upper
    triangle)]`` and L(t) (all 0 for a free slot). Slots are reused lowest first, so the ``top``
    used slots stay few. ``children`` holds the customers linking to each customer: the part
    that leaves with a customer is found by walking them (a leaf, the common case, leaves
    alone, and its L is tabulated).

    A Gibbs step is :meth:`conditional` then :meth:`relink`. The state is changed only when the
    new link changes the partition: removing c_i is evaluated, not applied.
    """

    def __init__(self, X: np.ndarray, prior: NIWPrior, links: np.ndarray) -> None:
        self.X, self.prior = X, prior
        n, d = X.shape
        self.L = _SmallNIW(prior, 2 * n)  # merged counts of A with itself
        self.F = self.L.flat_features(X)
        self.L1 = self.L.flat(self.F)  # L of each singleton
        self.links = links.copy()
        # Who links to whom (self links left out), as Python sets: the part that leaves with
        # a customer is found by walking them (it is small for most customers).
        self.children: list[set[int]] = [set() for _ in range(n)]
        for x, c in enumerate(self.links.tolist()):
            if c != x:
                self.children[c].add(x)
        self.table = _components(self.links)
        K = int(self.table.max()) + 1
        self.stat = np.zeros((n, self.F.shape[1]))
        for c in range(self.F.shape[1]):
            self.stat[:K, c] = np.bincount(self.table, weights=self.F[:, c], minlength=K)
        self.lml = np.zeros(n)
        self.lml[:K] = self.L.flat(self.stat[:K])
        self.active = np.zeros(n, dtype=bool)
        self.active[:K] = True
        self.top = K
        self.n_tables = K
        self._members: dict[int, np.ndarray] = {}  # slot -> sorted customers, while unchanged
        self._plan: tuple | None = None

    @property
    def indeg(self) -> np.ndarray:
        """Number of other customers linking to each customer."""
        return np.array([len(c) for c in self.children])

    @property
    def cnt(self) -> np.ndarray:
        return self.stat[:, 0]

    @property
    def s1(self) -> np.ndarray:
        return self.stat[:, 1:1 + self.X.shape[1]]

    @property
    def s2(self) -> np.ndarray:
        d = self.X.shape[1]
        i, j = self.L.iu
        full = np.zeros((len(self.stat), d, d))
        full[:, i, j] = self.stat[:, 1 + d:]
        full[:, j, i] = self.stat[:, 1 + d:]
        return full

    def _members_of(self, t: int) -> np.ndarray:
        m = self._members.get(t)
        if m is None:
            m = self._members[t] = (self.table == t).nonzero()[0]
        return m

    def conditional(self, i: int, Wa_i: np.ndarray) -> np.ndarray:
        """Unnormalized p(c_i = j | c_−i, X) over j (N,) given the row ``Wa_i`` of Δ (α + Δ_ii
        on the diagonal); remembers what :meth:`relink` needs.

        With c_i removed, i's table A = t splits into S (the customers whose links lead to i)
        and R = t \\ S (empty when i is on t's cycle). Linking to a point of another table B
        multiplies Δ_ij by exp(L(S ∪ B) − L(S) − L(B)), to a point of R by
        exp(L(t) − L(S) − L(R)); all by a common factor.
        """
        t, old = int(self.table[i]), int(self.links[i])
        k, stat, lml = self.top, self.stat, self.lml
        comp = None
        kids = self.children
        if old != i and not kids[i]:  # a leaf: S = {i}
            split, sS, LS = True, self.F[i], self.L1[i]
            rows = np.empty((k + 1, stat.shape[1]))
            np.add(stat[:k], sS, out=rows[:k])
            np.subtract(stat[t], sS, out=rows[k])
            vals = self.L.flat(rows)
            L_rest = vals[k]
        else:
            split = False
            if old != i:  # S: the customers whose links lead to i, with c_i = i
                kids[old].discard(i)
                part = [i]
                for x in part:  # the loop also visits what it appends
                    if kids[x]:
                        part.extend(kids[x])
                kids[old].add(i)
                split = old not in part  # else i is on the cycle: t stays connected
                if split:
                    comp = np.array(sorted(part))
            if split:
                sS = self.F[comp].sum(axis=0)
                rows = np.empty((k + 2, stat.shape[1]))
                np.add(stat[:k], sS, out=rows[:k])
                np.subtract(stat[t], sS, out=rows[k])
                rows[k + 1] = sS
                vals = self.L.flat(rows)
                L_rest, LS = vals[k], vals[k + 1]
            else:
                sS, LS = stat[t], lml[t]
                vals = self.L.flat(stat[:k] + sS)
        merged = vals[:k]
        gains = merged - lml[:k] - LS
        # A free slot has zero statistics and L = 0: its gain is 0 up to rounding.
        gains[t] = lml[t] - LS - L_rest if split else 0.0
        top_gain = max(float(gains.max()), 0.0)  # S itself: gain 0
        gains -= top_gain
        w = Wa_i * np.exp(gains, out=gains).take(self.table)
        if split:
            own = math.exp(-top_gain)
            if comp is None:
                w[i] = Wa_i[i] * own
            else:
                w[comp] = Wa_i[comp] * own
        self._plan = (i, t, split, comp, sS, LS, L_rest if split else 0.0, merged)
        return w

    def relink(self, i: int, j: int) -> None:
        """Set c_i = j after :meth:`conditional` for i, updating the tables it changes."""
        plan = self._plan
        if plan is None or plan[0] != i:
            raise RuntimeError("relink(i, j) must follow conditional(i, ...).")
        self._plan = None
        _, t, split, comp, sS, LS, L_rest, merged = plan
        old = int(self.links[i])
        if old != i:
            self.children[old].discard(i)
        self.links[i] = j
        if j != i:
            self.children[j].add(i)
        b = int(self.table[j])
        if b == t:
            if not split:
                return
            if comp is None:
                if j != i:
                    return  # back into the rest: same partition
            else:
                pos = comp.searchsorted(j)
                if pos == len(comp) or comp[pos] != j:
                    return
            u = int(self.active.argmin())  # S becomes a table of its own
            self.top = max(self.top, u + 1)
            self.active[u] = True
            self.n_tables += 1
            self.table[i if comp is None else comp] = u
            self.stat[u] = sS
            self.lml[u] = LS
            self.stat[t] -= sS
            self.lml[t] = L_rest
            self._members.pop(t, None)
            self._members.pop(u, None)
            return
        self.stat[b] += sS  # S joins table b
        self.lml[b] = merged[b]
        if split:
            self.table[i if comp is None else comp] = b
            self.stat[t] -= sS
            self.lml[t] = L_rest
        else:
            self.table[self._members_of(t)] = b
            self.active[t] = False
            self.n_tables -= 1
            self.stat[t] = 0.0
            self.lml[t] = 0.0
            while self.top > 1 and not self.active[self.top - 1]:
                self.top -= 1
        self._members.pop(t, None)
        self._members.pop(b, None)

    def log_likelihood(self) -> float:
        return float(self.lml[self.active].sum())

    def compact(self) -> None:
        """Renumber the used slots 0..K−1 (same partition, same statistics).

        A step costs one row per slot below ``top``; merges free slots anywhere, so from the
        all-singletons start ``top`` would stay near N while K falls to a few tens.
        """
        if self.top <= self.n_tables:
            return
        used = np.flatnonzero(self.active[:self.top])
        K = len(used)
        remap = np.empty(self.top, dtype=self.table.dtype)
        remap[used] = np.arange(K)
        self.table = remap[self.table]
        self.stat[:K] = self.stat[used]
        self.stat[K:self.top] = 0.0
        self.lml[:K] = self.lml[used]
        self.lml[K:self.top] = 0.0
        self.active[:K] = True
        self.active[K:self.top] = False
        self.top = K
        self._members.clear()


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
    init : {"singletons", "prior"}
        The chain's first state: every point at its own table (the authors' start, c_i = i),
        or a draw of the dd-CRP prior.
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
                 direction_gate: bool = False, init: str = "singletons", kappa0: float = 1.0,
                 nu0: float | None = None,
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
        self.init = init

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
        init = check_option(self.init, "init", GIBBS_STARTS)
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
        labels_s, log_post = _gibbs(Xs, W, c.alpha, prior, n_iter, rng, self.callback, init)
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


def link_log_prior(W: np.ndarray, alpha: float, links: np.ndarray, *,
                   row_totals: np.ndarray | None = None) -> float:
    """Σ_i log p(c_i) of the dd-CRP with weights W (diagonal: Δ_ii) and self weight α + Δ_ii.

    ``row_totals``: W.sum(axis=1) + α when the caller keeps it (a chain evaluates this often).
    """
    n = len(links)
    rows = np.arange(n)
    tot = W.sum(axis=1) + alpha if row_totals is None else row_totals
    w = W[rows, links] + np.where(links == rows, alpha, 0.0)
    return float(np.sum(np.log(w) - np.log(tot)))


def link_conditional(tables: _Tables, Wa: np.ndarray, i: int) -> np.ndarray:
    """Unnormalized p(c_i = j | c_−i, X) over j (N,) (:meth:`_Tables.conditional`).

    ``Wa[i, j]`` = Δ_ij, with α + Δ_ii on the diagonal; linking to a point of another table B
    multiplies by exp(L(A ∪ B) − L(A) − L(B)) (A: the customers that leave with i), scaled by a
    common factor.
    """
    return tables.conditional(i, Wa[i])


def _gibbs(X: np.ndarray, W: np.ndarray, alpha: float, prior: NIWPrior, n_iter: int,
           rng: np.random.Generator, callback: Callable[[int, int, int], Any] | None,
           init: str = "singletons") -> tuple[np.ndarray, float]:
    """Collapsed Gibbs over the links c_i; labels of the visited state of highest joint.

    ``init``: "singletons" starts from c_i = i (the authors' start), "prior" from a draw of
    the dd-CRP prior.
    """
    n = len(X)
    Wa = W.copy()
    Wa[np.diag_indices(n)] += alpha
    if init == "singletons":
        links = np.arange(n)
    else:
        cum = np.cumsum(Wa, axis=1)
        links = np.array([min(int(np.searchsorted(cum[i], rng.random() * cum[i, -1],
                                                  side="right")), n - 1) for i in range(n)])
        del cum
    tables = _Tables(X, prior, links)
    totals = W.sum(axis=1) + alpha
    best_lp, best_labels = -np.inf, tables.table.copy()
    for sweep in range(1, n_iter + 1):
        for step, i in enumerate(rng.permutation(n)):
            if step % 32 == 0 and tables.top > 2 * tables.n_tables + 16:
                tables.compact()
            cw = tables.conditional(i, Wa[i]).cumsum()
            j = min(int(cw.searchsorted(rng.random() * cw[-1], side="right")), n - 1)
            tables.relink(i, j)
        lp = link_log_prior(W, alpha, tables.links, row_totals=totals) + tables.log_likelihood()
        if lp > best_lp:
            best_lp, best_labels = lp, tables.table.copy()
        if callback is not None:
            callback(sweep, n_iter, int(tables.active.sum()))
    _, labels = np.unique(best_labels, return_inverse=True)
    return labels, best_lp
