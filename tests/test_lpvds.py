"""LPV-DS: reduced objective, P-QLF estimation, SDP certificates, repair, errors."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stableds.demos import Demonstrations
from stableds.ds.base import check_convergent_data, mixture_cache, mixture_gamma
from stableds.ds.lpvds import LPVDS
from stableds.exceptions import DataError, SolverError
from stableds.math.lyapunov import lyapunov_derivative
from stableds.optim.lpv import (
    estimate_lyapunov_matrix,
    fit_lpv_matrices,
    learn_lpv_parameters,
    lpv_mse,
    mse_reduction,
    repair_lmi,
)


def _rk4(model, x0, dt=0.01, steps=3000):
    x = np.atleast_2d(np.asarray(x0, dtype=float))
    for _ in range(steps):
        k1 = model.predict(x)
        k2 = model.predict(x + 0.5 * dt * k1)
        k3 = model.predict(x + 0.5 * dt * k2)
        k4 = model.predict(x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def _curved_2d(n_demos=3, T=150):
    """S-like curves to the origin: the radial velocity changes sign along the way, so QLF
    cannot follow them but a stretched P-QLF can."""
    demos = []
    for m in range(n_demos):
        s = np.linspace(0, 1, T)
        x = (1 - s) * (4 + 0.3 * m) * np.cos(3 * s)
        y = (1 - s) * 2 * np.sin(6 * s) + (1 - s) * (1 + 0.2 * m)
        demos.append(np.column_stack([x, y]))
    return Demonstrations.from_arrays(demos, dt=0.02, attractor=[0.0, 0.0])


def _spiral_3d(n_demos=3, T=150):
    demos = []
    for m in range(n_demos):
        s = np.linspace(0, 1, T)
        r = (1 - s) * (2 + 0.2 * m)
        demos.append(np.column_stack([r * np.cos(4 * s + m), r * np.sin(4 * s + m),
                                      (1 - s) * (1.5 + 0.1 * m)]) + [0.5, -0.2, 0.3])
    return Demonstrations.from_arrays(demos, dt=0.02, attractor=[0.5, -0.2, 0.3])


@pytest.fixture(scope="module")
def curved():
    return _curved_2d()


@pytest.fixture(scope="module")
def fitted_2d(curved):
    return {c: LPVDS(constraint=c, n_components=4, n_init=1).fit(curved)
            for c in ("qlf", "pqlf", "pqlf-joint")}


@pytest.fixture(scope="module")
def fitted_3d():
    demos = _spiral_3d()
    return demos, {c: LPVDS(constraint=c, n_components=3, n_init=1).fit(demos)
                   for c in ("qlf", "pqlf", "pqlf-joint")}


# -- the small-objective reduction ------------------------------------------------------
def test_reduced_objective_equals_n_sized_objective():
    rng = np.random.default_rng(0)
    N, K, d = 200, 3, 2
    E, V = rng.normal(size=(N, d)), rng.normal(size=(N, d))
    gamma = rng.dirichlet(np.ones(K), size=N)
    obj = mse_reduction(E, V, gamma, reg=1e-6)
    for _ in range(5):
        A = rng.normal(size=(K, d, d))
        direct = lpv_mse(A, E, V, gamma) + obj.reg * np.sum(A * A)
        assert obj.value(A) == pytest.approx(direct, rel=1e-10)
    # Brute force with the d·(K·d²) Kronecker features of the issue: Φ_n a = Σ_k γ_nk A_k e_n.
    a = rng.normal(size=(K, d, d))
    pred = np.array([sum(gamma[n, k] * a[k] @ E[n] for k in range(K)) for n in range(N)])
    assert lpv_mse(a, E, V, gamma) == pytest.approx(np.sum((V - pred) ** 2), rel=1e-12)


def test_reduced_sdp_matches_unconstrained_least_squares_when_constraint_inactive():
    rng = np.random.default_rng(1)
    N, K, d = 300, 2, 2
    E = rng.normal(size=(N, d))
    gamma = rng.dirichlet(np.ones(K), size=N)
    A_true = np.stack([-2 * np.eye(d), np.array([[-1.0, 0.5], [-0.5, -1.0]])])
    V = np.einsum("nk,kij,nj->ni", gamma, A_true, E)
    obj = mse_reduction(E, V, gamma, reg=1e-12)
    A, solve = fit_lpv_matrices(obj, np.eye(d), margin=1e-3)
    assert solve.status == "optimal"
    np.testing.assert_allclose(A, A_true, atol=1e-5)


# -- P-QLF estimation --------------------------------------------------------------------
def test_pqlf_estimate_is_normalized_spd_and_reduces_climbing_points(curved):
    E, V = curved.X - curved.attractor, curved.X_dot
    P = estimate_lyapunov_matrix(E, V, min_eig=0.05)
    assert np.allclose(P, P.T)
    assert np.trace(P) == pytest.approx(2.0, abs=1e-9)
    assert np.linalg.eigvalsh(P).min() >= 0.05 - 1e-12
    climb_I = np.mean(lyapunov_derivative(curved.X, V, curved.attractor) > 0)
    climb_P = np.mean(lyapunov_derivative(curved.X, V, curved.attractor, P) > 0)
    assert climb_I > 0.1
    assert climb_P < climb_I


def test_pqlf_estimate_rejects_bad_min_eig(curved):
    with pytest.raises(ValueError, match=r"min_eig must be in \(0, 1\]"):
        estimate_lyapunov_matrix(curved.X, curved.X_dot, min_eig=2.0)


# -- certificates ---------------------------------------------------------------------------
@pytest.mark.parametrize("constraint", ["qlf", "pqlf", "pqlf-joint"])
def test_certificate_holds_2d(fitted_2d, constraint):
    model = fitted_2d[constraint]
    cert = model.stability_certificate()
    assert cert.holds, cert.message
    assert cert.kind == ("qlf" if constraint == "qlf" else "pqlf")
    assert np.all(cert.max_eigs <= -model.margin_)
    assert cert.attractor_residual <= 1e-12
    np.testing.assert_allclose(model.b_, -np.einsum("kij,j->ki", model.A_, model.attractor_))


@pytest.mark.parametrize("constraint", ["qlf", "pqlf", "pqlf-joint"])
def test_certificate_holds_3d_and_rollouts_converge(fitted_3d, constraint):
    demos, models = fitted_3d
    model = models[constraint]
    assert model.stability_certificate().holds
    end = _rk4(model, demos.starts * 1.5 - 0.5 * demos.attractor, dt=0.02, steps=2500)
    assert np.all(np.linalg.norm(end - demos.attractor, axis=1) < 1e-2)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-10, 10, allow_nan=False), min_size=3, max_size=3),
       st.sampled_from(["qlf", "pqlf", "pqlf-joint"]))
def test_lyapunov_decreases_at_random_points(fitted_3d, point, constraint):
    _, models = fitted_3d
    model = models[constraint]
    x = np.asarray(point)
    e = x - model.attractor_
    if np.linalg.norm(e) < 1e-6:
        return
    vdot = lyapunov_derivative(x[None], model.predict(x[None]), model.attractor_, model.P_)[0]
    # V̇ ≤ −margin·‖e‖² by the LMIs; tiny relative slack for rounding.
    assert vdot <= -model.margin_ * (e @ e) * (1 - 1e-6)


def test_pqlf_at_least_as_accurate_as_qlf_on_curved_data(fitted_2d):
    mse = {c: m.fit_info_["mse"] for c, m in fitted_2d.items()}
    assert mse["pqlf"] <= mse["qlf"] * 1.0001
    assert mse["pqlf-joint"] <= mse["pqlf"] * (1 + 1e-6)


def test_predict_shapes_and_save_load(fitted_2d, tmp_path):
    from stableds.io import load, save

    model = fitted_2d["pqlf"]
    X = np.array([[1.0, 2.0], [-3.0, 0.5]])
    assert model.predict(X).shape == (2, 2)
    assert model.predict(X[0]).shape == (2,)
    back = load(save(model, tmp_path / "m.json"))
    assert np.array_equal(back.predict(X), model.predict(X))
    np.testing.assert_array_equal(back.P_, model.P_)
    assert back.stability_certificate().holds
    assert len(model.labels_) == len(_curved_2d().X)


def test_clustering_object_is_used(curved):
    class TwoBlobs:
        def fit(self, X, X_dot):
            idx = X[:, 0] > np.median(X[:, 0])
            self.labels_ = idx.astype(int)
            self.weights_ = np.array([np.mean(~idx), np.mean(idx)])
            self.means_ = np.stack([X[~idx].mean(0), X[idx].mean(0)])
            self.covariances_ = np.stack([np.cov(X[~idx].T), np.cov(X[idx].T)])
            return self

    model = LPVDS(clustering=TwoBlobs(), constraint="qlf").fit(curved)
    assert model.n_components_ == 2
    assert model.stability_certificate().holds


# -- repair and solver errors -------------------------------------------------------------
def test_repair_fixes_a_violated_lmi_exactly():
    P = np.array([[1.5, 0.3], [0.3, 0.5]])
    A = np.stack([np.array([[0.2, 1.0], [-1.0, -0.5]]), -np.eye(2)])
    margin = 0.01
    fixed = repair_lmi(A, P, margin)
    eig = np.linalg.eigvalsh(np.swapaxes(fixed, 1, 2) @ P + P @ fixed).max(axis=1)
    assert np.all(eig <= -margin)
    assert eig[0] == pytest.approx(-margin, rel=1e-6)  # shifted by exactly what is needed
    np.testing.assert_array_equal(fixed[1], A[1])  # already-certified component untouched
    c = (fixed[0] - A[0]) @ P  # the shift is a multiple of P⁻¹
    np.testing.assert_allclose(c, c[0, 0] * np.eye(2), atol=1e-12)


def test_solver_error_carries_infeasible_status():
    rng = np.random.default_rng(0)
    E, V = rng.normal(size=(50, 2)), rng.normal(size=(50, 2))
    obj = mse_reduction(E, V, np.ones((50, 1)))
    with pytest.raises(SolverError, match="infeasible") as info:
        fit_lpv_matrices(obj, np.zeros((2, 2)), margin=1.0)  # 0 ⪯ −I cannot hold
    assert info.value.status.startswith("infeasible")
    assert info.value.solver == "CLARABEL"


def test_learn_rejects_bad_options(curved):
    g = np.ones((len(curved.X), 1))
    with pytest.raises(ValueError, match="constraint must be one of 'qlf', 'pqlf'"):
        learn_lpv_parameters(curved.X, curved.X_dot, g, constraint="sos")
    with pytest.raises(ValueError, match="margin must be a finite number > 0"):
        learn_lpv_parameters(curved.X, curved.X_dot, g, margin=0)
    with pytest.raises(ValueError, match="constraint must be one of"):
        LPVDS(constraint="O2").fit(curved)


# -- bad input --------------------------------------------------------------------------------
def test_demo_moving_away_is_an_error(curved):
    away = [p[::-1] for p in curved.positions]
    demos = Demonstrations.from_arrays(away, dt=0.02, attractor=[0.0, 0.0])
    with pytest.raises(DataError, match=r"demonstration\(s\) 0 .* end farther from the attractor"):
        LPVDS().fit(demos)


def test_all_outward_arrays_are_an_error():
    X = np.linspace(0.1, 1, 30)[:, None] * np.array([[1.0, 2.0]])
    with pytest.raises(DataError, match="every sample moves away from the attractor"):
        LPVDS().fit(X, X.copy(), attractor=[0.0, 0.0])


def test_zero_velocities_are_an_error(curved):
    with pytest.raises(DataError, match="X_dot: all velocities are zero"):
        LPVDS().fit(curved.X, np.zeros_like(curved.X), attractor=[0.0, 0.0])


def test_duplicate_points_error_and_warning(curved):
    X = np.repeat(np.array([[1.0, 1.0], [2.0, 0.0], [1.0, -1.0]]), 10, axis=0)
    with pytest.raises(DataError, match="X has only 3 distinct position"):
        LPVDS().fit(X, -X, attractor=[0.0, 0.0])
    X2 = np.vstack([curved.X] + [curved.X[:40]] * 15)
    V2 = np.vstack([curved.X_dot] + [curved.X_dot[:40]] * 15)
    with pytest.warns(UserWarning, match="samples are exact duplicates"):
        check_convergent_data(X2, V2, np.zeros(2))


def test_not_fitted_certificate():
    from stableds.exceptions import NotFittedError

    with pytest.raises(NotFittedError, match="not fitted yet"):
        LPVDS().stability_certificate()


def test_gamma_in_fit_matches_model_responsibilities(fitted_2d, curved):
    model = fitted_2d["qlf"]
    K, d = model.n_components_, 2
    # temperature="auto" (the default) tempers the posterior after step 2 by temperature_.
    cache = mixture_cache(model.weights_, model.means_, model.covariances_,
                          np.zeros((K, d, d)), np.zeros((K, d)),
                          temperature=model.temperature_)
    np.testing.assert_array_equal(mixture_gamma(curved.X, cache), model.responsibilities(curved.X))


def test_3d_phys_gmm_mat_file_gives_certified_converging_lpvds(tmp_path):
    """3-D demonstrations in the phys-gmm/ds-opt .mat layout (cell array of 2d x T)."""
    from scipy.io import savemat

    from stableds.data import load_builtin, load_demos
    from stableds.metrics import grid_convergence

    demos = load_builtin("thesis3d")
    cells = np.empty((1, demos.n_demos), dtype=object)
    for m, (p, v, _t) in enumerate(demos):
        cells[0, m] = np.vstack([p.T, v.T])
    path = tmp_path / "thesis3d_physgmm.mat"
    savemat(path, {"data": cells, "dt": demos.dt})
    loaded = load_demos(path, attractor=demos.attractor)
    assert loaded.n_dims == 3 and loaded.n_demos == 9
    for constraint in ("qlf", "pqlf"):
        model = LPVDS(constraint=constraint, n_components=4).fit(loaded)
        assert model.stability_certificate().holds
        fraction, _ = grid_convergence(model, loaded, n_per_dim=3)
        assert fraction == 1.0


def test_cvxpy_inaccurate_note_is_not_passed_on():
    import warnings

    from stableds.optim.lpv import _solve

    class Inaccurate:
        status = None

        def solve(self, **_kw):
            warnings.warn("Solution may be inaccurate. Try another solver, ...", UserWarning,
                          stacklevel=1)
            self.status = "optimal_inaccurate"

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        status, _solver = _solve(Inaccurate(), "test problem")
    assert status == "optimal_inaccurate"      # returned for the caller to certify and report
    assert caught == []


def test_inaccurate_status_that_certifies_is_recorded_not_warned(curved, monkeypatch):
    import dataclasses
    import warnings

    import stableds.optim.lpv as lpv

    real = lpv.fit_lpv_matrices

    def inaccurate(*args, **kw):
        A, solve = real(*args, **kw)
        return A, dataclasses.replace(solve, status="optimal_inaccurate")

    monkeypatch.setattr(lpv, "fit_lpv_matrices", inaccurate)
    g = np.ones((len(curved.X), 1))
    E = curved.X - curved.attractor
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sol = learn_lpv_parameters(E, curved.X_dot, g, constraint="qlf")
    assert sol.status == "optimal_inaccurate"
    assert sol.details["certified_despite_status"] == "optimal_inaccurate"

    def failing(*args, **kw):  # an inaccurate status whose matrices fail: an error, with it
        A, solve = real(*args, **kw)
        return -A, dataclasses.replace(solve, status="optimal_inaccurate")

    monkeypatch.setattr(lpv, "fit_lpv_matrices", failing)
    with pytest.raises(SolverError, match="optimal_inaccurate") as info:
        learn_lpv_parameters(E, curved.X_dot, g, constraint="qlf")
    assert info.value.status == "optimal_inaccurate"


def _two_regions():
    """Points along a line (component 0) and a handful of points near a far corner that one
    component explains alone (component 1): its off-line directions are not seen by the data."""
    rng = np.random.default_rng(0)
    t = np.linspace(1.0, 0.05, 200)
    E0 = np.stack([t, 0.02 * rng.standard_normal(200)], axis=1)
    V0 = -E0 * 1.0
    E1 = np.array([[0.3, 0.8], [0.31, 0.81], [0.29, 0.79]])
    V1 = np.array([[-30.0, 10.0], [-31.0, 10.5], [-29.0, 9.5]])  # a burst of speed on few points
    E, V = np.vstack([E0, E1]), np.vstack([V0, V1])
    gamma = np.zeros((len(E), 2))
    gamma[:200, 0] = 1.0
    gamma[200:, 1] = 1.0
    return E, V, gamma


def test_the_gain_bound_caps_every_component_at_c_times_the_data_rate():
    from stableds.optim.lpv import data_gain_rate

    E, V, gamma = _two_regions()
    free = learn_lpv_parameters(E, V, gamma, constraint="qlf", gain_bound=None)
    rate = data_gain_rate(E, V)
    gains_free = np.linalg.norm(free.A, 2, axis=(1, 2))
    assert gains_free.max() > 2.0 * rate  # unbounded, the few-point component runs away
    sol = learn_lpv_parameters(E, V, gamma, constraint="qlf", gain_bound=2.0)
    gains = np.linalg.norm(sol.A, 2, axis=(1, 2))
    assert gains.max() <= 2.0 * rate * (1 + 1e-4)
    assert sol.details["max_gain_scaled"] <= sol.details["gain_bound_scaled"] * (1 + 1e-4)
    assert certify_ok(sol)


def certify_ok(sol):
    from stableds.math.lyapunov import certify_linear_mixture

    d = sol.A.shape[-1]
    return certify_linear_mixture(sol.A, np.zeros(sol.A.shape[:2]), np.zeros(d), P=sol.P,
                                  margin=sol.margin).holds


@pytest.mark.parametrize("constraint", ["pqlf", "pqlf-joint"])
def test_a_gain_bound_below_the_margin_is_raised_and_stays_feasible(constraint):
    from stableds.optim.lpv import feasible_gain_bound

    E, V, gamma = _two_regions()
    sol = learn_lpv_parameters(E, V, gamma, constraint=constraint, margin=0.5, gain_bound=1e-6)
    assert certify_ok(sol)
    imposed = sol.details["gain_bound_scaled"]
    assert imposed == pytest.approx(feasible_gain_bound(0.0, sol.P, 0.5 + 1e-4), rel=1e-9)
    assert sol.details["max_gain_scaled"] <= imposed * (1 + 1e-4)


def test_lpvds_gain_bound_setting_is_checked_and_used():
    demos = _curved_2d()
    with pytest.raises(ValueError, match="gain_bound"):
        LPVDS(gain_bound=-1.0).fit(demos)
    bounded = LPVDS(constraint="qlf", gain_bound=1.5).fit(demos)
    v_max = np.linalg.norm(demos.X_dot, axis=1).max()
    r_max = np.linalg.norm(demos.X - bounded.attractor_, axis=1).max()
    limit = max(1.5 * v_max / r_max,
                bounded.fit_info_["gain_bound_scaled"] * bounded.fit_info_["velocity_scale"]
                / bounded.fit_info_["position_scale"])
    assert np.linalg.norm(bounded.A_, 2, axis=(1, 2)).max() <= limit * (1 + 1e-4)
    assert "gain_bound_scaled" not in LPVDS(constraint="qlf", gain_bound=None).fit(
        demos).fit_info_


def test_lpvds_on_the_dirichlet_process_baseline_is_certified_and_named():
    from stableds.methods import make_model

    demos = _curved_2d()
    model = make_model("lpvds-dpgmm-pqlf", random_state=0)
    assert model.clustering == "dpgmm"
    model.fit(demos)
    assert model.stability_certificate().holds
    assert 1 <= model.n_components_ < 20
    with pytest.raises(ValueError, match="infers the number of components"):
        make_model("lpvds-dpgmm-pqlf", n_components=3)


def test_heldout_k_is_fit_gmms_choice_on_the_demonstrations_and_needs_two_of_them():
    from stableds.mixture import fit_gmm

    demos = _curved_2d()
    model = LPVDS(n_components="heldout").fit(demos)
    assert model.fit_info_["clustering_criterion"] == "heldout"
    # The same sweep as fit_gmm's on the demos (one fold per demonstration), cap HELDOUT_K_MAX.
    ref = fit_gmm(demos.X, "heldout", k_max=30, n_init=4, groups=demos.demo_ids, random_state=0)
    assert model.n_components_ == ref.n_components
    assert model.fit_info_["clustering_scores"] == ref.scores
    assert max(ref.scores) < 30  # its own stopping, not the cap
    default = LPVDS().fit(demos)
    assert default.fit_info_["clustering_criterion"] == "bic"
    assert max(default.fit_info_["clustering_scores"]) <= 10  # BIC_K_MAX
    fixed = LPVDS(n_components=2).fit(demos)
    assert fixed.fit_info_["clustering_criterion"] is None and fixed.n_components_ == 2
    with pytest.raises(DataError, match="needs Demonstrations with at least 2 of them; got "
                                        "stacked arrays"):
        LPVDS(n_components="heldout").fit(demos.X, demos.X_dot, attractor=demos.attractor)
    with pytest.raises(ValueError, match="n_components"):
        LPVDS(n_components="cv").fit(demos)
