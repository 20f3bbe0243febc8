"""Tempered scheduling weights γ_k ∝ (π_k N(x | k))^(1/τ) of GMR, SEDS and LPV-DS (issue 17,
item 5): the maths, the "auto" rule, the certificate with smoothing on, and the model file."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.special import softmax

from stableds import GMRDS, LPVDS, SEDS
from stableds.data import load_lasa
from stableds.ds.base import check_temperature, mixture_cache, mixture_gamma
from stableds.exceptions import ModelFileError
from stableds.formats import lpvds_yaml_text, model_from_lpvds_yaml
from stableds.io import model_from_json, model_to_json
from stableds.math.gaussian import (
    gaussian_log_pdf,
    log_responsibilities,
    responsibility_switch_rate,
    smoothing_temperature,
    tempered_mixture,
)
from stableds.math.lyapunov import lyapunov_derivative
from stableds.metrics import field_turn_along, path_turn


def _mixture(rng: np.random.Generator, K: int = 4, d: int = 3):
    means = rng.normal(size=(K, d)) * 3.0
    F = rng.normal(size=(K, d, d)) * 0.5
    covs = F @ np.swapaxes(F, 1, 2) + 0.3 * np.eye(d)
    weights = rng.dirichlet(np.ones(K))
    return weights, means, covs


@pytest.mark.parametrize("tau", [1.0, 2.5, 40.0])
def test_tempered_posterior_is_the_softmax_of_the_scaled_log_joint(tau):
    rng = np.random.default_rng(0)
    w, mu, cov = _mixture(rng)
    X = rng.normal(size=(50, 3)) * 3.0
    log_joint = gaussian_log_pdf(X, mu, cov) + np.log(w)
    expected = softmax(log_joint / tau, axis=1)
    got = np.exp(log_responsibilities(X, w, mu, cov, temperature=tau))
    np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-14)
    # The fast path of the models (quadratic features) computes the same weights.
    zeros = np.zeros((len(w), 3, 3))
    fast = mixture_gamma(X, mixture_cache(w, mu, cov, zeros, zeros[:, :, 0], temperature=tau))
    np.testing.assert_allclose(fast, expected, rtol=1e-8, atol=1e-12)


def test_the_tempered_posterior_is_a_plain_one_with_inflated_covariances():
    rng = np.random.default_rng(4)
    w, mu, cov = _mixture(rng)
    X = rng.normal(size=(40, 3)) * 3.0
    w2, cov2 = tempered_mixture(w, cov, 6.0)
    np.testing.assert_allclose(w2.sum(), 1.0)
    np.testing.assert_allclose(np.exp(log_responsibilities(X, w2, mu, cov2)),
                               np.exp(log_responsibilities(X, w, mu, cov, temperature=6.0)),
                               rtol=1e-9, atol=1e-14)


def test_tempering_flattens_the_weights():
    rng = np.random.default_rng(1)
    w, mu, cov = _mixture(rng)
    X = rng.normal(size=(200, 3)) * 3.0
    entropy = [float(-np.sum(g * np.log(g + 1e-300)) / len(X))
               for g in (np.exp(log_responsibilities(X, w, mu, cov, temperature=t))
                         for t in (1.0, 3.0, 30.0))]
    assert entropy[0] < entropy[1] < entropy[2] <= np.log(len(w)) + 1e-12


def test_switch_rate_is_the_directional_derivative_of_the_weights():
    rng = np.random.default_rng(2)
    w, mu, cov = _mixture(rng)
    X = rng.normal(size=(30, 3)) * 2.0
    t = rng.normal(size=(30, 3))
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    h = 1e-6
    for tau in (1.0, 4.0):
        g_plus = np.exp(log_responsibilities(X + h * t, w, mu, cov, temperature=tau))
        g_minus = np.exp(log_responsibilities(X - h * t, w, mu, cov, temperature=tau))
        numeric = 0.5 * np.abs((g_plus - g_minus) / (2 * h)).sum(axis=1)
        rate = responsibility_switch_rate(X, t, w, mu, cov, temperature=tau)
        np.testing.assert_allclose(rate, numeric, rtol=1e-5, atol=1e-9)


def test_smoothing_temperature_of_two_components_on_a_line():
    # Two equal 1-D Gaussians at ±a with variance s²: the log-odds are 2a x / (s² τ), so the
    # sharpest switch rate γ(1 − γ) · 2a / (s² τ) is a / (2 s² τ) (at x = 0):
    # τ = a · length / (2 s²) exactly.
    a, s2, length = 5.0, 0.25, 2.0
    w, mu, cov = np.array([0.5, 0.5]), np.array([[-a], [a]]), np.full((2, 1, 1), s2)
    x = np.linspace(-2 * a, 2 * a, 4001)[:, None]
    t = np.ones_like(x)
    tau = smoothing_temperature(x, t, w, mu, cov, switch_length=length)
    assert tau == pytest.approx(a * length / (2 * s2), rel=1e-4)
    rate = responsibility_switch_rate(x, t, w, mu, cov, temperature=tau)
    assert rate.max() * length <= 1.0 + 1e-9
    # Already slow enough: the posterior itself.
    assert smoothing_temperature(x, t, w, mu, cov, switch_length=0.01) == 1.0


@pytest.mark.parametrize("bad", [0.5, 0.0, -2.0, float("nan"), float("inf"), "smooth", True,
                                 None])
def test_bad_temperature_settings_are_refused_with_the_name(bad):
    with pytest.raises(ValueError, match="temperature"):
        check_temperature(bad)
    demos = load_lasa("Worm", subsample=10)
    with pytest.raises(ValueError, match="temperature"):
        GMRDS(n_components=2, temperature=bad).fit(demos)


@pytest.fixture(scope="module")
def worm_models():
    demos = load_lasa("Worm", subsample=2)
    # off_data="mixture": the reference fields below are the bare mixtures.
    plain = LPVDS(off_data="mixture").fit(demos)  # default: the plain posterior
    smooth = LPVDS(temperature="auto", off_data="mixture").fit(demos)
    return demos, plain, smooth


def test_auto_smoothing_keeps_the_certificate_and_lyapunov_decrease(worm_models):
    demos, plain, smooth = worm_models
    assert plain.temperature_ == 1.0
    assert smooth.temperature_ > 1.0
    cert = smooth.stability_certificate()
    assert cert.holds, cert.message
    rng = np.random.default_rng(3)
    lo, hi = demos.X.min(axis=0), demos.X.max(axis=0)
    span = hi - lo
    X = rng.uniform(lo - span, hi + span, size=(5000, 2))
    X = X[np.linalg.norm(X - smooth.attractor_, axis=1) > 1e-6]
    vdot = lyapunov_derivative(X, smooth.predict(X), smooth.attractor_, smooth.P_)
    assert np.all(vdot < 0)
    # V̇ ≤ −margin·λ_min(P)… at least as fast as the certified margin: V̇ ≤ −margin ‖e‖².
    e2 = np.sum((X - smooth.attractor_) ** 2, axis=1)
    assert np.all(vdot <= -smooth.margin_ * e2 * (1 - 1e-9))


def test_auto_smoothing_lowers_the_turn_along_the_demos(worm_models):
    demos, plain, smooth = worm_models

    def peak(model):
        return max(np.nanmax(field_turn_along(model, p, step=1.0, exclude_radius=2.0)[0])
                   for p in demos.positions)

    assert peak(plain) > 25.0          # the sharp switch of the plain posterior
    assert peak(smooth) < 20.0
    # ... and it is the weights that changed: same mixture, tempered.
    np.testing.assert_array_equal(plain.means_, smooth.means_)
    g_plain, g_smooth = plain.responsibilities(demos.X), smooth.responsibilities(demos.X)
    assert np.mean(g_smooth.max(axis=1)) < np.mean(g_plain.max(axis=1))


def test_temperature_is_saved_and_old_files_load_with_the_plain_posterior(worm_models):
    demos, plain, smooth = worm_models
    X = demos.X[::7]
    back = model_from_json(model_to_json(smooth))
    assert back.temperature_ == smooth.temperature_
    np.testing.assert_array_equal(back.predict(X), smooth.predict(X))
    doc = json.loads(model_to_json(smooth))
    # A file written before the setting existed: no temperature_ and no temperature.
    del doc["state"]["temperature_"]
    del doc["params"]["temperature"]
    old = model_from_json(json.dumps(doc))
    assert old.temperature_ == 1.0 and old.get_params()["temperature"] == 1.0
    g = np.exp(log_responsibilities(X, smooth.weights_, smooth.means_, smooth.covariances_))
    ref = np.einsum("nk,nkd->nd", g,
                    np.einsum("kde,ne->nkd", smooth.A_, X) + smooth.b_[None])
    np.testing.assert_allclose(old.predict(X), ref, rtol=1e-9, atol=1e-9)
    assert not np.allclose(old.predict(X), smooth.predict(X))


def test_lpvds_lib_export_of_a_tempered_model_runs_the_same_field(worm_models):
    demos, _, smooth = worm_models
    back = model_from_lpvds_yaml(lpvds_yaml_text(smooth))
    assert back.temperature_ == 1.0
    X = demos.X[::5]
    np.testing.assert_allclose(back.predict(X), smooth.predict(X), rtol=1e-7, atol=1e-9)


@pytest.mark.parametrize("value", [0.5, -1.0, [2.0, 3.0]])
def test_a_bad_temperature_in_a_file_is_refused(worm_models, value):
    doc = json.loads(model_to_json(worm_models[2]))
    doc["state"]["temperature_"] = value
    with pytest.raises(ModelFileError, match="temperature_"):
        model_from_json(json.dumps(doc))


def test_path_turn_of_a_corner_and_of_a_circle():
    corner = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
    turn = path_turn(corner, step=1.0)
    assert np.nanmax(turn) == pytest.approx(90.0)
    assert np.sum(turn > 1e-9) == 1
    R, h = 50.0, 1.0
    s = np.linspace(0.0, np.pi, 20000)
    circle = R * np.column_stack([np.cos(s), np.sin(s)])
    turn = path_turn(circle, step=h)
    np.testing.assert_allclose(turn[:-1], np.degrees(h / R), rtol=1e-3)
    # Near the target: NaN.
    near = path_turn(circle, step=h, target=circle[-1], exclude_radius=5.0)
    assert np.isnan(near[-1]) and np.isfinite(near[0])


def test_seds_with_smoothing_keeps_its_certificate():
    demos = load_lasa("Sshape", subsample=10)
    with pytest.warns(Warning):  # a short solve: ConvergenceWarning at max_iter
        model = SEDS(n_components=4, max_iter=40, temperature=8.0).fit(demos)
    assert model.temperature_ == 8.0
    assert model.stability_certificate().holds
    rng = np.random.default_rng(5)
    lo, hi = demos.X.min(axis=0), demos.X.max(axis=0)
    X = rng.uniform(lo - (hi - lo), hi + (hi - lo), size=(5000, 2))
    vdot = lyapunov_derivative(X, model.predict(X), model.attractor_)
    e2 = np.sum((X - model.attractor_) ** 2, axis=1)
    assert np.all(vdot <= -model.margin_ * e2 * (1 - 1e-9))
