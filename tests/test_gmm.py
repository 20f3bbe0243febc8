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

    X = np.zeros((100, 1))
    # Criterion (BIC) per K falls to K = 3, then a local dip at K = 5 that is not a new best.
    target = {1: 50.0, 2: 30.0, 3: 10.0, 4: 25.0, 5: 20.0, 6: 40.0, 7: 5.0, 8: 60.0}

    def screen(k):
        n_params = k - 1 + k * 1 + k * 1
        ll = -(target[k] - n_params * np.log(100)) / (2.0 * 100)
        return EMResult(np.ones(k) / k, np.zeros((k, 1)), np.ones((k, 1, 1)), ll, True)

    best, scores = _sweep(X, list(target), "bic", 3, screen)
    # K = 4, 5, 6 do not beat K = 3 (K = 5 is below K = 4 but not below the best): stop at 6.
    assert list(scores) == [1, 2, 3, 4, 5, 6] and best.n_components == 3
    best, scores = _sweep(X, list(target), "bic", None, screen)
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
