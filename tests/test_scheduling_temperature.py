"""Tempered scheduling weights γ_k ∝ (π_k N(x | k))^(1/τ) of GMR, SEDS and LPV-DS (issue 17,
item 5): the maths, the "auto" rule, the certificate with smoothing on, and the model file."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.special import softmax

from stableds import GMRDS, LPVDS, SEDS
from stableds.data import load_lasa
from stableds.ds.base import (
    TURN_STEP_FRACTION,
    check_temperature,
    corner_steps,
    field_turn_excess,
    mixture_cache,
    mixture_gamma,
    resample_by_arc_length,
    scheduling_temperature,
)
from stableds.exceptions import ModelFileError
from stableds.formats import lpvds_yaml_text, model_from_lpvds_yaml
from stableds.io import model_from_json, model_to_json
from stableds.math.gaussian import (
    gaussian_log_pdf,
    log_responsibilities,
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


def _two_systems_on_a_line(sharp: float):
    """Two components at x = ∓5 on the x axis, A_1 pointing along the path, A_2 turned by
    60°, variance ``sharp`` (small: a step-shaped switch); a straight path through both."""
    c, s = np.cos(np.pi / 3), np.sin(np.pi / 3)
    rot = np.array([[c, -s], [s, c]])
    A = np.stack([-np.eye(2), -rot])
    means = np.array([[-5.0, 0.0], [5.0, 0.0]])
    covs = np.stack([sharp * np.eye(2)] * 2)
    attractor = np.array([40.0, 0.0])
    b = -np.einsum("kij,j->ki", A, attractor)
    path = resample_by_arc_length(np.array([[-20.0, 0.0], [20.0, 0.0]]), 0.4)
    return np.array([0.5, 0.5]), means, covs, A, b, attractor, path


def test_field_turn_excess_counts_a_sharp_switch_and_exempts_corners():
    w, mu, cov, A, b, x_star, path = _two_systems_on_a_line(0.5)
    cache = mixture_cache(w, mu, cov, A, b)
    field = lambda X: np.einsum("nk,nkd->nd", mixture_gamma(X, cache),  # noqa: E731
                                np.einsum("kde,ne->nkd", A, X) + b[None])
    n_over, worst = field_turn_excess(field, [path], x_star)
    assert n_over >= 1 and worst > 20.0
    # A field that follows the path's own corner is not counted there ...
    corner = resample_by_arc_length(np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]]), 1.0)
    follow = lambda X: np.vstack([np.diff(X, axis=0), np.diff(X, axis=0)[-1:]])  # noqa: E731
    assert field_turn_excess(follow, [corner], np.array([100.0, 100.0])) == (0, 0.0)
    # ... and the exempt steps are the ones within 2 steps of the corner point (index 10).
    steps = corner_steps(np.array([0.0] * 8 + [90.0] + [0.0] * 9), 19, window=2)
    np.testing.assert_array_equal(np.flatnonzero(steps), [6, 7, 8, 9, 10])


def _field(w, mu, cov, A, b, tau=1.0):
    c = mixture_cache(w, mu, cov, A, b, temperature=tau)
    return lambda X: np.einsum("nk,nkd->nd", mixture_gamma(X, c),
                               np.einsum("kde,ne->nkd", A, X) + b[None])


def test_auto_tempers_only_as_far_as_the_turn_check_needs(monkeypatch):
    w, mu, cov, A, b, x_star, path = _two_systems_on_a_line(0.5)

    class Demos:
        positions = [path]
        length_unit = None  # the 1 % rule

    # Velocities the field matches equally badly at every τ (the error budget off).
    X, V = path, np.zeros_like(path)
    monkeypatch.setattr("stableds.ds.base.TEMPERATURE_ERROR_BUDGET", np.inf)
    tau = scheduling_temperature("auto", X, V, x_star, Demos, w, mu, cov, A, b)
    assert tau > 1.0
    dense = [resample_by_arc_length(path, TURN_STEP_FRACTION * 40.0)]  # the path is 40 long
    assert field_turn_excess(_field(w, mu, cov, A, b, tau), dense, x_star)[0] == 0
    # ... the smallest τ of the ladder that passes.
    assert field_turn_excess(_field(w, mu, cov, A, b, tau / 1.5), dense, x_star)[0] > 0
    # The same sharp switch between systems that agree: nothing to smooth, τ = 1.
    A_same = np.stack([A[0], A[0]])
    b_same = -np.einsum("kij,j->ki", A_same, x_star)
    assert scheduling_temperature("auto", X, V, x_star, Demos, w, mu, cov, A_same,
                                  b_same) == 1.0
    # No demonstrations to follow, or a number: as given.
    assert scheduling_temperature("auto", X, V, x_star, None, w, mu, cov, A, b) == 1.0
    assert scheduling_temperature(3.0, X, V, x_star, Demos, w, mu, cov, A, b) == 3.0


def test_auto_keeps_the_training_error_within_the_budget():
    # Velocities = the τ = 1 field: any tempering moves away from them; with a 5 % budget on
    # an error of 0 no τ > 1 is allowed, and the sharp switch stays.
    w, mu, cov, A, b, x_star, path = _two_systems_on_a_line(0.5)

    class Demos:
        positions = [path]
        length_unit = None  # the 1 % rule

    V = _field(w, mu, cov, A, b)(path)
    assert scheduling_temperature("auto", path, V, x_star, Demos, w, mu, cov, A, b) == 1.0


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
    plain = LPVDS(temperature=1.0, off_data="mixture").fit(demos)  # the plain posterior
    smooth = LPVDS(off_data="mixture").fit(demos)  # the default: "auto"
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
    assert peak(smooth) < 0.95 * peak(plain)
    # The rule's own check (steps of 1 mm, Worm's unit being mm; corners exempt) fails at
    # τ = 1 and passes at the chosen τ; τ is applied after the fit: the same A_k.
    assert demos.length_unit == "mm" and smooth.length_unit_ == "mm"
    paths = [resample_by_arc_length(p, 1.0) for p in demos.positions]
    assert field_turn_excess(plain.predict, paths, plain.attractor_)[0] > 0
    assert field_turn_excess(smooth.predict, paths, smooth.attractor_)[0] == 0
    np.testing.assert_array_equal(plain.A_, smooth.A_)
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
