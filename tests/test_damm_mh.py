"""DAMM's split / merge Metropolis–Hastings ratio against an enumerated posterior."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.special import gammaln, logsumexp

from stableds.mixture._niw import default_niw_prior, ig_log_marginal, niw_log_marginal
from stableds.mixture.damm import _Sampler, subcluster_log_ratio

ALPHA = 1.0


def _tiny() -> tuple[np.ndarray, np.ndarray]:
    """Four points: two pairs moving in different directions, close enough to be ambiguous."""
    X = np.array([[0.0, 0.0], [0.6, 0.2], [1.4, 0.9], [2.0, 1.3]])
    V = np.array([[1.0, 0.1], [1.0, -0.2], [0.3, 1.0], [-0.1, 1.0]])
    return X, V


def _sampler(X: np.ndarray, V: np.ndarray) -> _Sampler:
    return _Sampler(X, V, alpha=ALPHA, tau=1.0, a0=2.0, b0=2.0 * 0.2 ** 2,
                    prior=default_niw_prior(X, kappa0=0.01, psi_fraction=1.0), min_weight=0.0)


def _log_f(s: _Sampler, idx: list[int]) -> float:
    """log f(x_idx) written out: NIW marginal of positions × IG marginal of tangent angles."""
    if not idx:
        return 0.0
    X, U, w = s.X[idx], s.U[idx], s.w[idx]
    r = (w[:, None] * U).sum(0)
    m = r / np.linalg.norm(r)
    th2 = np.arccos(np.clip(U @ m, -1, 1)) ** 2
    d = X.shape[1]
    return float(niw_log_marginal(np.array([len(idx)]), X.sum(0)[None],
                                  (X.T @ X)[None], s.prior)[0]
                 + ig_log_marginal(np.array([(d - 1) * w.sum()]), np.array([np.sum(w * th2)]),
                                   s.a0, s.b0)[0])


def _partitions(items: list[int]):
    if not items:
        yield []
        return
    first, rest = items[0], items[1:]
    for p in _partitions(rest):
        for i in range(len(p)):
            yield p[:i] + [[first] + p[i]] + p[i + 1:]
        yield [[first]] + p


def _log_post(s: _Sampler, blocks: list[list[int]]) -> float:
    return sum(np.log(ALPHA) + gammaln(len(b)) + _log_f(s, b) for b in blocks)


def _log_sub_prob(s: _Sampler, idx: list[int], side: np.ndarray) -> float:
    """log p(z̄ | x) by brute force: DM(α/2, α/2) × f(left) × f(right), normalized."""
    def score(lab):
        n1 = int(sum(lab))
        n = len(lab)
        dm = (gammaln(ALPHA) - 2 * gammaln(ALPHA / 2) + gammaln(n1 + ALPHA / 2)
              + gammaln(n - n1 + ALPHA / 2) - gammaln(n + ALPHA))
        return (dm + _log_f(s, [i for i, b in zip(idx, lab, strict=True) if not b])
                + _log_f(s, [i for i, b in zip(idx, lab, strict=True) if b]))
    all_scores = [score(lab) for lab in itertools.product([0, 1], repeat=len(idx))]
    # The unordered sub-partition: both labellings.
    return np.logaddexp(score(list(side)), score([1 - t for t in side])) - logsumexp(all_scores)


def _key(z: np.ndarray) -> tuple:
    """Canonical form of a partition: blocks numbered by first appearance."""
    first: dict[int, int] = {}
    return tuple(first.setdefault(int(v), len(first)) for v in z)


def _labels(blocks: list[list[int]], n: int) -> np.ndarray:
    z = np.empty(n, dtype=int)
    for k, b in enumerate(blocks):
        z[b] = k
    return z


def test_split_ratio_is_the_augmented_posterior_ratio_and_merge_its_reverse():
    X, V = _tiny()
    s = _sampler(X, V)
    n = len(X)
    checked = 0
    for blocks in _partitions(list(range(n))):
        z = _labels(blocks, n)
        for k, b in enumerate(blocks):
            for side in itertools.product([0, 1], repeat=len(b)):
                side = np.array(side)
                if side.min() == side.max():
                    continue
                sub = np.zeros(n, dtype=int)
                sub[b] = side
                st = s._groups(z, sub)
                lp = s._sub_label_log_prob(np.array(b), side)
                assert lp == pytest.approx(_log_sub_prob(s, b, side), abs=1e-9)
                K = len(blocks)
                log_h = subcluster_log_ratio(np.log(ALPHA), 1.0, st["cnt"], st["L"],
                                             st["scnt"].reshape(K, 2), st["sL"].reshape(K, 2),
                                             lp)[k]
                left = [i for i, t in zip(b, side, strict=True) if not t]
                right = [i for i, t in zip(b, side, strict=True) if t]
                split = [c for c in blocks if c is not b] + [left, right]
                # π(ẑ, z̄') / π(z, z̄) with the children's sub-labels drawn from their own
                # conditional (so they cancel) and the merge's sub-labels set to (left, right).
                expect = _log_post(s, split) - _log_post(s, blocks) - _log_sub_prob(s, b, side)
                assert log_h == pytest.approx(expect, abs=1e-8)
                # The reverse merge of the two children, as the sampler computes it.
                z2 = _labels(split, n)
                st2 = s._groups(z2, np.zeros(n, dtype=int))
                kl, kr = z2[left[0]], z2[right[0]]
                merged = s._merged_log_marginal(z2, st2, kl, kr)
                idx = np.flatnonzero((z2 == kl) | (z2 == kr))
                lp2 = s._sub_label_log_prob(idx, z2[idx] == kr)
                assert s._merge_log_ratio(st2, kl, kr, merged, lp2) == pytest.approx(
                    -log_h, abs=1e-8)
                checked += 1
    assert checked > 20


def _transition_matrix(s: _Sampler, exact: bool) -> tuple[list[tuple], np.ndarray]:
    """Partition-to-partition transition matrix of a random-scan split / merge chain whose
    sub-labels are refreshed from their exact conditional before each move (so they are
    summed out) and whose test is the library's ratio (with or without the sub-label term).

    A split picks a component uniformly, a merge a pair uniformly (probability 1/2 each);
    their selection ratio is added to the library's log ratio.
    """
    n = len(s.X)
    parts = list(_partitions(list(range(n))))
    keys = [_key(_labels(b, n)) for b in parts]
    index = {k: i for i, k in enumerate(keys)}
    P = np.zeros((len(parts), len(parts)))
    for a, blocks in enumerate(parts):
        z = _labels(blocks, n)
        K = len(blocks)
        for k, b in enumerate(blocks):
            idx = np.array(b)
            for side in itertools.product([0, 1], repeat=len(b) - 1):
                side = np.array((0,) + side)  # one labelling per unordered sub-partition
                if side.max() == 0:
                    continue
                sub = np.zeros(n, dtype=int)
                sub[idx] = side
                st = s._groups(z, sub)
                lp = s._sub_label_log_prob(idx, side)
                log_h = subcluster_log_ratio(np.log(ALPHA), 1.0, st["cnt"][k], st["L"][k],
                                             st["scnt"][2 * k:2 * k + 2],
                                             st["sL"][2 * k:2 * k + 2], lp if exact else 0.0)
                sel = np.log(K) - np.log((K + 1) * K / 2)  # q(merge back) / q(this split)
                z2 = np.where((z == k) & (sub == 1), K, z)
                P[a, index[_key(z2)]] += 0.5 / K * np.exp(lp) * min(1.0, np.exp(log_h + sel))
        for k, j in itertools.combinations(range(K), 2):
            st = s._groups(z, np.zeros(n, dtype=int))
            idx = np.flatnonzero((z == k) | (z == j))
            lp = s._sub_label_log_prob(idx, z[idx] == j) if exact else 0.0
            log_h = s._merge_log_ratio(st, k, j, s._merged_log_marginal(z, st, k, j), lp)
            sel = np.log(K * (K - 1) / 2) - np.log(K - 1)
            z2 = np.where(z == j, k, z)
            P[a, index[_key(z2)]] += 0.5 / (K * (K - 1) / 2) * min(1.0, np.exp(log_h + sel))
        P[a, a] += 1.0 - P[a].sum()
    return keys, P


def test_chain_leaves_the_enumerated_posterior_invariant():
    X, V = _tiny()
    s = _sampler(X, V)
    n = len(X)
    keys, P = _transition_matrix(s, exact=True)
    logp = np.array([_log_post(s, b) for b in _partitions(list(range(n)))])
    p = np.exp(logp - logsumexp(logp))
    assert len(keys) == 15 and np.all(P >= -1e-15)
    # Detailed balance, hence the chain's visit frequencies converge to the posterior.
    flow = p[:, None] * P
    np.testing.assert_allclose(flow, flow.T, atol=1e-12)
    np.testing.assert_allclose(p @ P, p, atol=1e-12)
    # Chang & Fisher's point-mass approximation (the sub-label term left out) is biased here.
    _, Q = _transition_matrix(s, exact=False)
    w, vec = np.linalg.eig(Q.T)
    q = np.real(vec[:, np.argmin(np.abs(w - 1.0))])
    q /= q.sum()
    assert 0.5 * np.abs(q - p).sum() > 0.1


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(3, 6), tau=st.sampled_from([1.0, 0.5]))
def test_split_then_merge_ratios_cancel_on_random_data(seed, n, tau):
    """Property: for any data, tempering, component and sub-partition, merging the two
    children back has exactly the negative log ratio of the split, sub-label term included."""
    rng = np.random.default_rng(seed)
    X, V = rng.normal(size=(n, 2)), rng.normal(size=(n, 2))
    s = _sampler(X, V)
    s.tau = tau
    z = np.zeros(n, dtype=int)
    side = rng.integers(0, 2, n)
    side[0], side[-1] = 0, 1  # both children non-empty
    st_ = s._groups(z, side)
    idx = np.arange(n)
    lp = s._sub_label_log_prob(idx, side)
    assert lp <= 1e-12
    log_h = subcluster_log_ratio(np.log(ALPHA), tau, st_["cnt"], st_["L"],
                                 st_["scnt"].reshape(1, 2), st_["sL"].reshape(1, 2), lp)[0]
    z2 = side.copy()
    st2 = s._groups(z2, np.zeros(n, dtype=int))
    back = s._merge_log_ratio(st2, 0, 1, s._merged_log_marginal(z2, st2, 0, 1),
                              s._sub_label_log_prob(idx, z2 == 1))
    assert back == pytest.approx(-log_h, abs=1e-8)
