"""One EM for a fixed K and for the BIC / AIC sweep; scikit-learn's EM as the oracle."""

import numpy as np
import pytest

from stableds.data.builtin import load_builtin
from stableds.math.gaussian import gmm_log_likelihood
from stableds.mixture import fit_gmm
from stableds.mixture.gmm import _m_step, em_gmm, kmeans_init


def _sshape(step: int = 4) -> np.ndarray:
    demos = load_builtin("sshape2d")
    return np.hstack([demos.X, demos.X_dot])[::step]


def _same(a, b) -> None:
    np.testing.assert_array_equal(a.weights, b.weights)
    np.testing.assert_array_equal(a.means, b.means)
    np.testing.assert_array_equal(a.covariances, b.covariances)
    np.testing.assert_array_equal(a.labels, b.labels)


@pytest.mark.parametrize(("criterion", "n_init"), [("bic", 3), ("aic", 2)])
def test_a_sweep_fits_the_chosen_k_exactly_as_a_fixed_k(criterion, n_init):
    X = _sshape()
    swept = fit_gmm(X, criterion, k_max=8, n_init=n_init, random_state=3)
    k = swept.n_components
    assert len(swept.scores) > 1 and k == min(swept.scores, key=swept.scores.get)
    _same(swept, fit_gmm(X, k, n_init=n_init, random_state=3))


def test_a_fixed_k_keeps_the_best_of_its_restarts():
    X = _sshape()
    one = fit_gmm(X, 6, n_init=1, random_state=0)
    three = fit_gmm(X, 6, n_init=3, random_state=0)

    def ll(p):
        return float(np.mean(gmm_log_likelihood(X, p.weights, p.means, p.covariances)))

    assert ll(three) >= ll(one) - 1e-12
    # Restart 0 is the same run in both.
    if ll(three) == pytest.approx(ll(one), abs=1e-12):
        _same(one, three)


def test_seeds_generators_and_bad_seeds():
    X = _sshape(8)
    a = fit_gmm(X, 4, n_init=1, random_state=np.random.default_rng(5))
    b = fit_gmm(X, 4, n_init=1, random_state=np.random.default_rng(5))
    _same(a, b)
    with pytest.raises(TypeError, match="random_state"):
        fit_gmm(X, 4, random_state="seed")


def test_em_from_a_given_start_matches_sklearn_from_the_same_start():
    from sklearn.mixture import GaussianMixture

    X = _sshape()
    k, reg = 6, 1e-6 * float(np.mean(np.var(X, axis=0)))
    ours = em_gmm(X, k, reg_covar=reg, tol=1e-9, max_iter=2000, rng=np.random.default_rng(2))
    # The same start: the M-step of the same k-means labels.
    w0, mu0, cov0 = _m_step(X, np.eye(k)[kmeans_init(X, k, np.random.default_rng(2))], reg)
    ref = GaussianMixture(k, reg_covar=reg, tol=1e-9, max_iter=2000, weights_init=w0,
                          means_init=mu0, precisions_init=np.linalg.inv(cov0)).fit(X)
    assert ours.converged and ref.converged_
    assert ours.mean_log_likelihood == pytest.approx(ref.score(X), abs=1e-6)
    order = np.lexsort(ours.means.T)
    ref_order = np.lexsort(ref.means_.T)
    np.testing.assert_allclose(ours.means[order], ref.means_[ref_order], rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(ours.weights[order], ref.weights_[ref_order], atol=1e-5)


def test_the_sweep_stops_when_the_criterion_has_not_improved_for_patience_k():
    from stableds.mixture.gmm import EMResult, _sweep

    # Criterion per K falls to K = 3, then a local dip at K = 5 that is not a new best.
    target = {1: 50.0, 2: 30.0, 3: 10.0, 4: 25.0, 5: 20.0, 6: 40.0, 7: 5.0, 8: 60.0}

    def screen(k):
        return EMResult(np.ones(k) / k, np.zeros((k, 1)), np.ones((k, 1, 1)), 0.0, True)

    def score(fit):
        return target[fit.n_components]

    best, scores = _sweep(list(target), 3, screen, score)
    # K = 4, 5, 6 do not beat K = 3 (K = 5 is below K = 4 but not below the best): stop at 6.
    assert list(scores) == [1, 2, 3, 4, 5, 6] and best.n_components == 3
    best, scores = _sweep(list(target), None, screen, score)
    assert best.n_components == 7 and len(scores) == 8


def test_a_swept_k_is_scored_by_the_best_of_its_restarts():
    X = _sshape()
    swept = fit_gmm(X, "bic", k_max=6, n_init=3, random_state=1)
    for k, score in swept.scores.items():
        fixed = fit_gmm(X, k, n_init=3, random_state=1)
        n, D = X.shape
        n_params = k - 1 + k * D + k * D * (D + 1) // 2
        ll = float(np.mean(gmm_log_likelihood(X, fixed.weights, fixed.means, fixed.covariances)))
        assert score == pytest.approx(-2.0 * ll * n + n_params * np.log(n), rel=1e-6)


# ------------------------------------------------- K by the likelihood of held-out demonstrations
def _wobbly_demos(seed: int = 0, n_demos: int = 5, n: int = 200) -> tuple[np.ndarray, np.ndarray]:
    """Densely sampled passes along one S curve, each shifted and bent its own way: consecutive
    samples repeat each other (BIC's independence assumption fails)."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, n)
    X, groups = [], []
    for d in range(n_demos):
        phase = rng.uniform(0.0, 2.0 * np.pi)
        x = (np.c_[10.0 * t, 3.0 * np.sin(2.0 * np.pi * t)] + rng.normal(0.0, 0.4, 2)
             + 0.3 * np.c_[np.sin(5.0 * t + phase), np.cos(4.0 * t + phase)])
        X.append(x + rng.normal(0.0, 0.002, x.shape))
        groups += [f"demo{d}"] * n
    return np.vstack(X), np.array(groups)


def test_heldout_stops_on_its_own_where_bic_runs_to_the_cap():
    X, groups = _wobbly_demos(n=400)
    heldout = fit_gmm(X, "heldout", k_max=12, n_init=2, groups=groups, random_state=0)
    bic = fit_gmm(X, "bic", k_max=12, n_init=2, patience=None, random_state=0)
    # The held-out criterion has a maximum of its own: the sweep ended 3 K after it, below
    # the cap; BIC on the 2000 dependent samples wants (nearly) all 12 it may use.
    assert max(heldout.scores) == heldout.n_components + 3 < 12
    assert heldout.n_components <= 5
    assert bic.n_components >= 11
    assert heldout.n_components == min(heldout.scores, key=heldout.scores.get)


def test_heldout_score_of_one_gaussian_is_the_held_out_density():
    from scipy.stats import multivariate_normal

    from stableds.math.spd import scaled_reg_covar

    X, groups = _wobbly_demos(1, n_demos=3, n=60)
    fit = fit_gmm(X, "heldout", k_max=3, n_init=1, patience=None, groups=groups,
                  random_state=0)
    reg = scaled_reg_covar(X, 1e-6)
    per_demo = []
    for g in np.unique(groups):
        rest, held = X[groups != g], X[groups == g]
        # K = 1: EM from any start is one M-step, the maximum-likelihood Gaussian of the rest.
        cov = np.cov(rest.T, bias=True) + reg * np.eye(2)
        per_demo.append(multivariate_normal(rest.mean(0), cov).logpdf(held).mean())
    assert fit.scores[1] == pytest.approx(-2.0 * np.mean(per_demo), rel=1e-9)
    # Relabelling the demonstrations changes nothing.
    renamed = fit_gmm(X, "heldout", k_max=3, n_init=1, patience=None,
                      groups=np.char.add("x", groups), random_state=0)
    assert renamed.scores == fit.scores


def test_em_from_given_parameters_is_em_from_the_seeding_that_gives_them():
    X = _sshape()
    k, reg = 4, 1e-6 * float(np.mean(np.var(X, axis=0)))
    seeded = em_gmm(X, k, reg_covar=reg, rng=np.random.default_rng(5))
    start = _m_step(X, np.eye(k)[kmeans_init(X, k, np.random.default_rng(5))], reg)
    given = em_gmm(X, k, reg_covar=reg, init=start)
    for a, b in zip(seeded, given, strict=True):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="needs rng"):
        em_gmm(X, 3, reg_covar=1e-6)


@pytest.mark.parametrize(("groups", "message"), [
    (None, "needs groups"),
    (np.zeros(10), r"one label per point \(1000\); got 10"),
    (np.zeros(1000), "at least 2 demonstrations in groups; got 1"),
])
def test_heldout_refuses_missing_groups(groups, message):
    X, _ = _wobbly_demos()
    with pytest.raises(ValueError, match=message):
        fit_gmm(X, "heldout", groups=groups)
