"""Bayesian non-parametric, direction-aware mixtures: PC-GMM (dd-CRP) and DAMM."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import integrate, stats

from stableds.exceptions import DataError
from stableds.math.spd import is_spd
from stableds.mixture import DAMM, PCGMM, fit_clustering
from stableds.mixture._niw import (
    default_niw_prior,
    ig_log_marginal,
    niw_log_marginal,
    niw_posterior,
    sample_niw,
    student_t_log_pdf,
    sufficient_statistics,
)
from stableds.mixture.consistency import direction_spread, unit_directions
from stableds.mixture.damm import geodesic_sq, mean_directions, merge_straight
from stableds.mixture.pcgmm import (
    _components,
    _gibbs,
    _SmallNIW,
    _Tables,
    default_length_scale,
    link_conditional,
    link_log_prior,
    pc_similarity,
)


def _segments(n: int = 120, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Three elongated Gaussian blobs: A (+x) and B (−x) overlap in position, C moves +y."""
    rng = np.random.default_rng(seed)
    parts, vels, truth = [], [], []
    specs = [((0.0, 0.0), (1.0, 0.0)), ((0.0, 0.0), (-1.0, 0.0)), ((10.0, 10.0), (0.0, 1.0))]
    for k, (center, direction) in enumerate(specs):
        u = np.asarray(direction)
        perp = np.array([-u[1], u[0]])
        t = rng.normal(0.0, 1.5, n)
        X = np.asarray(center) + t[:, None] * u + rng.normal(0.0, 0.15, n)[:, None] * perp
        V = u + rng.normal(0.0, 0.05, (n, 2))
        parts.append(X)
        vels.append(V)
        truth.append(np.full(n, k))
    return np.vstack(parts), np.vstack(vels), np.concatenate(truth)


def _purity(labels: np.ndarray, truth: np.ndarray) -> float:
    """Fraction of points whose component's majority true segment is their own."""
    ok = 0
    for k in np.unique(labels):
        ok += np.bincount(truth[labels == k]).max()
    return ok / len(labels)


# --------------------------------------------------------------------------- NIW maths
def test_niw_marginal_matches_student_t_chain_rule():
    rng = np.random.default_rng(3)
    X = rng.normal(size=(25, 2)) @ np.array([[1.0, 0.4], [0.0, 0.5]]) + 2.0
    prior = default_niw_prior(rng.normal(size=(50, 2)), kappa0=0.5, psi_fraction=0.7)
    total = 0.0
    for i in range(len(X)):
        n, s1, s2 = sufficient_statistics(X[:i], np.zeros(i, dtype=int), 1)
        total += student_t_log_pdf(X[i:i + 1], n[0], s1[0], s2[0], prior)[0]
    n, s1, s2 = sufficient_statistics(X, np.zeros(len(X), dtype=int), 1)
    assert niw_log_marginal(n, s1, s2, prior)[0] == pytest.approx(total, rel=1e-10)


def test_niw_marginal_1d_single_point_is_student_t():
    # Known case: for one 1-D point the NIW marginal is t_ν0(μ0, ψ0 (κ0 + 1) / (κ0 ν0)).
    prior = default_niw_prior(np.array([[0.0], [1.0]]), kappa0=0.7, nu0=3.5, psi_fraction=1.0)
    mu0, k0, v0, psi0 = prior.mu0[0], prior.kappa0, prior.nu0, prior.psi0[0, 0]
    scale = np.sqrt(psi0 * (k0 + 1) / (k0 * v0))
    for x in (-1.3, 0.2, 4.0):
        n, s1, s2 = sufficient_statistics(np.array([[x]]), np.zeros(1, dtype=int), 1)
        expected = stats.t.logpdf(x, df=v0, loc=mu0, scale=scale)
        assert niw_log_marginal(n, s1, s2, prior)[0] == pytest.approx(expected, rel=1e-10)


def test_empty_group_has_zero_log_marginal():
    prior = default_niw_prior(np.random.default_rng(0).normal(size=(10, 3)))
    out = niw_log_marginal(np.zeros(1), np.zeros((1, 3)), np.zeros((1, 3, 3)), prior)
    assert out[0] == pytest.approx(0.0, abs=1e-10)


def test_sample_niw_moments():
    rng = np.random.default_rng(1)
    X = rng.normal(size=(40, 2)) * [2.0, 0.5]
    prior = default_niw_prior(X)
    n, s1, s2 = sufficient_statistics(X, np.zeros(40, dtype=int), 1)
    G = 20000
    mu, sig = sample_niw(np.repeat(n, G), np.repeat(s1, G, 0), np.repeat(s2, G, 0), prior, rng)
    kn, vn, mun, psin = niw_posterior(n, s1, s2, prior)
    np.testing.assert_allclose(sig.mean(axis=0), psin[0] / (vn[0] - 3), rtol=0.05, atol=0.01)
    np.testing.assert_allclose(mu.mean(axis=0), mun[0], atol=0.03)


def test_ig_marginal_matches_numeric_integral():
    v = np.array([0.2, -0.5, 0.1, 0.4])
    a0, b0 = 2.0, 0.3
    val, _ = integrate.quad(lambda s2: np.prod(stats.norm.pdf(v, 0, np.sqrt(s2)))
                            * stats.invgamma.pdf(s2, a=a0, scale=b0), 0, np.inf)
    assert ig_log_marginal(4, np.sum(v ** 2), a0, b0) == pytest.approx(np.log(val), rel=1e-8)


# ------------------------------------------------------------------ directional helpers
def test_direction_spread_hand_computation():
    X_dot = np.array([[1.0, 0.0], [0.0, 2.0], [3.0, 0.0], [-1.0, 0.0], [0.0, 0.0]])
    labels = np.array([0, 0, 1, 1, 1])
    # comp 0: mean of (1,0),(0,1) has norm √2/2 → 1 − √2/2; comp 1: (1,0),(−1,0) → 1;
    # the zero-velocity point is ignored, so both components weigh 2.
    expected = ((1 - np.sqrt(2) / 2) * 2 + 1.0 * 2) / 4
    assert direction_spread(X_dot, labels) == pytest.approx(expected)
    assert direction_spread(X_dot[:3], np.zeros(3, dtype=int)) == pytest.approx(
        1 - np.linalg.norm([2, 1]) / 3)


def test_direction_spread_errors():
    with pytest.raises(DataError, match=r"labels must have shape \(2,\) to match X_dot"):
        direction_spread(np.ones((2, 2)), [0])
    with pytest.raises(DataError, match="labels must be non-negative integers"):
        direction_spread(np.ones((2, 2)), [0.5, 1.0])
    with pytest.raises(DataError, match="X_dot has no nonzero velocity"):
        direction_spread(np.zeros((2, 2)), [0, 1])


def test_similarity_and_geodesic():
    X = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 0.0]])
    V = np.array([[1.0, 0.0], [0.5, np.sqrt(0.75)], [0.0, 0.0]])
    S = pc_similarity(X, V, 1.0)
    # The authors' kernel: (1 + cos 60°) · exp(−l ‖x_i − x_j‖); a zero-velocity pair has
    # directionality 1 (their cos = NaN → 0 rule), the diagonal is Δ_ii = 2 for a moving point.
    assert S[0, 1] == pytest.approx(1.5 * np.exp(-1.0))
    assert S[0, 2] == pytest.approx(1.0) and S[2, 2] == pytest.approx(1.0)
    assert S[0, 0] == pytest.approx(2.0)
    # Opposite flows are nearly, not exactly, excluded; the optional 90° gate excludes them.
    assert pc_similarity(X[:2], np.array([[1.0, 0.0], [-1.0, 0.0]]), 1.0)[0, 1] == 0.0
    assert pc_similarity(X[:2], np.array([[1.0, 0.0], [0.0, 1.0]]), 1.0)[0, 1] > 0.3
    assert pc_similarity(X[:2], np.array([[1.0, 0.0], [0.0, 1.0]]), 1.0,
                         direction_gate=True)[0, 1] == 0.0
    U = np.array([[1.0, 0.0], [0.0, 1.0]])
    np.testing.assert_allclose(geodesic_sq(U, np.array([[1.0, 0.0]]))[:, 0], [0, np.pi ** 2 / 4])
    M, R = mean_directions(U, np.ones(2), np.array([0, 0]), 1)
    np.testing.assert_allclose(M[0], [np.sqrt(0.5), np.sqrt(0.5)])


# ------------------------------------------------------------------------ estimators
@pytest.mark.parametrize("cls,kw", [(PCGMM, {"direction_gate": True}), (DAMM, {})])
def test_recovers_segments_and_separates_opposite_flows(cls, kw):
    X, V, truth = _segments()
    model = cls(random_state=0, **kw).fit(X, V)
    assert model.n_components_ == 3
    assert _purity(model.labels_, truth) > 0.97
    assert model.direction_spread_ < 0.01
    assert is_spd(model.covariances_)
    assert model.weights_.sum() == pytest.approx(1.0)
    assert model.means_.shape == (3, 2) and model.labels_.shape == (len(X),)
    # A position-only clustering cannot separate the overlapping opposite flows.
    gmm = fit_clustering("gmm", X, V, random_state=0)
    assert direction_spread(V, gmm.labels) > 0.2


def test_pcgmm_as_published_merges_exactly_overlapping_opposite_flows():
    # Without the gate one cross link (prior Δ ≈ 1 + cos 180° ≈ 0, but > 0) merges two tables,
    # and pooling two identical position distributions gains more than that link costs: the
    # published model keeps C apart but puts A and B together (documented in pcgmm.py).
    X, V, truth = _segments()
    model = PCGMM(random_state=0).fit(X, V)
    assert model.n_components_ == 2
    groups = sorted(tuple(np.bincount(truth[model.labels_ == k], minlength=3) > 0)
                    for k in range(2))
    assert groups == [(False, False, True), (True, True, False)]


def _two_flows(n: int = 150, seed: int = 3) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A hairpin: a lane moving +x and, 0.6 above it, a lane moving back along −x."""
    rng = np.random.default_rng(seed)
    t = rng.uniform(0.0, 5.0, (2, n))
    A = np.c_[t[0], rng.normal(0, 0.1, n)]
    B = np.c_[t[1], 0.6 + rng.normal(0, 0.1, n)]
    V = np.vstack([np.tile([1.0, 0.0], (n, 1)), np.tile([-1.0, 0.0], (n, 1))])
    return np.vstack([A, B]), V + rng.normal(0, 0.05, V.shape), np.repeat([0, 1], n)


def test_pcgmm_separates_two_flows():
    X, V, truth = _two_flows()
    model = PCGMM(random_state=0).fit(X, V)
    # Long uniform segments take several Gaussians each, but no component mixes the flows.
    assert model.n_components_ >= 2
    assert _purity(model.labels_, truth) > 0.98


def test_small_niw_matches_log_marginal():
    rng = np.random.default_rng(0)
    for d in (1, 2, 3, 4):
        X = rng.normal(size=(40, d))
        prior = default_niw_prior(X, kappa0=1.0, nu0=d + 0.5)
        labels = rng.integers(0, 5, 40)
        cnt, s1, s2 = sufficient_statistics(X, labels, 5)
        np.testing.assert_allclose(_SmallNIW(prior, 80)(cnt, s1, s2),
                                   niw_log_marginal(cnt, s1, s2, prior), rtol=1e-10)


def _check_tables(tab: _Tables, X: np.ndarray) -> None:
    """Tables = weakly connected components of the links; cached statistics consistent."""
    comp = _components(tab.links)
    # Same partition: each table slot maps to exactly one component and vice versa.
    pairs = set(zip(tab.table.tolist(), comp.tolist(), strict=True))
    assert len(pairs) == len(set(comp.tolist())) == len(set(tab.table.tolist()))
    n = len(X)
    assert tab.active.sum() == len(pairs)
    cnt, s1, s2 = sufficient_statistics(X, tab.table, n)
    np.testing.assert_allclose(tab.cnt, cnt)
    np.testing.assert_allclose(tab.s1, s1, atol=1e-9)
    np.testing.assert_allclose(tab.s2, s2, atol=1e-9)
    act = tab.active
    np.testing.assert_allclose(tab.lml[act], niw_log_marginal(cnt[act], s1[act], s2[act],
                                                              tab.prior), rtol=1e-9)
    assert np.all(tab.lml[~act] == 0.0)
    np.testing.assert_array_equal(tab.indeg, np.bincount(tab.links, minlength=n)
                                  - (tab.links == np.arange(n)))


def test_pcgmm_tables_follow_links_through_moves():
    rng = np.random.default_rng(1)
    X = rng.normal(size=(25, 2))
    Wa = pc_similarity(X, rng.normal(size=(25, 2)), 0.5) + np.eye(25)
    prior = default_niw_prior(X, kappa0=1.0)
    tab = _Tables(X, prior, rng.integers(0, 25, 25))
    _check_tables(tab, X)
    for _ in range(400):
        i = int(rng.integers(25))
        w = tab.conditional(i, Wa[i])  # evaluates removing c_i; changes nothing
        assert w.shape == (25,) and np.all(w > 0)
        _check_tables(tab, X)
        # Any new link (self, same table, a leaf's old table, another table) keeps the
        # tables = components of the links, with consistent statistics.
        tab.relink(i, int(rng.integers(25)) if rng.random() < 0.8 else i)
        _check_tables(tab, X)
    with pytest.raises(RuntimeError, match="must follow conditional"):
        tab.relink(0, 1)


def test_pcgmm_compact_keeps_partition_and_conditional():
    """Renumbering the slots changes neither the tables' statistics nor any conditional."""
    rng = np.random.default_rng(4)
    X, V = rng.normal(size=(30, 2)), rng.normal(size=(30, 2))
    Wa = pc_similarity(X, V, 0.5) + 2.0 * np.eye(30)
    tab = _Tables(X, default_niw_prior(X, kappa0=1.0), np.arange(30))  # 30 singletons
    for i in range(0, 28, 2):  # merge pairs, leaving free slots below the used ones
        tab.conditional(i, Wa[i])
        tab.relink(i, i + 1)
    assert tab.top == 30 and tab.n_tables == 16
    before = [tab.conditional(i, Wa[i]) for i in range(30)]
    tab.compact()
    assert tab.top == tab.n_tables == 16
    _check_tables(tab, X)
    for i in range(30):
        w = tab.conditional(i, Wa[i])
        np.testing.assert_allclose(w / w.sum(), before[i] / before[i].sum(), rtol=1e-10)
    tab.conditional(0, Wa[0])
    tab.relink(0, 5)  # moves keep working after the renumbering
    _check_tables(tab, X)


def test_pcgmm_init_option():
    X, V, _ = _segments(n=40, seed=2)
    with pytest.raises(ValueError, match="init must be one of 'singletons', 'prior'; got 'x'"):
        PCGMM(init="x").fit(X, V)
    seen = []
    PCGMM(init="singletons", n_iter=1, subsample=1,
          callback=lambda it, n, k: seen.append(k)).fit(X, V)
    assert PCGMM().init == "singletons" and seen[0] < len(X)


def _joint(X, W, alpha, prior, links):
    comp = _components(links)
    cnt, s1, s2 = sufficient_statistics(X, comp, int(comp.max()) + 1)
    return link_log_prior(W, alpha, links) + niw_log_marginal(cnt, s1, s2, prior).sum()


def test_pcgmm_gibbs_conditional_matches_brute_force():
    rng = np.random.default_rng(2)
    X, V = rng.normal(size=(6, 2)), rng.normal(size=(6, 2))
    W = pc_similarity(X, V, 0.7)
    alpha = 2.0
    Wa = W + alpha * np.eye(6)
    prior = default_niw_prior(X, kappa0=1.0)
    links = np.array([1, 2, 0, 3, 3, 4])
    for i in range(6):
        tab = _Tables(X, prior, links)
        p = link_conditional(tab, Wa, i)
        brute = []
        for j in range(6):
            c = tab.links.copy()
            c[i] = j
            brute.append(_joint(X, W, alpha, prior, c))
        brute = np.exp(np.array(brute) - max(brute))
        np.testing.assert_allclose(p / p.sum(), brute / brute.sum(), rtol=1e-8)


def _canonical(labels: np.ndarray) -> tuple:
    first: dict[int, int] = {}
    return tuple(first.setdefault(int(v), len(first)) for v in labels)


@pytest.mark.parametrize(("init", "data_seed"), [("singletons", 5), ("prior", 3)])
def test_pcgmm_chain_equals_brute_force_gibbs_on_the_same_seed(init, data_seed):
    """The cached, lazily-updated sampler draws the same chain as collapsed Gibbs written
    out by brute force (joint probability of every candidate link), from the same stream."""
    X, V, _ = _segments(7, seed=data_seed)
    n, alpha, n_iter = len(X), 2.0, 3
    W = pc_similarity(X, V, default_length_scale(X))
    prior = default_niw_prior(X, kappa0=1.0)
    labels, lp = _gibbs(X, W, alpha, prior, n_iter, np.random.default_rng(7), None, init)

    rng = np.random.default_rng(7)
    Wa = W + alpha * np.eye(n)
    cum = np.cumsum(Wa, axis=1)
    links = np.arange(n) if init == "singletons" else np.array(
        [min(int(np.searchsorted(cum[i], rng.random() * cum[i, -1], side="right")), n - 1)
         for i in range(n)])
    best = (-np.inf, None)
    for _ in range(n_iter):
        for i in rng.permutation(n):
            joint = []
            for j in range(n):
                c = links.copy()
                c[i] = j
                joint.append(_joint(X, W, alpha, prior, c))
            cw = np.cumsum(np.exp(np.array(joint) - max(joint)))
            links[i] = min(int(np.searchsorted(cw, rng.random() * cw[-1], side="right")), n - 1)
        value = _joint(X, W, alpha, prior, links)
        if value > best[0]:
            best = (value, _components(links))
    assert _canonical(labels) == _canonical(best[1]) and len(set(labels.tolist())) > 1
    assert lp == pytest.approx(best[0], rel=1e-10)


def test_default_length_scale_rule():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(300, 2))
    l = default_length_scale(X)
    # l = sensitivity / (2 · mode of the pairwise distances): scale-equivariant, linear in it.
    assert default_length_scale(3.0 * X) == pytest.approx(l / 3.0, rel=1e-6)
    assert default_length_scale(X, 4.0) == pytest.approx(2.0 * l)
    assert PCGMM(n_iter=1).fit(X, rng.normal(size=X.shape)).length_scale_ == pytest.approx(l)


@pytest.mark.parametrize("cls", [PCGMM, DAMM])
def test_seeded_reproducible(cls):
    X, V, _ = _segments(n=60, seed=4)
    a = cls(random_state=7).fit(X, V)
    b = cls(random_state=7).fit(X, V)
    np.testing.assert_array_equal(a.labels_, b.labels_)
    np.testing.assert_allclose(a.covariances_, b.covariances_)


@pytest.mark.parametrize("cls", [PCGMM, DAMM])
def test_zero_velocity_points_and_callback(cls):
    X, V, _ = _segments(n=50, seed=2)
    V[::10] = 0.0  # positions only for these points
    calls = []
    model = cls(random_state=0, callback=lambda *a: calls.append(a)).fit(X, V)
    assert len(calls) == model.n_iter_
    assert calls[-1][:2] == (model.n_iter_, model.n_iter_)
    assert all(c[2] >= 1 for c in calls)
    assert model.labels_.shape == (len(X),)
    assert np.all(model.predict(X[:5]) < model.n_components_)


def test_damm_3d_and_pcgmm_subsampling():
    rng = np.random.default_rng(5)
    X3 = np.vstack([rng.normal([0, 0, 0], [2, 0.2, 0.2], (150, 3)),
                    rng.normal([0, 8, 0], [0.2, 0.2, 2], (150, 3))])
    V3 = np.vstack([np.tile([1.0, 0, 0], (150, 1)), np.tile([0, 0, 1.0], (150, 1))])
    V3 += rng.normal(0, 0.05, V3.shape)
    damm = DAMM(random_state=0).fit(X3, V3)
    assert damm.n_components_ == 2 and damm.directions_.shape == (2, 3)
    X, V, truth = _segments(n=100, seed=1)
    pc = PCGMM(random_state=0, subsample=3).fit(X, V)
    assert pc.labels_.shape == (300,)
    assert 2 <= pc.n_components_ <= 6


def test_fit_clustering_uses_bnp_models():
    X, V, _ = _segments(n=60)
    for name in ("pcgmm", "damm"):
        mix = fit_clustering(name, X, V, random_state=0)
        assert mix.covariances.shape == (mix.n_components, 2, 2)
        assert is_spd(mix.covariances)


# ---------------------------------------------------------------------------- errors
@pytest.mark.parametrize("cls", [PCGMM, DAMM])
def test_bad_input_messages(cls):
    X, V, _ = _segments(n=20)
    bad = X.copy()
    bad[3, 1] = np.nan
    with pytest.raises(DataError, match=r"X contains 1 NaN or infinite value\(s\)"):
        cls().fit(bad, V)
    with pytest.raises(DataError, match=r"X_dot must have the same shape as X \(60, 2\); "
                                        r"got \(59, 2\)"):
        cls().fit(X, V[:-1])
    with pytest.raises(DataError, match="X has 2 point\\(s\\) but a 2-D component needs at "
                                        "least 3"):
        cls().fit(X[:2], V[:2])
    with pytest.raises(DataError, match="X_dot has no nonzero velocity"):
        cls().fit(X, np.zeros_like(V))
    with pytest.raises(ValueError, match="alpha must be a finite number > 0; got -1"):
        cls(alpha=-1).fit(X, V)
    with pytest.raises(TypeError, match="random_state must be None, an int or a numpy "
                                        "Generator"):
        cls(random_state="seed").fit(X, V)


def test_setting_errors():
    X, V, _ = _segments(n=20)
    with pytest.raises(ValueError, match="length_scale must be a positive number or 'auto'"):
        PCGMM(length_scale="big").fit(X, V)
    with pytest.raises(ValueError, match="n_iter must be an integer >= 1; got 0"):
        PCGMM(n_iter=0).fit(X, V)
    with pytest.raises(ValueError, match="effective_points must be an integer >= 1; got 0"):
        DAMM(effective_points=0).fit(X, V)
    with pytest.raises(AttributeError, match="This DAMM is not fitted yet"):
        DAMM().predict(X)


# ------------------------------------------------------------------ EM + BIC sweep (gmm.py)
def _blobs(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.vstack([rng.normal(c, 0.3, size=(150, 2)) for c in ([0, 0], [5, 5], [0, 6])])


def test_em_gmm_matches_sklearn_likelihood_and_parameters():
    from sklearn.mixture import GaussianMixture

    from stableds.mixture.gmm import em_gmm

    X = _blobs()
    w, mu, cov, mean_ll, converged = em_gmm(X, 3, reg_covar=1e-6, tol=1e-8,
                                            rng=np.random.default_rng(0))
    ref = GaussianMixture(3, reg_covar=1e-6, tol=1e-8, random_state=0).fit(X)
    assert converged
    assert mean_ll == pytest.approx(ref.score(X), abs=1e-6)
    order, ref_order = np.argsort(mu[:, 0] + 10 * mu[:, 1]), np.argsort(
        ref.means_[:, 0] + 10 * ref.means_[:, 1])
    np.testing.assert_allclose(mu[order], ref.means_[ref_order], atol=1e-5)
    np.testing.assert_allclose(cov[order], ref.covariances_[ref_order], atol=1e-5)
    np.testing.assert_allclose(w[order], ref.weights_[ref_order], atol=1e-6)


def test_em_gmm_likelihood_never_decreases():
    from stableds.mixture.gmm import em_gmm

    X = _blobs(3)
    lls = [em_gmm(X, 4, reg_covar=1e-6, max_iter=it, tol=0.0, rng=np.random.default_rng(1))[3]
           for it in range(1, 12)]
    assert np.all(np.diff(lls) >= -1e-12)


def test_bic_sweep_stops_after_two_rises_and_scores_match_definition():
    from stableds.mixture import fit_gmm
    from stableds.mixture.gmm import em_gmm

    X = _blobs()
    full = fit_gmm(X, "bic", k_max=8, patience=None, random_state=0)
    early = fit_gmm(X, "bic", k_max=8, random_state=0)
    assert full.n_components == early.n_components == 3
    assert sorted(full.scores) == list(range(1, 9))
    ks = sorted(early.scores)
    assert ks[-1] < 8  # stopped early
    s = [early.scores[k] for k in ks]
    assert s[-1] > s[-2] > s[-3]  # two consecutive rises ended it
    # BIC = −2 log L + p log N with p = K−1 + K·D + K·D(D+1)/2 (screening run of K = 1).
    _, _, _, ll, _ = em_gmm(X, 1, reg_covar=1e-6 * np.mean(np.var(X, 0)),
                            rng=np.random.default_rng(0))
    assert early.scores[1] == pytest.approx(-2 * ll * len(X) + 5 * np.log(len(X)))
    with pytest.raises(ValueError, match="patience must be an integer >= 1; got 0"):
        fit_gmm(X, "bic", patience=0)


def test_dpgmm_finds_the_blobs_prunes_empty_sticks_and_is_seeded():
    from stableds.mixture import DPGMM

    X, V, truth = _segments()
    est = DPGMM(n_components=15, random_state=0).fit(X, V)
    # Positions only: the overlapping A/B blob and C; never the 15 sticks of the truncation.
    assert 2 <= est.n_components_ < 15
    assert np.all(est.weights_ >= 0.01) and est.weights_.sum() == pytest.approx(1.0)
    assert all(is_spd(c) for c in est.covariances_)
    again = DPGMM(n_components=15, random_state=0).fit(X, V)
    np.testing.assert_array_equal(est.means_, again.means_)
    # C (far away, moving +y) never shares a component with A/B.
    assert not set(est.labels_[truth == 2]) & set(est.labels_[truth < 2])


def test_dpgmm_through_fit_clustering_and_bad_settings():
    from stableds.mixture import DPGMM

    X, V, _ = _segments(60)
    mix = fit_clustering("dpgmm", X, V, random_state=1)
    assert mix.means.shape[1] == 2 and len(mix.labels) == len(X)
    with pytest.raises(ValueError, match="min_weight"):
        DPGMM(min_weight=-1).fit(X, V)
    with pytest.raises(DataError):
        DPGMM().fit(X, V[:-1])


def test_damm_merge_straight_joins_collinear_pieces_only():
    rng = np.random.default_rng(0)
    t = rng.uniform(0.0, 9.0, 300)
    lane = np.c_[t, rng.normal(0, 0.1, 300)]
    X = np.vstack([lane, lane + [0.0, 1.5], lane + [0.0, 3.0]])
    V = np.vstack([np.tile([1.0, 0.0], (300, 1)), np.tile([1.0, 0.0], (300, 1)),
                   np.tile([-1.0, 0.0], (300, 1))])
    U, moving = unit_directions(V)
    # Each lane over-segmented into three pieces along its length.
    labels = np.concatenate([np.digitize(t, [3.0, 6.0]) + 3 * k for k in range(3)])
    prior = default_niw_prior(X, kappa0=0.01, psi_fraction=1.0)
    out = merge_straight(X, U, moving.astype(float), labels, prior, max_angle=np.deg2rad(10),
                         tolerance=1.0)
    # The pieces of each lane are merged; parallel lanes 1.5 apart (15 σ) and the opposite
    # lane stay apart.
    assert len(np.unique(out)) == 3
    for k in range(3):
        assert len(np.unique(out[300 * k:300 * (k + 1)])) == 1
    assert len(np.unique(merge_straight(X, U, moving.astype(float), labels, prior,
                                        max_angle=np.deg2rad(10), tolerance=0.0))) == 9


# ------------------------------------------------- DAMM covariance shrinkage (issue 16, gen)
def test_shrink_to_isotropic_keeps_trace_and_eigenvectors_and_moves_eigenvalues_to_mean():
    from stableds.math.spd import shrink_to_isotropic

    rng = np.random.default_rng(3)
    A = rng.normal(size=(4, 3, 3))
    C = A @ np.swapaxes(A, 1, 2) + 0.1 * np.eye(3)
    w, Q = np.linalg.eigh(C)
    for s in (0.0, 0.3, 1.0):
        S = shrink_to_isotropic(C, s)
        assert is_spd(S)
        np.testing.assert_allclose(np.trace(S, axis1=1, axis2=2), np.trace(C, axis1=1, axis2=2))
        # Same eigenvectors, eigenvalues a fraction s of the way to their mean.
        target = (1 - s) * w + s * w.mean(1, keepdims=True)
        np.testing.assert_allclose(np.einsum("kji,kjl,kli->ki", Q, S, Q), target, atol=1e-10)
    np.testing.assert_allclose(shrink_to_isotropic(C, 0.0), C)


def test_shrinkage_gives_a_point_beside_a_long_component_to_that_component():
    # The failure it fixes: beside a long thin component the tails fall off so fast across it
    # that a small round neighbour owns the point; shrunk, the long one does.
    from stableds.math.gaussian import gaussian_log_pdf
    from stableds.math.spd import shrink_to_isotropic

    means = np.array([[0.0, 0.0], [6.0, 0.0]])
    covs = np.array([np.diag([25.0, 0.04]), np.eye(2)])
    x = np.array([[2.0, 1.5]])
    assert np.argmax(gaussian_log_pdf(x, means, covs)) == 1
    assert np.argmax(gaussian_log_pdf(x, means, shrink_to_isotropic(covs, 0.5))) == 0


def test_damm_covariance_shrinkage_changes_only_the_covariances():
    from stableds.math.spd import shrink_to_isotropic

    X, V, _ = _segments(n=80)
    raw = DAMM(covariance_shrinkage=0.0, random_state=0).fit(X, V)
    half = DAMM(random_state=0).fit(X, V)  # default 0.5
    np.testing.assert_array_equal(raw.labels_, half.labels_)
    np.testing.assert_allclose(raw.means_, half.means_)
    np.testing.assert_allclose(half.covariances_, shrink_to_isotropic(raw.covariances_, 0.5))
    ev = np.linalg.eigvalsh(half.covariances_)
    ev0 = np.linalg.eigvalsh(raw.covariances_)
    assert np.all(ev[:, -1] / ev[:, 0] < ev0[:, -1] / ev0[:, 0])  # rounder, every component
    for bad in (1.5, -0.1):
        with pytest.raises(ValueError, match="covariance_shrinkage"):
            DAMM(covariance_shrinkage=bad).fit(X, V)
