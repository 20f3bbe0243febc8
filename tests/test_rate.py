"""The guaranteed exponential rate of QLF / P-QLF certificates and its time-to-target bound.

Checked independently of the package's integrators: trajectories come from scipy's adaptive
``solve_ivp``, and V̇ ≤ −λV is evaluated at random points with random convex weights.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from stableds.math.lyapunov import (
    certify_linear_mixture,
    exponential_rate,
    lyapunov_value,
    time_to_tolerance_bound,
)


def _random_stable_mixture(rng: np.random.Generator, K: int, d: int):
    """K matrices with A_kᵀP + P A_k ≺ 0 for a random SPD P (A_k = P⁻¹(S_k − Q_k))."""
    G = rng.normal(size=(d, d))
    P = G @ G.T + 0.5 * np.eye(d)
    Pinv = np.linalg.inv(P)
    A = []
    for _ in range(K):
        H = rng.normal(size=(d, d))
        Qk = H @ H.T + 0.2 * np.eye(d)          # SPD: the dissipative part
        S = rng.normal(size=(d, d))
        S = S - S.T                              # skew: rotation, changes nothing in V̇
        A.append(Pinv @ (S - Qk))
    return np.array(A), P


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), K=st.integers(1, 4), d=st.integers(1, 4))
def test_vdot_never_exceeds_minus_rate_times_v(seed, K, d):
    rng = np.random.default_rng(seed)
    A, P = _random_stable_mixture(rng, K, d)
    lam = exponential_rate(A, P)
    assert lam > 0
    E = rng.normal(size=(200, d)) * 10.0 ** rng.uniform(-3, 3, size=(200, 1))
    W = rng.dirichlet(np.ones(K), size=200)
    F = np.einsum("nk,kij,nj->ni", W, A, E)
    Vdot = 2.0 * np.einsum("ni,ij,nj->n", E, P, F)
    V = np.einsum("ni,ij,nj->n", E, P, E)
    assert np.all(Vdot + lam * V <= 1e-9 * lam * V)


def test_rate_is_tight_for_one_system():
    # A single diagonal system: the slowest eigenvalue is the rate of V = ‖e‖² (twice it).
    A = np.diag([-3.0, -0.5])[None]
    assert exponential_rate(A) == pytest.approx(1.0)
    cert = certify_linear_mixture(A, np.zeros((1, 2)), np.zeros(2))
    assert cert.rate == pytest.approx(1.0)
    # Along the slow axis the bound is exact: ‖e(t)‖ = e^{-0.5 t}.
    t = cert.time_to_reach(np.array([1.0, 0.0]), 1e-2)
    assert t[0] == pytest.approx(np.log(1e4) / 1.0)
    assert t[0] == pytest.approx(np.log(100) / 0.5)


def test_rate_of_a_failing_certificate_is_not_positive():
    A = np.array([[[0.1, 0.0], [0.0, -1.0]]])
    cert = certify_linear_mixture(A, np.zeros((1, 2)), np.zeros(2))
    assert not cert.holds and cert.rate <= 0
    assert np.isinf(cert.time_to_reach(np.ones(2), 0.1)).all()


def test_rate_with_non_spd_p_is_nan():
    assert np.isnan(exponential_rate(np.array([-np.eye(2)]), -np.eye(2)))


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_measured_time_never_exceeds_the_bound(seed):
    """A softmax-weighted mixture of the A_k, integrated by solve_ivp: first time within tol."""
    rng = np.random.default_rng(seed)
    K, d = 3, 2
    A, P = _random_stable_mixture(rng, K, d)
    x_star = rng.normal(size=d)
    b = -np.einsum("kij,j->ki", A, x_star)
    cert = certify_linear_mixture(A, b, x_star, P=P)
    assert cert.holds
    centers = x_star + rng.normal(size=(K, d)) * 3

    def f(_t, x):
        logits = -0.5 * np.sum((x - centers) ** 2, axis=1)
        w = np.exp(logits - logits.max())
        w /= w.sum()
        return np.einsum("k,kij,j->i", w, A, x - x_star)

    tol = 1e-2
    x0 = x_star + rng.normal(size=d) * 5
    bound = float(cert.time_to_reach(x0, tol)[0])
    assert np.isfinite(bound)

    def inside(_t, x):
        return np.linalg.norm(x - x_star) - tol
    inside.terminal = True

    sol = solve_ivp(f, (0.0, bound * 1.5 + 1.0), x0, events=inside, rtol=1e-9, atol=1e-12)
    assert sol.t_events[0].size == 1, "the trajectory never reached the tolerance"
    assert sol.t_events[0][0] <= bound * (1 + 1e-6)


def test_bound_is_zero_inside_and_grows_with_distance():
    t = time_to_tolerance_bound(np.array([0.01, 1.0, 100.0]), rate=2.0, min_eig_P=1.0,
                                tol=0.5, distance=np.array([0.1, 1.0, 10.0]))
    assert t[0] == 0.0 and 0 < t[1] < t[2]
    assert t[2] == pytest.approx(np.log(100 / 0.25) / 2.0)


def test_time_to_reach_validates_its_arguments():
    cert = certify_linear_mixture(-np.eye(2)[None], np.zeros((1, 2)), np.zeros(2))
    with pytest.raises(ValueError, match="tol must be a positive finite distance; got 0.0"):
        cert.time_to_reach(np.ones(2), 0.0)
    with pytest.raises(ValueError, match="columns"):
        cert.time_to_reach(np.ones(3), 0.1)


def test_lyapunov_value_matches_rate_definition():
    rng = np.random.default_rng(0)
    A, P = _random_stable_mixture(rng, 2, 3)
    X = rng.normal(size=(5, 3))
    assert np.all(lyapunov_value(X, np.zeros(3), P) > 0)


# -- the off-data field (``off_data="contract"``, ds.base.OffDataField) ----------------------
from stableds import LPVDS, SEDS, rollout  # noqa: E402
from stableds.data import load_builtin  # noqa: E402
from stableds.ds import base  # noqa: E402
from stableds.ds.base import (  # noqa: E402
    OFF_DATA_CORE,
    OFF_DATA_NEAR_SHARE,
    OFF_DATA_WIDTH,
    constant_off_data_rate,
    off_data_field,
    off_data_near_rate,
    off_data_rate,
    off_data_weight,
    support_points,
)
from stableds.exceptions import ModelFileError  # noqa: E402
from stableds.io import model_from_json, model_to_json  # noqa: E402
from stableds.metrics import arrival_times, grid_starts  # noqa: E402


def _curve(n: int = 400) -> np.ndarray:
    s = np.linspace(0.0, 1.0, n)
    return np.column_stack([30.0 * np.cos(3 * s), 20.0 * np.sin(2 * s)])


def _support(X):
    scale = float(np.sqrt(np.mean(np.sum(X ** 2, axis=1))))
    return support_points(X, np.zeros(2), scale)


@pytest.mark.parametrize("max_points", [None, 20])
def test_support_points_cover_every_training_point(monkeypatch, max_points):
    if max_points is not None:   # fewer points than the rule asks for: widths grow instead
        monkeypatch.setattr(base, "OFF_DATA_MAX_POINTS", max_points)
    X = _curve()
    pts, widths = _support(X)
    assert 1 <= len(pts) < len(X) and widths.shape == (len(pts),)
    if max_points is not None:
        assert len(pts) == max_points
    dist = np.linalg.norm(X[:, None] - pts[None], axis=2) / widths[None]
    assert dist.min(axis=1).max() <= 1 + 1e-9
    assert off_data_weight(X, pts, widths).max() < 3e-3


def test_support_widths_narrow_towards_the_target():
    X = _curve()
    pts, widths = _support(X)
    r = np.linalg.norm(pts, axis=1)
    scale = float(np.sqrt(np.mean(np.sum(X ** 2, axis=1))))
    np.testing.assert_allclose(widths, OFF_DATA_WIDTH * np.maximum(r, OFF_DATA_CORE * scale))


def test_the_tube_width_is_read_when_the_field_is_built(monkeypatch):
    # a study that sets OFF_DATA_WIDTH (bench_pose --tube-widths) must reach the fit: the
    # default is read at call time, not bound at import
    X = _curve()
    narrow, _ = _support(X)
    monkeypatch.setattr(base, "OFF_DATA_WIDTH", 4 * OFF_DATA_WIDTH)
    wide, widths = _support(X)
    assert len(wide) < len(narrow)
    r = np.linalg.norm(wide, axis=1)
    scale = float(np.sqrt(np.mean(np.sum(X ** 2, axis=1))))
    np.testing.assert_allclose(widths, 4 * OFF_DATA_WIDTH * np.maximum(r, OFF_DATA_CORE * scale))
    field = base.off_data_field(X, -X, np.zeros(2), margin=1e-3)
    assert len(field.points) == len(wide)


def test_off_data_weight_vanishes_on_the_data_and_is_one_far_away():
    X = _curve()
    pts, widths = _support(X)
    assert off_data_weight(X, pts, widths).max() < 3e-3
    far = X + np.array([0.0, 15.0 * widths.max()])
    assert off_data_weight(far, pts, widths).min() > 0.999
    # Monotone in the distance along a ray leaving the data.
    ray = X[200] + np.outer(np.linspace(0, 10 * widths.max(), 30), [0.0, -1.0])
    beta = off_data_weight(ray, pts, widths)
    assert np.all(np.diff(beta) >= -1e-12) and beta[-1] > 0.99


@pytest.mark.parametrize("min_eig", [1.0, 1e-3])
def test_off_data_system_meets_the_margin_for_any_p(min_eig):
    rng = np.random.default_rng(1)
    X = _curve()
    X_dot = -0.01 * X   # slow data: the margin, not the data's rate, sets ρ
    Q, _ = np.linalg.qr(rng.normal(size=(2, 2)))
    P = Q @ np.diag([min_eig, 2.0]) @ Q.T
    margin = 0.5
    far = off_data_field(X, X_dot, np.zeros(2), margin=margin, P=P)
    A0 = -far.rate * np.eye(2)
    assert np.linalg.eigvalsh(A0.T @ P + P @ A0).max() <= -margin * (1 - 1e-12)
    assert far.rate >= margin / min_eig


@pytest.fixture(scope="module")
def sshape():
    demos = load_builtin("sshape2d")
    return demos.subset(range(min(3, demos.n_demos)))


@pytest.fixture(scope="module", params=["seds", "lpvds"])
def fitted_pair(request, sshape):
    """The same model with and without the off-data field (the blend is added after the fit,
    so the learned mixtures are identical)."""
    def make(off_data):
        if request.param == "seds":
            return SEDS(n_components=3, off_data=off_data).fit(sshape)
        return LPVDS(n_components=3, off_data=off_data).fit(sshape)
    return make("contract"), make("mixture")


def test_off_data_field_keeps_the_fit_and_takes_over_far_away(fitted_pair, sshape):
    blended, plain = fitted_pair
    np.testing.assert_array_equal(blended.A_, plain.A_)
    F, F0 = blended.predict(sshape.X), plain.predict(sshape.X)
    scale = np.sqrt(np.mean(np.sum(sshape.X_dot ** 2, axis=1)))
    assert np.abs(F - F0).max() < 5e-3 * scale
    far = blended.off_data_field_
    x = sshape.attractor + 50.0 * far.widths.max() * np.array([1.0, -0.5])
    rho = off_data_rate(np.linalg.norm(x - blended.attractor_), far.rate, far.speed,
                        far.near_rate)
    np.testing.assert_allclose(blended.predict(x), -rho * (x - blended.attractor_), rtol=1e-9)
    assert plain.off_data_field_ is None


def test_off_data_field_is_in_the_certificate(fitted_pair):
    blended, plain = fitted_pair
    cert, cert0 = blended.stability_certificate(), plain.stability_certificate()
    far = blended.off_data_field_
    # −ρI and, where the rate varies with the distance, −ρ_near·I join the systems.
    extra = 2 if far.fastest_rate > far.rate else 1
    assert cert.holds and len(cert.max_eigs) == len(cert0.max_eigs) + extra
    assert cert.rate <= cert0.rate * (1 + 1e-12)
    # A far system slower than the mixture's margin would lower the certified rate.
    slow = model_from_json(model_to_json(blended))
    slow.off_data_rate_ = 1e-3 * slow.off_data_rate_
    slow._after_load()
    assert slow.stability_certificate().rate < cert.rate


def test_measured_arrival_of_fitted_models_never_exceeds_the_bound(fitted_pair, sshape):
    blended, _ = fitted_pair
    cert = blended.stability_certificate()
    starts = grid_starts(sshape, n_per_dim=5)
    tol = 1e-2 * float(np.linalg.norm(starts - sshape.attractor, axis=1).max())
    bound = cert.time_to_reach(starts, tol)
    dt = sshape.dt / 4
    res = rollout(blended, starts, dt=dt, max_steps=int(np.ceil(bound.max() / dt)) + 10, tol=tol)
    measured = arrival_times(res, tol)
    assert np.all(np.isfinite(measured))
    assert np.all(measured <= bound + dt)


def test_model_files_keep_the_off_data_field_and_old_files_load_without_it(fitted_pair, sshape):
    import json

    blended, plain = fitted_pair
    again = model_from_json(model_to_json(blended))
    np.testing.assert_array_equal(again.predict(sshape.X), blended.predict(sshape.X))
    doc = json.loads(model_to_json(blended))
    old = json.loads(model_to_json(plain))
    # A file written before the setting existed: no off_data setting, no off_data fields.
    del old["params"]["off_data"]
    for name in ("off_data_points_", "off_data_widths_", "off_data_rate_"):
        del old["state"][name]
    legacy = model_from_json(json.dumps(old))
    assert legacy.off_data == "mixture" and legacy.off_data_field_ is None
    np.testing.assert_array_equal(legacy.predict(sshape.X), plain.predict(sshape.X))
    # An edited file: the blend's rate must stay positive.
    doc["state"]["off_data_rate_"] = -1.0
    with pytest.raises(ModelFileError, match="off_data"):
        model_from_json(json.dumps(doc))


def test_off_data_rate_moves_at_the_demos_speed_between_its_two_rates():
    r = np.geomspace(1e-4, 1e4, 200)
    rho = off_data_rate(r, 0.5, 2.0, 40.0)
    assert np.all((rho >= 0.5) & (rho <= 40.0))
    middle = (r > 2.0 / 40.0) & (r < 2.0 / 0.5)
    np.testing.assert_allclose(rho[middle] * r[middle], 2.0)       # the RMS speed
    np.testing.assert_allclose(rho[r > 4.0], 0.5)
    np.testing.assert_allclose(rho[r < 0.05], 40.0)
    assert np.all(np.diff(rho) <= 0)                                # slower further out
    # No speed (files written before it existed): the constant rate.
    np.testing.assert_array_equal(off_data_rate(r, 0.5, 0.0, 0.0), np.full_like(r, 0.5))


def test_off_data_near_rate_is_the_demos_own_rate_near_the_target():
    # Demos of ẋ = −k x: every training point has ‖ẋ‖ / ‖x‖ = k, far above the RMS rule.
    t = np.linspace(0, 1, 200)[:, None]
    X = np.hstack([np.exp(-5 * t) * 10, np.zeros_like(t)])
    far = off_data_field(X, -5 * X, np.zeros(2), margin=1e-3)
    np.testing.assert_allclose(far.near_rate, 5.0, rtol=1e-9)
    assert far.rate <= far.near_rate and far.fastest_rate == far.near_rate


def test_third_session_files_load_with_the_constant_off_data_rate(fitted_pair, sshape):
    import json

    blended, _ = fitted_pair
    doc = json.loads(model_to_json(blended))
    for name in ("off_data_speed_", "off_data_near_rate_"):
        del doc["state"][name]
    old = model_from_json(json.dumps(doc))
    far = old.off_data_field_
    assert far.speed == 0.0 and far.fastest_rate == far.rate
    x = sshape.attractor + 50.0 * far.widths.max() * np.array([1.0, -0.5])
    np.testing.assert_allclose(old.predict(x), -far.rate * (x - old.attractor_), rtol=1e-9)
    # A near rate below the rate is an edited file.
    doc = json.loads(model_to_json(blended))
    doc["state"]["off_data_near_rate_"] = 0.5 * doc["state"]["off_data_rate_"]
    with pytest.raises(ModelFileError, match="near rate"):
        model_from_json(json.dumps(doc))


def test_constant_off_data_rate_drops_the_distance_dependence(fitted_pair, sshape):
    blended, plain = fitted_pair
    far = blended.off_data_field_
    assert far.speed > 0 and far.fastest_rate > far.rate  # the default varies with distance
    const = model_from_json(model_to_json(blended))
    constant_off_data_rate(const)
    got = const.off_data_field_
    assert got.speed == 0.0 and got.fastest_rate == got.rate == far.rate
    # near the target, off the data, the field contracts at ρ instead of up to ρ_near
    x = sshape.attractor + 0.5 * far.speed / far.near_rate * np.array([0.6, -0.8])
    assert off_data_weight(x[None], far.points, far.widths)[0] == 1.0  # off the data
    e = x - const.attractor_
    rho = off_data_rate(np.linalg.norm(e), far.rate, far.speed, far.near_rate)
    assert rho == far.near_rate > far.rate
    np.testing.assert_allclose(const.predict(x), -far.rate * e)
    np.testing.assert_allclose(blended.predict(x), -rho * e)
    # one system less in the certificate (−ρ_near·I), which still holds; files keep it
    cert = const.stability_certificate()
    assert cert.holds and len(cert.max_eigs) == len(blended.stability_certificate().max_eigs) - 1
    back = model_from_json(model_to_json(const))
    X = sshape.X[::40]
    np.testing.assert_array_equal(back.predict(X), const.predict(X))
    # a model without an off-data field is left as it is
    before = plain.predict(X)
    constant_off_data_rate(plain)
    np.testing.assert_array_equal(plain.predict(X), before)


def test_fitted_near_rate_is_the_mixtures_own_rate_near_the_target(fitted_pair, sshape):
    # off the data the field never approaches the target faster than the fitted field does
    # on the training points nearest it (the plain model has the same mixture)
    blended, plain = fitted_pair
    r = np.linalg.norm(sshape.X - sshape.attractor, axis=1)
    near = sshape.X[np.argsort(r, kind="stable")[:int(np.ceil(OFF_DATA_NEAR_SHARE * len(r)))]]
    far = blended.off_data_field_
    expected = off_data_near_rate(near, plain.predict(near), sshape.attractor, far.rate)
    assert far.near_rate == pytest.approx(expected, rel=1e-9)
    demos_rate = off_data_near_rate(near, sshape.X_dot[np.argsort(r, kind="stable")[
        :len(near)]], sshape.attractor, far.rate)
    assert far.near_rate != pytest.approx(demos_rate, rel=1e-6)  # not the demos' velocities
