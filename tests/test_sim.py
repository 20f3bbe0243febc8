"""Tests of stableds.sim: arms, controller, closed-loop DS-driven runs.

Kinematics and dynamics are cross-checked against independent computations written here:
forward kinematics by an explicit modified-DH product, gravity torque by finite differences of
the potential energy, the mass matrix from centre-of-mass Jacobians (kinetic energy).
"""

from __future__ import annotations

import importlib
import subprocess
import sys
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stableds.exceptions import DataError
from stableds.rollout import Force, Hold, MovingTarget, Push, RolloutStatus, Wrench
from stableds.sim import (
    Gains,
    PandaArm,
    ThesisArm,
    _backend,
    computed_torque,
    damped_pseudoinverse,
    desired_joint_velocity,
    make_arm,
    nullspace_projector,
    simulate_arm,
    simulate_many,
    thesis_arm_ik,
    track_joint_trajectory,
)
from stableds.sim.arms import THESIS_DH, THESIS_TOOL_A
from stableds.sim.simulate import onset_weight

RTB_REASON = 'needs the robot extra (roboticstoolbox-python): pip install "stableds[robot]"'


@pytest.fixture(scope="module")
def rtb():
    return pytest.importorskip("roboticstoolbox", reason=RTB_REASON)


@pytest.fixture(scope="module")
def arm3(rtb):
    return ThesisArm()


@pytest.fixture(scope="module")
def panda(rtb):
    return PandaArm()


# -- independent kinematics of the thesis arm ------------------------------------------------
def _mdh(alpha: float, a: float, d: float, theta: float) -> np.ndarray:
    """Craig's link transform Rx(α) Dx(a) Rz(θ) Dz(d)."""
    ca, sa, ct, st_ = np.cos(alpha), np.sin(alpha), np.cos(theta), np.sin(theta)
    return np.array([[ct, -st_, 0.0, a],
                     [st_ * ca, ct * ca, -sa, -sa * d],
                     [st_ * sa, ct * sa, ca, ca * d],
                     [0.0, 0.0, 0.0, 1.0]])


def _frames(q: np.ndarray, unit: float = 1.0) -> list[np.ndarray]:
    """Base-to-link-i transforms of the thesis arm (i = 1..3) and the tool, by hand."""
    T = np.eye(4)
    out = []
    for (alpha, a, d), theta in zip(THESIS_DH, q, strict=True):
        T = T @ _mdh(alpha, a * unit, d * unit, theta)
        out.append(T)
    out.append(T @ _mdh(0.0, THESIS_TOOL_A * unit, 0.0, 0.0))
    return out


def _position(q: np.ndarray) -> np.ndarray:
    return _frames(q)[-1][:3, 3]


angles = st.lists(st.floats(-np.pi, np.pi, allow_nan=False), min_size=3, max_size=3)


@settings(max_examples=40, deadline=None)
@given(angles)
def test_thesis_fk_matches_own_dh_product(q):
    arm = ThesisArm()
    pytest.importorskip("roboticstoolbox", reason=RTB_REASON)
    q = np.array(q)
    np.testing.assert_allclose(arm.position(q), _position(q), atol=1e-9)
    np.testing.assert_allclose(arm.robot().fkine(q).A, _frames(q, 0.01)[-1], atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(angles, st.sampled_from(["up", "down"]))
def test_closed_form_ik_round_trip(q, elbow):
    point = _position(np.array(q))
    if np.hypot(point[0], point[1]) < 5.0 + 1e-6 or abs(np.sin(q[2])) < 1e-3:
        return  # on the offset cylinder or at full stretch / fold: branches coincide
    q_ik = thesis_arm_ik(point, offset=5.0, upper=45.0, fore=45.0, elbow=elbow)
    np.testing.assert_allclose(_position(q_ik), point, atol=1e-8)
    assert (q_ik[2] < 0) == (elbow == "up")


def test_thesis_ik_agrees_with_rtb_numerical_ik(arm3, rtb):
    point = np.array([17.0, -31.0, -13.0])
    q_closed = arm3.inverse_kinematics(point)
    T = np.eye(4)
    T[:3, 3] = point * arm3.length_unit
    sol = arm3.robot().ets().ikine_LM(T, q0=q_closed + 0.2, mask=[1, 1, 1, 0, 0, 0], seed=0,
                                        tol=1e-16, ilimit=200)
    assert sol.success
    np.testing.assert_allclose(arm3.position(sol.q), point, atol=1e-6)
    np.testing.assert_allclose(sol.q, q_closed, atol=1e-5)


def test_thesis_workspace_contains_target_and_all_starts(arm3):
    from stableds.data import load_builtin
    demos = load_builtin("thesis3d")
    for point in [demos.attractor, *demos.starts]:
        q = arm3.inverse_kinematics(point)
        np.testing.assert_allclose(arm3.position(q), point, atol=1e-9)
        assert np.linalg.norm(point) < np.hypot(90.0, 5.0)


def test_unreachable_points_give_clear_errors(arm3):
    with pytest.raises(DataError, match=r"start \[62\. +62\. +30\.\] is 92\.671 from the "
                                        r"shoulder; the thesis arm reaches points within 90\.14"):
        arm3.inverse_kinematics([62.0, 62.0, 30.0], name="start")
    with pytest.raises(DataError, match=r"is 3\.000 from the vertical base axis.*Move the point"):
        arm3.inverse_kinematics([3.0, 0.0, 10.0])
    with pytest.raises(DataError, match="3-D position"):
        arm3.inverse_kinematics([1.0, 2.0, 3.0, 1.0, 0.0, 0.0, 0.0])


# -- independent dynamics --------------------------------------------------------------------
def _coms(arm: ThesisArm, q: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """(world centre of mass, world rotation) of each link, metres."""
    out = []
    for link, T in zip(arm.robot().links, _frames(q, arm.length_unit)[:3], strict=True):
        out.append((T[:3, :3] @ np.asarray(link.r) + T[:3, 3], T[:3, :3]))
    return out


def _potential(arm: ThesisArm, q: np.ndarray) -> float:
    masses = [link.m for link in arm.robot().links]
    return float(sum(m * 9.81 * c[2] for m, (c, _) in zip(masses, _coms(arm, q), strict=True)))


def test_gravity_torque_is_gradient_of_potential_energy(arm3):
    rng = np.random.default_rng(3)
    for _ in range(5):
        q = rng.uniform(-np.pi, np.pi, 3)
        h = 1e-6
        grad = np.array([(_potential(arm3, q + h * e) - _potential(arm3, q - h * e)) / (2 * h)
                         for e in np.eye(3)])
        M, g = arm3.dynamics(q, np.zeros(3))
        np.testing.assert_allclose(g, grad, atol=1e-6)
        np.testing.assert_allclose(arm3.gravity_torque(q), grad, atol=1e-6)


def test_mass_matrix_matches_kinetic_energy_of_links(arm3):
    rng = np.random.default_rng(4)
    links = arm3.robot().links
    for _ in range(3):
        q = rng.uniform(-np.pi, np.pi, 3)
        frames = _frames(q, arm3.length_unit)
        M_own = np.zeros((3, 3))
        h = 1e-6
        for i, (link, (_, R)) in enumerate(zip(links, _coms(arm3, q), strict=True)):
            Jv = np.column_stack([(_coms(arm3, q + h * e)[i][0] - _coms(arm3, q - h * e)[i][0])
                                  / (2 * h) for e in np.eye(3)])
            Jw = np.column_stack([frames[j][:3, 2] if j <= i else np.zeros(3) for j in range(3)])
            I_world = R @ np.asarray(link.I) @ R.T
            M_own += link.m * Jv.T @ Jv + Jw.T @ I_world @ Jw
        M, _ = arm3.dynamics(q, np.zeros(3))
        np.testing.assert_allclose(M, M_own, atol=1e-7)


def test_panda_dynamics_consistent_with_library_terms(panda):
    robot = panda.robot()
    rng = np.random.default_rng(5)
    q, qd = panda.posture + rng.normal(0, 0.3, 7), rng.normal(0, 0.5, 7)
    M, h = panda.dynamics(q, qd)
    np.testing.assert_allclose(M, robot.inertia(q), atol=1e-10)
    np.testing.assert_allclose(h, robot.coriolis(q, qd) @ qd + robot.gravload(q), atol=1e-9)
    assert np.all(np.linalg.eigvalsh(M) > 0)
    # gravity against the potential energy of the link centres of mass (link frames from rtb)
    def potential(qq):
        Ts = robot.fkine_all(qq)
        return sum(link.m * 9.81 * (Ts[i + 1].A @ np.r_[link.r, 1.0])[2]
                   for i, link in enumerate(robot.links))
    e = 1e-6
    grad = [(potential(q + e * v) - potential(q - e * v)) / (2 * e) for v in np.eye(7)]
    np.testing.assert_allclose(robot.gravload(q), grad, atol=1e-6)


def test_payload_adds_its_weight_at_the_tool(arm3):
    q = np.array([0.0, 0.0, 0.0])  # arm stretched horizontally along x
    g0 = arm3.dynamics(q, np.zeros(3))[1]
    g1 = arm3.dynamics(q, np.zeros(3), payload=1.5)[1]
    np.testing.assert_allclose(np.abs(g1 - g0)[1:], 1.5 * 9.81 * np.array([0.9, 0.45]),
                               rtol=1e-9)
    assert arm3.robot().links[-1].m == 2.0  # the nominal model is untouched


# -- controller maths ------------------------------------------------------------------------
def test_computed_torque_is_seed_equation():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(3, 3))
    M, h = A @ A.T + np.eye(3), rng.normal(size=3)
    q, qd, qdes, qddes, qdddes = (rng.normal(size=3) for _ in range(5))
    tau = computed_torque(M, h, q, qd, qdes, qddes, qdddes, 100.0, 20.0)
    np.testing.assert_allclose(
        tau, M @ (qdddes - 20.0 * (qd - qddes) - 100.0 * (q - qdes)) + h)


def test_damped_pseudoinverse_and_nullspace():
    rng = np.random.default_rng(1)
    J = rng.normal(size=(6, 7))
    np.testing.assert_allclose(damped_pseudoinverse(J, 0.01, 1e-3), np.linalg.pinv(J),
                               atol=1e-10)
    N = nullspace_projector(J)
    np.testing.assert_allclose(J @ N, 0.0, atol=1e-10)
    np.testing.assert_allclose(N @ N, N, atol=1e-10)
    qdot = desired_joint_velocity(J, np.ones(6), Gains(posture=3.0), np.zeros(7),
                                  rng.normal(size=7))
    np.testing.assert_allclose(J @ qdot, np.ones(6), atol=1e-10)
    J_sing = np.array([[1.0, 1.0], [1.0, 1.0]])
    inv = damped_pseudoinverse(J_sing, 0.1, 0.05)
    assert np.all(np.isfinite(inv)) and np.linalg.norm(inv, 2) <= 1 / (2 * 0.1) + 1e-12


def test_gains_validation():
    with pytest.raises(ValueError, match="gains.kp must be positive"):
        Gains(kp=-1.0)
    with pytest.raises(ValueError, match="gains.kd has 2 values but the arm has 3 joints"):
        Gains(kd=[1.0, 2.0]).for_joints(3)
    kp, kd = Gains(kp=[1.0, 2.0, 3.0]).for_joints(3)
    np.testing.assert_allclose(kp, [1, 2, 3])
    np.testing.assert_allclose(kd, 40.0)


def test_controller_tracks_a_joint_trajectory(arm3):
    w = 2.0

    def reference(t):
        a = np.array([0.5, 0.3, 0.4])
        base = arm3.posture
        return (base + a * np.sin(w * t), a * w * np.cos(w * t), -a * w * w * np.sin(w * t))

    run = track_joint_trajectory(arm3, reference, t_max=2.0)
    assert run.status is RolloutStatus.MAX_STEPS
    err = np.abs(run.q - run.q_desired).max(axis=1)
    # starts at rest on a moving reference: e(t) ≈ ė₀ t e^{−ωt} with ω = √K_p = 20 rad/s
    assert 0.01 < run.max_error < 0.025
    assert err[run.times > 0.5].max() < 1e-4
    offset = track_joint_trajectory(arm3, reference, t_max=2.0, q0=arm3.posture + 0.2)
    err = np.abs(offset.q - offset.q_desired).max(axis=1)
    assert err[0] == pytest.approx(0.2) and err[offset.times > 1.0].max() < 1e-4
    plain = Gains(observer=0.0)
    heavy = track_joint_trajectory(arm3, reference, t_max=2.0, payload=2.0, integrator="rk4",
                                   gains=plain)
    heavy_err = np.abs(heavy.q - heavy.q_desired).max(axis=1)[heavy.times > 0.5].max()
    assert 10 * err[run.times > 0.5].max() < heavy_err < 0.2  # unmodelled load: worse, bounded
    # the disturbance observer takes the load out, as far as its bandwidth follows the load's
    # variation along this 2 rad/s motion: halved at the default 2/s, 10x at 20/s
    for gains, factor in ((Gains(), 0.5), (Gains(observer=20.0), 0.1)):
        observed = track_joint_trajectory(arm3, reference, t_max=3.0, payload=2.0,
                                          integrator="rk4", gains=gains)
        late = np.abs(observed.q - observed.q_desired).max(axis=1)[observed.times > 2.0].max()
        assert late < factor * heavy_err, (gains.observer, late, heavy_err)


def test_unstable_gains_are_reported_as_diverged(arm3):
    run = track_joint_trajectory(arm3, lambda t: (arm3.posture, np.zeros(3), np.zeros(3)),
                                 t_max=5.0, dt=0.01, gains=Gains(kp=1e6, kd=1e4),
                                 q0=arm3.posture + 0.1)
    assert run.status is RolloutStatus.DIVERGED


# -- closed loop with a learned DS -----------------------------------------------------------
@pytest.fixture(scope="module")
def thesis_model(rtb):
    from stableds.data import load_builtin
    from stableds.demos import subsample
    from stableds.ds.lpvds import LPVDS
    demos = load_builtin("thesis3d")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = LPVDS(constraint="qlf", n_components=4, n_init=2).fit(subsample(demos, 4))
    assert model.stability_certificate().holds
    return model, demos


def test_closed_loop_thesis_arm_reaches_target_from_several_starts(arm3, thesis_model):
    model, demos = thesis_model
    starts = np.array(demos.starts)[[0, 4, 7]]
    runs = simulate_many(model, arm3, starts, dt=2e-3, tol=1.0)
    for run, start in zip(runs, starts, strict=True):
        assert run.status is RolloutStatus.CONVERGED, (start, run.final_distance)
        assert run.final_distance < 1.0
        np.testing.assert_allclose(run.ee_measured[0], start, atol=1e-8)
        assert run.distance[0] > 20 * run.final_distance
        assert run.tracking_error.max() < 3.0  # within 3 cm of the DS's desired path
        np.testing.assert_allclose(run.ee_desired[-1], demos.attractor, atol=2.0)
        assert run.q.shape == run.q_desired.shape == (len(run.times), 3)
        assert run.orientation_error is None


def test_time_limit_status(arm3, thesis_model):
    model, demos = thesis_model
    run = simulate_arm(model, arm3, demos.starts[0], t_max=0.5)
    assert run.status is RolloutStatus.MAX_STEPS and run.duration == pytest.approx(0.5)
    assert run.distance[-1] < run.distance[0]


def test_simulation_input_errors(arm3, thesis_model):
    model, _ = thesis_model
    with pytest.raises(DataError, match=r"start \[95\. +0\. +0\.\] is 95\.000 from the shoulder"):
        simulate_arm(model, arm3, [95.0, 0.0, 0.0])
    with pytest.raises(DataError, match="controls position only"):
        simulate_arm(model, arm3, [1.0, 20.0, 3.0, 1.0, 0.0, 0.0, 0.0])
    with pytest.raises(DataError, match=r"perturbations\[0\] \(Wrench\) has 6 values"):
        simulate_arm(model, arm3, [20.0, 20.0, 0.0],
                     perturbations=[Wrench(start=0.1, duration=0.1, force=np.ones(6))])
    with pytest.raises(ValueError, match="reference must be one of 'measured', 'desired'"):
        simulate_arm(model, arm3, [20.0, 20.0, 0.0], reference="ideal")
    with pytest.raises(ValueError, match="dt must be a finite number > 0"):
        simulate_arm(model, arm3, [20.0, 20.0, 0.0], dt=0.0)
    with pytest.raises(TypeError, match="gains must be a stableds.sim.Gains"):
        simulate_arm(model, arm3, [20.0, 20.0, 0.0], gains={"kp": 1.0})
    with pytest.raises(DataError, match=r"model's target has 3 values but the start has 7"):
        simulate_arm(model, PandaArm(), [0.4, 0.0, 0.4, 1.0, 0.0, 0.0, 0.0])
    with pytest.raises(DataError, match="Wrench.force must be a force"):
        Wrench(start=0.0, duration=1.0, force=[1.0, 2.0])


def test_arm_takes_the_rollout_perturbations(arm3, thesis_model):
    model, demos = thesis_model
    start = demos.starts[0]
    calm = simulate_arm(model, arm3, start, t_max=0.6)
    held = simulate_arm(model, arm3, start, t_max=0.6,
                        perturbations=[Hold(start=0.2, duration=0.3)])
    # complete from the end of the 50 ms onset to the start of the 50 ms release
    win = (held.times >= 0.25) & (held.times <= 0.45)
    assert np.abs(held.qd_desired[win]).max() < 1e-9 < np.abs(calm.qd_desired[win]).max()
    np.testing.assert_array_equal(held.q[held.times < 0.2], calm.q[calm.times < 0.2])
    sped = simulate_arm(model, arm3, start, t_max=0.6,
                        perturbations=Force(start=0.1, duration=0.2, velocity=[0.0, 0.0, 30.0]))
    assert sped.perturbations[0].velocity[2] == 30.0
    k = int(np.searchsorted(sped.times, 0.3))  # the window's end: 30 cm/s for ~0.15 s
    assert sped.ee_desired[k, 2] > calm.ee_desired[k, 2] + 2.0
    with pytest.raises(TypeError, match="an arm run takes the rollout perturbations"):
        simulate_arm(model, arm3, start, perturbations=[object()])
    with pytest.raises(DataError, match=r"perturbations\[0\] \(Force\) .* shape \(3,\)"):
        simulate_arm(model, arm3, start, perturbations=[Force(0.1, 0.1, [1.0, 0.0])])
    with pytest.raises(DataError, match=r"\(Push\) on an arm is an end-effector jump"):
        simulate_arm(model, arm3, start, perturbations=[Push(0.1, [1.0, 0.0])])
    with pytest.raises(DataError, match="the moved target .* from the shoulder"):
        simulate_arm(model, arm3, start, perturbations=[MovingTarget(0.1, 0.0, [90.0, 0, 0])])


def test_plant_rk4_is_the_classical_scheme(arm3):
    from stableds.sim.simulate import _Plant

    plant = _Plant(arm3, 0.0, "rk4", 2e-3)
    q, qd, tau = np.array([0.3, -0.4, 0.8]), np.array([0.5, 0.1, -0.3]), np.array([1.0, 2.0, 0.5])
    acc, dt = plant._accel, plant.dt
    k1v, k1q = acc(q, qd, tau), qd
    k2q = qd + 0.5 * dt * k1v
    k2v = acc(q + 0.5 * dt * k1q, k2q, tau)
    k3q = qd + 0.5 * dt * k2v
    k3v = acc(q + 0.5 * dt * k2q, k3q, tau)
    k4q = qd + dt * k3v
    k4v = acc(q + dt * k3q, k4q, tau)
    q_new, qd_new = plant.step(q, qd, tau, None)
    np.testing.assert_allclose(q_new, q + dt / 6 * (k1q + 2 * k2q + 2 * k3q + k4q), rtol=1e-13)
    np.testing.assert_allclose(qd_new, qd + dt / 6 * (k1v + 2 * k2v + 2 * k3v + k4v), rtol=1e-13)


# -- the 7-joint arm -------------------------------------------------------------------------
class _PoseAttractor:
    """v = −k(p − p*), ω = −k·rotvec(q ⊗ q*⁻¹): a simple globally stable pose DS."""

    def __init__(self, target: np.ndarray, k: float = 1.5) -> None:
        self.attractor_ = np.asarray(target, dtype=float)
        self.k = k

    def predict(self, x):
        from stableds.math import quaternion as quat
        r = quat.multiply(x[3:], quat.conjugate(self.attractor_[3:]))
        r = -r if r[0] < 0 else r
        return np.concatenate([-self.k * (x[:3] - self.attractor_[:3]),
                               -self.k * quat.rotation_vector(r)])


@pytest.fixture(scope="module")
def pose_model(rtb, small_pose_fit):
    return small_pose_fit()


def test_panda_ik_round_trip_and_errors(panda):
    pose = panda.pose(panda.posture)
    target = pose + np.r_[0.05, -0.1, 0.08, 0, 0, 0, 0]
    q = panda.inverse_kinematics(target)
    np.testing.assert_allclose(panda.pose(q)[:3], target[:3], atol=1e-8)
    from stableds.math import quaternion as quat
    assert quat.angle(panda.pose(q)[3:], target[3:]) < 1e-7
    with pytest.raises(DataError, match=r"target \[1\.5 +0\. +0\.5\] is 1\.509 m from the "
                                        "shoulder; the Panda reaches about 0.958 m"):
        panda.inverse_kinematics([1.5, 0.0, 0.5, 1.0, 0.0, 0.0, 0.0])
    with pytest.raises(DataError, match="quaternion .* must have unit norm"):
        panda.inverse_kinematics([0.4, 0.0, 0.5, 2.0, 0.0, 0.0, 0.0])


def test_panda_learned_pose_ds_converges_with_push(panda, pose_model):
    from stableds.math import quaternion as quat
    model, demos = pose_model
    start = np.concatenate([demos.positions[0][0], demos.quaternions[0][0]])
    push = Wrench(start=0.8, duration=0.15, force=[0.0, 30.0, 0.0])
    pushed = simulate_arm(model, panda, start, dt=2e-3, t_max=8.0, perturbations=[push])
    assert pushed.status is RolloutStatus.CONVERGED
    assert pushed.final_distance < panda.default_tol
    assert pushed.orientation_error[-1] < 0.02 < pushed.orientation_error[0]
    assert quat.angle(pushed.quat_measured[-1], model.attractor_[3:]) < 0.02
    calm = simulate_arm(model, panda, start, dt=2e-3, t_max=push.end + 0.3)
    window = (pushed.times >= push.start) & (pushed.times < push.end + 0.3)
    n = min(len(calm.times), len(pushed.times))
    deviation = np.linalg.norm(pushed.ee_measured[:n] - calm.ee_measured[:n], axis=1)
    assert deviation[window[:n]].max() > 0.01  # the push moved the arm
    assert deviation[(pushed.times[:n] < push.start)].max() < 1e-9


def test_panda_replans_from_measured_state_and_keeps_posture(panda):
    from stableds.math import quaternion as quat
    target = panda.pose(panda.posture)
    ds = _PoseAttractor(target)
    rot = quat.from_rotation_vector(np.array([0.3, -0.4, 0.2]))
    start = np.concatenate([target[:3] + [0.15, -0.2, 0.1], quat.multiply(rot, target[3:])])
    push = Wrench(start=0.5, duration=0.2, force=[0.0, 40.0, 0.0, 0.0, 0.0, 2.0])
    run = simulate_arm(ds, panda, start, dt=2e-3, reference="measured", perturbations=[push])
    assert run.status is RolloutStatus.CONVERGED
    np.testing.assert_allclose(run.ee_desired, run.ee_measured, atol=1e-12)
    # the target pose is the posture's own pose: the null-space task brings the joints there
    assert np.abs(run.q[-1] - panda.posture).max() < 0.05


def test_panda_position_only_ds(panda):
    class _Lin:
        attractor_ = panda.position(panda.posture)

        def predict(self, x):
            return -2.0 * (x - self.attractor_)

    run = simulate_arm(_Lin(), panda, _Lin.attractor_ + [0.1, 0.1, -0.1], dt=2e-3)
    assert run.status is RolloutStatus.CONVERGED and run.quat_measured is None


# -- packaging -------------------------------------------------------------------------------
def test_import_does_not_load_roboticstoolbox():
    code = ("import sys, stableds.sim; "
            "print('roboticstoolbox' in sys.modules, 'mujoco' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "False False"


def test_missing_extra_gives_install_hint(monkeypatch):
    monkeypatch.setattr(_backend, "_CACHE", {})
    real = importlib.import_module

    def fake(name, *args):
        if name.startswith("roboticstoolbox"):
            raise ImportError("No module named 'roboticstoolbox'")
        return real(name, *args)

    monkeypatch.setattr(importlib, "import_module", fake)
    hint = r'roboticstoolbox-python.*pip install "stableds\[robot\]"'
    with pytest.raises(ImportError, match=hint):
        ThesisArm().robot()


def test_make_arm():
    assert isinstance(make_arm("arm3"), ThesisArm)
    assert isinstance(make_arm("panda"), PandaArm)
    with pytest.raises(ValueError, match="name must be one of 'arm3', 'panda'"):
        make_arm("puma")


def test_loop_orientation_angle_matches_quaternion_module():
    from stableds.math import quaternion as quat
    from stableds.sim.simulate import _angle
    rng = np.random.default_rng(7)
    P = quat.normalize(rng.normal(size=(50, 4)))
    Q = quat.normalize(rng.normal(size=(50, 4)))
    Q[:5] = P[:5] * -1.0  # same rotation, opposite sign
    for p, q in zip(P, Q, strict=True):
        assert _angle(p, q) == pytest.approx(float(quat.angle(p, q)), abs=1e-12)


def test_clamping_loop_holds_a_joint_at_its_limit_and_moves_the_others():
    from stableds.sim.controller import LIMIT_MARGIN, clamp_joint_velocity

    gains = Gains(damping=1e-6)
    limits = np.array([[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]])
    # Redundant: one task row, three joints. Joint 0 sits at its upper limit.
    J = np.array([[1.0, 1.0, 1.0]])
    q = np.array([1.0 - LIMIT_MARGIN, 0.0, 0.0])
    free = np.array([1.0, 1.0, 1.0]) / 3.0          # the unclamped minimum-norm solution
    out = clamp_joint_velocity(J, np.array([1.0]), gains, q, free, limits, dt=0.01)
    np.testing.assert_allclose(out, [0.0, 0.5, 0.5], atol=1e-9)
    np.testing.assert_allclose(J @ out, [1.0], atol=1e-9)   # the task is still met
    # Moving back inside, or a step that stays inside, is left alone.
    back = np.array([-0.3, 0.1, 0.1])
    assert clamp_joint_velocity(J, J @ back, gains, q, back, limits, dt=0.01) is back
    # Every joint blocked: the arm holds still instead of crossing a limit.
    q_all = np.array([1.0, 1.0, 1.0]) - LIMIT_MARGIN
    out = clamp_joint_velocity(J, np.array([1.0]), gains, q_all, free, limits, dt=0.01)
    np.testing.assert_array_equal(out, np.zeros(3))


def test_enforced_joint_limit_holds_the_desired_motion_and_still_reaches(thesis_model):
    model, demos = thesis_model

    class NarrowElbow(ThesisArm):
        """Joint 3's lower limit inside the range the free run passes through (to -2.74)."""

        @property
        def joint_limits(self):
            lim = np.array(super().joint_limits)
            lim[0, 2] = -2.65
            return lim

    arm = NarrowElbow()
    free = simulate_arm(model, arm, demos.starts[0], t_max=20.0, joint_limits="ignore")
    held = simulate_arm(model, arm, demos.starts[0], t_max=20.0)
    assert free.converged and free.max_limit_violation > 0.05
    assert held.converged and held.max_limit_violation < 1e-3
    assert held.settings["joint_limits"] == "enforce"
    with pytest.raises(ValueError, match="joint_limits"):
        simulate_arm(model, arm, demos.starts[0], joint_limits="soft")


# -- the measured loop, the perturbations on the arm, the disturbance observer (issue 17) ------
def test_observer_step_recovers_a_constant_disturbance_and_is_clamped():
    from stableds.sim import observe_disturbance
    rng = np.random.default_rng(11)
    A = rng.normal(size=(3, 3))
    M, h = A @ A.T + np.eye(3), rng.normal(size=3)
    d = np.array([2.0, -1.0, 0.5])
    tau, qd, dt, gain = rng.normal(size=3), rng.normal(size=3), 1e-3, 4.0
    qd_next = qd + dt * np.linalg.solve(M, tau + d - h)  # the plant's semi-implicit step
    est = np.zeros(3)
    for k in range(1, 4):
        est = observe_disturbance(est, M, h, qd, qd_next, tau, gain=gain, dt=dt, limit=10.0)
        np.testing.assert_allclose(est, d * (1 - np.exp(-gain * dt * k)), rtol=1e-9)
    big = observe_disturbance(np.zeros(3), M, h, qd, qd_next, tau, gain=1e6, dt=dt, limit=1.0)
    np.testing.assert_allclose(big, np.clip(d, -1.0, 1.0), atol=1e-9)
    off = observe_disturbance(est, M, h, qd, qd_next, tau, gain=0.0, dt=dt, limit=10.0)
    np.testing.assert_array_equal(off, np.zeros(3))
    with pytest.raises(ValueError, match="gains.observer"):
        Gains(observer=-1.0)


def test_observer_follows_a_contact_only_up_to_its_innovation_bound():
    from stableds.sim import observe_disturbance
    M, h, tau, qd = np.diag([2.0, 3.0]), np.zeros(2), np.zeros(2), np.zeros(2)
    d = np.array([40.0, 0.5])  # a push on joint 1, a small load on joint 2
    dt, gain = 1e-3, 2.0
    qd_next = qd + dt * np.linalg.solve(M, d)
    alpha = -np.expm1(-gain * dt)
    kw = {"gain": gain, "dt": dt, "limit": 100.0}
    bounded = observe_disturbance(np.zeros(2), M, h, qd, qd_next, tau, contact=2.0, **kw)
    np.testing.assert_allclose(bounded, alpha * np.array([2.0, 0.5]), rtol=1e-9)
    linear = observe_disturbance(np.zeros(2), M, h, qd, qd_next, tau, contact=np.inf, **kw)
    np.testing.assert_allclose(linear, alpha * d, rtol=1e-9)
    assert Gains().observer_contact == 2.0 and Gains(observer_contact=np.inf)
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="gains.observer_contact"):
            Gains(observer_contact=bad)


def test_measured_loop_is_the_default_and_replans_after_a_push(arm3, thesis_model):
    """A 60 N push towards the target: the measured loop re-plans from where the push left
    the arm and arrives earlier; the desired loop pulls the arm back onto its plan and
    arrives as if never pushed."""
    model, demos = thesis_model
    start = demos.starts[0]
    calm = simulate_arm(model, arm3, start, dt=2e-3, t_max=15.0, reference="desired")
    k = int(round(1.0 / calm.dt))
    toward = demos.attractor - calm.ee_measured[k]
    push = Wrench(start=1.0, duration=0.2, force=60.0 * toward / np.linalg.norm(toward))
    measured = simulate_arm(model, arm3, start, dt=2e-3, t_max=15.0, perturbations=[push])
    desired = simulate_arm(model, arm3, start, dt=2e-3, t_max=15.0, perturbations=[push],
                           reference="desired")
    assert measured.settings["reference"] == "measured"
    assert measured.converged and desired.converged and calm.converged
    assert measured.duration < desired.duration - 0.02
    # a linear observer (no innovation bound) gives the push's impulse back once it is over
    # (sim.controller module docstring) and the re-planning gains nothing
    linear = simulate_arm(model, arm3, start, dt=2e-3, t_max=15.0, perturbations=[push],
                          gains=Gains(observer_contact=np.inf))
    assert linear.converged and linear.duration > measured.duration + 0.1
    assert np.abs(linear.disturbance).max() > 2 * np.abs(measured.disturbance).max()
    assert desired.duration == pytest.approx(calm.duration, abs=0.05)
    # measured loop: the DS reads the measured end effector, so x_d = x_m at every step
    np.testing.assert_allclose(measured.ee_desired, measured.ee_measured, atol=1e-9)
    assert desired.tracking_error.max() > 1.0  # the push moved the arm off the plan


def test_arm_push_jumps_the_end_effector_and_the_run_recovers(arm3, thesis_model):
    model, demos = thesis_model
    start = demos.starts[0]
    offset = np.array([4.0, -3.0, 2.0])
    for reference in ("measured", "desired"):
        run = simulate_arm(model, arm3, start, dt=2e-3, t_max=15.0, reference=reference,
                           perturbations=[Push(time=1.0, offset=offset)])
        k = int(round(1.0 / run.dt))
        assert run.converged, reference
        # one step of motion before the jump, the jump itself after it
        step = run.ee_measured[k] - run.ee_measured[k - 1]
        before = run.ee_measured[k - 1] - run.ee_measured[k - 2]
        np.testing.assert_allclose(step - before, offset, atol=0.05)
        np.testing.assert_allclose(run.qd[k], run.qd[k - 1], atol=0.05)  # velocities kept


def test_onset_weight_is_a_minimum_jerk_step_inside_the_window():
    start, end = np.array([1.0, 2.0]), np.array([2.0, 2.1])  # 1 s window, 0.1 s window
    w = lambda t: onset_weight(t, start, end)  # noqa: E731
    np.testing.assert_allclose(w(1.0), [0.0, 0.0])
    np.testing.assert_allclose(w(1.025), [0.5, 0.0], atol=1e-12)  # half-way through the ramp
    np.testing.assert_allclose(w(1.05), [1.0, 0.0])
    np.testing.assert_allclose(w(1.5), [1.0, 0.0])
    np.testing.assert_allclose(w(1.975), [0.5, 0.0], atol=1e-12)
    np.testing.assert_allclose(w(2.0), [0.0, 0.0])
    np.testing.assert_allclose(w(2.05), [0.0, 1.0])  # short window: ramps of 0.025 s
    np.testing.assert_allclose(w(2.0125), [0.0, 0.5], atol=1e-12)
    # zero slope and curvature at both ends of a ramp: velocity and acceleration continuous
    h = 1e-5
    for t0 in (1.0, 1.05, 1.95, 2.0):
        d1 = (w(t0 + h)[0] - w(t0 - h)[0]) / (2 * h)
        d2 = (w(t0 + h)[0] - 2 * w(t0)[0] + w(t0 - h)[0]) / h**2
        assert abs(d1) < 1e-4 and abs(d2) < 5.0  # the ramp's largest w'' is 5.77/T² = 2309
    assert np.all(np.diff([w(t)[0] for t in np.linspace(1.0, 1.05, 50)]) >= 0)


@pytest.mark.parametrize("perturbation", [Hold(start=0.3, duration=0.3),
                                          Force(start=0.3, duration=0.3,
                                                velocity=[0.0, 0.0, 10.0])],
                         ids=["hold", "force"])
def test_jerk_stays_bounded_across_a_window_on_the_thesis_arm(arm3, thesis_model,
                                                              perturbation):
    """A window's onset and release are ramped: the run's peak jerk is the unperturbed one
    (the start, where the DS asks for its velocity from rest), not the 1e5 m/s³ of a desired
    velocity that steps in one control period."""
    model, demos = thesis_model
    start = demos.starts[0]
    kw = {"dt": 1e-3, "t_max": 0.8}
    calm = simulate_arm(model, arm3, start, **kw)
    run = simulate_arm(model, arm3, start, perturbations=[perturbation], **kw)
    edges = (run.times[3:] > 0.29) & (run.times[3:] < 0.62)  # jerk entries around the window
    assert run.jerk[edges].max() <= 1.5 * calm.peak_jerk
    assert run.peak_jerk <= 1.5 * calm.peak_jerk
    # the window still acts: the held arm stands behind, the forced one above the calm run
    k = int(np.searchsorted(run.times, 0.55))
    if isinstance(perturbation, Hold):
        assert np.linalg.norm(run.qd_desired[k]) < 1e-9 < np.linalg.norm(calm.qd_desired[k])
    else:
        assert run.ee_desired[k, 2] > calm.ee_desired[k, 2] + 1.0


def test_arm_hold_and_moving_target(arm3, thesis_model):
    model, demos = thesis_model
    start = demos.starts[0]
    calm = simulate_arm(model, arm3, start, dt=2e-3, t_max=15.0)
    held = simulate_arm(model, arm3, start, dt=2e-3, t_max=15.0,
                        perturbations=[Hold(start=1.0, duration=1.0)])
    assert held.converged and held.duration == pytest.approx(calm.duration + 1.0, abs=0.3)
    window = (held.times > 1.2) & (held.times < 1.95)  # before the 50 ms release
    assert np.linalg.norm(held.qd[window], axis=1).max() < 0.05  # the arm stands still
    offset = np.array([5.0, 0.0, 3.0])
    moved = simulate_arm(model, arm3, start, dt=2e-3, t_max=15.0,
                         perturbations=[MovingTarget(start=1.0, duration=1.0, offset=offset)])
    assert moved.converged
    np.testing.assert_allclose(moved.target, demos.attractor + offset)
    assert np.linalg.norm(moved.ee_measured[-1] - (demos.attractor + offset)) < moved.tol
    assert np.linalg.norm(moved.ee_measured[-1] - demos.attractor) > 5.0


@pytest.mark.parametrize("reference", ["measured", "desired"])
def test_payload_leaves_at_most_1_mm_with_the_observer(arm3, thesis_model, reference):
    model, demos = thesis_model
    start = demos.starts[4]
    kw = {"dt": 2e-3, "t_max": 15.0, "tol": 1e-9, "payload": 1.0, "reference": reference}
    observed = simulate_arm(model, arm3, start, **kw)
    plain = simulate_arm(model, arm3, start, gains=Gains(observer=0.0), **kw)
    assert observed.final_distance * arm3.length_unit <= 1e-3  # <= 1 mm at rest
    assert plain.final_distance * arm3.length_unit > 5e-3     # without it: several mm
    # at rest the estimate is the payload's weight on the joints
    q = observed.q[-1]
    load = arm3.dynamics(q, np.zeros(3), payload=1.0)[1] - arm3.dynamics(q, np.zeros(3))[1]
    np.testing.assert_allclose(-observed.disturbance[-1], load, atol=0.05)


def test_observer_leaves_the_nominal_run_unchanged(arm3, thesis_model):
    model, demos = thesis_model
    start = demos.starts[4]
    for integrator, t_max in (("semi-implicit", 10.0), ("rk4", 3.0)):
        with_obs = simulate_arm(model, arm3, start, dt=2e-3, integrator=integrator,
                                t_max=t_max)
        without = simulate_arm(model, arm3, start, dt=2e-3, integrator=integrator,
                               gains=Gains(observer=0.0), t_max=t_max)
        assert with_obs.status is without.status
        n = min(len(with_obs.times), len(without.times))
        gap = np.linalg.norm(with_obs.ee_measured[:n] - without.ee_measured[:n], axis=1)
        assert gap.max() < 0.05  # cm: same motion, no overshoot
        assert np.abs(with_obs.disturbance).max() < 0.5  # N·m: nothing to compensate
    assert np.abs(with_obs.disturbance).max() > 0.0


def test_panda_payload_with_observer(panda, pose_model):
    model, demos = pose_model
    start = np.concatenate([demos.positions[0][0], demos.quaternions[0][0]])
    run = simulate_arm(model, panda, start, dt=2e-3, t_max=10.0, tol=1e-9, payload=1.0)
    assert run.final_distance <= 1e-3 and run.orientation_error[-1] < 0.01


def test_limit_avoidance_is_zero_away_from_limits_and_points_inwards():
    from stableds.sim.controller import limit_avoidance
    limits = np.array([[-1.0, -2.0, 0.0], [1.0, 2.0, 3.0]])
    np.testing.assert_array_equal(limit_avoidance(np.array([0.0, 0.0, 1.5]), limits,
                                                  buffer=0.3), np.zeros(3))
    a = limit_avoidance(np.array([0.9, -1.95, 3.0]), limits, buffer=0.3)
    np.testing.assert_allclose(a, [-0.2, 0.25, -0.3])  # (b − d) inwards, b at the limit


def test_limit_avoidance_moves_the_null_space_only():
    """On a redundant arm the avoidance term leaves the task velocity unchanged and moves a
    joint in its buffer away from the limit."""
    from stableds.sim.controller import desired_joint_velocity
    J = np.array([[1.0, 1.0, 0.0], [0.0, 1.0, 1.0]])
    task = np.array([0.3, -0.1])
    limits = np.array([[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]])
    q = np.array([0.95, 0.0, 0.0])  # joint 0 in its upper buffer
    gains = Gains(damping=0.0, limit_avoidance=5.0, posture=0.0)
    plain = desired_joint_velocity(J, task, gains, q, None)
    avoid = desired_joint_velocity(J, task, gains, q, None, limits)
    np.testing.assert_allclose(J @ avoid, task, atol=1e-12)
    assert avoid[0] < plain[0]
    off = desired_joint_velocity(J, task, Gains(damping=0.0, limit_avoidance=0.0, posture=0.0),
                                 q, None, limits)
    np.testing.assert_allclose(off, plain)
    with pytest.raises(ValueError, match="gains.limit_buffer"):
        Gains(limit_buffer=0.0)


def test_seeded_panda_ik_stays_on_the_seed_branch(panda):
    """A pose reached from a configuration far from the ready pose: the seeded IK returns the
    configuration next to the seed; the unseeded one (from the ready pose) another branch."""
    q_far = np.array([0.7, -0.6, -2.1, -2.6, -2.5, 3.0, 1.0])
    goal = panda.pose(q_far + 0.05)
    q = panda.inverse_kinematics(goal, seed=q_far)
    np.testing.assert_allclose(panda.pose(q)[:3], goal[:3], atol=1e-9)
    from stableds.math import quaternion as quat
    assert quat.angle(panda.pose(q)[3:], goal[3:]) < 1e-8
    assert np.linalg.norm(q - (q_far + 0.05)) < 0.05
    low, high = panda.joint_limits
    assert np.all(q - low >= 0.05 - 1e-12) and np.all(high - q >= 0.05 - 1e-12)
    assert np.linalg.norm(panda.inverse_kinematics(goal) - q_far) > 1.0
    with pytest.raises(DataError, match="seed must hold 7 joint angles"):
        panda.inverse_kinematics(goal, seed=np.zeros(3))


def test_start_configuration_is_seeded_with_the_target(panda, arm3):
    q_target = np.array([0.3, -0.2, 0.4, -2.0, -0.5, 1.9, 1.2])
    target = panda.pose(q_target)
    start = panda.pose(q_target + np.r_[0.3, 0.2, -0.3, 0.2, 0.3, -0.2, 0.3])
    q0 = panda.start_configuration(start, target)
    np.testing.assert_allclose(panda.pose(q0)[:3], start[:3], atol=1e-9)
    seeded = panda.inverse_kinematics(start, seed=panda.inverse_kinematics(target))
    np.testing.assert_array_equal(q0, seeded)
    # the thesis arm: the elbow branch nearest the seed
    up = arm3.inverse_kinematics([40.0, 10.0, 30.0])
    down = ThesisArm(elbow="down").inverse_kinematics([40.0, 10.0, 30.0])
    assert up[2] < 0 < down[2]
    np.testing.assert_allclose(arm3.inverse_kinematics([40.0, 10.0, 30.0], seed=down), down)
    np.testing.assert_allclose(arm3.inverse_kinematics([40.0, 10.0, 30.0], seed=up), up)


def test_panda_torque_is_saturated_at_the_motor_limits(panda, pose_model, arm3, thesis_model):
    """A 0.5 m/s upward Force switched on over its 25 ms onset asks joint 2 for about
    136 N·m, above the Panda's 87 N·m; the enforced run sends exactly the clipped torque."""
    model, demos = pose_model
    start = np.concatenate([demos.positions[0][0], demos.quaternions[0][0]])
    kw = {"dt": 1e-3, "t_max": 0.55,
          "perturbations": [Force(0.5, 0.1, [0.0, 0.0, 0.5, 0.0, 0.0, 0.0])]}
    free = simulate_arm(model, panda, start, torque_limits="ignore", **kw)
    limited = simulate_arm(model, panda, start, **kw)
    limit = np.array(panda.torque_limits)
    assert limited.settings["torque_limits"] == "enforce"
    assert free.saturated is None and free.saturated_steps == 0
    assert np.abs(free.tau[:, 1]).max() > 87.0 + 20.0
    assert np.all(np.abs(limited.tau) <= limit + 1e-12)
    k = int(np.argmax(limited.saturated))
    assert limited.saturated_steps >= 1 and 0.5 <= limited.times[k] < 0.525  # in the onset
    np.testing.assert_allclose(limited.q[: k + 1], free.q[: k + 1], atol=1e-12)
    np.testing.assert_allclose(limited.tau[k], np.clip(free.tau[k], -limit, limit), atol=1e-9)
    assert limited.peak_torque <= 87.0
    # the thesis arm has no published limits: nothing is saturated
    assert ThesisArm.torque_limits is None
    run3 = simulate_arm(thesis_model[0], arm3, thesis_model[1].starts[0], t_max=0.05)
    assert run3.saturated is None
    with pytest.raises(ValueError, match="torque_limits"):
        simulate_arm(model, panda, start, torque_limits="clip", **kw)
