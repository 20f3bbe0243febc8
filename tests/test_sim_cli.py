"""``stableds simulate MODEL --robot arm3|panda``: end to end through ``stableds.app.cli.main``,
plus the pieces of :mod:`stableds.app.robot` and :mod:`stableds.plotting.arm`."""

from __future__ import annotations

import csv
import warnings
from pathlib import Path

import numpy as np
import pytest

from stableds.app.cli import main
from stableds.app.robot import (
    FIGURE_FILES,
    arm_runs_csv,
    prepare_robot_job,
)
from stableds.data import load_builtin
from stableds.exceptions import DataError
from stableds.plotting import (
    plot_arm_paths_3d,
    plot_distance,
    plot_joint_angles,
    plot_orientation_error,
    plot_tracking,
)
from stableds.rollout import RolloutStatus, Wrench
from stableds.sim import ArmRun

RTB_REASON = "roboticstoolbox-python is not installed (pip install 'stableds[robot]')"
THESIS_TARGET = np.array([17.0, -31.0, -13.0])


# -- fixtures ----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def rtb():
    return pytest.importorskip("roboticstoolbox", reason=RTB_REASON)


@pytest.fixture(scope="module")
def thesis_model_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("models") / "thesis.json"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["fit", "builtin:thesis3d", "--method", "lpvds-qlf", "-k", "3",
                     "-o", str(path)]) == 0
    return path


@pytest.fixture(scope="module")
def pose_model_file(tmp_path_factory) -> Path:
    import stableds
    demos = load_builtin("pose6d")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = stableds.PoseDS(
            position_learner=stableds.LPVDS(constraint="qlf", n_components=3),
            orientation_learner=stableds.LPVDS(constraint="qlf", n_components=3)).fit(demos)
    assert model.stability_certificate().holds
    path = tmp_path_factory.mktemp("models") / "pose.json"
    stableds.save(model, path)
    return path


def _read_csv(path: Path) -> tuple[list[str], list[list[str]]]:
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], rows[1:]


def _column(header: list[str], rows: list[list[str]], *names: str) -> np.ndarray:
    idx = [header.index(n) for n in names]
    return np.array([[float(r[i]) for i in idx] for r in rows])


def _fails(argv: list[str], capsys) -> str:
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("stableds: error: "), err
    return err


# -- the thesis arm ----------------------------------------------------------------------------
def test_arm3_command_writes_runs_and_figures(rtb, thesis_model_file, tmp_path, capsys):
    from stableds.sim import ThesisArm
    out = tmp_path / "arm3"
    starts = np.array([[-13.0, -8.0, 20.0], [24.0, 17.0, 6.0]])
    argv = ["simulate", str(thesis_model_file), "--robot", "arm3", "-o", str(out)]
    for s in starts:
        argv += ["--start", ",".join(f"{v:g}" for v in s)]
    assert main(argv) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [line.split(":")[0] for line in lines[:2]] == ["run 1", "run 2"]
    assert all(" converged after " in line and "(tol 0.5 cm)" in line for line in lines[:2])
    assert lines[2].startswith(f"wrote {out}/: runs.csv, paths_3d.png")
    assert sorted(p.name for p in out.iterdir()) == sorted(["runs.csv", *FIGURE_FILES])

    header, rows = _read_csv(out / "runs.csv")
    assert header == ["run", "t", "q1", "q2", "q3", "q1_desired", "q2_desired", "q3_desired",
                      "x", "y", "z", "x_desired", "y_desired", "z_desired", "distance",
                      "status"]
    run_ids = np.array([int(r[0]) for r in rows])
    assert set(run_ids) == {1, 2} and {r[-1] for r in rows} == {"converged"}
    t = _column(header, rows, "t")[:, 0]
    xyz = _column(header, rows, "x", "y", "z")
    dist = _column(header, rows, "distance")[:, 0]
    # distance column is ‖ee − target‖, recomputed here
    np.testing.assert_allclose(dist, np.linalg.norm(xyz - THESIS_TARGET, axis=1), atol=1e-6)
    arm = ThesisArm()
    q = _column(header, rows, "q1", "q2", "q3")
    for k in np.linspace(0, len(rows) - 1, 25).astype(int):  # FK of the logged joints
        np.testing.assert_allclose(arm.position(q[k]), xyz[k], atol=1e-6)
    for i, start in enumerate(starts, start=1):
        sel = run_ids == i
        np.testing.assert_allclose(xyz[sel][0], start, atol=1e-6)
        np.testing.assert_allclose(np.diff(t[sel]), 1e-3, atol=1e-9)  # the seed's 1 kHz
        assert dist[sel][-1] < 0.5 < dist[sel][0] / 50
    _check_png(out / "paths_3d.png")


def test_arm3_takes_every_perturbation_kind_and_recovers(rtb, thesis_model_file, tmp_path,
                                                         capsys):
    """push, force, hold and target on the arm, the point rollouts' syntax; measured loop."""
    specs = ["push@1.0:4,-3,2", "force@0.5+0.3:0,0,10", "hold@2+0.5", "target@3+1:3,0,2",
             "wrench@1.5+0.2:0,30,0"]
    argv = ["simulate", str(thesis_model_file), "--robot", "arm3", "--start", "-13,-8,20",
            "--dt", "0.002", "-o", str(tmp_path / "all")]
    for spec in specs:
        argv += ["--perturb", spec]
    assert main(argv) == 0
    line = capsys.readouterr().out.splitlines()[0]
    assert line.startswith("run 1: converged after "), line
    for text in ("push (4, -3, 2) at 1 s", "force (extra velocity) (0, 0, 10) from 0.5 s",
                 "hold from 2 s for 0.5 s", "target moved by (3, 0, 2) from 3 s for 1 s",
                 "wrench (0, 30, 0) from 1.5 s for 0.2 s"):
        assert text in line, (text, line)
    assert "not applied" not in line
    header, rows = _read_csv(tmp_path / "all" / "runs.csv")
    xyz = _column(header, rows, "x", "y", "z")
    dist = _column(header, rows, "distance")[:, 0]
    moved = THESIS_TARGET + [3.0, 0.0, 2.0]
    np.testing.assert_allclose(dist[-1], np.linalg.norm(xyz[-1] - moved), atol=1e-6)
    assert dist[-1] < 0.5
    # measured loop: the desired end effector is the measured one at every step
    np.testing.assert_allclose(xyz, _column(header, rows, "x_desired", "y_desired",
                                            "z_desired"), atol=1e-6)


def _check_png(path: Path) -> None:
    from matplotlib.image import imread
    image = imread(path)
    assert image.ndim == 3 and image.shape[0] > 300 and image.shape[1] > 300
    assert image[..., :3].std() > 0.05  # not blank


def test_unreachable_start_is_refused_before_simulating(rtb, thesis_model_file, tmp_path,
                                                        capsys):
    out = tmp_path / "never"
    err = _fails(["simulate", str(thesis_model_file), "--robot", "arm3", "--start", "10,20,0",
                  "--start", "95,0,0", "-o", str(out)], capsys)
    assert "--start 2 [95. 0. 0.] is 95.000 from the shoulder; the thesis arm reaches " \
           "points within 90.14 of the shoulder" in err
    assert not out.exists()
    err = _fails(["simulate", str(thesis_model_file), "--robot", "arm3", "--start", "1,2,30",
                  "-o", str(out)], capsys)
    assert "--start 1 [ 1. 2. 30.] is 2.236 from the vertical base axis" in err


def test_existing_folder_needs_force(rtb, thesis_model_file, tmp_path, capsys):
    out = tmp_path / "busy"
    out.mkdir()
    (out / "notes.txt").write_text("keep")
    argv = ["simulate", str(thesis_model_file), "--robot", "arm3", "--start", "-13,-8,20",
            "-o", str(out), "--max-steps", "100"]
    err = _fails(argv, capsys)
    assert f"{out} already exists" in err and "--force" in err
    assert main(argv + ["--force"]) == 0
    line = capsys.readouterr().out.splitlines()[0]
    assert line.startswith("run 1: max_steps after 0.100 s, final distance ")
    assert (out / "notes.txt").read_text() == "keep" and (out / "runs.csv").exists()


@pytest.mark.parametrize("extra, message", [
    (["--push-force", "30,0,0"], "--push-force and --push-at go together"),
    (["--push-force", "30,0", "--push-at", "1+0.2"], r"--push-force must be FX,FY,FZ \(N\)"),
    (["--push-force", "30,0,0", "--push-at", "1.0"], "--push-at must be T[+]D"),
    (["--push-force", "30,0,0", "--push-at", "1+0"], "--push-at must be T[+]D"),
    (["--perturb", "wrench@1+0.2:1,2,3,4,5,6"],
     r"perturbations\[0\] \(Wrench\) has 6 values but a position run takes a force"),
    (["--perturb", "push@1:1,1"],
     r"perturbations\[0\] \(Push\) on an arm is an end-effector jump of a position \(3,\)"),
    (["--perturb", "target@1+0:1,1,1,0"], r"\(MovingTarget\) on an arm is a target displacement"),
    (["--perturb", "target@1+0:80,0,0"],
     r"the moved target .* \[ 97\. -31\. -13\.\] is 102\.660 from the shoulder"),
    (["--reference", "ideal"], "argument --reference: invalid choice"),
    (["--perturb", "wrench@1+0.2:1,2"], "--perturb wrench vector must be FX,FY,FZ"),
    (["--figure", "f.png"], "--figure is for point rollouts"),
    (["--integrator", "adaptive"], "--integrator adaptive is for point rollouts"),
    (["--start", "1,2,3,4,5,6,7"], "every --start must have the same number"),
])
def test_bad_robot_options_exit_2(rtb, thesis_model_file, tmp_path, capsys, extra, message):
    import re
    err = _fails(["simulate", str(thesis_model_file), "--robot", "arm3", "--start", "-13,-8,20",
                  "-o", str(tmp_path / "x"), *extra], capsys)
    assert re.search(message, err), err


def test_model_and_start_dimensions_must_fit_the_arm(rtb, thesis_model_file, pose_model_file,
                                                     tmp_path, capsys):
    err = _fails(["simulate", str(pose_model_file), "--robot", "arm3", "--start", "1,20,3",
                  "-o", str(tmp_path / "a")], capsys)
    assert "--robot arm3 drives a 3-D position DS (thesis units, cm); MODEL (PoseDS) is 7-D" \
           in err and "Use --robot panda" in err
    err = _fails(["simulate", str(thesis_model_file), "--robot", "arm3", "--start",
                  "1,20,3,1,0,0,0", "-o", str(tmp_path / "b")], capsys)
    assert "--robot arm3 with a 3-D model takes starts X,Y,Z in the thesis units (cm); got 7" \
           in err
    err = _fails(["simulate", str(pose_model_file), "--robot", "panda", "--start",
                  "0.4,0,0.4,2,0,0,0", "-o", str(tmp_path / "c")], capsys)
    assert "--start 1's quaternion (qw, qx, qy, qz) must have unit norm; got norm 2" in err
    err = _fails(["simulate", str(pose_model_file), "--robot", "panda", "--start",
                  "1.5,0,0.5", "-o", str(tmp_path / "d")], capsys)
    assert "--start 1 [1.5 0. 0.5] is 1.509 m from the shoulder; the Panda reaches about" in err


# -- the 7-joint arm ---------------------------------------------------------------------------
def test_panda_pose_ds_recovers_from_push(rtb, pose_model_file, tmp_path, capsys):
    demos = load_builtin("pose6d")
    start = np.concatenate([demos.positions[0][0], demos.quaternions[0][0]])
    out = tmp_path / "panda"
    assert main(["simulate", str(pose_model_file), "--robot", "panda",
                 "--start", ",".join(repr(float(v)) for v in start),
                 "--push-force", "30,0,0", "--push-at", "1.0+0.2", "--dt", "0.002",
                 "--reference", "desired", "-o", str(out)]) == 0
    captured = capsys.readouterr()
    line = captured.out.splitlines()[0]
    assert captured.err.count("stableds: warning: --push-force/--push-at are deprecated; use "
                              "--perturb wrench@1.0+0.2:30,0,0") == 1
    assert line.startswith("run 1: converged after ") and "tol 0.005 m" in line
    assert "wrench (30, 0, 0) from 1 s for 0.2 s" in line and "not applied" not in line
    assert (out / "orientation_error.png").exists()
    _check_png(out / "orientation_error.png")
    header, rows = _read_csv(out / "runs.csv")
    assert header[2:9] == [f"q{j}" for j in range(1, 8)]
    assert header[-6:] == ["qw", "qx", "qy", "qz", "orientation_error", "status"]
    t = _column(header, rows, "t")[:, 0]
    np.testing.assert_allclose(np.diff(t), 2e-3, atol=1e-9)
    assert t[-1] > 1.5  # the run went through the push window
    err = _column(header, rows, "orientation_error")[:, 0]
    assert err[0] > 1.0 and err[-1] < 0.02
    assert _column(header, rows, "distance")[-1, 0] < 0.005
    # desired loop: the push drove the arm off its desired path, and it came back
    gap = np.linalg.norm(_column(header, rows, "x", "y", "z")
                         - _column(header, rows, "x_desired", "y_desired", "z_desired"), axis=1)
    assert gap[(t >= 1.0) & (t < 1.5)].max() > 0.02
    assert gap[(t > 0.5) & (t < 1.0)].max() < 5e-3 and gap[-1] < 5e-3


def test_panda_position_start_takes_target_or_reachable_orientation(rtb, pose_model_file):
    from stableds.io import load
    model = load(pose_model_file)
    job = prepare_robot_job(model, [[0.3, 0.2, 0.5], [0.07, -0.08, 0.19]], robot="panda")
    np.testing.assert_allclose(job.starts[0], np.r_[0.3, 0.2, 0.5, model.attractor_[3:]])
    assert job.start_notes[0] == "target orientation"
    assert "IK from the ready pose" in job.start_notes[1]
    q = job.arm.inverse_kinematics(job.starts[1])
    np.testing.assert_allclose(job.arm.position(q), [0.07, -0.08, 0.19], atol=1e-6)
    # options not on the command line: the seed's 1 kHz and semi-implicit Euler
    assert job.settings["dt"] == 1e-3 and job.settings["integrator"] == "semi-implicit"
    assert job.settings["t_max"] == pytest.approx(20.0) and job.settings["perturbations"] == ()
    assert job.settings["reference"] == "measured"  # the thesis' double loop by default
    job = prepare_robot_job(model, [[0.3, 0.2, 0.5]], robot="panda", dt=0.01, integrator="rk4")
    assert job.settings["dt"] == 0.01 and job.settings["integrator"] == "rk4"


# -- pieces without a robot --------------------------------------------------------------------
def test_parse_push_is_a_deprecated_wrench():
    from stableds.app.cli import parse_perturbation, parse_push

    with pytest.warns(FutureWarning, match=r"use --perturb wrench@1.5\+0.25:30,0,-5"):
        push = parse_push("30,0,-5", "1.5+0.25")
    assert isinstance(push, Wrench) and (push.start, push.duration) == (1.5, 0.25)
    np.testing.assert_array_equal(push.force, [30.0, 0.0, -5.0])
    same = parse_perturbation("wrench@1.5+0.25:30,0,-5")
    assert (same.start, same.duration) == (push.start, push.duration)
    np.testing.assert_array_equal(same.force, push.force)
    assert parse_push(None, None) is None
    with pytest.warns(FutureWarning):
        assert parse_push("1,2,3,0,0,0.5", "0+1").force.shape == (6,)
    with pytest.raises(ValueError, match=r"--push-force must be FX,FY,FZ \(N\) or .*got '1,2'"):
        parse_push("1,2", "0+1")
    with pytest.raises(ValueError, match="--push-force must be comma-separated numbers"):
        parse_push("a,b,c", "0+1")
    with pytest.raises(ValueError, match=r"--push-at must be T\+D.*got '-1\+1'"):
        parse_push("1,2,3", "-1+1")


def _synthetic_run(pose: bool, n: int = 3, push: bool = True) -> ArmRun:
    """A hand-made run: exponential approach to a target, for the figure and CSV code."""
    t = np.linspace(0.0, 2.0, 201)
    target = np.array([1.0, -2.0, 0.5])
    start = np.array([4.0, 1.0, 3.0])
    ee = target + np.exp(-2.0 * t)[:, None] * (start - target)
    q = np.outer(np.exp(-t), np.linspace(0.5, 1.5, n))
    extra = {}
    if pose:
        extra = {"quat_measured": np.tile([1.0, 0.0, 0.0, 0.0], (len(t), 1)),
                 "quat_desired": np.tile([1.0, 0.0, 0.0, 0.0], (len(t), 1)),
                 "target_quaternion": np.array([1.0, 0.0, 0.0, 0.0]),
                 "orientation_error": 1.2 * np.exp(-1.5 * t), "angle_tol": 0.02}
    return ArmRun(arm="test", status=RolloutStatus.MAX_STEPS, times=t, q=q, qd=-q, q_desired=q,
                  qd_desired=-q, tau=np.zeros_like(q), ee_measured=ee, ee_desired=ee + 0.01,
                  target=target, distance=np.linalg.norm(ee - target, axis=1),
                  joint_limits=np.array([[-3.0] * n, [3.0] * n]), tol=0.1, dt=0.01,
                  perturbations=(Wrench(start=0.5, duration=0.2, force=[1.0, 0.0, 0.0]),)
                  if push else (), **extra)


def test_csv_layout_and_values():
    runs = [_synthetic_run(False), _synthetic_run(False, push=False)]
    text = arm_runs_csv(runs)
    lines = text.splitlines()
    assert lines[0].split(",")[:3] == ["run", "t", "q1"] and lines[0].endswith("distance,status")
    assert len(lines) == 1 + 2 * 201
    first = [float(v) for v in lines[1].split(",")[:-1]]
    np.testing.assert_allclose(first[8:11], [4.0, 1.0, 3.0])
    assert lines[-1].startswith("2,2,") and lines[-1].endswith(",max_steps")
    pose = arm_runs_csv([_synthetic_run(True, n=7)]).splitlines()
    assert pose[0].split(",")[-6:] == ["qw", "qx", "qy", "qz", "orientation_error", "status"]
    assert len(pose[0].split(",")) == 2 + 14 + 6 + 1 + 5 + 1
    with pytest.raises(ValueError, match=r"runs\[1\] does not match runs\[0\]"):
        arm_runs_csv([_synthetic_run(False), _synthetic_run(True)])


@pytest.mark.parametrize("make", [plot_arm_paths_3d, plot_joint_angles, plot_distance,
                                  plot_tracking, plot_orientation_error])
def test_figures_have_titles_labels_and_legends(make):
    runs = [_synthetic_run(True, n=7), _synthetic_run(True, n=7, push=False)]
    fig = make(runs)
    axes = [ax for ax in fig.axes if ax.axison or ax.name == "3d"]
    assert axes and all(ax.get_xlabel() for ax in axes if ax.get_subplotspec().is_last_row())
    assert fig._suptitle is not None or axes[0].get_title()
    texts = [t.get_text() for ax in fig.axes if ax.get_legend() for t in ax.get_legend().texts]
    assert "run 1 (max_steps)" in texts and "run 2 (max_steps)" in texts
    if make in (plot_distance, plot_orientation_error):
        assert axes[0].get_yscale() == "log"
        assert any(t.startswith("tolerance ") for t in texts) and "push" in texts


def test_figure_input_errors():
    with pytest.raises(ValueError, match="runs must be a non-empty sequence"):
        plot_distance([])
    with pytest.raises(TypeError, match=r"runs\[1\] must be a stableds.sim.ArmRun; got int"):
        plot_distance([_synthetic_run(False), 3])
    with pytest.raises(ValueError, match="run 1 has no orientation error"):
        plot_orientation_error(_synthetic_run(False))


def test_start_rows_must_exist(rtb, thesis_model_file):
    from stableds.io import load
    opts = {"robot": "arm3", "dt": 0.01, "max_steps": 10, "integrator": "rk4"}
    with pytest.raises(DataError, match="the model's target"):
        class _Far:
            attractor_ = np.array([200.0, 0.0, 0.0])
        prepare_robot_job(_Far(), [[10.0, 20.0, 0.0]], **opts)
    job = prepare_robot_job(load(thesis_model_file), [[10.0, 20.0, 0.0]], **opts)
    assert job.unit == "cm" and not job.pose


def test_missing_robot_extra_is_one_line(monkeypatch, tmp_path, capsys):
    """Without roboticstoolbox the command ends with the install hint, not a traceback."""
    import stableds
    from stableds.sim import _backend

    def missing():
        raise ImportError(f"stableds.sim needs roboticstoolbox-python. Install the robot extra: "
                          f"{_backend.INSTALL_HINT}")

    monkeypatch.setattr(_backend, "rtb", missing)
    model = stableds.GMRDS(n_components=1).fit(load_builtin("thesis3d"))
    path = tmp_path / "m.json"
    stableds.save(model, path)
    err = _fails(["simulate", str(path), "--robot", "arm3", "--start", "10,20,0",
                  "-o", str(tmp_path / "out")], capsys)
    assert 'Install the robot extra: pip install "stableds[robot]"' in err
    assert not (tmp_path / "out").exists()
