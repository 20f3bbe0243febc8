"""The off-data weight's truncated kernel sum (math.kernel_sum, ds.base.off_data_index).

β_c = exp(−G·S_c) with S_c the kernel sum cut off at c widths must stay within
OFF_DATA_TOLERANCE of the full sum's β everywhere (on the data, beside it, far from it, in 1–4
dimensions), the one-point and batch paths must agree, and the field it blends must keep the
certificate (V̇ ≤ −λV at every point, whatever β is).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stableds import LPVDS, SEDS, Demonstrations
from stableds.data import load_builtin
from stableds.ds import base
from stableds.ds.base import (
    OFF_DATA_GAIN,
    OFF_DATA_TOLERANCE,
    mixture_velocity,
    off_data_rate,
    off_data_weight,
    support_points,
)
from stableds.io import model_from_json, model_to_json
from stableds.math import kernel_sum
from stableds.math.kernel_sum import kernel_sum_index, kernel_sum_one, kernel_sums
from stableds.math.lyapunov import lyapunov_derivative

# Rounding of the exponents (of order ε·‖x‖²/h² with ‖x‖/h ≲ 10³ here) on top of the bound.
ROUNDING = 1e-11


def full_sum(X: np.ndarray, points: np.ndarray, widths: np.ndarray) -> np.ndarray:
    """S(x) over every centre, from the differences (no expansion, no cut-off)."""
    sq = np.sum((X[:, None, :] - points[None]) ** 2, axis=2)
    return np.exp(-sq / (2.0 * widths ** 2)).sum(axis=1)


def _curve_support(d: int, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Support points of a random curve ending at the origin, as a fit makes them."""
    rng = np.random.default_rng(seed)
    s = np.linspace(1.0, 0.0, n)[:, None]
    X = s * rng.normal(size=d) * 30.0 + np.sin(np.pi * s) * rng.normal(size=d) * 10.0
    scale = float(np.sqrt(np.mean(np.sum(X ** 2, axis=1))))
    return support_points(X, np.zeros(d), scale)


def _queries(points: np.ndarray, widths: np.ndarray, rng: np.random.Generator,
             n: int) -> np.ndarray:
    """On the support points, a few widths beside them, on the cut-off, and far away."""
    d = points.shape[1]
    k = rng.integers(0, len(points), size=n)
    u = rng.normal(size=(n, d))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    reach = np.concatenate([np.zeros(n // 4), rng.uniform(0, 4, n // 4),
                            rng.uniform(6, 9, n // 4), rng.uniform(20, 200, n - 3 * (n // 4))])
    return points[k] + u * (reach * widths[k])[:, None]


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), d=st.integers(1, 4), n=st.integers(20, 400))
def test_truncated_weight_is_within_the_bound_of_the_full_sum(seed, d, n):
    points, widths = _curve_support(d, n, seed)
    X = _queries(points, widths, np.random.default_rng(seed + 1), 200)
    exact = np.exp(-OFF_DATA_GAIN * full_sum(X, points, widths))
    beta = off_data_weight(X, points, widths)
    # β_c ≥ β (the truncated sum is smaller) and β_c − β ≤ G·M·e^(−c²/2) = OFF_DATA_TOLERANCE.
    assert np.all(beta - exact >= -ROUNDING)
    assert np.all(beta - exact <= OFF_DATA_TOLERANCE + ROUNDING)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), d=st.integers(1, 4), m=st.integers(1, 300),
       tolerance=st.sampled_from([1e-3, 1e-9, 1e-14]))
def test_truncated_sum_bound_holds_for_any_widths(seed, d, m, tolerance):
    rng = np.random.default_rng(seed)
    points = rng.normal(size=(m, d)) * 5.0
    widths = np.exp(rng.uniform(-3.0, 1.0, size=m))     # widths over a factor of 50
    index = kernel_sum_index(points, widths, tolerance=tolerance)
    X = np.vstack([_queries(points, widths, rng, 120), rng.normal(size=(30, d)) * 20.0])
    S = full_sum(X, points, widths)
    gap = S - kernel_sums(X, index)
    # Exponents from ‖x‖² − 2xᵀp + ‖p‖² (the dense path) round by ~ε(‖x‖² + ‖p‖²)/2h².
    r2 = np.sum(X ** 2, axis=1) + np.max(np.sum(points ** 2, axis=1))
    rounding = 1e-15 * (1.0 + S * r2 * index.inv.max())
    assert np.all(gap >= -rounding) and np.all(gap <= tolerance + rounding)
    assert index.floor * m == pytest.approx(tolerance) or index.cutoff == 0.0
    assert (index.grid is None) == (d > kernel_sum.GRID_MAX_DIMS)


@pytest.mark.parametrize("grid_one_point", [True, False])
@pytest.mark.parametrize("d", [2, 3])
def test_one_point_path_equals_the_batch_path(monkeypatch, grid_one_point, d):
    if grid_one_point:    # the cell look-up even for few centres
        monkeypatch.setattr(kernel_sum, "ONE_POINT_GRID_MIN", 0)
    points, widths = _curve_support(d, 300, seed=d)
    index = kernel_sum_index(points, widths, tolerance=1e-10)
    X = _queries(points, widths, np.random.default_rng(3), 300)
    batch = kernel_sums(X, index)
    one = np.array([kernel_sum_one(x, index) for x in X])
    np.testing.assert_allclose(one, batch, rtol=1e-10, atol=ROUNDING)
    # Far points have no centre within its cut-off: zero on both paths (up to the rounding of
    # e^(−c²/2), 1e-26 here).
    far = X[batch < 1e-20]
    assert len(far) and all(kernel_sum_one(x, index) < 1e-20 for x in far)


def test_truncated_sum_is_continuous_across_cells():
    """S_c has no jumps where a centre enters a cell's list: along a fine line through the
    support, consecutive values differ by at most the kernel's slope times the step."""
    points, widths = _curve_support(2, 300, seed=5)
    index = kernel_sum_index(points, widths, tolerance=1e-6)   # a large floor, to show jumps
    a, b = points.min(axis=0) - widths.max(), points.max(axis=0) + widths.max()
    t = np.linspace(0.0, 1.0, 20_001)[:, None]
    line = a + t * (b - a)
    S = kernel_sums(line, index)
    step = float(np.linalg.norm(b - a)) / 20_000
    # |d/dx exp(−r²/2h²)| ≤ e^(−1/2)/h: the sum moves by at most Σ_m step·e^(−1/2)/h_m.
    assert np.abs(np.diff(S)).max() <= step * np.exp(-0.5) * np.sum(1.0 / widths) * 1.01
    assert np.abs(np.diff(S)).max() <= 0.1 * S.max()


def test_kernel_sum_index_refuses_bad_input():
    with pytest.raises(ValueError, match="tolerance"):
        kernel_sum_index(np.zeros((2, 2)), np.ones(2), tolerance=0.0)
    with pytest.raises(ValueError, match="widths"):
        kernel_sum_index(np.zeros((2, 2)), np.array([1.0, -1.0]), tolerance=1e-9)
    with pytest.raises(ValueError, match="one width per point"):
        kernel_sum_index(np.zeros((2, 2)), np.ones(3), tolerance=1e-9)


# -- fitted models ---------------------------------------------------------------------------
def _demos_3d() -> Demonstrations:
    rng = np.random.default_rng(0)
    t = np.linspace(0.0, 1.0, 120)[:, None]
    pos = [(1 - t) ** 2 * (rng.normal(size=3) * 0.3 + [1.0, 0.5, -0.4])
           + np.sin(np.pi * t) * (1 - t) * [0.0, 0.3, 0.2] for _ in range(3)]
    return Demonstrations.from_arrays(pos, dt=0.02, attractor=np.zeros(3))


@pytest.fixture(scope="module", params=["seds-2d", "lpvds-2d", "lpvds-3d"])
def fitted(request):
    if request.param == "lpvds-3d":
        demos = _demos_3d()
        return LPVDS(n_components=2).fit(demos), demos
    demos = load_builtin("sshape2d")
    demos = demos.subset(range(min(3, demos.n_demos)))
    if request.param == "seds-2d":
        return SEDS(n_components=3).fit(demos), demos
    return LPVDS(n_components=3).fit(demos), demos


def _starts(model, demos: Demonstrations, n: int) -> np.ndarray:
    far = model.off_data_field_
    rng = np.random.default_rng(7)
    lo, hi = demos.X.min(axis=0), demos.X.max(axis=0)
    box = lo - 0.5 * (hi - lo) + rng.random((n, demos.X.shape[1])) * 2.0 * (hi - lo)
    return np.vstack([demos.X[::7], _queries(far.points, far.widths, rng, n), box])


def test_fitted_field_equals_the_full_sum_blend_within_the_bound(fitted):
    model, demos = fitted
    X = _starts(model, demos, 300)
    far = model.off_data_field_
    beta = np.exp(-OFF_DATA_GAIN * full_sum(X, far.points, far.widths))
    plain = dict(model._cache)
    plain["off_data"] = None
    mix = mixture_velocity(X, plain)
    contract = -_rho(far, X - model.attractor_)[:, None] * (X - model.attractor_)
    reference = mix + beta[:, None] * (contract - mix)
    F = model.predict(X)
    gap = np.linalg.norm(contract - mix, axis=1)
    err = np.linalg.norm(F - reference, axis=1)
    assert np.all(err <= (OFF_DATA_TOLERANCE + ROUNDING) * gap + 1e-12 * np.abs(F).max())
    one = np.vstack([model.predict(x) for x in X[::5]])
    np.testing.assert_allclose(one, F[::5], rtol=1e-9, atol=1e-12 * np.abs(F).max())


def test_one_point_paths_of_a_model_agree(fitted, monkeypatch):
    """The one product over every support point (few points) and the cell look-up (many)
    give the batch's velocities; far away both return A_0(x − x*) exactly."""
    model, demos = fitted
    X = _starts(model, demos, 60)
    F = model.predict(X)
    monkeypatch.setattr(base, "ONE_POINT_GRID_MIN", 0)
    grid = model_from_json(model_to_json(model))
    assert grid._cache["one_point"] is None and model._cache["one_point"] is not None
    scale = np.abs(F).max()
    for m in (model, grid):
        one = np.vstack([m.predict(x) for x in X])
        np.testing.assert_allclose(one, F, rtol=1e-9, atol=1e-12 * scale)
    far = model.off_data_field_
    x = model.attractor_ + 100.0 * far.widths.max()
    for m in (model, grid):
        e = x - model.attractor_
        np.testing.assert_array_equal(m.predict(x), -_rho(far, e) * e)


def test_model_file_round_trip_predicts_identically(fitted):
    model, demos = fitted
    X = _starts(model, demos, 100)
    again = model_from_json(model_to_json(model))
    np.testing.assert_array_equal(again.predict(X), model.predict(X))
    for x in X[::10]:
        np.testing.assert_array_equal(again.predict(x), model.predict(x))


def test_truncated_field_keeps_the_certified_rate(fitted):
    """The certificate is computed from the blended systems alone; the field actually
    evaluated (truncated β, on and off the data, where β is exactly 1) meets its rate."""
    model, demos = fitted
    cert = model.stability_certificate()
    assert cert.holds and cert.rate > 0
    X = _starts(model, demos, 400)
    X = X[np.linalg.norm(X - model.attractor_, axis=1) > 1e-9]
    P = cert.P
    P_ = np.eye(X.shape[1]) if P is None else P
    e = X - model.attractor_
    V = np.einsum("ni,ij,nj->n", e, P_, e)
    Vdot = lyapunov_derivative(X, model.predict(X), model.attractor_, P)
    assert np.all(Vdot <= -cert.rate * V * (1 - 1e-9))
    # The certificate does not depend on the cut-off: the same with a far looser tolerance.
    loose = model_from_json(model_to_json(model))
    loose_index = kernel_sum_index(loose._cache["off_data"][0].points,
                                   loose.off_data_widths_, tolerance=1e-2)
    loose._cache["off_data"] = (loose_index, *loose._cache["off_data"][1:])
    Vdot_loose = lyapunov_derivative(X, loose.predict(X), model.attractor_, P)
    assert np.all(Vdot_loose <= -cert.rate * V * (1 - 1e-9))
    assert loose.stability_certificate().rate == cert.rate


def test_off_data_tolerance_sets_the_cut_off(fitted):
    model, _ = fitted
    index = model._cache["off_data"][0]
    M = len(model.off_data_points_)
    assert index.tolerance == pytest.approx(OFF_DATA_TOLERANCE / OFF_DATA_GAIN)
    assert OFF_DATA_GAIN * M * np.exp(-0.5 * index.cutoff ** 2) == pytest.approx(
        OFF_DATA_TOLERANCE)


def _rho(far, E):
    """ρ(x) of the off-data field at the offsets E = x − x* (n, d) or (d,)."""
    return off_data_rate(np.linalg.norm(E, axis=-1), far.rate, far.speed, far.near_rate)
