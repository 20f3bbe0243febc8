"""DiffeoDS and the coupling-layer diffeomorphism of stableds.math.diffeo."""

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stableds import Demonstrations, DiffeoDS, load, rollout, save
from stableds.ds.base import off_data_weight
from stableds.ds.diffeo import DIRECTION_POINTS, DIRECTION_WEIGHT
from stableds.exceptions import DataError, ModelFileError
from stableds.math import diffeo as D
from stableds.methods import make_model
from stableds.metrics import cosine_dissimilarity, grid_starts

SMALL = {"n_layers": 4, "n_features": 16, "max_iter": 80}


def _maps(seed: int, d: int = 2, L: int = 5, M: int = 12, scale: float = 0.5):
    rng = np.random.default_rng(seed)
    maps = D.random_couplings(d, L, M, 0.7, rng)
    theta = rng.normal(size=maps.weights.shape) * scale
    for layer, k in enumerate(maps.conditioners):
        theta[layer, :, k] = 0.0
    return D.CouplingMaps(maps.conditioners, maps.frequencies, maps.phases, theta)


def _turning_demos(d: int = 2, n_demos: int = 3) -> Demonstrations:
    """Arcs that turn 200° around the attractor at the origin (no quadratic V fits them)."""
    t = np.linspace(0.0, 1.0, 120)
    pos = []
    for m in range(n_demos):
        radius = (10.0 + m) * (1.0 - t) ** 1.5
        angle = np.pi * (0.2 + 1.1 * t)
        p = np.zeros((len(t), d))
        p[:, 0], p[:, 1] = radius * np.cos(angle), radius * np.sin(angle)
        if d > 2:
            p[:, 2] = 3.0 * np.sin(np.pi * t) * (1.0 - t)
        pos.append(p)
    return Demonstrations.from_arrays(pos, dt=0.02, attractor=np.zeros(d))


def _numeric_gradient(loss, maps: D.CouplingMaps, h: float = 1e-6) -> np.ndarray:
    """Central differences of loss(maps) in each free weight (column k_l stays 0)."""
    num = np.zeros_like(maps.weights)
    for idx in np.ndindex(num.shape):
        if idx[2] == maps.conditioners[idx[0]]:
            continue
        for sign in (1, -1):
            th = maps.weights.copy()
            th[idx] += sign * h
            num[idx] += sign * loss(D.CouplingMaps(maps.conditioners, maps.frequencies,
                                                   maps.phases, th)) / (2 * h)
    return num


@pytest.fixture(scope="module")
def model() -> DiffeoDS:
    return DiffeoDS(**SMALL).fit(_turning_demos())


# -- the map ------------------------------------------------------------------------------------
@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), d=st.integers(1, 4), spread=st.floats(0.1, 100.0))
def test_coupling_inverse_undoes_forward_at_random_points(seed, d, spread):
    maps = _maps(seed, d=d, scale=2.0)
    U = np.random.default_rng(seed + 1).normal(size=(50, d)) * spread
    Z, J = D.coupling_forward(U, maps, jacobian=True)
    assert np.allclose(D.coupling_inverse(Z, maps), U, atol=1e-9 * max(1.0, spread))
    assert np.allclose(np.linalg.det(J), 1.0)   # unit triangular layers: det J = 1


def test_jacobian_matches_finite_differences():
    maps = _maps(3, d=3)
    U = np.random.default_rng(0).normal(size=(20, 3))
    _, J = D.coupling_forward(U, maps, jacobian=True)
    h = 1e-6
    cols = [(D.coupling_forward(U + h * e, maps)[0] - D.coupling_forward(U - h * e, maps)[0])
            / (2 * h) for e in np.eye(3)]
    assert np.allclose(J, np.stack(cols, axis=2), atol=1e-6)


def test_matching_gradient_matches_finite_differences():
    maps = _maps(5, d=2, L=3, M=6)
    rng = np.random.default_rng(1)
    U, Q = rng.normal(size=(30, 2)), rng.normal(size=(30, 2))
    _, grad = D.matching_loss(maps, U, Q, ridge=1e-2)
    num = _numeric_gradient(lambda m: D.matching_loss(m, U, Q, ridge=1e-2)[0], maps)
    assert np.allclose(grad, num, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("d", [2, 3])
def test_direction_gradient_matches_finite_differences(d):
    maps = _maps(6, d=d, L=4, M=6)
    rng = np.random.default_rng(2)
    U, V = rng.normal(size=(25, d)), rng.normal(size=(25, d))
    _, grad = D.direction_loss(maps, U, V)
    num = _numeric_gradient(lambda m: D.direction_loss(m, U, V)[0], maps)
    assert np.abs(grad).max() > 1e-3
    assert np.allclose(grad, num, rtol=1e-5, atol=1e-7)


def test_direction_loss_is_the_fields_angle_to_the_velocities():
    maps = _maps(7, d=2)
    U = np.random.default_rng(3).normal(size=(40, 2))
    identity = D.CouplingMaps(maps.conditioners, maps.frequencies, maps.phases,
                              np.zeros_like(maps.weights))
    # φ = identity: the field runs along −u, so −u scores 0, u 2, a right angle 1
    assert D.direction_loss(identity, U, -3.0 * U)[0] == pytest.approx(0.0, abs=1e-12)
    assert D.direction_loss(identity, U, U)[0] == pytest.approx(2.0)
    assert D.direction_loss(identity, U, U @ [[0.0, 1.0], [-1.0, 0.0]])[0] == pytest.approx(1.0)
    # a curved φ: the velocities J_φ⁻¹(−(φ(u) − φ(0))) (the field's directions) score 0
    E, W = D.latent_pullback(U, maps, D.coupling_forward(np.zeros((1, 2)), maps)[0][0])
    assert D.direction_loss(maps, U, -W)[0] == pytest.approx(0.0, abs=1e-10)
    assert D.direction_loss(maps, U, -U)[0] > 1e-3


def test_direction_points_drop_rest_and_the_attractor_and_thin_evenly():
    U = np.arange(20.0).reshape(10, 2)
    V = np.ones((10, 2)) * 2.0
    V[3] = 1e-6                       # at rest
    U[0] = 0.0                        # the attractor
    P, Vhat = D.direction_points(U, V, 100)
    assert len(P) == 8 and not np.any(np.all(P == U[3], axis=1))
    assert np.allclose(np.linalg.norm(Vhat, axis=1), 1.0)
    P4, _ = D.direction_points(U, V, 4)
    assert len(P4) == 4 and np.array_equal(P4[[0, -1]], P[[0, -1]])


def test_direction_term_aligns_the_field_with_the_demonstrations():
    demos = _turning_demos()
    X, X_dot = demos.X, demos.X_dot
    fits = {w: DiffeoDS(**SMALL, direction_weight=w).fit(demos) for w in (0.0, 0.3)}
    edot = {w: cosine_dissimilarity(X_dot, m.predict(X)) for w, m in fits.items()}
    assert np.isnan(fits[0.0].fit_info_["direction_loss"])
    plain = fits[0.0]
    points = D.direction_points(X / plain.scale_, X_dot, DIRECTION_POINTS)
    assert fits[0.3].fit_info_["direction_loss"] < D.direction_loss(plain._maps(), *points)[0]
    assert edot[0.3] < 0.8 * edot[0.0]
    assert fits[0.3].stability_certificate().holds


def test_inverse_lipschitz_bound_holds():
    maps = _maps(8, d=2, scale=1.0)
    bound = D.inverse_lipschitz_bound(maps)
    rng = np.random.default_rng(2)
    Z1, Z2 = rng.normal(size=(2000, 2)) * 3, rng.normal(size=(2000, 2)) * 3
    ratio = (np.linalg.norm(D.coupling_inverse(Z1, maps) - D.coupling_inverse(Z2, maps), axis=1)
             / np.linalg.norm(Z1 - Z2, axis=1))
    assert 1.0 <= bound and ratio.max() <= bound


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 10_000), floor=st.sampled_from([0.0, 0.3]))
def test_speed_lower_bound_holds_everywhere(seed, floor):
    rng = np.random.default_rng(seed)
    centers = rng.normal(size=(15, 2))
    eta, offset = rng.normal(size=15) * 2, float(rng.normal())
    low = D.speed_lower_bound(centers, 0.8, eta, offset, floor)
    assert low >= floor
    pts = rng.normal(size=(5000, 2)) * 1.5
    assert D.speed_field(pts, centers, 0.8, eta, offset, floor).min() >= low * (1 - 1e-12)


def test_speed_floor_is_met_without_flattening():
    # s = floor + exp(σ): the floor holds whatever the fitted weights, and (unlike the former
    # exp(σ) whose negative weights were shrunk onto the floor) the profile above it is kept.
    rng = np.random.default_rng(0)
    U = rng.normal(size=(300, 2))
    ratio = np.exp(3 * np.sin(4 * U[:, 0]))
    centers = D.cover_centers(U, 0.2)
    free, free_offset = D.fit_speed(U, ratio, centers, 0.4, ridge=1e-6)
    assert D.speed_lower_bound(centers, 0.4, free, free_offset) < 0.5   # the floor binds
    eta, offset = D.fit_speed(U, ratio, centers, 0.4, ridge=1e-6, floor=0.5)
    assert D.speed_lower_bound(centers, 0.4, eta, offset, 0.5) >= 0.5
    s_free = D.speed_field(U, centers, 0.4, free, free_offset)
    s = D.speed_field(U, centers, 0.4, eta, offset, 0.5)
    assert s.min() >= 0.5
    fast = ratio > 2.0          # well above the floor: fitted as well as without it
    err = np.abs(np.log(s) - np.log(ratio))[fast].mean()
    err_free = np.abs(np.log(s_free) - np.log(ratio))[fast].mean()
    assert err <= 1.5 * err_free + 0.05


# -- the model ----------------------------------------------------------------------------------
def test_fits_a_turning_motion_and_certifies_it(model):
    demos = _turning_demos()
    cert = model.stability_certificate()
    assert cert.holds and cert.kind == "diffeo" and cert.rate >= model.margin_
    pred = model.predict(demos.X)
    cos = np.sum(pred * demos.X_dot, axis=1) / (
        np.linalg.norm(pred, axis=1) * np.linalg.norm(demos.X_dot, axis=1) + 1e-300)
    assert np.median(cos) > 0.95
    assert np.allclose(model.predict(np.zeros(2)), 0.0, atol=1e-12)


@settings(max_examples=30, deadline=None)
@given(direction=st.floats(0, 2 * np.pi), distance=st.floats(30.0, 1e4))
def test_v_decreases_far_outside_the_data(model, direction, distance):
    x = distance * np.array([np.cos(direction), np.sin(direction)])
    f = model.predict(x)
    V = lambda p: model.lyapunov(p[None, :])[0][0]  # noqa: E731
    h = 1e-6 * distance / max(np.linalg.norm(f), 1e-300)
    v_dot = (V(x + h * f) - V(x - h * f)) / (2 * h)   # independent of the closed form
    assert v_dot < 0
    rate = -v_dot / V(x)
    assert rate >= model.stability_certificate().rate * (1 - 1e-4)
    # far off the data (β = 1) the off-data floor alone gives the latent rate 2ρ, or the
    # demonstrations' top speed where that is slower (the floor's speed cap)
    assert (rate >= 2.0 * model.off_data_rate_ * (1 - 1e-4)
            or np.linalg.norm(f) >= model.off_data_speed_ * (1 - 1e-4))


def test_rollouts_arrive_within_the_certificate_bound(model):
    cert = model.stability_certificate()
    starts = np.array([[12.0, 3.0], [-15.0, 8.0], [40.0, -40.0], [0.5, -9.0]])
    tol = 0.05
    bound = cert.time_to_reach(starts, tol)
    assert np.all(np.isfinite(bound))
    res = rollout(model, starts, dt=0.01, tol=tol, max_steps=200_000, method="rk4")
    for traj, b in zip(res, bound, strict=True):
        dist = np.linalg.norm(traj.positions - model.attractor_, axis=1)
        arrived = np.flatnonzero(dist <= tol)
        assert len(arrived), "the rollout never reached the tolerance"
        assert traj.times[arrived[0]] <= b


def test_model_file_round_trip_and_tampered_files(model, tmp_path):
    path = tmp_path / "m.json"
    save(model, path)
    back = load(path)
    X = np.random.default_rng(0).normal(size=(30, 2)) * 10
    assert np.allclose(back.predict(X), model.predict(X))
    assert back.stability_certificate().rate == pytest.approx(model.stability_certificate().rate)
    doc = json.loads(path.read_text())
    state = doc["state"]
    k = int(state["conditioners_"]["data"][0])
    state["weights_"]["data"][k] = 0.3          # θ_0[0, k]: layer 0 now shifts its own input
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(doc))
    with pytest.raises(ModelFileError, match="not coupling layers"):
        load(bad)
    doc = json.loads(path.read_text())
    # s ≥ s_floor holds whatever η, so a slower field than stated needs a lower floor
    doc["state"]["speed_floor_"] *= 0.5
    bad.write_text(json.dumps(doc))
    with pytest.raises(ModelFileError, match="certificate"):
        load(bad)
    del doc["certificate"]                       # without the summary: loads, but fails
    bad.write_text(json.dumps(doc))
    assert not load(bad).stability_certificate().holds
    doc = json.loads(path.read_text())
    doc["state"]["off_data_rate_"] = 0.0         # off_data="contract" needs a rate > 0
    bad.write_text(json.dumps(doc))
    with pytest.raises(ModelFileError, match="off_data='contract' needs"):
        load(bad)
    doc = json.loads(path.read_text())
    doc["state"]["off_data_speed_"] = -1.0        # the floor's speed cap must be ≥ 0
    bad.write_text(json.dumps(doc))
    with pytest.raises(ModelFileError, match="off_data_speed_' must be ≥ 0"):
        load(bad)


def test_three_and_one_dimensional_data():
    demos3 = _turning_demos(d=3)
    m3 = DiffeoDS(**SMALL).fit(demos3)
    assert m3.stability_certificate().holds
    assert m3.predict(demos3.X).shape == demos3.X.shape
    t = np.linspace(0, 1, 50)[:, None]
    demos1 = Demonstrations.from_arrays([5 * (1 - t) ** 2, -4 * (1 - t) ** 2], dt=0.02,
                                        attractor=np.zeros(1))
    m1 = DiffeoDS(**SMALL).fit(demos1)
    assert m1.stability_certificate().holds
    assert np.all(m1.predict(np.array([[3.0], [-2.0]])) * np.array([[3.0], [-2.0]]) < 0)


def test_seeded_and_registered():
    demos = _turning_demos()
    a = make_model("diffeo", random_state=1)
    for k, v in SMALL.items():
        setattr(a, k, v)
    b = DiffeoDS(**SMALL, random_state=1)
    c = DiffeoDS(**SMALL, random_state=2)
    X = np.random.default_rng(3).normal(size=(10, 2)) * 5
    pa, pb, pc = (m.fit(demos).predict(X) for m in (a, b, c))
    assert np.array_equal(pa, pb) and not np.allclose(pa, pc)


def test_bad_input_is_refused_clearly():
    demos = _turning_demos()
    with pytest.raises(DataError, match="needs Demonstrations"):
        DiffeoDS().fit(demos.X, demos.X_dot, attractor=np.zeros(2))
    with pytest.raises(ValueError, match="n_layers must be an integer >= 1"):
        DiffeoDS(n_layers=0).fit(demos)
    with pytest.raises(ValueError, match="rate must be 'auto' or a positive "):
        DiffeoDS(rate="fast").fit(demos)
    with pytest.raises(ValueError, match="n_layers must be 'auto' or a positive "):
        DiffeoDS(n_layers="many").fit(demos)
    with pytest.raises(ValueError, match="bandwidth must be 'auto' or a positive "):
        DiffeoDS(bandwidth="wide").fit(demos)
    with pytest.raises(ValueError, match="direction_weight must be 'auto' or a number ≥ 0"):
        DiffeoDS(direction_weight="strong").fit(demos)
    with pytest.raises(ValueError, match="direction_weight"):
        DiffeoDS(direction_weight=-0.1).fit(demos)


@pytest.mark.parametrize("d", [2, 3])
def test_auto_layers_and_bandwidth_follow_the_dimension(d):
    # "auto": 6 layers per coordinate and the bandwidth 0.7·√(2/d) (the same length relative
    # to one coordinate's RMS spread ℓ/√d): 12 × 0.7 in 2-D (the former defaults), 18 in 3-D
    demos = _turning_demos(d)
    kw = {"n_features": 8, "max_iter": 5}
    auto = DiffeoDS(**kw).fit(demos)
    assert auto.n_components_ == 6 * d
    explicit = DiffeoDS(**kw, n_layers=6 * d, bandwidth=0.7 * np.sqrt(2.0 / d)).fit(demos)
    X = np.random.default_rng(4).normal(size=(20, d)) * 6
    assert np.array_equal(auto.predict(X), explicit.predict(X))
    other = DiffeoDS(**kw, n_layers=6 * d, bandwidth=0.7).fit(demos)
    assert (d == 2) == np.array_equal(auto.predict(X), other.predict(X))


def test_plot_draws_the_models_own_level_sets(model):
    pytest.importorskip("matplotlib")
    from stableds.plotting import _lyapunov_on, plot_model

    pts = np.random.default_rng(0).normal(size=(40, 2)) * 10
    V, V_dot = _lyapunov_on(model, model.stability_certificate(), pts, model.predict(pts))
    assert np.allclose(V, model.lyapunov(pts)[0]) and np.all(V_dot < 0)
    quadratic = np.sum(pts ** 2, axis=1)
    assert not np.allclose(V / V.max(), quadratic / quadratic.max(), atol=1e-2)   # curved
    fig = plot_model(model, _turning_demos(), density=20)
    assert fig.axes[0].collections


def test_demos_of_different_shapes_are_unrolled_one_by_one():
    one = _turning_demos()
    assert DiffeoDS(**SMALL).fit(one).fit_info_["paths"] == "mean"
    mirrored = [p * np.array([1.0, -1.0]) for p in one.positions]   # the other way round
    both = Demonstrations.from_arrays([*one.positions, *mirrored], dt=0.02,
                                      attractor=np.zeros(2))
    model = DiffeoDS(**SMALL).fit(both)
    assert model.fit_info_["paths"] == "each" and model.fit_info_["path_spread"] > 0.4
    # direction_weight="auto": the direction term with one line per demo only
    assert model.fit_info_["direction_weight"] == DIRECTION_WEIGHT > 0
    assert np.isfinite(model.fit_info_["direction_loss"])
    plain = DiffeoDS(**SMALL, direction_weight=0.0).fit(both)
    assert not np.array_equal(plain.weights_, model.weights_)
    auto_one = DiffeoDS(**SMALL).fit(one)
    assert auto_one.fit_info_["direction_weight"] == 0.0
    assert np.array_equal(auto_one.weights_,
                          DiffeoDS(**SMALL, direction_weight=0.0).fit(one).weights_)
    pred = model.predict(both.X)
    cos = np.sum(pred * both.X_dot, axis=1) / (
        np.linalg.norm(pred, axis=1) * np.linalg.norm(both.X_dot, axis=1) + 1e-300)
    assert np.median(cos) > 0.9 and model.stability_certificate().holds
    with pytest.raises(ValueError, match="paths must be one of 'auto', 'mean', 'each'"):
        DiffeoDS(paths="all").fit(one)


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 10_000), d=st.integers(1, 4), spread=st.floats(0.1, 30.0))
def test_point_velocity_equals_the_batch_field(seed, d, spread):
    maps = _maps(seed, d=d, scale=0.5)
    rng = np.random.default_rng(seed + 7)
    centers = rng.normal(size=(25, d))
    eta, offset, floor = rng.normal(size=25), float(rng.normal()), 0.2
    z_star = D.coupling_forward(np.zeros((1, d)), maps)[0][0]
    field = D.point_field(maps, z_star, 0.7, centers, 0.6, eta, offset, floor)
    U = rng.normal(size=(20, d)) * spread
    U[0] = centers[3] + 0.01        # inside bumps, and at the attractor
    U[1] = 0.0
    s = D.speed_field(U, centers, 0.6, eta, offset, floor)
    batch = D.pullback_velocity(U, maps, z_star, 0.7, s)
    point = np.array([D.point_velocity(field, u.tolist()) for u in U])
    assert np.allclose(point, batch, rtol=1e-12, atol=1e-12 * np.abs(batch).max())
    # with the layers' Hermite tables over the span of a few points (points beyond it are
    # evaluated exactly): equal to the tables' error, ~(ω_max h)⁴/384 of the layer bounds
    tabled = D.point_field(maps, z_star, 0.7, centers, 0.6, eta, offset, floor,
                           span=rng.normal(size=(5, d)))
    assert d == 1 or any(layer[4] is not None for layer in tabled.layers)
    point = np.array([D.point_velocity(tabled, u.tolist()) for u in U])
    assert np.allclose(point, batch, rtol=1e-8, atol=1e-9 * np.abs(batch).max())
    # the bumps' q² handed in (as the learner takes it, in one product with other rows)
    given = np.array([D.point_velocity(tabled, u.tolist(), bumps=tabled.bump_table @ np.r_[
        u, 1.0, u @ u]) for u in U])
    assert np.allclose(given, point, rtol=1e-13, atol=1e-13 * np.abs(point).max())


def test_layer_tables_are_accurate_and_exact_at_their_nodes():
    maps = _maps(3, d=3, scale=1.0)
    z_star = D.coupling_forward(np.zeros((1, 3)), maps)[0][0]
    field = D.point_field(maps, z_star, 1.0, np.zeros((0, 3)), 1.0, np.zeros(0), 0.0,
                          span=np.zeros((1, 3)))
    U = np.random.default_rng(0).uniform(-1.5, 1.5, size=(200, 3))   # inside every table
    E, W = D.latent_pullback(U, maps, z_star)
    point = np.array([D.point_velocity(field, u.tolist()) for u in U])
    err = np.abs(point + W).max() / np.abs(W).max()
    assert err < 1e-9
    # the table of layer 0: n intervals of 8 coefficients per shifted coordinate
    s0, inv_h, n, rows = field.layers[0][4]
    assert n > 100 and len(rows) == n * 8 * 2


def test_predict_fast_path_equals_the_batch_path(model, monkeypatch):
    import stableds.ds.diffeo as module

    X = np.random.default_rng(4).normal(size=(module.POINT_BATCH, 2)) * 8
    fast = np.array([model.predict(x) for x in X])
    assert np.array_equal(model.predict(X), fast)                  # small batch: point path
    monkeypatch.setattr(module, "POINT_BATCH", 0)
    batch = model.predict(X)
    assert np.allclose(fast, batch, rtol=1e-9, atol=1e-9 * np.abs(batch).max())
    assert model.predict(X[0]).shape == (2,)


@pytest.mark.parametrize(("d", "off_data"), [(3, "contract"), (1, "contract"),
                                             (2, "mixture")])
def test_predict_fast_path_equals_the_batch_path_in_every_dimension(d, off_data, monkeypatch):
    # the d-D loop (3-D, 1-D) and the 2-D loop without an off-data floor (no β rows in the
    # one-point product), at points on the demos (β ≈ 0), beside them and far off (β ≈ 1,
    # where the floor's speed cap binds)
    import stableds.ds.diffeo as module

    demos = _turning_demos(d=d) if d > 1 else Demonstrations.from_arrays(
        [5 * (1 - np.linspace(0, 1, 50)[:, None]) ** 2], dt=0.02, attractor=np.zeros(1))
    fitted = DiffeoDS(**SMALL, off_data=off_data).fit(demos)
    assert (fitted._off_index is None) == (off_data == "mixture")
    rng = np.random.default_rng(11)
    on = demos.X[np.linspace(0, len(demos.X) - 1, 6).astype(int)]
    X = np.vstack([on, on + rng.normal(size=(6, d)), rng.normal(size=(6, d)) * 40])
    if off_data == "contract":
        beta = off_data_weight(X, fitted.off_data_points_, fitted.off_data_widths_)
        assert beta.min() < 1e-3 and beta.max() > 0.99
    fast = np.array([fitted.predict(x) for x in X])
    monkeypatch.setattr(module, "POINT_BATCH", 0)
    batch = fitted.predict(X)
    assert np.allclose(fast, batch, rtol=1e-9, atol=1e-10 * np.abs(batch).max())


def test_files_from_before_the_distance_speed_model_load_unchanged(tmp_path):
    # Files written before `speed_model` (and per-bump radii) hold one scalar radius and no
    # speed_model setting: they load as speed_model="ratio" (s = s_floor + e^σ) and give the
    # field they were written with.
    demos = _turning_demos()
    old = DiffeoDS(**SMALL, speed_model="ratio", speed_radius=0.1, off_data="mixture").fit(demos)
    path = tmp_path / "old.json"
    save(old, path)
    doc = json.loads(path.read_text())
    del doc["params"]["speed_model"], doc["params"]["off_data"]
    for name in ("off_data_points_", "off_data_widths_", "off_data_rate_", "off_data_speed_"):
        del doc["state"][name]
    doc["params"]["speed_radius"] = 0.1
    doc["state"]["speed_radius_"] = 0.1
    path.write_text(json.dumps(doc))
    back = load(path)
    assert back.speed_model == "ratio" and back.speed_radius_ == 0.1
    assert back.off_data == "mixture" and len(back.off_data_points_) == 0
    X = np.random.default_rng(5).normal(size=(30, 2)) * 8
    assert np.allclose(back.predict(X), old.predict(X), rtol=1e-12, atol=1e-12)
    assert back.stability_certificate().holds
    new = DiffeoDS(**SMALL).fit(demos)
    assert new.speed_model == "distance" and not np.allclose(new.predict(X), old.predict(X))
    # files written before the floor's speed cap load without it (off_data_speed_ = 0)
    path = tmp_path / "capless.json"
    save(new, path)
    doc = json.loads(path.read_text())
    del doc["state"]["off_data_speed_"]
    path.write_text(json.dumps(doc))
    uncapped = load(path)
    assert uncapped.off_data_speed_ == 0.0
    new.off_data_speed_ = 0.0
    new._after_load()
    far = X * 5
    assert np.allclose(uncapped.predict(far), new.predict(far), rtol=1e-12, atol=1e-12)
    assert np.allclose(uncapped.predict(far[0]), new.predict(far[0]), rtol=1e-12)
    with pytest.raises(ValueError, match="speed_model must be one of 'distance', 'ratio'"):
        DiffeoDS(speed_model="log").fit(demos)
    with pytest.raises(ValueError, match="speed_radius must be a finite number > 0"):
        DiffeoDS(speed_radius=(0.5, -1.0)).fit(demos)


def test_distance_speed_model_sets_the_speed_from_the_latent_distance(model):
    # s = s_floor + e^σ μ + β min(ρ/a, v_cap/(ℓa‖J⁻¹E‖)), μ = ‖E‖/‖J⁻¹E‖:
    # ‖f‖ = ℓa (s_floor ‖J⁻¹E‖ + e^σ ‖E‖) + β min(ℓρ‖J⁻¹E‖, v_cap), β the off-data weight
    X = np.random.default_rng(6).normal(size=(50, 2)) * 10
    U = (X - model.attractor_) / model.scale_
    E, W = D.latent_pullback(U, model._maps(), model._latent_target)
    sigma = np.log(D.speed_field(U, model.speed_centers_, model.speed_radius_,
                                 model.speed_weights_, model.speed_offset_))
    beta = off_data_weight(X, model.off_data_points_, model.off_data_widths_)
    assert beta.max() > 0.5 and beta.min() < 0.5    # points on and off the data
    w = np.linalg.norm(W, axis=1)
    cap = model.off_data_speed_
    added = beta * np.minimum(model.scale_ * model.off_data_rate_ * w, cap)
    assert np.any(model.scale_ * model.off_data_rate_ * w > cap)   # the cap binds somewhere
    want = model.scale_ * model.gain_ * (model.speed_floor_ * w
                                         + np.exp(sigma) * np.linalg.norm(E, axis=1)) + added
    assert np.allclose(np.linalg.norm(model.predict(X), axis=1), want, rtol=1e-10)
    for x in X[:8]:                              # the one-point path caps it the same way
        assert np.allclose(model.predict(x), model.predict(np.vstack([x] * 5))[0], rtol=1e-8)
    mu = D.distance_multiplier(E, W)
    assert np.all(mu >= 1.0 / D.inverse_lipschitz_bound(model._maps()) * (1 - 1e-12))


def test_off_data_floor_brings_every_grid_start_in_quickly():
    # Off the demos the learned speed factor can be small (σ = σ₀, and μ small where φ⁻¹
    # stretches); the off-data floor β ρ/a gives a latent rate ≥ ρβ ≥ 3/T·β there. Here the
    # slowest grid start takes 1.05 T with it and 2.0 T without.
    demos = _turning_demos()
    T = demos.longest_duration
    floor = DiffeoDS(**SMALL).fit(demos)
    bare = DiffeoDS(**SMALL, off_data="mixture").fit(demos)
    assert floor.off_data_rate_ >= 3.0 / T * (1 - 1e-9)
    starts = grid_starts(demos)
    kw = {"dt": 0.01, "tol": 0.05, "max_steps": int(1.5 * T / 0.01), "method": "rk4"}
    assert rollout(floor, starts, **kw).converged_fraction == 1.0
    assert rollout(bare, starts, **kw).converged_fraction < 1.0
    # the floor only adds speed: the certificate is the same as without it, and on the
    # training points the field is unchanged to the weight's 2e-3·ρ/a
    assert floor.stability_certificate().rate == pytest.approx(bare.stability_certificate().rate)
    s_floor, _ = floor._field((demos.X - floor.attractor_) / floor.scale_)
    s_bare, _ = bare._field((demos.X - bare.attractor_) / bare.scale_)
    assert np.all(s_floor >= s_bare)
    assert np.all(s_floor - s_bare <= 3e-3 * floor.off_data_rate_ / floor.gain_)
    far = starts[np.argmax(np.linalg.norm(starts, axis=1))][None]
    s_far, W_far = floor._field((far - floor.attractor_) / floor.scale_)
    cap = floor.off_data_speed_ / (floor.scale_ * floor.gain_ * np.linalg.norm(W_far[0]))
    assert s_far[0] >= min(floor.off_data_rate_ / floor.gain_, cap) * 0.99
    # the floor's own physical speed stays below the demonstrations' top speed
    top = np.max(np.linalg.norm(demos.X_dot, axis=1))
    assert floor.off_data_speed_ == pytest.approx(top)
    X = np.random.default_rng(3).normal(size=(400, 2)) * 30
    s_f, W = floor._field((X - floor.attractor_) / floor.scale_)
    s_b, _ = bare._field((X - bare.attractor_) / bare.scale_)
    added = floor.scale_ * floor.gain_ * (s_f - s_b) * np.linalg.norm(W, axis=1)
    assert np.all(added >= 0) and np.all(added <= top * (1 + 1e-9))
    assert added.max() > 0.5 * top
    with pytest.raises(ValueError, match="off_data must be one of 'contract', 'mixture'"):
        DiffeoDS(**SMALL, off_data="blend").fit(demos)


def test_wendland_bump_values():
    u = np.array([0.0, 0.25, 0.5, 1.0, 1.5, 7.0])
    kept = u.copy()
    np.testing.assert_allclose(D.wendland(u), (np.maximum(1 - u, 0) ** 4) * (4 * u + 1),
                               rtol=1e-15)
    np.testing.assert_array_equal(D.wendland(u)[[0, 3, 4, 5]], [1.0, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(u, kept)                          # its input is not changed
    assert D.wendland(0.5) == pytest.approx(0.1875, rel=1e-15)      # and a plain float works


def test_capped_floor_is_one_rule_for_one_point_and_batches():
    from stableds.math.diffeo import capped_floor
    w = np.array([0.0, 0.5, 2.0, 10.0])
    out = capped_floor(3.0, 4.0, w)
    np.testing.assert_allclose(out, [3.0, 3.0, 2.0, 0.4])          # min(extra, cap / ‖W‖)
    assert [capped_floor(3.0, 4.0, float(v)) for v in w] == pytest.approx(out.tolist())
    np.testing.assert_array_equal(capped_floor(3.0, 0.0, w), np.full(4, 3.0))   # no cap
