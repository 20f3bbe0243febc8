"""SEDS' smoothing inside the solve (issue 17 item 5): the covariance floor of the
parametrization, parameters held during a continued solve, the floored warm start, the
generic search ``ds.base.smoothest_field`` and ``SEDS(temperature="auto")`` using them."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.optimize import approx_fprime

from stableds import SEDS
from stableds.data import load_lasa
from stableds.ds.base import (
    TEMPERATURE_ERROR_BUDGET,
    field_turn_excess,
    mixture_cache,
    mixture_velocity,
    resample_by_arc_length,
    smoothest_field,
    turn_step,
)
from stableds.optim.seds import (
    FarField,
    SedsLayout,
    feasible_initial_guess,
    floored_initial_guess,
    pack_parameters,
    seds_objective,
    solve_seds,
    unpack_parameters,
)


def _floor(K: int, d: int, seed: int) -> np.ndarray:
    F = np.random.default_rng(seed).normal(size=(K, d, d)) * 0.4
    return F @ np.swapaxes(F, 1, 2)


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("far", [None, FarField(weight=0.05, spread=3.0, rate=0.7, cond_var=0.5)])
def test_the_floor_bounds_every_covariance_and_keeps_the_gradient_exact(d, far):
    K, reg = 3, 1e-3
    F = _floor(K, d, d)
    layout = SedsLayout(K, d, "mse", margin=(0.05, 0.1, 0.2), reg=reg, far=far,
                        size_scale=1.0, temperature=1.5, cov_floor=F)
    rng = np.random.default_rng(d)
    theta = rng.normal(size=layout.size)
    theta[layout.blocks()["L"]] -= 4.0  # L Lᵀ tiny: Σ_x sits on its floor
    p = unpack_parameters(theta, layout)
    gap = np.linalg.eigvalsh(p.cov_x - F - reg * np.eye(d))
    assert np.all(gap >= -1e-12) and gap.min() < 1e-3
    # The margins grow with the floored Σ_x and still hold exactly.
    sym = np.linalg.eigvalsh(p.A + np.swapaxes(p.A, 1, 2)).max(axis=1)
    assert np.all(sym <= -layout.margins_for(p.cov_x) * (1 - 1e-9))
    # pack inverts unpack under the same floor, and refuses a Σ_x below it.
    q = unpack_parameters(pack_parameters(p, layout), layout)
    np.testing.assert_allclose(q.cov_x, p.cov_x, atol=1e-10)
    with pytest.raises(ValueError, match="cov_x"):
        pack_parameters(replace(p, cov_x=p.cov_x - F), layout)
    X, V = rng.normal(size=(40, d)), rng.normal(size=(40, d))
    _, g = seds_objective(theta, layout, X, V)
    num = approx_fprime(theta, lambda t: seds_objective(t, layout, X, V)[0], 1e-6)
    assert np.allclose(g, num, atol=2e-5 * max(1.0, np.abs(num).max()))


def _problem(seed: int = 0, K: int = 3, d: int = 2):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(120, d))
    V = -X @ np.array([[1.0, 0.6], [-0.6, 1.0]])[:d, :d].T + 0.1 * rng.normal(size=(120, d))
    means = rng.normal(size=(K, 2 * d))
    covs = np.stack([np.eye(2 * d) * 0.5 + 0.1 * np.ones((2 * d, 2 * d))] * K)
    init = feasible_initial_guess(np.full(K, 1.0 / K), means, covs, 0.05, 1e-4)
    return X, V, init


def test_held_parameters_stay_and_the_floor_holds_in_the_solution():
    X, V, init = _problem()
    K, d = init.means.shape
    floor = 0.8
    start = floored_initial_guess(init, floor, 0.05, 1e-4)
    res = solve_seds(X, V, start, objective="mse", margin=0.05, reg=1e-4, max_iter=200,
                     cov_floor=np.broadcast_to(floor * np.eye(d), (K, d, d)),
                     fixed=("weights", "means"))
    assert res.value < res.initial_value
    np.testing.assert_array_equal(res.params.means, start.means)
    np.testing.assert_allclose(res.params.weights, start.weights, rtol=1e-12)
    assert np.linalg.eigvalsh(res.params.cov_x).min() >= floor + 1e-4 - 1e-9
    # Nothing held: the means move.
    free = solve_seds(X, V, start, objective="mse", margin=0.05, reg=1e-4, max_iter=200)
    assert np.abs(free.params.means - start.means).max() > 1e-3
    with pytest.raises(ValueError, match="fixed must name"):
        solve_seds(X, V, start, objective="mse", margin=0.05, reg=1e-4, fixed=("A",))


def test_floored_initial_guess_raises_only_the_narrow_directions():
    _, _, init = _problem(seed=3)
    d = init.means.shape[1]
    lam = np.linalg.eigvalsh(init.cov_x)
    floor = float(np.median(lam))  # some directions below it, some above
    out = floored_initial_guess(init, floor, 0.05, 1e-4, size_scale=1.0)
    new = np.linalg.eigvalsh(out.cov_x)
    np.testing.assert_allclose(new, np.maximum(lam, floor + 2e-4), rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(out.means, init.means)
    np.testing.assert_array_equal(out.weights, init.weights)
    # Feasible under the floor (the size-grown margins included): packs without error.
    K = len(init.weights)
    layout = SedsLayout(K, d, "mse", margin=0.05, reg=1e-4, size_scale=1.0,
                        cov_floor=np.broadcast_to(floor * np.eye(d), (K, d, d)))
    pack_parameters(out, layout)


class _Demos:
    length_unit = None

    def __init__(self, path):
        self.positions = [path]


def _line_fields(variances):
    """Two components on a straight path whose systems differ by 60°, one cache per
    variance (small: a step-shaped switch)."""
    c, s = np.cos(np.pi / 3), np.sin(np.pi / 3)
    A = np.stack([-np.eye(2), -np.array([[c, -s], [s, c]])])
    means = np.array([[-5.0, 0.0], [5.0, 0.0]])
    x_star = np.array([40.0, 0.0])
    b = -np.einsum("kij,j->ki", A, x_star)
    path = resample_by_arc_length(np.array([[-20.0, 0.0], [20.0, 0.0]]), 0.4)
    return [(v, mixture_cache(np.array([0.5, 0.5]), means, np.stack([v * np.eye(2)] * 2), A, b))
            for v in variances], path, x_star


def test_smoothest_field_takes_the_first_smooth_candidate_within_the_budget():
    cands, path, x_star = _line_fields([0.3, 3.0, 30.0, 300.0])
    demos = _Demos(path)
    step_paths = [resample_by_arc_length(path, 0.4)]
    turns = [field_turn_excess(lambda P, c=c: mixture_velocity(P, c), step_paths, x_star)[0]
             for _, c in cands]
    assert turns[0] > 0 and turns[2] == 0  # the sharp switch fails, a wide one passes
    first_pass = next(v for (v, _), n in zip(cands, turns, strict=True) if n == 0)
    # Velocities every field matches: the error budget does not bind.
    X = path
    V = mixture_velocity(X, cands[0][1])
    built = []

    def lazy():
        for v, c in cands:
            built.append(v)
            yield v, c
    got = smoothest_field(lazy(), X, V, x_star, demos, default=None)
    # The reference's velocities are matched exactly by it, so the budget (5 % of its error,
    # zero) excludes every other candidate: the fewest failing steps among those allowed is
    # the reference itself.
    assert got == 0.3
    # Velocities matched equally by all (the budget open): the first that passes, and the
    # candidates after it are never built.
    far = V + 1e3
    built.clear()
    assert smoothest_field(lazy(), X, far, x_star, demos, default=None) == first_pass
    assert built == [v for v, _ in cands][:built.index(first_pass) + 1]
    # No paths: the default, nothing built.
    built.clear()
    assert smoothest_field(lazy(), X, far, x_star, None, default="none") == "none"
    assert built == []


def _turns_and_error(model, demos):
    """The fit's own check on the stored field: failing steps, and the mean training
    velocity error (1/N) Σ ‖f(x_n) − ẋ_n‖."""
    paths = [resample_by_arc_length(np.asarray(p, dtype=float),
                                    turn_step(demos.positions, demos.length_unit))
             for p in demos.positions]
    cache = mixture_cache(model.weights_, model.means_, model.covariances_, model.A_,
                          model.b_, temperature=model.temperature_)
    n_over = field_turn_excess(lambda P: mixture_velocity(P, cache), paths,
                               model.attractor_)[0]
    error = float(np.mean(np.linalg.norm(mixture_velocity(demos.X, cache) - demos.X_dot,
                                         axis=1)))
    return n_over, error


@pytest.mark.filterwarnings("ignore::stableds.exceptions.ConvergenceWarning")
def test_auto_smooths_a_sharp_seds_fit_inside_the_solve_within_the_budget():
    demos = load_lasa("Angle", subsample=10)
    plain = SEDS(n_components=6, max_iter=300, temperature=1.0).fit(demos)
    smooth = SEDS(n_components=6, max_iter=300, covariance_floor="auto").fit(demos)
    # The default keeps the fit (no floor).
    default = SEDS(n_components=6, max_iter=300).fit(demos)
    np.testing.assert_array_equal(default.covariances_, plain.covariances_)
    n_plain, e_plain = _turns_and_error(plain, demos)
    n_smooth, e_smooth = _turns_and_error(smooth, demos)
    assert n_plain > 0 and n_smooth == 0
    assert e_smooth <= (1.0 + TEMPERATURE_ERROR_BUDGET) * e_plain
    assert smooth.n_iter_ > plain.n_iter_  # solved again
    # The floor widened the narrowest components (the certificate does not depend on them).
    K = smooth.n_components_
    assert (np.linalg.eigvalsh(smooth.covariances_[:K]).min()
            > np.linalg.eigvalsh(plain.covariances_[:K]).min())
    assert smooth.stability_certificate().holds


@pytest.mark.filterwarnings("ignore::stableds.exceptions.ConvergenceWarning")
def test_the_floor_setting_is_checked():
    with pytest.raises(ValueError, match="covariance_floor"):
        SEDS(covariance_floor="on").fit(load_lasa("CShape", subsample=20))


@pytest.mark.filterwarnings("ignore::stableds.exceptions.ConvergenceWarning")
def test_auto_keeps_a_fit_that_passes_unchanged():
    demos = load_lasa("CShape", subsample=10)
    plain = SEDS(n_components=6, max_iter=300, temperature=1.0).fit(demos)
    auto = SEDS(n_components=6, max_iter=300, covariance_floor="auto").fit(demos)
    assert _turns_and_error(plain, demos)[0] == 0
    assert auto.n_iter_ == plain.n_iter_ and auto.temperature_ == 1.0
    np.testing.assert_array_equal(auto.A_, plain.A_)
    np.testing.assert_array_equal(auto.covariances_, plain.covariances_)
