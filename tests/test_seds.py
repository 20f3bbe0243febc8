"""SEDS: parametrization, gradients, initialization, certificate, fitting and bad input."""

from __future__ import annotations

import warnings
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import approx_fprime

from stableds.demos import Demonstrations
from stableds.ds.base import mixture_cache, mixture_velocity
from stableds.ds.seds import (
    MIN_RESPONSIBILITY_SHARE,
    SEDS,
    SEDS_INWARD_RATE_PER_DURATION,
    SEDS_OUTWARD_RATE_PER_DURATION,
    SEDS_RATE_PER_DURATION,
    SELECT_PATIENCE,
    _candidate_ks,
    _thinning_step,
)
from stableds.exceptions import ConvergenceWarning, DataError, SolverError
from stableds.io import model_from_json, model_to_json
from stableds.math.gaussian import gmm_log_likelihood, gmr_linear_parameters
from stableds.math.lyapunov import lyapunov_derivative
from stableds.optim.seds import (
    STALL_WINDOW,
    FarField,
    SedsLayout,
    SedsParams,
    SedsResult,
    StopReason,
    component_margins,
    drop_unused_components,
    feasible_initial_guess,
    joint_gaussians,
    pack_parameters,
    seds_bic,
    seds_n_parameters,
    seds_objective,
    solve_seds,
    unpack_parameters,
    with_far_field,
)
from stableds.rollout import rollout


# -- data --------------------------------------------------------------------------------------
def _spiral_demos(d: int = 2, n_demos: int = 3, T: int = 120, seed: int = 0,
                  attractor: np.ndarray | None = None) -> Demonstrations:
    """Trajectories of a stable linear-spiral system (a curved but QLF-learnable motion)."""
    rng = np.random.default_rng(seed)
    target = np.zeros(d) if attractor is None else np.asarray(attractor, float)
    A = -0.8 * np.eye(d)
    A[0, 1], A[1, 0] = 1.2, -1.2
    dt = 0.05
    pos = []
    for m in range(n_demos):
        x = rng.uniform(-1, 1, d) * 3 + 4 * np.eye(d)[m % d]
        traj = [x]
        for _ in range(T - 1):
            x = x + dt * (A @ x)
            traj.append(x)
        pos.append(np.array(traj) + target)
    return Demonstrations.from_arrays(pos, dt=dt, attractor=target, velocity_method="central")


@pytest.fixture(scope="module")
def demos2d() -> Demonstrations:
    return _spiral_demos()


@pytest.fixture(scope="module")
def model2d(demos2d: Demonstrations) -> SEDS:
    return SEDS(n_components=3, random_state=0).fit(demos2d)


def _brute_mse(params, X, V):
    """Independent GMR evaluation through the joint GMM (math.gaussian)."""
    jm, jc = joint_gaussians(params)
    mu_x, cov_x, A, b = gmr_linear_parameters(jm, jc, X.shape[1])
    logw = np.log(params.weights) + np.stack(
        [_logpdf(X, mu_x[k], cov_x[k]) for k in range(len(A))], axis=1)
    gam = np.exp(logw - logw.max(axis=1, keepdims=True))
    gam /= gam.sum(axis=1, keepdims=True)
    F = sum(gam[:, k:k + 1] * (X @ A[k].T + b[k]) for k in range(len(A)))
    return 0.5 * np.mean(np.sum((F - V) ** 2, axis=1))


def _logpdf(X, mu, S):
    d = len(mu)
    diff = X - mu
    sol = np.linalg.solve(S, diff.T).T
    return -0.5 * (np.sum(diff * sol, axis=1) + np.linalg.slogdet(S)[1] + d * np.log(2 * np.pi))


# -- objective and gradient ----------------------------------------------------------------------
FAR = FarField(weight=0.05, spread=3.0, rate=0.7, cond_var=0.5)


@pytest.mark.parametrize("far", [None, FAR])
@pytest.mark.parametrize("objective", ["mse", "likelihood"])
@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("size_scale", [0.0, 2.0])
@pytest.mark.parametrize("temperature", [1.0, 2.5])
def test_gradient_matches_finite_differences(objective, d, far, size_scale, temperature):
    rng = np.random.default_rng(d)
    layout = SedsLayout(3, d, objective, margin=(0.05, 0.1, 0.2), reg=1e-3, far=far,
                        size_scale=size_scale, temperature=temperature)
    theta = 0.5 * rng.normal(size=layout.size)
    X, V = rng.normal(size=(40, d)), rng.normal(size=(40, d))
    J, g = seds_objective(theta, layout, X, V)
    num = approx_fprime(theta, lambda t: seds_objective(t, layout, X, V)[0], 1e-6)
    assert np.allclose(g, num, atol=2e-5 * max(1.0, np.abs(num).max()))


@pytest.mark.parametrize("far", [None, FAR])
@pytest.mark.parametrize("tau", [1.0, 3.0])
def test_mse_objective_is_the_error_of_the_tempered_field(far, tau):
    """The MSE is measured with the scheduling weights the model is evaluated with:
    ``ds.base.mixture_cache(..., temperature=τ)`` of the stored mixture, far field included."""
    rng = np.random.default_rng(7)
    layout = SedsLayout(3, 2, "mse", margin=0.05, reg=1e-3, far=far, temperature=tau)
    theta = 0.5 * rng.normal(size=layout.size)
    X, V = rng.normal(size=(60, 2)), rng.normal(size=(60, 2))
    J, _ = seds_objective(theta, layout, X, V)
    q = with_far_field(unpack_parameters(theta, layout), far)
    F = mixture_velocity(X, mixture_cache(q.weights, q.means, q.cov_x, q.A,
                                          np.zeros(q.means.shape), temperature=tau))
    assert J == pytest.approx(0.5 * np.mean(np.sum((F - V) ** 2, axis=1)), rel=1e-10)
    if tau != 1.0:
        J1, _ = seds_objective(theta, replace(layout, temperature=1.0), X, V)
        assert abs(J1 - J) > 1e-6 * J


@pytest.mark.parametrize("far", [None, FAR])
@pytest.mark.parametrize("objective", ["mse", "likelihood"])
def test_objective_matches_brute_force(objective, far):
    rng = np.random.default_rng(3)
    layout = SedsLayout(3, 2, objective, margin=0.05, reg=1e-3, far=far)
    theta = 0.5 * rng.normal(size=layout.size)
    X, V = rng.normal(size=(60, 2)), rng.normal(size=(60, 2))
    J, _ = seds_objective(theta, layout, X, V)
    # The brute force sees the fixed component as one more row of an ordinary joint GMM.
    params = with_far_field(unpack_parameters(theta, layout), far)
    assert params.weights.sum() == pytest.approx(1.0, abs=1e-12)
    if objective == "mse":
        assert J == pytest.approx(_brute_mse(params, X, V), rel=1e-10)
    else:
        jm, jc = joint_gaussians(params)
        ll = gmm_log_likelihood(np.hstack([X, V]), params.weights, jm, jc)
        assert J == pytest.approx(-np.mean(ll), rel=1e-10)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), d=st.integers(1, 3), K=st.integers(1, 4),
       objective=st.sampled_from(["mse", "likelihood"]), scale=st.floats(0.1, 1.5))
def test_parametrization_always_feasible(seed, d, K, objective, scale):
    margin = 0.03
    layout = SedsLayout(K, d, objective, margin=margin, reg=1e-4, size_scale=seed % 3)
    theta = scale * np.random.default_rng(seed).normal(size=layout.size)
    p = unpack_parameters(theta, layout)
    jm, jc = joint_gaussians(p)
    assert np.all(p.weights > 0) and np.all(p.weights <= 1)                     # (d)
    assert p.weights.sum() == pytest.approx(1.0, abs=1e-12)                      # (e)
    assert np.all(np.linalg.eigvalsh(p.cov_x) >= 1e-4 * (1 - 1e-6))
    assert np.all(np.linalg.eigvalsh(jc) > 0)                                    # (c)
    sym = p.A + np.swapaxes(p.A, 1, 2)
    grown = margin * (1 + (seed % 3) * np.trace(p.cov_x, axis1=1, axis2=2) / d)
    assert np.all(np.linalg.eigvalsh(sym).max(axis=1) <= -grown * (1 - 1e-9))   # (b)
    # (a): μ_ẋ = A μ_x in the attractor frame, i.e. b = μ_ẋ − A μ_x = −A x* = 0.
    _, _, A, b = gmr_linear_parameters(jm, jc, d)
    assert np.allclose(A, p.A, atol=1e-8 * max(1.0, np.abs(p.A).max()))
    assert np.allclose(b, 0.0, atol=1e-8 * max(1.0, np.abs(jm).max()))
    # pack inverts unpack (the model, not necessarily the vector: B's sign is free).
    q = unpack_parameters(pack_parameters(p, layout), layout)
    assert np.allclose(q.A, p.A, atol=1e-9 * max(1.0, np.abs(p.A).max()))
    assert np.allclose(q.cov_x, p.cov_x) and np.allclose(q.weights, p.weights)


def test_seed_parameter_counts_and_bic():
    assert seds_n_parameters(3, 2, "mse") == 3 * 19
    assert seds_n_parameters(3, 2, "likelihood") == 3 * 13
    # Likelihood: the seed's eq. 12, T·J + n_p/2·log T.
    assert seds_bic(0.5, 100, 2, 2, "likelihood") == pytest.approx(50 + 0.5 * 26 * np.log(100))
    # MSE: −log L̂ of Gaussian residuals with σ̂² = 2J/d, plus the same penalty.
    sigma2 = 2 * 0.5 / 2
    expected = 0.5 * 100 * 2 * (np.log(2 * np.pi * sigma2) + 1) + 0.5 * 38 * np.log(100)
    assert seds_bic(0.5, 100, 2, 2, "mse") == pytest.approx(expected)


def _brute_gaussian_bic(J, T, K, d):
    """−log L of T·d i.i.d. N(0, σ²) residuals whose squares sum to 2TJ, at the best σ²."""
    from scipy.optimize import minimize_scalar

    def nll(log_s2):
        s2 = np.exp(log_s2)
        return 0.5 * T * d * np.log(2 * np.pi * s2) + 2 * T * J / (2 * s2)

    best = minimize_scalar(nll, bounds=(-30, 30), method="bounded",
                           options={"xatol": 1e-10}).fun
    return best + 0.5 * seds_n_parameters(K, d, "mse") * np.log(T)


@settings(max_examples=25, deadline=None)
@given(J=st.floats(1e-4, 1e3), T=st.integers(10, 5000), K=st.integers(1, 8),
       d=st.integers(1, 4), c=st.floats(1e-3, 1e3))
def test_mse_bic_is_the_gaussian_bic_and_unit_free(J, T, K, d, c):
    assert seds_bic(J, T, K, d, "mse") == pytest.approx(_brute_gaussian_bic(J, T, K, d),
                                                        rel=1e-7, abs=1e-6)
    # Rescaling the velocities by c multiplies J by c²: every K's score moves by the same
    # constant, so the chosen K does not depend on the units (eq. 12 read literally does).
    shift = seds_bic(c * c * J, T, K, d, "mse") - seds_bic(J, T, K, d, "mse")
    assert shift == pytest.approx(0.5 * T * d * np.log(c * c), rel=1e-9, abs=1e-6)
    assert (seds_bic(c * c * J, T, K + 1, d, "mse") - seds_bic(c * c * J, T, K, d, "mse")
            == pytest.approx(seds_bic(J, T, K + 1, d, "mse") - seds_bic(J, T, K, d, "mse"),
                             rel=1e-9, abs=1e-6))


def _wave_demos(n_demos: int = 3, T: int = 150) -> Demonstrations:
    """A straight approach with 1.5 periods of a sideways wave: no single linear DS fits it."""
    pos = []
    for m in range(n_demos):
        s = np.linspace(0.0, 1.0, T)
        s = 3 * s ** 2 - 2 * s ** 3
        pos.append(np.column_stack([10 * (1 - s), 3 * (1 + 0.1 * m) * np.sin(3 * np.pi * s)]))
    return Demonstrations.from_arrays(pos, dt=0.02, attractor=np.zeros(2),
                                      velocity_method="central")


@pytest.mark.filterwarnings("ignore::stableds.exceptions.ConvergenceWarning")
def test_bic_lets_k_grow_only_where_it_helps():
    wave = SEDS(n_components="bic", k_range=(1, 6), random_state=0).fit(_wave_demos())
    chosen = min(wave.bic_scores_, key=wave.bic_scores_.get)
    # Components no training point belongs to are dropped after the solve. (Two linear
    # systems suffice for the wave at the MSE floor of 0.1 / T or less; it took 3 at 0.3 / T.)
    assert 2 <= wave.n_components_ <= chosen
    assert wave.bic_scores_[wave.n_components_] < wave.bic_scores_[1]
    # One linear DS plus 5 % velocity noise: extra components only fit noise.
    rng = np.random.default_rng(0)
    A = np.array([[-0.8, 1.2], [-1.2, -0.8]])
    X = rng.uniform(-5, 5, size=(400, 2))
    V = X @ A.T
    V = V + 0.05 * np.sqrt(np.mean(V ** 2)) * rng.normal(size=V.shape)
    linear = SEDS(n_components="bic", k_range=(1, 6), random_state=0).fit(
        X, V, attractor=np.zeros(2))
    assert linear.n_components_ == 1
    # The sweep stopped after the score rose SELECT_PATIENCE times in a row.
    ks = sorted(linear.bic_scores_)
    assert ks == list(range(1, SELECT_PATIENCE + 2))
    tail = [linear.bic_scores_[k] for k in ks]
    assert all(b > a for a, b in zip(tail[:-1], tail[1:], strict=True))


@pytest.mark.filterwarnings("ignore::stableds.exceptions.ConvergenceWarning")
def test_default_k_is_the_largest_the_data_support(demos2d):
    # k_max is lowered to n // (2d + 1) when the data cannot support it.
    small = demos2d.subset([0])
    X, V = small.X[:23], small.X_dot[:23]
    assert _candidate_ks("max", (1, 12), 23, 2) == [23 // 5]
    capped = SEDS(k_range=(1, 12), max_iter=20, random_state=0).fit(
        X, V, attractor=np.zeros(2))
    # (After the solve, components that fewer than 1 % of the points belong to are dropped.)
    assert 1 <= capped.n_components_ <= 23 // 5 and capped.bic_scores_ == {}
    full = SEDS(k_range=(2, 3), max_iter=20, random_state=0).fit(demos2d)
    assert full.n_components_ == 3 and full.bic_scores_ == {}
    assert full.stability_certificate().holds


def test_thinning_step_keeps_enough_points():
    assert _thinning_step(3500, 2, 12, 1000) == 3
    assert _thinning_step(900, 2, 12, 1000) == 1
    # Never fewer points than k_max components need (2d + 1 each).
    assert _thinning_step(400, 2, 40, 50) == 2
    assert 400 // _thinning_step(400, 2, 40, 50) >= 40 * 5


def test_stalling_rule_stops_and_counts_as_converged(demos2d):
    from stableds.mixture.gmm import fit_gmm

    X, V = demos2d.X / 2.0, demos2d.X_dot / 2.0
    gmm = fit_gmm(np.hstack([X, V]), 3, random_state=0)
    init = feasible_initial_guess(gmm.weights, gmm.means, gmm.covariances, 0.05, 1e-4)
    loose = solve_seds(X, V, init, objective="mse", margin=0.05, reg=1e-4, max_iter=2000,
                       tol=1e-2)
    tight = solve_seds(X, V, init, objective="mse", margin=0.05, reg=1e-4, max_iter=2000,
                       tol=1e-6)
    assert loose.converged and loose.status == 0
    assert STALL_WINDOW < loose.n_iter < tight.n_iter
    assert tight.value <= loose.value
    assert loose.stop_reason is StopReason.STALLED
    capped = solve_seds(X, V, init, objective="mse", margin=0.05, reg=1e-4, max_iter=5,
                        tol=1e-6)
    assert capped.stop_reason is StopReason.MAX_ITER and not capped.converged


def test_fit_info_reports_the_stop_and_only_max_iter_warns(demos2d):
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        model = SEDS(n_components=3, random_state=0).fit(demos2d)
    info = model.fit_info_
    assert info["stop_reason"] in (StopReason.STALLED, StopReason.CONVERGED)
    assert info["n_iter"] == model.n_iter_ < model.max_iter and model.converged_
    with pytest.warns(ConvergenceWarning, match="max_iter=5"):
        capped = SEDS(n_components=3, max_iter=5, random_state=0).fit(demos2d)
    assert capped.fit_info_["stop_reason"] is StopReason.MAX_ITER


# -- initialization --------------------------------------------------------------------------
def test_em_initial_guess_is_feasible_and_keeps_what_it_can():
    rng = np.random.default_rng(0)
    K, d, margin = 3, 2, 0.1
    means = rng.normal(size=(K, 2 * d))
    M = rng.normal(size=(K, 2 * d, 2 * d))
    covs = M @ np.swapaxes(M, 1, 2) + 0.1 * np.eye(2 * d)
    init = feasible_initial_guess(np.array([0.2, 0.3, 0.5]), means, covs, margin, 1e-4)
    assert np.all(np.linalg.eigvalsh(init.A + np.swapaxes(init.A, 1, 2)).max(axis=1)
                  <= -margin)
    assert np.allclose(init.cov_x, covs[:, :d, :d])
    assert np.allclose(init.means, means[:, :d])
    # The skew part of the EM regression matrix is kept.
    A_em = np.swapaxes(np.linalg.solve(covs[:, :d, :d], np.swapaxes(covs[:, d:, :d], 1, 2)), 1, 2)
    assert np.allclose(init.A - np.swapaxes(init.A, 1, 2), A_em - np.swapaxes(A_em, 1, 2))
    # An already feasible A is unchanged (the projection is the identity on the set).
    A_ok = np.array([[-2.0, 1.0], [-0.5, -1.0]])
    c = covs.copy()
    c[:, d:, :d] = A_ok @ c[:, :d, :d]
    assert np.allclose(feasible_initial_guess(np.ones(K) / K, means, c, margin, 1e-4).A, A_ok)
    # The transformed guess can be encoded and the joint GMM obeys eq. 11.
    layout = SedsLayout(K, d, "likelihood", margin, 1e-4)
    pack_parameters(init, layout)
    jm, _ = joint_gaussians(init)
    assert np.allclose(jm[:, d:], np.einsum("kij,kj->ki", init.A, init.means))


def test_component_margins_scale_with_each_components_rate():
    d, base = 2, 0.02
    means = np.array([[3.0, 4.0, -0.5, 0.0],      # far and slow: RMS speed 0.5 < distance 5
                      [0.3, 0.4, -3.0, -4.0],     # near and fast: distance 0.5, speed 5
                      [0.0, 0.0, 0.0, 0.0]])      # at x*, spread only
    covs = np.zeros((3, 4, 4))
    covs[:, :d, :d] = np.eye(d) * np.array([1e-8, 1e-8, 0.02])[:, None, None]
    covs[:, d:, d:] = np.eye(d) * np.array([1e-8, 1e-8, 0.5])[:, None, None]
    got = component_margins(means, covs, base)
    rho_third = np.sqrt(2 * 0.5) / np.sqrt(2 * 0.02)                         # = 5
    assert got == pytest.approx([base, base * 10.0, base * rho_third], rel=1e-6)


def test_component_margins_raise_the_floor_of_components_heading_for_the_target():
    d, base, inward = 2, 0.02, 0.06
    means = np.array([[3.0, 4.0, -0.3, -0.4],     # moving straight to x*: cos = 1
                      [3.0, 4.0, 0.4, -0.3],      # sideways: cos = 0
                      [3.0, 4.0, 0.3, 0.4],       # away: cos = -1
                      [3.0, 4.0, -0.4, -0.3]])    # in between: 0 < cos < 1
    covs = np.zeros((4, 4, 4))
    covs[:, :d, :d] = 1e-8 * np.eye(d)
    covs[:, d:, d:] = 1e-8 * np.eye(d)
    got = component_margins(means, covs, base, inward=inward)
    mv = means[3, d:]
    cos = -means[3, :d] @ mv / (5.0 * np.linalg.norm(mv))
    assert 0 < cos < 1
    assert got == pytest.approx([inward, base, base, base + (inward - base) * cos], rel=1e-6)
    # Without ``inward`` every component keeps the set-wide floor (all slower than ρ = 1).
    assert component_margins(means, covs, base) == pytest.approx([base] * 4, rel=1e-6)
    # ``outward`` raises the component moving away, by −cos in between; both together.
    outward = 0.09
    assert component_margins(means, covs, base, outward=outward) == pytest.approx(
        [base, base, outward, base], rel=1e-6)
    mixed = means.copy()
    mixed[3, d:] = -mv                                      # the in-between one, reversed
    assert component_margins(mixed, covs, base, inward=inward, outward=outward) == pytest.approx(
        [inward, base, outward, base + (outward - base) * cos], rel=1e-6)


def _out_and_back_demos() -> Demonstrations:
    """Strokes that first move straight away from x* = 0 (5 → 15 along x), turn and come back."""
    pos = []
    for off in (-0.3, 0.0, 0.3):
        s = np.linspace(0.0, 1.0, 60)
        out = np.c_[5.0 + 10.0 * s, np.full_like(s, 3.0 + off)]
        th = np.linspace(np.pi / 2, -np.pi / 2, 30)[1:]
        turn = np.c_[15.0 + (3.0 + off) * np.cos(th), (3.0 + off) * np.sin(th)]
        back = turn[-1][None] * np.linspace(1.0, 0.0, 80)[1:, None]
        pos.append(np.vstack([out, turn, back]))
    return Demonstrations.from_arrays(pos, dt=0.02, attractor=np.zeros(2),
                                      velocity_method="central")


def _outward_margin(model: SEDS, demos: Demonstrations) -> float:
    """The margin of the component whose data's mean velocity points most straight away
    (the field's own μ_ẋ = A μ_x cannot: it heads inwards)."""
    gamma = model.responsibilities(demos.X)[:, :len(model.margins_)]
    mx = (gamma.T @ (demos.X - model.attractor_)) / gamma.sum(axis=0)[:, None]
    mv = (gamma.T @ demos.X_dot) / gamma.sum(axis=0)[:, None]
    cos = -np.einsum("kd,kd->k", mx, mv) / (np.linalg.norm(mx, axis=1)
                                            * np.linalg.norm(mv, axis=1))
    k = int(np.argmin(cos))
    return float(model.margins_[k])


@pytest.mark.filterwarnings("ignore::stableds.exceptions.ConvergenceWarning")
def test_likelihood_components_moving_away_get_the_outward_floor(monkeypatch):
    """The likelihood's components whose data move away from x* contract at least at
    ``SEDS_OUTWARD_RATE_PER_DURATION["likelihood"]`` / T (times −cos); MSE keeps one floor
    for sideways and outward components."""
    demos = _out_and_back_demos()
    T = demos.longest_duration
    kappa = SEDS_OUTWARD_RATE_PER_DURATION["likelihood"]
    assert kappa > SEDS_RATE_PER_DURATION["likelihood"]
    assert SEDS_OUTWARD_RATE_PER_DURATION["mse"] == SEDS_RATE_PER_DURATION["mse"]
    fit = SEDS(objective="likelihood", n_components=6, far_field=False, random_state=0).fit(demos)
    assert fit.stability_certificate().holds
    top = np.linalg.eigvalsh(fit.A_ + np.swapaxes(fit.A_, 1, 2)).max(axis=1)
    assert np.all(top <= -fit.margins_ * (1 - 1e-6))
    assert _outward_margin(fit, demos) >= 0.8 * kappa / T
    # Without the outward floor the same component sits near the set-wide floor.
    monkeypatch.setitem(SEDS_OUTWARD_RATE_PER_DURATION, "likelihood",
                        SEDS_RATE_PER_DURATION["likelihood"])
    plain = SEDS(objective="likelihood", n_components=6, far_field=False,
                 random_state=0).fit(demos)
    assert _outward_margin(plain, demos) < 0.5 * kappa / T


def test_components_few_points_belong_to_are_dropped_and_the_solve_continues():
    """``margin="auto"``: a component below MIN_RESPONSIBILITY_SHARE of the points is removed
    and the others are refitted (the points it held are fitted again), certificate kept."""
    demos = _arriving_demos()
    X = demos.X - demos.attractor
    sx = float(np.sqrt(np.mean(np.var(demos.X, axis=0))))
    sv = float(np.sqrt(np.mean(demos.X_dot ** 2)))
    E, V = X / sx, demos.X_dot / sv
    # Two components on the data and a third one on a handful of points beside them.
    far_pt = E[np.argmax(E[:, 0])] + np.array([0.0, 0.05])
    eye = np.broadcast_to(np.eye(2), (3, 2, 2))
    init = SedsParams(weights=np.array([0.5, 0.495, 0.005]),
                      means=np.vstack([E.mean(axis=0), 0.2 * E.mean(axis=0), far_pt]),
                      cov_x=np.stack([np.eye(2), 0.1 * np.eye(2), 2e-3 * np.eye(2)]),
                      A=-np.stack([np.eye(2)] * 3), cond_cov=eye.copy())
    result = solve_seds(E, V, init, objective="mse", margin=0.01, reg=1e-4, max_iter=5)
    _, _, mask = drop_unused_components(result, E, None,
                                        min_responsibility=MIN_RESPONSIBILITY_SHARE * len(E))
    assert not mask[2] and mask[:2].all()
    model = SEDS(n_components=3, max_iter=50)
    more, far, n_iter, margins = model._drop_and_resolve(result, E, V, None, np.full(3, 0.01),
                                                         "mse", 1e-4, 50, result.n_iter, 5e-4)
    assert far is None and more.params.n_components == 2 and margins.shape == (2,)
    assert n_iter > result.n_iter
    top = np.linalg.eigvalsh(more.params.A + np.swapaxes(more.params.A, 1, 2)).max(axis=1)
    assert np.all(top <= -0.01 * (1 - 1e-9))
    # The refit is no worse than the kept components left as they were.
    kept, _, _ = drop_unused_components(result, E, None,
                                        min_responsibility=MIN_RESPONSIBILITY_SHARE * len(E))
    layout = SedsLayout(2, 2, "mse", 0.01, 1e-4)
    assert more.value <= seds_objective(pack_parameters(kept.params, layout), layout, E, V)[0]


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), K=st.integers(1, 4))
def test_per_component_margins_hold_exactly(seed, K):
    rng = np.random.default_rng(seed)
    margins = rng.uniform(0.01, 2.0, size=K)
    layout = SedsLayout(K, 2, "mse", margin=tuple(margins), reg=1e-4)
    p = unpack_parameters(rng.normal(size=layout.size), layout)
    top = np.linalg.eigvalsh(p.A + np.swapaxes(p.A, 1, 2)).max(axis=1)
    assert np.all(top <= -margins * (1 - 1e-9))
    # The encoding round-trips with the same per-component floors.
    assert np.allclose(unpack_parameters(pack_parameters(p, layout), layout).A, p.A, atol=1e-8)


def _arriving_demos() -> Demonstrations:
    """Straight strokes into x* = 0 at a constant speed that only drops in the last 5 %."""
    dt, pos = 0.01, []
    for angle in (0.2, 0.6, 1.0):
        x = 10.0 * np.array([np.cos(angle), np.sin(angle)])
        traj = [x]
        while np.linalg.norm(x) > 1e-3:
            r = np.linalg.norm(x)
            x = x - dt * 8.0 * min(1.0, r / 0.5) * x / r
            traj.append(x)
        pos.append(np.array(traj))
    return Demonstrations.from_arrays(pos, dt=dt, attractor=np.zeros(2),
                                      velocity_method="central")


@pytest.mark.filterwarnings("ignore::stableds.exceptions.ConvergenceWarning")
def test_auto_margins_raise_the_floor_where_motion_is_fast():
    demos = _arriving_demos()
    auto = SEDS(n_components=4, far_field=False, random_state=0).fit(demos)
    assert auto.margins_.shape == (4,) and np.all(auto.margins_ >= auto.margin_ * (1 - 1e-9))
    top = np.linalg.eigvalsh(auto.A_ + np.swapaxes(auto.A_, 1, 2)).max(axis=1)
    assert np.all(top <= -auto.margins_ * (1 - 1e-6))
    assert auto.stability_certificate().holds
    # Speed is constant, so a component's rate grows as its distance to x* shrinks: the
    # nearest component gets the highest floor, the farthest keeps the floor of data that
    # head straight for x* (the strokes are straight), grown only by its size:
    # ε_in (1 + tr Σ_k / (d s²)), s² the data's mean variance.
    order = np.argsort(np.linalg.norm(auto.means_ - auto.attractor_, axis=1))
    assert auto.margins_[order[0]] > 2.0 * auto.margins_[order[-1]]
    far = order[-1]
    size = np.trace(auto.covariances_[far]) / (2 * np.mean(np.var(demos.X, axis=0)))
    eps_in = SEDS_INWARD_RATE_PER_DURATION["mse"] / demos.longest_duration
    assert auto.margin_ < eps_in
    assert auto.margins_[far] == pytest.approx(eps_in * (1 + size), rel=2e-2)


def test_float_margin_is_one_floor_for_all(demos2d):
    fixed = SEDS(n_components=3, margin=0.05, far_field=False, random_state=0).fit(demos2d)
    assert np.allclose(fixed.margins_, 0.05 * (1 + 1e-6))


def test_likelihood_decreases_from_feasible_init(demos2d):
    from stableds.mixture.gmm import fit_gmm

    X, V = demos2d.X / 2.0, demos2d.X_dot / 2.0
    gmm = fit_gmm(np.hstack([X, V]), 3, random_state=0)
    init = feasible_initial_guess(gmm.weights, gmm.means, gmm.covariances, 0.05, 1e-4)
    res = solve_seds(X, V, init, objective="likelihood", margin=0.05, reg=1e-4, max_iter=200)
    assert res.value < res.initial_value - 1e-3


# -- fitted models ---------------------------------------------------------------------------
def test_fitted_certificate_and_state(model2d):
    cert = model2d.stability_certificate()
    assert cert.holds and cert.kind == "qlf"
    assert np.all(cert.max_eigs <= -model2d.margin_)
    assert cert.attractor_residual <= 1e-9
    # Three learned components and the fixed far-field one.
    assert model2d.n_components_ == 3 and model2d.far_field_
    assert model2d.joint_means_.shape == (4, 4) and model2d.joint_covariances_.shape == (4, 4, 4)
    assert model2d.n_iter_ > 0 and isinstance(model2d.converged_, bool)
    # The stored GMR parameters are those of the stored joint GMM.
    mu, cov, A, b = gmr_linear_parameters(model2d.joint_means_, model2d.joint_covariances_, 2)
    assert np.allclose(A, model2d.A_, atol=1e-8) and np.allclose(b, model2d.b_, atol=1e-8)
    assert np.allclose(mu, model2d.means_) and np.allclose(cov, model2d.covariances_)


@settings(max_examples=30, deadline=None)
@given(pts=st.lists(st.tuples(st.floats(-50, 50), st.floats(-50, 50)), min_size=1,
                    max_size=20))
def test_lyapunov_derivative_negative_at_random_points(model2d, pts):
    X = np.array(pts)
    X = X[np.linalg.norm(X - model2d.attractor_, axis=1) > 1e-6]
    if len(X) == 0:
        return
    Vdot = lyapunov_derivative(X, model2d.predict(X), model2d.attractor_)
    assert np.all(Vdot < 0)


def test_2d_fit_is_accurate_and_rollouts_converge(demos2d, model2d):
    err = model2d.predict(demos2d.X) - demos2d.X_dot
    assert np.sqrt(np.mean(err ** 2)) < 0.05 * np.sqrt(np.mean(demos2d.X_dot ** 2))
    rng = np.random.default_rng(1)
    lo, hi = demos2d.bounding_box()
    starts = np.vstack([demos2d.starts, rng.uniform(lo - 1, hi + 1, size=(20, 2))])
    res = rollout(model2d, starts, dt=0.02, max_steps=5000, tol=1e-2)
    assert res.converged.all()


@pytest.fixture(scope="module")
def demos3d() -> Demonstrations:
    try:
        from stableds.data import load_builtin

        return load_builtin("thesis3d")
    except (ImportError, KeyError, ValueError):  # pragma: no cover - data helper absent
        return _spiral_demos(d=3, n_demos=4, attractor=[1.0, -2.0, 0.5])


@pytest.mark.filterwarnings("ignore::stableds.exceptions.ConvergenceWarning")
def test_3d_rollouts_from_demo_starts_and_random_starts_converge(demos3d):
    model = SEDS(n_components="bic", k_range=(2, 4), random_state=0).fit(demos3d)
    assert model.stability_certificate().holds
    assert set(model.bic_scores_) == {2, 3, 4}
    assert model.n_components_ == min(model.bic_scores_, key=model.bic_scores_.get)
    rng = np.random.default_rng(0)
    lo, hi = demos3d.bounding_box()
    starts = np.vstack([demos3d.starts, rng.uniform(lo, hi, size=(20, 3))])
    span = float(np.linalg.norm(hi - lo))
    res = rollout(model, starts, dt=0.01, max_steps=20000, tol=1e-3 * span, method="adaptive")
    assert res.converged.all()


def test_likelihood_model_is_certified(demos2d):
    model = SEDS(n_components=2, objective="likelihood", random_state=0).fit(demos2d)
    assert model.stability_certificate().holds
    ll = model.log_likelihood(demos2d.X, demos2d.X_dot)
    assert ll.shape == (demos2d.n_samples,)
    # objective_value_ is the negative mean log-likelihood in data units.
    assert model.objective_value_ == pytest.approx(-ll.mean(), rel=1e-6, abs=1e-6)


def test_save_load_round_trip(model2d, demos2d):
    loaded = model_from_json(model_to_json(model2d))
    assert isinstance(loaded, SEDS)
    X = demos2d.X[::7]
    assert np.array_equal(loaded.predict(X), model2d.predict(X))
    assert loaded.stability_certificate().holds
    assert loaded.bic_scores_ == model2d.bic_scores_
    assert np.array_equal(loaded.joint_covariances_, model2d.joint_covariances_)
    assert loaded.far_field_ is True and loaded.n_components_ == model2d.n_components_ == 3


def test_far_field_sends_far_starts_straight_to_the_target(demos2d):
    # The fixed component alone (off_data="mixture": without the off-data blend, which
    # governs far starts otherwise, see tests/test_rate.py).
    model = SEDS(n_components=3, off_data="mixture", random_state=0).fit(demos2d)
    plain = SEDS(n_components=3, far_field=False, off_data="mixture", random_state=0).fit(demos2d)
    # On the demonstrations the fixed component changes the fit very little ...
    def rmse(m):
        return np.sqrt(np.mean((m.predict(demos2d.X) - demos2d.X_dot) ** 2))
    assert rmse(model) <= 1.05 * rmse(plain)
    # ... far away it takes over: the field points at x* at the set's own rate. (Along the
    # axis of the long component of this spiral, σ ≈ 7.5 spreads, the learned field still
    # shares the responsibility 50 spreads out; 200 spreads out only the far field is left.)
    spread = np.sqrt(np.mean(np.var(demos2d.X, axis=0)))
    rate = np.sqrt(np.mean(demos2d.X_dot ** 2)) / spread
    angles = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    far = model.attractor_ + 200 * spread * np.c_[np.cos(angles), np.sin(angles)]
    f = model.predict(far)
    home = model.attractor_ - far
    cos = np.sum(f * home, axis=1) / (np.linalg.norm(f, axis=1) * np.linalg.norm(home, axis=1))
    assert np.all(cos > 0.999)
    assert np.allclose(np.linalg.norm(f, axis=1), rate * np.linalg.norm(home, axis=1), rtol=1e-3)
    res = rollout(model, model.attractor_ + (far - model.attractor_) / 4, dt=0.05 / rate,
                  max_steps=2000)   # 100 set time constants
    assert all(res.converged)
    assert model.stability_certificate().holds
    assert model.margins_[-1] == pytest.approx(2 * rate, rel=1e-9)


def test_likelihood_far_field_is_appended_after_the_fit(demos2d):
    with_far = SEDS(n_components=3, objective="likelihood", random_state=0).fit(demos2d)
    plain = SEDS(n_components=3, objective="likelihood", far_field=False,
                 random_state=0).fit(demos2d)
    # Same learned components (the optimizer never saw the fixed one) ...
    assert np.allclose(with_far.A_[:3], plain.A_, rtol=1e-12, atol=1e-12)
    assert np.allclose(with_far.weights_[:3] / (1 - with_far.weights_[3]), plain.weights_,
                       rtol=1e-12, atol=0.0)
    assert with_far.weights_.sum() == pytest.approx(1.0, abs=1e-12)          # (e)
    assert model_from_json(model_to_json(with_far)).weights_.sum() == pytest.approx(1.0)
    # ... and the same field on the data, while far away it points at the target.
    assert np.allclose(with_far.predict(demos2d.X), plain.predict(demos2d.X), rtol=0,
                       atol=1e-3 * np.abs(demos2d.X_dot).max())
    far = with_far.attractor_ + 1e3 * np.array([[1.0, 0.0], [0.0, -1.0], [-0.6, 0.8]])
    f = with_far.predict(far)
    home = with_far.attractor_ - far
    assert np.all(np.sum(f * home, axis=1) / (np.linalg.norm(f, axis=1)
                                               * np.linalg.norm(home, axis=1)) > 0.999)


def test_max_iter_gives_convergence_warning(demos2d):
    with pytest.warns(ConvergenceWarning, match=r"reached max_iter=2 before converging"):
        model = SEDS(n_components=2, max_iter=2).fit(demos2d)
    assert not model.converged_ and model.stability_certificate().holds


# -- bad input -------------------------------------------------------------------------------
def test_error_when_attractor_cannot_be_inferred():
    # Three straight strokes ending 20 apart: no common end point to take as the target.
    s = np.linspace(0.0, 1.0, 30)[:, None]
    pos = [np.array([20.0 * m - 100, 80]) * (1 - s) + np.array([20.0 * m, 0]) * s
           for m in range(3)]
    demos = Demonstrations.from_arrays(pos)
    with pytest.raises(DataError, match=r"cannot infer the attractor: the demonstrations end "
                                        r"up to .* Pass attractor=\[\.\.\.\] to fit"):
        SEDS(n_components=1).fit(demos)
    # An explicit attractor is accepted.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        model = SEDS(n_components=1).fit(demos, attractor=[0.0, 0.0])
    assert model.stability_certificate().holds


def test_error_when_k_exceeds_data(demos2d):
    small = demos2d.subset([0])
    X, V = small.X[:12], small.X_dot[:12]
    with pytest.raises(DataError, match=r"n_components=3 needs at least 15 points in 2-D "
                                        r"\(5 per component\); got 12"):
        SEDS(n_components=3).fit(X, V, attractor=np.zeros(2))
    with pytest.raises(DataError, match=r"k_range starts at K=4, but 12 points in 2-D support "
                                        r"at most K=2"):
        SEDS(k_range=(4, 6)).fit(X, V, attractor=np.zeros(2))
    with pytest.raises(DataError, match=r"k_range starts at K=4, but 12 points in 2-D support "
                                        r"at most K=2"):
        SEDS(n_components="bic", k_range=(4, 6)).fit(X, V, attractor=np.zeros(2))


@pytest.mark.parametrize("kwargs, exc, match", [
    ({"objective": "elbo"}, ValueError, r"objective must be one of 'mse', 'likelihood'"),
    ({"margin": -1.0}, ValueError, r"margin must be a finite number > 0"),
    ({"margin": "big"}, ValueError, r"margin must be 'auto' or a positive number"),
    ({"n_components": "aic"}, ValueError, r"n_components must be one of 'max', 'bic'"),
    ({"k_range": (3, 2)}, ValueError, r"k_range must satisfy k_min <= k_max"),
    ({"max_iter": 0}, ValueError, r"max_iter must be an integer >= 1"),
    ({"far_field": "yes"}, TypeError, r"far_field must be True or False; got 'yes'\."),
])
def test_bad_settings(demos2d, kwargs, exc, match):
    with pytest.raises(exc, match=match):
        SEDS(**kwargs).fit(demos2d)


def test_solver_failure_is_a_solver_error(demos2d):
    X, V = demos2d.X, demos2d.X_dot
    from stableds.mixture.gmm import fit_gmm

    gmm = fit_gmm(np.hstack([X, V]), 2, random_state=0)
    init = feasible_initial_guess(gmm.weights, gmm.means, gmm.covariances, 0.1, 1e-4)
    bad = V.copy()
    bad[0, 0] = 1e308  # the objective overflows
    with pytest.raises(SolverError, match=r"not finite at the initial guess"):
        solve_seds(X, bad, init, objective="mse", margin=0.1, reg=1e-4)


def test_abnormal_solver_stop_is_a_solver_error(demos2d, monkeypatch):
    import scipy.optimize

    import stableds.optim.seds as seds_mod

    def failing_minimize(fun, x0, **kwargs):
        return scipy.optimize.OptimizeResult(
            x=np.asarray(x0) + 0.3, fun=fun(np.asarray(x0) + 0.3)[0], nit=3, status=2,
            message="ABNORMAL_TERMINATION_IN_LNSRCH", success=False)

    monkeypatch.setattr(seds_mod, "minimize", failing_minimize)
    with pytest.raises(SolverError, match=r"L-BFGS-B stopped without converging: "
                                          r"ABNORMAL_TERMINATION_IN_LNSRCH") as info:
        SEDS(n_components=2).fit(demos2d)
    assert info.value.status == "ABNORMAL_TERMINATION_IN_LNSRCH"
    assert info.value.solver == "L-BFGS-B"


@pytest.mark.parametrize("far", [None, FAR])
def test_components_no_point_belongs_to_are_dropped(far):
    rng = np.random.default_rng(5)
    X = rng.normal(size=(300, 2))
    eye = np.broadcast_to(np.eye(2), (3, 2, 2))
    A = np.stack([-np.eye(2), -2 * np.eye(2), -0.01 * np.eye(2)])
    params = SedsParams(weights=np.array([0.5, 0.45, 0.05]) * (1 - (far.weight if far else 0)),
                        means=np.array([[0.5, 0.0], [-0.5, 0.0], [40.0, 40.0]]),
                        cov_x=0.5 * eye.copy(), A=A, cond_cov=eye.copy())
    result = SedsResult(params=params, value=1.0, initial_value=2.0, n_iter=3, converged=True,
                        status=0, message="", margins=np.array([0.1, 0.2, 0.3]))
    kept, far_kept, mask = drop_unused_components(result, X, far, min_responsibility=1e-3)
    np.testing.assert_array_equal(mask, [True, True, False])
    assert kept.params.n_components == 2
    np.testing.assert_array_equal(kept.margins, [0.1, 0.2])
    total = kept.params.weights.sum() + (far_kept.weight if far else 0.0)
    assert total == pytest.approx(1.0, rel=1e-12)

    def field(p, far):
        q = with_far_field(p, far)
        return mixture_velocity(X, mixture_cache(q.weights, q.means, q.cov_x, q.A,
                                                 np.zeros(q.means.shape)))

    np.testing.assert_allclose(field(kept.params, far_kept), field(params, far), rtol=1e-9,
                               atol=1e-12)
    same, _, none = drop_unused_components(kept, X, far_kept, min_responsibility=1e-3)
    assert none.all() and same is kept


@pytest.mark.filterwarnings("ignore::stableds.exceptions.ConvergenceWarning")
def test_a_number_temperature_is_inside_the_mse_objective(demos2d):
    """``temperature=τ`` fits the components to the tempered weights they are used with: the
    training MSE at τ is lower than that of the τ = 1 fit tempered afterwards (the field
    before, for SEDS), and the stored J is that of the tempered field."""
    tau = 4.0
    fitted = SEDS(n_components=4, temperature=tau, off_data="mixture", random_state=0).fit(
        demos2d)
    plain = SEDS(n_components=4, temperature=1.0, off_data="mixture", random_state=0).fit(
        demos2d)
    assert fitted.temperature_ == tau

    def mse(m, t):
        cache = mixture_cache(m.weights_, m.means_, m.covariances_, m.A_, m.b_, temperature=t)
        return 0.5 * float(np.mean(np.sum((mixture_velocity(demos2d.X, cache)
                                           - demos2d.X_dot) ** 2, axis=1)))

    assert fitted.objective_value_ == pytest.approx(mse(fitted, tau), rel=1e-9)
    assert mse(fitted, tau) < 0.95 * mse(plain, tau)
    assert fitted.stability_certificate().holds
