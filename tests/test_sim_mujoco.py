"""The MuJoCo Panda (issue 17 item 3): the shipped MJCF agrees with roboticstoolbox's DH
Panda, the table stops the arm, and the pose DS drives it in the measured loop."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from stableds.rollout import Hold, RolloutStatus, Wrench
from stableds.sim import PandaArm, make_arm, simulate_arm

pytest.importorskip("roboticstoolbox",
                    reason='needs the robot extra: pip install "stableds[robot]"')
pytest.importorskip("mujoco", reason='needs the mujoco extra: pip install "stableds[mujoco]"')

from stableds.sim.mujoco_arm import MuJoCoPandaArm  # noqa: E402


@pytest.fixture(scope="module")
def arms():
    return MuJoCoPandaArm(), PandaArm()


def test_mjcf_agrees_with_the_dh_panda(arms):
    mj, dh = arms
    robot = dh.robot()
    rng = np.random.default_rng(2)
    for _ in range(6):
        q = dh.posture + rng.normal(0.0, 0.6, 7)
        qd = rng.normal(0.0, 0.8, 7)
        np.testing.assert_allclose(mj.transform(q), robot.fkine(q).A, atol=1e-9)
        np.testing.assert_allclose(mj.jacobian(q), robot.jacob0(q), atol=1e-9)
        M, h = mj.dynamics(q, qd)
        np.testing.assert_allclose(M, robot.inertia(q), atol=1e-10)
        np.testing.assert_allclose(h, robot.coriolis(q, qd) @ qd + robot.gravload(q), atol=1e-9)
        np.testing.assert_allclose(mj.gravity_torque(q), robot.gravload(q), atol=1e-10)
    assert isinstance(make_arm("panda-mujoco"), MuJoCoPandaArm)


class _Goal:
    """v = −2(x − x*): straight to a position target."""

    def __init__(self, target):
        self.attractor_ = np.asarray(target, dtype=float)

    def predict(self, x):
        return -2.0 * (x - self.attractor_)


def test_the_table_stops_the_end_effector():
    above = np.array([0.5, 0.0, 0.12])
    below = _Goal([0.5, 0.0, -0.08])  # under the table top (z = 0)
    runs = {table: simulate_arm(below, MuJoCoPandaArm(table=table), above, dt=2e-3, t_max=2.0)
            for table in (True, False)}
    on, off = runs[True], runs[False]
    assert on.status is RolloutStatus.MAX_STEPS
    assert on.ee_measured[:, 2].min() > 0.015  # the 2 cm hand rests on the table
    assert off.converged and off.ee_measured[-1, 2] < -0.07  # without it the target is met


@pytest.fixture(scope="module")
def pose_model(small_pose_fit):
    """PoseDS (LPV-DS K = 2 both parts) on make_pose_dataset(n_demos=4, n_samples=60)."""
    return small_pose_fit()


def test_pose_ds_drives_the_mujoco_panda_through_push_and_hold(pose_model):
    model, demos = pose_model
    start = np.concatenate([demos.positions[0][0], demos.quaternions[0][0]])
    arm = MuJoCoPandaArm()
    run = simulate_arm(model, arm, start, dt=2e-3, t_max=12.0, tol=1e-3,
                       angle_tol=0.01, perturbations=[Wrench(1.0, 0.2, [0.0, 30.0, 0.0]),
                                                      Hold(2.0, 0.5)])
    assert run.converged and run.settings["reference"] == "measured"
    assert run.final_distance < 1e-3 and run.orientation_error[-1] < 0.01
    # on hold (after its 50 ms onset, before its release) the desired end-effector twist is
    # zero (only the null-space posture term moves)
    for k in np.flatnonzero((run.times >= 2.05) & (run.times <= 2.45))[::25]:
        twist = arm.jacobian(run.q_desired[k]) @ run.qd_desired[k]
        assert np.abs(twist).max() < 1e-9
    assert np.abs(run.qd_desired[(run.times > 2.0) & (run.times < 2.5)]).max() > 0


def test_cli_drives_the_mujoco_panda(tmp_path, capsys):
    from stableds.app.cli import main
    from stableds.data.pose import make_pose_dataset
    from stableds.ds.lpvds import LPVDS
    from stableds.ds.pose import PoseDS
    from stableds.io import save
    demos = make_pose_dataset(n_demos=3, n_samples=40)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = PoseDS(position_learner=LPVDS(constraint="qlf", n_components=2),
                       orientation_learner=LPVDS(constraint="qlf", n_components=2)).fit(demos)
    path = tmp_path / "pose.json"
    save(model, path)
    start = np.concatenate([demos.positions[0][0], demos.quaternions[0][0]])
    out = tmp_path / "mj"
    assert main(["simulate", str(path), "--robot", "panda-mujoco", "--start",
                 ",".join(repr(float(v)) for v in start), "--dt", "0.002", "--max-steps", "250",
                 "--perturb", "wrench@0.1+0.1:0,20,0", "-o", str(out)]) == 0
    line = capsys.readouterr().out.splitlines()[0]
    assert line.startswith("run 1: max_steps after 0.500 s") and "peak jerk" in line
    assert (out / "runs.csv").exists() and (out / "orientation_error.png").exists()


def test_a_wrench_acts_at_the_tool_point(arms):
    """The loop's push Jᵀ F (tool-site Jacobian) is MuJoCo's generalized force of the wrench
    applied at the tool point (``mj_applyFT``), not at a body origin or centre of mass."""
    import mujoco
    mj, dh = arms
    model, data, site = mj.mujoco_model()
    F = np.array([30.0, -10.0, 5.0, 1.0, 2.0, -0.5])
    rng = np.random.default_rng(5)
    for q in (dh.posture, dh.posture + rng.normal(0.0, 0.5, 7)):
        J = mj.jacobian(q)  # leaves data's kinematics and com frames at q
        qfrc = np.zeros(7)
        mujoco.mj_applyFT(model, data, F[:3], F[3:], data.site_xpos[site].copy(),
                          int(model.site_bodyid[site]), qfrc)
        np.testing.assert_allclose(J.T @ F, qfrc, atol=1e-10)
        np.testing.assert_allclose(J, dh.robot().jacob0(q), atol=1e-9)


def test_thesis3d_mapping_and_reachable_starts(arms):
    from stableds.data import load_builtin
    from stableds.exceptions import DataError
    from stableds.sim import reachable_starts, to_panda_workspace
    from stableds.sim.mujoco_arm import THESIS3D_CENTRE, THESIS3D_SCALE
    mj, _ = arms
    demos = load_builtin("thesis3d")
    mapped = to_panda_workspace(demos)
    c, s = np.array(THESIS3D_CENTRE), THESIS3D_SCALE
    for p, pm, v, vm in zip(demos.positions, mapped.positions, demos.velocities,
                            mapped.velocities, strict=True):
        np.testing.assert_allclose(pm, c + s * p)
        np.testing.assert_allclose(vm, s * v)
    np.testing.assert_allclose(mapped.attractor, c + s * demos.attractor)
    starts = reachable_starts(mj, mapped, 9)
    assert len(starts) >= 5
    low, high = mj.joint_limits
    for point in starts:
        q = mj.start_configuration(point, mapped.attractor)  # simulate_arm's start IK
        np.testing.assert_allclose(mj.transform(q)[:3, 3], point, atol=1e-6)
        assert np.all(q - low >= 0.04) and np.all(high - q >= 0.04) and point[2] >= 0.1
    with pytest.raises(DataError, match="must be 3-D positions; got 2-D"):
        to_panda_workspace(load_builtin("sshape2d"))


def test_no_contact_at_the_ready_pose(arms):
    """Only the hand can touch the table: at rest in the ready pose nothing does."""
    import mujoco
    mj, dh = arms
    model, data, _ = mj.mujoco_model()
    data.qpos[:] = dh.posture
    data.qvel[:] = 0.0
    mujoco.mj_forward(model, data)
    assert data.ncon == 0


def test_missing_mujoco_names_the_extra(monkeypatch):
    import sys

    from stableds.sim import _backend
    monkeypatch.setattr(_backend, "_CACHE", {})
    monkeypatch.setitem(sys.modules, "mujoco", None)  # import mujoco now raises ImportError
    with pytest.raises(ImportError,
                       match=r'needs the package .mujoco.*pip install "stableds\[mujoco\]"'):
        MuJoCoPandaArm().mujoco_model()


def test_pushed_pose_run_through_a_near_singularity_converges(small_pose_fit):
    """The CLI case of benchmarks/README.md ("MuJoCo Panda"): demo 2's start, a 30 N push
    along y and a 0.5 s hold. The push drives the arm near a singularity (σ_min ≈ 0.01);
    with the old largest damping λ = 0.01 the IK's joint speeds there (σ/(σ² + λ²) ≈ 50 rad
    per m) flipped the wrist to a branch from which the target lay behind joint 6's and 7's
    limits and the run stopped 16 cm short; with the default λ = 0.05 it converges."""
    from stableds.sim import Gains
    # The README's model file (pose_small.json): the bare mixture fields and the raw clock it
    # was written with (no off-data blend, untempered weights).
    model, demos = small_pose_fit(off_data="mixture", temperature=1.0, coupling="arrival")
    start = np.concatenate([demos.positions[1][0], demos.quaternions[1][0]])
    # 0.25 s with its 50 ms onset and release ramps: the impulse of the README's 0.2 s step
    # push (30 N × 0.2 s), which the ramps would otherwise soften below the flip
    perts = [Wrench(1.0, 0.25, [0.0, 30.0, 0.0]), Hold(2.0, 0.5)]
    arm = MuJoCoPandaArm()
    run = simulate_arm(model, arm, start, dt=2e-3, t_max=12.0, perturbations=perts)
    assert run.converged and run.max_limit_violation < 0.02
    stuck = simulate_arm(model, arm, start, dt=2e-3, t_max=12.0, perturbations=perts,
                         gains=Gains(damping=0.01))
    assert stuck.status is RolloutStatus.MAX_STEPS and stuck.final_distance > 0.1


def test_pose6d_starts_are_reached_inside_the_limits(arms):
    """simulate_arm's start IK (seeded with the target's configuration) reaches all ten
    pose6d starts of the benchmark exactly and inside the limits. Among them demo 5's start,
    which the unseeded IK (from the ready pose) puts on another branch (joint 1 ≈ 1.56 rad
    against 0.04 rad at the target), from which the pushed run stopped 217 mm short."""
    from stableds.data import load_builtin
    from stableds.math import quaternion as quat
    from stableds.sim import reachable_starts
    mj, _ = arms
    demos = load_builtin("pose6d")
    starts = reachable_starts(mj, demos, 10)
    assert len(starts) == 10
    low, high = mj.joint_limits
    for point in starts:
        q = mj.start_configuration(point, demos.attractor)
        np.testing.assert_allclose(mj.transform(q)[:3, 3], point[:3], atol=1e-9)
        assert quat.angle(mj.pose(q)[3:], point[3:]) < 1e-8
        assert np.all(q - low >= 0.04) and np.all(high - q >= 0.04)
    demo5 = np.concatenate([demos.positions[4][0], demos.quaternions[4][0]])
    assert np.any(np.all(np.isclose(starts, demo5), axis=1))
    q_target = mj.inverse_kinematics(demos.attractor)
    seeded = mj.start_configuration(demo5, demos.attractor)
    unseeded = mj.inverse_kinematics(demo5)
    assert abs(seeded[0] - q_target[0]) < 0.2 and abs(unseeded[0] - q_target[0]) > 1.0
