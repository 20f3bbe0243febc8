"""Pose demonstrations, pose files, QuaternionDS and PoseDS (SE(3)) with rollouts."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from stableds import io
from stableds.data.pose import POSE_ATTRACTOR, load_pose_demos, make_pose_dataset
from stableds.demos import Demonstrations
from stableds.ds.gmr import GMRDS
from stableds.ds.learners import make_learner
from stableds.ds.lpvds import LPVDS
from stableds.ds.pose import SYNC_BOUNDS, PoseCertificate, PoseDS, synchronization_factor
from stableds.ds.quaternion import QuaternionDS
from stableds.ds.seds import SEDS
from stableds.ds.spaces import PoseSpace, QuaternionSpace
from stableds.exceptions import DataError, ModelFileError
from stableds.math import quaternion as quat
from stableds.metrics import pose_errors, pose_time_to_tolerance
from stableds.pose import PoseDemonstrations
from stableds.rollout import Force, Hold, MovingTarget, Push, RolloutStatus, rollout


@pytest.fixture(scope="module")
def demos() -> PoseDemonstrations:
    return make_pose_dataset(n_samples=40)


@pytest.fixture(scope="module")
def model(demos) -> PoseDS:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return PoseDS(position_learner=LPVDS(constraint="pqlf", n_components=2),
                      orientation_learner=LPVDS(constraint="qlf", n_components=2)).fit(demos)


@pytest.fixture(scope="module")
def qds(model) -> QuaternionDS:
    return model.orientation_


def _arrays(n: int = 2, T: int = 10):
    rng = np.random.default_rng(0)
    pos = [rng.normal(size=(T, 3)) for _ in range(n)]
    q = [quat.exp(0.1 * np.cumsum(rng.normal(size=(T, 3)), axis=0)) for _ in range(n)]
    return pos, q


# -- PoseDemonstrations ------------------------------------------------------------------------
def test_from_arrays_derives_velocities_and_attractor():
    pos, q = _arrays()
    d = PoseDemonstrations.from_arrays(pos, q, dt=0.1)
    assert d.n_demos == 2 and d.n_samples == 20 and d.attractor.shape == (7,)
    assert np.allclose(d.linear_velocities[0][:-1], np.diff(pos[0], axis=0) / 0.1)
    assert np.allclose(d.angular_velocities[1], quat.angular_velocity(q[1], dt=0.1))
    assert np.allclose(d.attractor_position, np.mean([p[-1] for p in pos], axis=0))
    assert d.poses[0].shape == (10, 7) and d.X.shape == (20, 7) and d.twists.shape == (20, 6)
    assert d.starts.shape == (2, 7) and d.dt == pytest.approx(0.1)
    assert d.position_demos().n_dims == 3 and d.subset([1]).n_demos == 1 and d.notes == ()


def test_body_frame_angular_velocities_are_rotated_to_world():
    pos, q = _arrays(1)
    wb = quat.angular_velocity(q[0], dt=0.1, frame="body")
    d = PoseDemonstrations.from_arrays(pos, q, angular_velocities=[wb], dt=0.1,
                                       angular_frame="body")
    assert np.allclose(d.angular_velocities[0], quat.angular_velocity(q[0], dt=0.1))


def test_non_unit_and_mixed_sign_quaternions_are_fixed_with_notes():
    pos, q = _arrays(1)
    bad = q[0] * np.where(np.arange(10) % 3 == 0, -1.0, 1.0)[:, None]
    bad[4] *= 2.0
    with pytest.warns(UserWarning, match=r"quaternions\[0\]: 1 non-unit quaternion\(s\) "
                                         r"\(largest \|‖q‖ − 1\| = 1\) were normalized"):
        d = PoseDemonstrations.from_arrays(pos, [bad])
    assert np.allclose(d.quaternions[0], q[0])
    assert np.all(np.sum(d.quaternions[0][1:] * d.quaternions[0][:-1], axis=1) > 0)
    assert any("sign of 6 sample(s) was flipped" in n for n in d.notes)  # relative to sample 0


def test_demos_are_moved_to_the_target_hemisphere():
    pos, q = _arrays(1)
    target = np.concatenate([pos[0][-1], q[0][-1]])
    d = PoseDemonstrations.from_arrays(pos, [-q[0]], attractor=target)
    assert np.allclose(d.quaternions[0], q[0])
    assert any("negated" in n for n in d.notes)


@pytest.mark.parametrize("kwargs, message", [
    ({"quaternions": "short"}, r"quaternions: demonstration 1 has 9 sample\(s\) but its "
                               r"positions have 10; positions and orientations must be "
                               r"sampled at the same times\."),
    ({"quaternions": "one"}, r"quaternions: got 1 demonstration\(s\) but positions has 2; pass "
                             r"one array per demonstration\."),
    ({"positions": "2d"}, r"positions: demonstration 0 has shape \(10, 2\); expected 3 columns "
                          r"\(x, y, z\)\."),
    ({"quaternions": "3col"}, r"quaternions: demonstration 0 has shape \(10, 3\); expected 4 "
                              r"columns \(w, x, y, z\)\."),
    ({"quaternions": "nan"}, r"quaternions\[0\] contains 1 NaN or infinite value\(s\)"),
    ({"positions": "nan"}, r"positions\[1\] contains 1 NaN or infinite value\(s\)"),
    ({"quaternions": "zero"}, r"quaternions\[1\] contains 1 zero quaternion\(s\) \(first at "
                              r"index \(3,\)\); a rotation needs a non-zero quaternion"),
    ({"attractor": np.zeros(6)}, r"attractor must be a pose \(x, y, z, qw, qx, qy, qz\) of "
                                 r"shape \(7,\); got \(6,\)\."),
    ({"attractor": np.zeros(7)}, r"attractor quaternion contains 1 zero quaternion"),
    ({"angular_velocities": "short"}, r"angular_velocities: demonstration 0 has 9 sample\(s\) "
                                      r"but its positions have 10"),
    ({"linear_velocities": "one"}, r"linear_velocities: got 1 demonstration\(s\) but positions "
                                   r"has 2"),
    ({"positions": "tiny"}, r"positions: demonstration 0 has 2 sample\(s\); each needs at "
                            r"least 3\."),
])
def test_from_arrays_errors(kwargs, message):
    pos, q = _arrays()
    args = {"positions": pos, "quaternions": q}
    variants = {
        "short": lambda a: [a[0], a[1][:-1]],
        "one": lambda a: a[:1],
        "2d": lambda a: [p[:, :2] for p in a],
        "3col": lambda a: [x[:, :3] for x in a],
        "nan": lambda a: [a[0].copy(), a[1].copy()],
        "zero": lambda a: [a[0], np.vstack([a[1][:3], np.zeros(4), a[1][4:]])],
        "tiny": lambda a: [p[:2] for p in a],
    }
    extra = {}
    for key, value in kwargs.items():
        if key in ("positions", "quaternions") and isinstance(value, str):
            args[key] = variants[value](args[key])
            if value == "nan":
                args[key][0 if key == "quaternions" else 1][2, 1] = np.nan
            if value == "tiny":
                args["quaternions"] = [x[:2] for x in q]
        elif key == "angular_velocities":
            extra[key] = [np.zeros((9, 3)), np.zeros((10, 3))]
        elif key == "linear_velocities":
            extra[key] = [np.zeros((10, 3))]
        else:
            extra[key] = value
    with pytest.raises(DataError, match=message):
        PoseDemonstrations.from_arrays(args["positions"], args["quaternions"], **extra)


def test_from_poses_checks_columns():
    with pytest.raises(DataError, match=r"poses: demonstration 0 has shape \(5, 6\); expected 7 "
                                        r"columns \(x, y, z, qw, qx, qy, qz\)\."):
        PoseDemonstrations.from_poses(np.zeros((1, 5, 6)))


# -- built-in dataset and files ------------------------------------------------------------
def test_builtin_pose_dataset_is_deterministic_and_rich():
    a, b = make_pose_dataset(), make_pose_dataset()
    assert a.name == "pose6d" and 5 <= a.n_demos <= 7
    assert all(np.array_equal(x, y) for x, y in zip(a.poses, b.poses, strict=True))
    assert np.allclose(a.attractor, POSE_ATTRACTOR)
    start_angles = np.rad2deg(quat.angle(a.starts[:, 3:], a.attractor_quaternion))
    assert start_angles.min() >= 59.9 and start_angles.max() <= 150.1
    for q, p in zip(a.quaternions, a.positions, strict=True):
        u = quat.log_at(a.attractor_quaternion, q)
        assert np.all(np.diff(np.linalg.norm(u, axis=1)) <= 1e-12)     # error shrinks
        first, late = u[1] / np.linalg.norm(u[1]), u[-2] / np.linalg.norm(u[-2])
        assert np.degrees(np.arccos(first @ late)) > 45                # the axis turns
        chord = p[-1] - p[0]
        off_line = np.linalg.norm(np.cross(p - p[0], chord), axis=1) / np.linalg.norm(chord)
        assert off_line.max() > 0.02                                   # curved path
        assert np.linalg.norm(p[-1] - a.attractor_position) < 1e-12


def _write_csv(path, d: PoseDemonstrations, with_velocities: bool = False) -> None:
    cols = "demo,t,x,y,z,qw,qx,qy,qz" + (",vx,vy,vz,wx,wy,wz" if with_velocities else "")
    lines = ["# pose demos", cols]
    for m, (t, pose) in enumerate(zip(d.times, d.poses, strict=True)):
        for i in range(len(t)):
            row = [m, t[i], *pose[i]]
            if with_velocities:
                row += [*d.linear_velocities[m][i], *d.angular_velocities[m][i]]
            lines.append(",".join(repr(float(v)) if j else str(v) for j, v in enumerate(row)))
    path.write_text("\n".join(lines) + "\n")


def test_load_csv_round_trip(tmp_path, demos):
    file = tmp_path / "poses.csv"
    _write_csv(file, demos)
    back = load_pose_demos(file, attractor=demos.attractor)
    assert back.n_demos == demos.n_demos and back.name == "poses"
    for a, b in zip(back.poses, demos.poses, strict=True):
        assert np.allclose(a, b)
    assert np.allclose(back.angular_velocities[2], demos.angular_velocities[2])
    file2 = tmp_path / "vel.csv"
    _write_csv(file2, demos.subset([0]), with_velocities=True)
    back2 = load_pose_demos(file2)
    assert np.allclose(back2.angular_velocities[0], demos.angular_velocities[0])


def test_load_npy_and_npz(tmp_path, demos):
    stacked = np.array(demos.poses)
    np.save(tmp_path / "p.npy", stacked)
    a = load_pose_demos(tmp_path / "p.npy", dt=demos.dt)
    assert a.n_demos == demos.n_demos and np.allclose(a.X, demos.X)
    np.savez(tmp_path / "p.npz", poses=stacked, times=np.array(demos.times),
             attractor=demos.attractor)
    b = load_pose_demos(tmp_path / "p.npz")
    assert np.allclose(b.attractor, demos.attractor) and np.allclose(b.times[0], demos.times[0])
    # the key of files written before the names were unified ('target') reads the same
    moved = demos.attractor + np.r_[0.01, 0, 0, 0, 0, 0, 0]
    np.savez(tmp_path / "old.npz", poses=stacked, dt=demos.dt, target=moved)
    assert np.allclose(load_pose_demos(tmp_path / "old.npz").attractor, moved)
    np.savez(tmp_path / "both.npz", poses=stacked, target=moved, attractor=moved)
    with pytest.raises(DataError, match="both 'attractor' and 'target' are present"):
        load_pose_demos(tmp_path / "both.npz")
    np.savez(tmp_path / "per.npz", pose_0=stacked[0], pose_1=stacked[1][:30], dt=0.5)
    c = load_pose_demos(tmp_path / "per.npz")
    assert [len(p) for p in c.positions] == [40, 30] and c.dt == pytest.approx(0.5)


@pytest.mark.parametrize("content, message", [
    ("demo,x,y,z,qw,qx,qy\n0,1,2,3,1,0,0\n", r"missing pose column\(s\) \['qz'\]"),
    ("demo,x,y,z,qw,qx,qy,qz,extra\n0,1,2,3,1,0,0,0,5\n",
     r"unknown column\(s\) \['extra'\]"),
    ("demo,x,y,z,qw,qx,qy,qz,vx,vy\n0,1,2,3,1,0,0,0,5,5\n",
     r"linear velocity columns must be given for x, y and z or not at all; found only "
     r"\['vx', 'vy'\]"),
    ("x,y,z,qw,qx,qy,qz\n1,2,3,1,0,0,0\n", r"no 'demo' column in the header"),
    ("demo,x,y,z,qw,qx,qy,qz\n0,1,2,3,0,0,0,0\n0,1,2,3,1,0,0,0\n0,1,2,3,1,0,0,0\n",
     r"quaternions\[0\] contains 1 zero quaternion"),
])
def test_load_csv_errors(tmp_path, content, message):
    file = tmp_path / "bad.csv"
    file.write_text(content)
    with pytest.raises(DataError, match=message):
        load_pose_demos(file)


def test_load_file_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"missing.csv does not exist"):
        load_pose_demos(tmp_path / "missing.csv")
    (tmp_path / "a.mat").write_text("x")
    with pytest.raises(DataError, match=r"unknown extension '\.mat' for pose demonstrations"):
        load_pose_demos(tmp_path / "a.mat")
    np.savez(tmp_path / "k.npz", poses=np.zeros((5, 7)) + [0, 0, 0, 1, 0, 0, 0], velocity=1)
    with pytest.raises(DataError, match=r"unknown key\(s\) \['velocity'\]"):
        load_pose_demos(tmp_path / "k.npz")
    np.save(tmp_path / "w.npy", np.zeros((2, 5, 6)))
    with pytest.raises(DataError, match=r"must have shape \(M, T, 7\) or \(T, 7\)"):
        load_pose_demos(tmp_path / "w.npy")


# -- QuaternionDS --------------------------------------------------------------------------
def test_quaternion_ds_is_sign_and_scale_invariant(qds, demos):
    Q = demos.X[:, 3:]
    w = qds.predict(Q)
    assert w.shape == (len(Q), 3)
    assert np.allclose(qds.predict(-Q), w) and np.allclose(qds.predict(3.0 * Q), w)
    assert np.allclose(qds.predict(Q[5]), w[5]) and qds.predict(Q[5]).shape == (3,)
    assert np.allclose(qds.predict(qds.attractor_), 0.0, atol=1e-12)


def test_default_tangent_learner_keeps_the_posterior_weights(demos):
    # the default orientation part schedules with the posterior itself (τ = 1), not the
    # position fields' turn-checked temperature; an explicit learner keeps its own settings
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        default = QuaternionDS(learner=None)
        default.fit(demos)
    learner = default.learner_
    assert learner.get_params()["temperature"] == 1.0 and learner.temperature_ == 1.0
    assert learner.get_params()["off_data"] == "contract" and learner.off_data_field_ is not None
    assert default.get_params()["learner"] is None  # the file keeps the default, not a copy
    explicit = make_learner("lpvds-qlf", "learner", "lpvds-qlf")
    assert explicit.get_params()["temperature"] == "auto"


def test_quaternion_ds_input_errors(qds):
    with pytest.raises(DataError, match=r"X contains a zero quaternion"):
        qds.predict(np.zeros(4))
    with pytest.raises(DataError, match=r"X contains a zero quaternion"):
        qds.predict(np.array([[1.0, 0, 0, 0], [0, 0, 0, 0]]))
    with pytest.raises(DataError, match=r"X must have 4 columns"):
        qds.predict(np.zeros((2, 3)))


def test_angular_velocity_integrates_to_the_tangent_field(qds):
    # integrating ω = f(q) for a short time moves u = log(q*⁻¹q) by h·g(u) (exact relation)
    rng = np.random.default_rng(1)
    Q = quat.exp_at(qds.attractor_, rng.uniform(-0.8, 0.8, size=(20, 3)) / np.sqrt(3))
    h = 1e-6
    u0 = qds.tangent(Q)
    u1 = qds.tangent(quat.integrate(Q, qds.predict(Q), h))
    assert np.allclose((u1 - u0) / h, qds.tangent_velocity(Q), atol=1e-4)


@settings(max_examples=60, deadline=None)
@given(arrays(np.float64, 3, elements=st.floats(-1.6, 1.6)))
def test_lyapunov_decreases_in_tangent_space(qds, u):
    if not 1e-6 < np.linalg.norm(u) < np.pi / 2:
        return
    g = qds.learner_.predict(u)
    assert float(u @ g) < 0                                 # V = ‖u‖², V̇ = 2uᵀg < 0 (QLF)


@settings(max_examples=12, deadline=None)
@given(arrays(np.float64, 4, elements=st.floats(-1, 1)).filter(lambda q: np.linalg.norm(q) > .2))
def test_orientation_rollouts_from_random_orientations_converge(qds, q0):
    q0 = q0 / np.linalg.norm(q0)
    if quat.angle(q0, qds.attractor_) > np.pi - 1e-3:      # the cut locus
        return
    res = rollout(qds, q0, dt=0.05, max_steps=2000, tol=1e-3)
    assert res.status[0] is RolloutStatus.CONVERGED
    angles = quat.angle(res.positions[0], qds.attractor_)
    assert np.all(np.diff(angles) <= 1e-9)                  # ‖u‖ decreases monotonically


def test_quaternion_certificate(qds):
    cert = qds.stability_certificate()
    assert cert.holds and cert.kind == "qlf"
    assert cert.details["level"] == np.inf and "cut locus" in cert.details["region"]
    assert cert.lyapunov.startswith("V(u) = uᵀu")


def test_quaternion_ds_from_arrays_and_learner_errors(demos):
    Q, W = demos.X[:, 3:], demos.twists[:, 3:]
    m = QuaternionDS(learner=LPVDS(constraint="qlf", n_components=1)).fit(
        Q, W, attractor=demos.attractor_quaternion)
    assert m.stability_certificate().holds
    with pytest.raises(DataError, match=r"attractor \(the target quaternion\) is required"):
        QuaternionDS().fit(Q, W)
    with pytest.raises(TypeError, match=r"fit expects PoseDemonstrations, or quaternions"):
        QuaternionDS().fit(Q)
    with pytest.raises(ValueError, match=r"learner: the fitted GMRDS has no valid stability "
                                         r"certificate"):
        QuaternionDS(learner=GMRDS(n_components=2)).fit(demos)
    with pytest.raises(TypeError, match=r"learner must be a method name such as 'lpvds-qlf'"):
        QuaternionDS(learner=3).fit(demos)
    with pytest.raises(ValueError, match=r"learner: method must be one of"):
        QuaternionDS(learner="nope").fit(demos)


def test_quaternion_space_translate_moves_the_equilibrium_exactly(qds):
    space = qds.state_space()
    assert isinstance(space, QuaternionSpace)
    delta = np.array([0.2, -0.4, 0.3])
    moved = space.translate(qds.attractor_[None, :], delta)
    res = rollout(qds, quat.identity(), dt=0.05, max_steps=2000, tol=1e-4,
                  perturbations=[MovingTarget(0.0, 0.0, delta)])
    assert res.status[0] is RolloutStatus.CONVERGED
    assert quat.angle(res.target, moved[0]) < 1e-12
    reach = pose_time_to_tolerance(res, position_tol=1.0, angle_tol=1e-4)  # orientation-only
    assert reach[0] == pytest.approx(res.times[0][-1])
    with pytest.raises(ValueError, match=r"must be a rotation vector \(3,\); got shape \(6,\)"):
        space.translate(qds.attractor_[None, :], np.zeros(6))


def test_quaternion_ds_with_seds_learner_round_trips():
    small = make_pose_dataset(n_demos=3, n_samples=25)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        m = QuaternionDS(learner=SEDS(n_components=1)).fit(small)
    assert m.stability_certificate().holds and m.stability_certificate().kind == "qlf"
    back = io.model_from_json(io.model_to_json(m))
    assert np.array_equal(back.predict(small.X[:, 3:]), m.predict(small.X[:, 3:]))
    assert back.get_params()["learner"]["class"] == "SEDS"


# -- PoseDS --------------------------------------------------------------------------------
def test_pose_predict_shapes_and_single_path(model, demos):
    X = demos.X
    V = model.predict(X)
    assert V.shape == (len(X), 6)
    single = np.array([model.predict(x) for x in X[::7]])
    assert single.shape[1] == 6 and np.allclose(single, V[::7], atol=1e-14)
    assert np.allclose(V[:, :3], model.position_.predict(X[:, :3]))
    # the orientation part on the coupling's clock: same direction, rate σ(x, q)
    free = np.hstack([model.position_.predict(X[:, :3]), model.orientation_.predict(X[:, 3:])])
    sigma = model.clock_rate(X, free)
    assert np.allclose(V[:, 3:], sigma[:, None] * free[:, 3:])
    assert sigma.min() >= SYNC_BOUNDS[0] and sigma.max() <= SYNC_BOUNDS[1]
    with pytest.raises(DataError, match=r"X must have 7 columns"):
        model.predict(np.zeros(6))
    bad = demos.starts[0].copy()
    bad[3:] = 0.0
    with pytest.raises(DataError, match=r"zero quaternion"):
        model.predict(bad)


def test_pose_certificate(model):
    cert = model.stability_certificate()
    assert isinstance(cert, PoseCertificate)
    assert cert.holds and cert.position.holds and cert.orientation.holds
    assert cert.position.kind == "pqlf" and cert.orientation.kind == "qlf"
    assert cert.to_dict()["holds"] is True


def test_pose_rollout_converges_from_demo_and_new_starts(model, demos):
    rng = np.random.default_rng(3)
    new = np.hstack([model.attractor_[:3] + rng.uniform(-0.4, 0.4, size=(8, 3)),
                     quat.normalize(rng.normal(size=(8, 4)))])
    starts = np.vstack([demos.starts, new])
    res = rollout(model, starts, dt=0.02, max_steps=2500, tol=model.position_tol)
    assert all(s is RolloutStatus.CONVERGED for s in res.status)
    pos, ang = pose_errors(res.final_positions, model.attractor_)
    assert np.all(pos <= model.position_tol) and np.all(ang <= model.angle_tol)
    reach = pose_time_to_tolerance(res, position_tol=model.position_tol,
                                   angle_tol=model.angle_tol)
    assert np.all(np.isfinite(reach))
    assert np.allclose(reach, [t[-1] for t in res.times], atol=0.021)
    # a looser tolerance is reached earlier
    early = pose_time_to_tolerance(res, position_tol=0.05, angle_tol=0.2)
    assert np.all(early < reach)


def test_pose_time_to_tolerance_is_nan_when_not_reached(model, demos):
    res = rollout(model, demos.starts[:2], dt=0.02, max_steps=20)
    assert np.all(np.isnan(pose_time_to_tolerance(res, position_tol=1e-3, angle_tol=1e-2)))


def test_pose_rollout_recovers_from_perturbations(model, demos):
    delta = np.array([0.05, -0.03, 0.02, 0.0, 0.0, 0.6])
    perts = [Push(0.5, np.array([0.1, 0, 0, 0, 1.2, 0])),
             Force(1.0, 0.3, np.array([0, 0.3, 0, 0.8, 0, 0])),
             Hold(1.6, 0.2), MovingTarget(2.0, 0.5, delta)]
    res = rollout(model, demos.starts[:3], dt=0.02, max_steps=2500, tol=model.position_tol,
                  perturbations=perts)
    assert all(s is RolloutStatus.CONVERGED for s in res.status)
    moved = model.state_space().translate(model.attractor_[None, :], delta)[0]
    assert np.allclose(res.target, moved)
    pos, ang = pose_errors(res.final_positions, moved)
    assert np.all(pos <= model.position_tol) and np.all(ang <= model.angle_tol)
    # the push rotated the orientation by 1.2 rad about y (world frame) at t = 0.5
    t, X = res.times[0], res.positions[0]
    i = int(np.flatnonzero(t == 0.5)[0])
    jump = quat.multiply(X[i + 1, 3:], quat.conjugate(X[i, 3:]))
    assert np.allclose(quat.rotation_vector(jump), [0, 1.2, 0], atol=1e-12)


def test_pose_space_distance_combines_both_tolerances():
    space = PoseSpace(1e-3, 1e-2)
    target = POSE_ATTRACTOR
    X = np.tile(target, (3, 1))
    X[0, 0] += 2e-3                                           # position out, angle in
    X[1, 3:] = quat.multiply(target[3:], quat.from_rotation_vector(np.array([0, 0, 0.02])))
    d = space.distance(X, target)
    assert np.allclose(d, [2e-3, 2e-3, 0.0])
    assert space.tol == 1e-3
    with pytest.raises(ValueError, match=r"position_tol must be a finite number > 0"):
        PoseSpace(0.0, 1.0)


def test_pose_model_file_round_trip(model, demos):
    text = io.model_to_json(model)
    back = io.model_from_json(text)
    assert isinstance(back, PoseDS)
    X = demos.X
    assert np.array_equal(back.predict(X), model.predict(X))
    assert np.array_equal(back.predict(X[3]), model.predict(X[3]))
    assert back.stability_certificate().holds
    assert back.get_params()["orientation_learner"]["class"] == "LPVDS"
    q_back = io.model_from_json(io.model_to_json(model.orientation_))
    assert np.array_equal(q_back.predict(X[:, 3:]), model.orientation_.predict(X[:, 3:]))


def test_pose_fit_errors(demos):
    with pytest.raises(TypeError, match=r"fit expects PoseDemonstrations, or poses X \(N, 7\)"):
        PoseDS().fit(Demonstrations.from_arrays([np.zeros((5, 3))]))
    with pytest.raises(DataError, match=r"attractor must be a pose \(x, y, z, qw, qx, qy, qz\) "
                                        r"of shape \(7,\); got \(4,\)"):
        PoseDS().fit(demos, attractor=np.ones(4))
    with pytest.raises(ValueError, match=r"angle_tol must be a finite number > 0"):
        PoseDS(angle_tol=-1.0).fit(demos)
    with pytest.raises(DataError, match=r"X must be \(N, 7\) poses and y \(N, 6\) twists"):
        PoseDS().fit(demos.X, demos.twists[:, :3], attractor=demos.attractor)


# -- coupled pose: position and orientation arrive together (issue 17 item 4) -----------------
def test_synchronization_factor_matches_the_times_to_go():
    # position: d = 0.1 at speed 0.1 → T_p = 1·ln(100); orientation: θ = 1 at 0.5 rad/s → 2·ln(100)
    sigma = synchronization_factor([0.1], [1.0], [0.1], [0.5], position_tol=1e-3,
                                   angle_tol=1e-2)
    assert sigma[0] == pytest.approx(2.0)  # the late orientation is hurried twice as fast
    lo, hi = SYNC_BOUNDS
    cases = synchronization_factor([0.1, 0.1, 1e-4, 0.1], [1.0, 1e-3, 1.0, 1.0],
                                   [0.1, 0.1, 1e-4, 0.1], [1e-6, 0.5, 0.5, 1e6],
                                   position_tol=1e-3, angle_tol=1e-2)
    # clipped above; orientation already arrived: slowest clock; position arrived: fastest
    np.testing.assert_allclose(cases, [hi, lo, hi, lo])


def test_clock_calibration_weight():
    # distance, angle, speed, angular speed: the raw clock s would be clipped at σ_max here
    args = ([0.4, 0.05, 1e-4], [1.0] * 3, [0.1] * 3, [1e-3] * 3)
    raw = synchronization_factor(*args, position_tol=1e-3, angle_tol=1e-2)
    np.testing.assert_allclose(raw, SYNC_BOUNDS[1])
    calibrated = synchronization_factor(*args, position_tol=1e-3, angle_tol=1e-2, reach=0.4)
    # neutral at the demonstrations' reach, the full clock at the tolerance, in between
    # σ = s^w with w = (1 − ln(d/tol)/ln(R/tol))²
    w = (1 - np.log(0.05 / 1e-3) / np.log(0.4 / 1e-3)) ** 2
    np.testing.assert_allclose(calibrated, [1.0, SYNC_BOUNDS[1] ** w, SYNC_BOUNDS[1]])
    beyond = synchronization_factor([2.0], [1.0], [0.1], [1e-3], position_tol=1e-3,
                                    angle_tol=1e-2, reach=0.4)
    np.testing.assert_allclose(beyond, 1.0)  # farther than the demos: the fitted field
    # a reach within the tolerance leaves nothing to calibrate: the raw clock
    np.testing.assert_allclose(synchronization_factor(*args, position_tol=1e-3, angle_tol=1e-2,
                                                      reach=1e-3), raw)


def test_clock_reach_is_learned_stored_and_checked(model, demos):
    far = np.linalg.norm(demos.X[:, :3] - model.attractor_[:3], axis=1).max()
    assert model.clock_reach_ == pytest.approx(far)
    back = io.model_from_json(io.model_to_json(model))
    assert back.clock_reach_ == model.clock_reach_
    data = model.to_dict()
    data["state"]["clock_reach_"] = "far"
    with pytest.raises(ModelFileError, match=r"'clock_reach_' must be a finite distance >= 0 "
                                             r"or null; got 'far'"):
        PoseDS.from_dict(data)
    data["state"] = [1, 2]
    with pytest.raises(ModelFileError, match=r"field 'state' must be a mapping"):
        PoseDS.from_dict(data)
    # files written before the calibration keep their raw clock
    data = model.to_dict()
    del data["state"]["clock_reach_"]
    old = PoseDS.from_dict(data)
    assert old.clock_reach_ is None
    X = demos.X
    free = np.hstack([model.position_.predict(X[:, :3]), model.orientation_.predict(X[:, 3:])])
    d = np.linalg.norm(X[:, :3] - model.attractor_[:3], axis=1)
    theta = quat.angle(model.attractor_[3:], X[:, 3:])
    speeds = np.linalg.norm(free[:, :3], axis=1), np.linalg.norm(free[:, 3:], axis=1)
    np.testing.assert_allclose(old.clock_rate(X, free), synchronization_factor(
        d, theta, *speeds, position_tol=model.position_tol, angle_tol=model.angle_tol))
    single = np.array([old.predict(x) for x in X[::9]])
    np.testing.assert_allclose(single, old.predict(X[::9]), atol=1e-12)


def _arrival_gaps(model, demos, dt=0.01):
    from stableds.ds.spaces import PoseSpace
    res = rollout(model, demos.starts, dt=dt, max_steps=5000, tol=model.position_tol)
    assert all(s is RolloutStatus.CONVERGED for s in res.status)
    gaps = []
    for t, X in zip(res.times, res.positions, strict=True):
        pos, ang = PoseSpace.errors(X, res.target)
        times = [t[np.flatnonzero(err > tol)[-1] + 1]
                 for err, tol in ((pos, model.position_tol), (ang, model.angle_tol))]
        gaps.append(abs(times[0] - times[1]) / max(times))
    return np.array(gaps)


def test_coupled_pose_arrives_together_from_the_demo_starts():
    from stableds.data import load_builtin
    demos = load_builtin("pose6d")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        # The position field of before issue 14's off-data blend (off_data="mixture"): with
        # the blend the uncoupled parts of this set happen to arrive within 12 % already.
        coupled = PoseDS(position_learner=LPVDS(off_data="mixture")).fit(demos)
    assert coupled.coupling == "time"
    data = coupled.to_dict()
    data["params"]["coupling"] = "none"
    free = PoseDS.from_dict(data)  # the same learned parts, uncoupled
    coupled_gaps, free_gaps = _arrival_gaps(coupled, demos), _arrival_gaps(free, demos)
    assert coupled_gaps.max() <= 0.2, coupled_gaps     # within 20% of each other's time
    assert free_gaps.max() > 0.2, free_gaps            # without the coupling they are not
    # the calibrated clock leaves the fitted orientation field on the demonstrations: the
    # angular-velocity error there is the uncoupled one within 5 %; the raw clock over the
    # whole path ("arrival", and files written before the calibration) is ≠ 1 along the
    # demos and costs > 20 %, for arrivals as close or closer
    data["params"]["coupling"] = "arrival"
    raw = PoseDS.from_dict(data)
    assert _arrival_gaps(raw, demos).max() <= 0.2
    legacy = PoseDS.from_dict({**coupled.to_dict(), "state": {
        k: v for k, v in coupled.to_dict()["state"].items() if k != "clock_reach_"}})
    np.testing.assert_array_equal(legacy.predict(demos.X), raw.predict(demos.X))
    omega = np.concatenate(demos.angular_velocities)
    rmse = {name: quat.angular_velocity_rmse(m.predict(demos.X)[:, 3:], omega)
            for name, m in (("time", coupled), ("none", free), ("arrival", raw))}
    assert rmse["time"] <= 1.05 * rmse["none"], rmse
    assert rmse["arrival"] > 1.2 * rmse["none"], rmse
    assert raw.stability_certificate().orientation_scale == SYNC_BOUNDS[0]
    # both certificates hold; the guaranteed rate counts the slowest clock
    cert, free_cert = coupled.stability_certificate(), free.stability_certificate()
    assert cert.holds and cert.orientation_scale == SYNC_BOUNDS[0]
    assert cert.rate == pytest.approx(min(cert.position.rate,
                                          SYNC_BOUNDS[0] * cert.orientation.rate))
    assert free_cert.orientation_scale == 1.0 and free_cert.rate >= cert.rate
    # the position field is untouched by the coupling
    X = demos.X[::5]
    np.testing.assert_array_equal(coupled.predict(X)[:, :3], free.predict(X)[:, :3])
    # files written before the option load uncoupled (their behaviour)
    del data["params"]["coupling"]
    assert PoseDS.from_dict(data).coupling == "none"
    back = io.model_from_json(io.model_to_json(coupled))
    assert back.coupling == "time"
    np.testing.assert_array_equal(back.predict(X), coupled.predict(X))
    with pytest.raises(ValueError, match="coupling must be one of 'time', 'arrival', 'none'"):
        PoseDS(coupling="phase").fit(demos)


def test_pose_parts_keep_the_constant_off_data_rate(model, demos):
    """PoseDS gives both parts the constant off-data rate (ds.pose module docstring): the
    distance-dependent rate of a point model would hurry the parts' final approach beyond
    what the clock re-times."""
    alone = LPVDS(constraint="pqlf", n_components=2).fit(demos.position_demos())
    assert alone.off_data_field_.speed > 0  # a point model's default
    for part in (model.position_, model.orientation_.learner_):
        far = part.off_data_field_
        assert far.speed == 0.0 and far.fastest_rate == far.rate > 0
    back = io.model_from_json(io.model_to_json(model))
    assert back.position_.off_data_field_.speed == 0.0
    np.testing.assert_array_equal(back.predict(demos.X[::7]), model.predict(demos.X[::7]))


def test_coupled_pose_on_a_real_recording():
    # RoboTasks pouring (Auddy et al. 2023): 9 kinesthetic demos, 0.55 m with a 108° turn
    from stableds.data import load_builtin
    demos = load_builtin("robottasks-pouring")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        coupled = PoseDS().fit(demos)
    assert coupled.stability_certificate().holds
    data = coupled.to_dict()
    data["params"]["coupling"] = "none"
    free = PoseDS.from_dict(data)
    coupled_gaps, free_gaps = (_arrival_gaps(m, demos, dt=demos.dt) for m in (coupled, free))
    assert coupled_gaps.max() <= 0.2 < free_gaps.max(), (coupled_gaps, free_gaps)
    omega = np.concatenate(demos.angular_velocities)
    errors = [quat.angular_velocity_rmse(m.predict(demos.X)[:, 3:], omega) for m in
              (coupled, free)]
    assert errors[0] <= 1.05 * errors[1], errors


def test_plot_pose_errors_draws_both_errors_of_every_run(model, demos):
    from stableds.plotting import plot_pose_errors
    data = model.to_dict()
    data["params"]["coupling"] = "none"
    runs = {name: rollout(m, demos.starts[:2], dt=0.05, max_steps=400, tol=model.position_tol)
            for name, m in (("time", model), ("none", PoseDS.from_dict(data)))}
    fig = plot_pose_errors(runs, demos, position_tol=1e-3, angle_tol=1e-2, unit="m")
    ax_p, ax_o = fig.axes
    assert ax_p.get_yscale() == ax_o.get_yscale() == "log"
    assert ax_p.get_ylabel() == "position error [m]"
    assert ax_o.get_ylabel() == "orientation error [rad]"
    for ax in (ax_p, ax_o):
        labels = [t.get_text() for t in ax.get_legend().texts]
        assert labels == ["demonstrations", "time", "none", "tolerance"]
        assert len(ax.get_lines()) == demos.n_demos + 2 * 2 + 1
    res = runs["time"]
    curve = ax_o.get_lines()[demos.n_demos]   # the first rollout after the demos
    np.testing.assert_allclose(curve.get_ydata(), np.maximum(
        quat.angle(res.target[3:], res.positions[0][:, 3:]), 1e-6))
    np.testing.assert_allclose(ax_p.get_lines()[-1].get_ydata(), 1e-3)
