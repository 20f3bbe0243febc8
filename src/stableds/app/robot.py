"""The work behind ``stableds simulate MODEL --robot arm3|panda --start ... -o DIR``.

:func:`run_robot_cli` checks everything first (model and start dimensions, that the IK reaches
the model's target and every start, the push options, the output folder), then simulates one
run per start, writes ``runs.csv`` and the figures into the folder and reports one line per
run. It never prints: progress and results go through the ``progress`` and ``report``
callables given by the command line. It takes plain keyword arguments; the command line
parses its flags (``--perturb``, the deprecated ``--push-force/--push-at``) into them.

Arms, models and starts
-----------------------
``--robot arm3``
    The thesis' 3-joint arm (:class:`~stableds.sim.ThesisArm`). The model is a 3-D position
    DS in the thesis' units (centimetres, shoulder at the origin, e.g. a model fitted on
    ``builtin:thesis3d``); starts are ``X,Y,Z`` in the same units.
``--robot panda`` (``--robot panda-mujoco``: the same arm in the MuJoCo physics engine, with a
table, the ``mujoco`` extra)
    The 7-joint Franka Panda (:class:`~stableds.sim.PandaArm`), metres. The model is a pose DS
    (:class:`~stableds.PoseDS`, 7-D state, e.g. fitted on ``builtin:pose6d``) or a 3-D
    position DS in metres. Starts of a pose DS are ``x,y,z,qw,qx,qy,qz`` (a quaternion within
    1 % of unit norm is normalized) or just ``x,y,z``: the start pose then has the model's
    **target orientation**, or — if the IK cannot reach that pose — the orientation the arm
    takes at that position when its IK starts from the ready pose (always reachable).

Settings taken from the command line
------------------------------------
* ``--dt``: control and integration step; the thesis' 1 kHz (0.001 s) unless ``--dt`` is
  given explicitly (the option's 0.01 s default is meant for point rollouts).
* ``--max-steps``: the time limit is ``max_steps × dt``.
* ``--integrator``: ``euler`` (semi-implicit Euler, the default for arms) or ``rk4``;
  ``adaptive`` is refused.
* ``--reference measured|desired``: the DS reads the **measured** end effector at every step
  (the default: the outer loop of the thesis' Figure 2, which re-plans after a disturbance)
  or runs on its own integrated desired state (the arm is pulled back to the planned path).
* ``--perturb``: the point rollouts' perturbations with the same syntax and meaning, acting
  on the end effector (:func:`~stableds.sim.simulate_arm`): ``push@T:dx,dy,dz`` (a jump;
  ``dx,dy,dz,rx,ry,rz`` with a rotation vector for a pose DS), ``force@T+D:vx,vy,vz`` (an
  extra desired velocity), ``hold@T+D`` (the desired motion stops), ``target@T+D:dx,dy,dz``
  (the target moves); and for arms only ``wrench@T+D:FX,FY,FZ[,MX,MY,MZ]`` (N, N·m; the
  moment only for pose runs), an external push on the end effector from T for D seconds
  (:class:`~stableds.rollout.Wrench`). ``--push-force F --push-at T+D`` is a deprecated
  spelling of ``--perturb wrench@T+D:F``. The run statuses are the rollouts' values
  (``converged``, ``max_steps``, ``diverged``).
* ``--joint-limits enforce|ignore``: hold the desired motion inside the joint limits (the
  default; the other joints take over the task) or only report them.
* ``--force``: write into an existing, non-empty folder (its files are overwritten).

Files written into DIR
----------------------
``runs.csv``
    Long form, one row per control step of each run: ``run, t, q1..qn`` (measured joint
    angles, rad), ``q1_desired..qn_desired``, ``x, y, z`` (measured end effector, workspace
    units), ``x_desired, y_desired, z_desired``, ``distance`` (to the target), for pose runs
    ``qw, qx, qy, qz, orientation_error`` (rad), and ``status`` of the run.
``paths_3d.png, joint_angles.png, distance.png, tracking.png``
    See :mod:`stableds.plotting.arm`; ``orientation_error.png`` as well for pose runs.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .._validation import as_float_array, check_positive_int
from ..exceptions import DataError, StableDSError
from ..rollout import Force, Hold, MovingTarget, Push, Wrench
from ..sim import _backend
from ..sim.arms import Arm
from ..sim.mujoco_arm import make_arm
from ..sim.simulate import ArmRun, check_arm_perturbations, simulate_arm

__all__ = ["run_robot_cli", "RobotExtraMissing", "RobotJob", "prepare_robot_job",
           "arm_runs_csv", "write_arm_runs", "run_summary", "ROBOT_DT", "FIGURE_FILES"]

#: Control period of the arms unless --dt is given (the 1 kHz of the thesis "Robust Guidance of
#: Robotic Manipulators based on Stable-Estimator for Dynamical Systems").
ROBOT_DT = 1e-3
#: Figures written for every run set; the orientation figure only for pose runs.
FIGURE_FILES = ("paths_3d.png", "joint_angles.png", "distance.png", "tracking.png")
ORIENTATION_FIGURE = "orientation_error.png"
_INTEGRATORS = {"euler": "semi-implicit", "rk4": "rk4"}
_UNIT_NAMES = {0.01: "cm", 1.0: "m", 0.001: "mm"}
#: Quaternions of --start within this relative distance of unit norm are normalized.
_QUATERNION_SLACK = 1e-2


class RobotExtraMissing(StableDSError, ImportError):
    """roboticstoolbox-python is not installed; the message says how to install it.

    An :class:`ImportError` (so ``except ImportError`` still catches it) that is also a
    :class:`~stableds.exceptions.StableDSError`, so the command line ends with one line.
    """


@dataclass(frozen=True)
class RobotJob:
    """A checked simulation request: the arm, the start states and the run settings.

    Attributes
    ----------
    arm : Arm
    starts : ndarray (k, 3) or (k, 7)
        Start position or pose of each run (the arm's workspace units).
    start_notes : tuple of str
        How each start was completed (empty, or the orientation chosen for a position start).
    settings : dict
        Keyword arguments of :func:`~stableds.sim.simulate_arm` (dt, t_max, integrator,
        joint_limits, perturbations).
    unit : str
        Name of the workspace unit, for labels and messages.
    """

    arm: Arm
    starts: np.ndarray
    start_notes: tuple[str, ...]
    settings: dict
    unit: str

    @property
    def pose(self) -> bool:
        return self.starts.shape[1] == 7


def run_robot_cli(model: Any, starts: Any, out: str | Path, *, robot: str = "arm3",
                  dt: float | None = None, max_steps: int = 20000,
                  integrator: str | None = None, joint_limits: str = "enforce",
                  reference: str = "measured",
                  perturbations: Sequence[Any] = (), overwrite: bool = False,
                  progress: Callable[[str], None], report: Callable[[str], None]
                  ) -> tuple[Path, ...]:
    """Check, simulate every start, write ``runs.csv`` and the figures into ``out``.

    Parameters
    ----------
    model : fitted DS
        Position DS (arm3, or panda in metres) or pose DS (panda).
    starts : array-like (k, 3) or (k, 7)
        One row per ``--start``.
    out : path
        Output folder (created if missing).
    robot, dt, max_steps, integrator, joint_limits, reference, perturbations
        See :func:`prepare_robot_job`.
    overwrite : bool
        Write into a non-empty folder (``--force``), overwriting its files.
    progress, report : callable str -> None
        Where progress lines and result lines (one per run, then the files) go.

    Returns
    -------
    tuple of Path
        The files written.

    Raises
    ------
    FileExistsError
        ``out`` is a non-empty folder and ``overwrite`` is False, or ``out`` is a file.
    DataError
        Model or start of the wrong dimension, or a target / start outside the arm's
        reachable workspace (the message names the point and the reach).
    ValueError
        Bad options (integrator, time step).
    TypeError
        An object that is not a perturbation.
    RobotExtraMissing
        roboticstoolbox-python is missing (``pip install "stableds[robot]"``), or mujoco for
        ``panda-mujoco`` (``pip install "stableds[mujoco]"``); an ImportError.
    """
    force = bool(overwrite)
    from ..io import check_output_folder

    folder = check_output_folder(out, force)
    try:
        _backend.rtb()
        if robot == "panda-mujoco":
            _backend.mujoco()
    except ImportError as exc:
        raise RobotExtraMissing(str(exc)) from None
    job = prepare_robot_job(model, starts, robot=robot, dt=dt, max_steps=max_steps,
                            integrator=integrator, joint_limits=joint_limits,
                            reference=reference, perturbations=perturbations)
    runs = []
    for i, (start, note) in enumerate(zip(job.starts, job.start_notes, strict=True)):
        progress(f"{job.arm.name}: run {i + 1}/{len(job.starts)} from "
                 f"{_fmt(start)}{' (' + note + ')' if note else ''} ...")
        run = simulate_arm(model, job.arm, start, **job.settings)
        runs.append(run)
        report(run_summary(run, i, unit=job.unit))
    progress(f"writing runs.csv and figures to {folder}/ ...")
    files = write_arm_runs(runs, folder, unit=job.unit, overwrite=force)
    report(f"wrote {folder}/: {', '.join(f.name for f in files)}")
    return files


# -- checking the request ------------------------------------------------------------------------
def prepare_robot_job(model: Any, starts: Any, *, robot: str = "arm3",
                      dt: float | None = None, max_steps: int = 20000,
                      integrator: str | None = None, joint_limits: str = "enforce",
                      reference: str = "measured",
                      perturbations: Sequence[Any] = ()) -> RobotJob:
    """Check the model, the starts and the options against the arm before anything runs.

    Every start and the model's target are put through the arm's inverse kinematics, so an
    unreachable point fails here with a :class:`DataError` naming it and the arm's reach.

    Parameters
    ----------
    model : fitted DS
    starts : array-like (k, 3) or (k, 7)
    robot : {"arm3", "panda", "panda-mujoco"}
    dt : float, optional
        Control period; default :data:`ROBOT_DT` (1 kHz).
    max_steps : int
        The time limit is ``max_steps * dt``.
    integrator : {"euler", "rk4"}, optional
        Plant integrator (default semi-implicit Euler).
    joint_limits : {"enforce", "ignore"}
    reference : {"measured", "desired"}
        Where the DS reads the end effector (``--reference``): the measured state (the
        thesis' Figure 2 loop, default) or its own integrated desired state.
    perturbations : sequence of Push, Force, Hold, MovingTarget, Wrench

    Raises
    ------
    DataError, ValueError, TypeError
        See :func:`run_robot_cli`.
    """
    arm = make_arm(robot or "arm3")
    target = _model_target(model, arm)
    rows = _start_rows(starts, arm, target.shape[0])
    arm.inverse_kinematics(target, name="the model's target")
    completed, notes = [], []
    for i, row in enumerate(rows):
        start, note = _complete_start(arm, row, target, f"--start {i + 1}")
        completed.append(start)
        notes.append(note)
    dt = _time_step(dt)
    max_steps = check_positive_int(max_steps, "--max-steps")
    n_task = 6 if target.shape[0] == 7 else 3
    if reference not in ("measured", "desired"):
        raise ValueError(f"--reference must be measured or desired; got {reference!r}.")
    settings = {"dt": dt, "t_max": max_steps * dt, "integrator": _integrator(integrator),
                "joint_limits": joint_limits, "reference": reference,
                "perturbations": check_arm_perturbations(perturbations, n_task=n_task, arm=arm,
                                                         target=target)}
    return RobotJob(arm=arm, starts=np.array(completed), start_notes=tuple(notes),
                    settings=settings, unit=_UNIT_NAMES.get(arm.length_unit, "units"))


def _model_target(model: Any, arm: Arm) -> np.ndarray:
    if not hasattr(model, "attractor_"):
        raise ValueError(
            f"MODEL ({type(model).__name__}) has no attractor_; simulate a fitted model file.")
    target = as_float_array(model.attractor_, "the model's target", ndim=1)
    d = target.shape[0]
    if arm.name == "arm3" and d != 3:
        hint = " Use --robot panda for a pose DS." if d == 7 else ""
        raise DataError(
            f"--robot arm3 drives a 3-D position DS (thesis units, cm); MODEL "
            f"({type(model).__name__}) is {d}-D. Fit a model on 3-D data such as "
            f"builtin:thesis3d.{hint}")
    if arm.supports_orientation and d not in (3, 7):
        raise DataError(
            f"--robot {arm.name} drives a pose DS (7-D: x, y, z, qw, qx, qy, qz, e.g. fitted on "
            f"builtin:pose6d) or a 3-D position DS in metres; MODEL ({type(model).__name__}) "
            f"is {d}-D.")
    return target


def _start_rows(starts: Any, arm: Arm, d_model: int) -> np.ndarray:
    rows = as_float_array(starts, "--start", ndim=(1, 2))
    rows = rows[None, :] if rows.ndim == 1 else rows
    if rows.shape[0] == 0:
        raise ValueError("--start is required: give a start point like --start 10,-5,20.")
    allowed = (3, 7) if d_model == 7 else (3,)
    if rows.shape[1] not in allowed:
        if d_model == 7:
            expected = "x,y,z or x,y,z,qw,qx,qy,qz (metres, unit quaternion)"
        elif arm.name == "arm3":
            expected = "X,Y,Z in the thesis units (cm)"
        else:
            expected = "x,y,z in metres (the model is a position DS)"
        raise DataError(
            f"--robot {arm.name} with a {d_model}-D model takes starts {expected}; got "
            f"{rows.shape[1]} values per --start.")
    return rows


def _complete_start(arm: Arm, row: np.ndarray, target: np.ndarray, name: str
                    ) -> tuple[np.ndarray, str]:
    """The start state the run uses, after checking that the IK reaches it."""
    if row.shape[0] == 7:
        start = np.concatenate([row[:3], _unit_quaternion(row[3:], name)])
        arm.inverse_kinematics(start, name=name)
        return start, ""
    if target.shape[0] == 3:
        arm.inverse_kinematics(row, name=name)
        return row.copy(), ""
    pose = np.concatenate([row, target[3:]])
    try:
        arm.inverse_kinematics(pose, name=name)
        return pose, "target orientation"
    except DataError:
        q = arm.inverse_kinematics(row, name=name)  # position only: fails if out of reach
    natural = arm.pose(q)[3:]
    return (np.concatenate([row, natural]),
            "orientation of the IK from the ready pose: the target orientation is out of the "
            "IK's reach there")


def _unit_quaternion(quat: np.ndarray, name: str) -> np.ndarray:
    norm = float(np.linalg.norm(quat))
    if not abs(norm - 1.0) <= _QUATERNION_SLACK:
        raise DataError(
            f"{name}'s quaternion (qw, qx, qy, qz) must have unit norm; got norm {norm:.4g}. "
            "Give a unit quaternion such as 1,0,0,0.")
    return quat / norm


def _time_step(dt: float | None) -> float:
    if dt is None:
        return ROBOT_DT
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"--dt must be a positive number of seconds; got {dt!r}.")
    return float(dt)


def _integrator(name: str | None) -> str:
    if name is None:
        return "semi-implicit"
    if name not in _INTEGRATORS:
        raise ValueError(
            f"--integrator {name} is for point rollouts; with --robot use euler "
            "(semi-implicit Euler, the default) or rk4.")
    return _INTEGRATORS[name]


# -- results -------------------------------------------------------------------------------------
def run_summary(run: ArmRun, index: int, *, unit: str = "") -> str:
    """One line on a run: status, duration, final distance (and orientation error), the peak
    jerk of the end effector, the perturbations and any torque saturation."""
    u = f" {unit}" if unit else ""
    parts = [f"run {index + 1}: {run.status.value} after {run.duration:.3f} s, final distance "
             f"{run.final_distance:.4g}{u} (tol {run.tol:g}{u})"]
    if run.orientation_error is not None:
        parts.append(f"orientation error {run.orientation_error[-1]:.4g} rad "
                     f"(tol {run.angle_tol:g})")
    parts.append(f"peak jerk {run.peak_jerk:.4g} m/s^3")
    for p in run.perturbations:
        parts.append(_describe(p, run.duration))
    violation = run.max_limit_violation
    if violation > 1e-9:
        how = "tracking overshoot" if run.settings.get("joint_limits") == "enforce" \
            else "not enforced"
        parts.append(f"joint limits exceeded by up to {violation:.3f} rad ({how})")
    if run.saturated_steps:
        parts.append(f"torque saturated at {run.saturated_steps} of {len(run.times)} steps "
                     f"(motor limits, peak |tau| {run.peak_torque:.4g} N m)")
    return "; ".join(parts)


def _describe(p: Any, duration: float) -> str:
    """How ``run_summary`` names a perturbation, in the --perturb vocabulary."""
    if isinstance(p, Push):
        text, start = f"push {_fmt(p.offset)} at {p.time:g} s", p.time
    else:
        window = f"from {p.start:g} s for {p.duration:g} s"
        if isinstance(p, Wrench):
            text = f"wrench {_fmt(p.force)} {window}"
        elif isinstance(p, Force):
            text = f"force (extra velocity) {_fmt(p.velocity)} {window}"
        elif isinstance(p, MovingTarget):
            text = f"target moved by {_fmt(p.offset)} {window}"
        elif isinstance(p, Hold):
            text = f"hold {window}"
        else:  # pragma: no cover - check_arm_perturbations refuses other objects
            text = type(p).__name__
        start = p.start
    return text + ("" if duration >= start else " not applied (the run ended before it)")


def arm_runs_csv(runs: Sequence[ArmRun]) -> str:
    """Long-form CSV text of the runs (columns in the module docstring)."""
    if len(runs) == 0:
        raise ValueError("runs must hold at least one ArmRun.")
    n = runs[0].q.shape[1]
    pose = runs[0].orientation_error is not None
    header = (["run", "t"] + [f"q{j + 1}" for j in range(n)]
              + [f"q{j + 1}_desired" for j in range(n)] + ["x", "y", "z"]
              + ["x_desired", "y_desired", "z_desired", "distance"]
              + (["qw", "qx", "qy", "qz", "orientation_error"] if pose else []) + ["status"])
    from ..io import csv_text

    rows = []
    for i, run in enumerate(runs):
        if run.q.shape[1] != n or (run.orientation_error is not None) != pose:
            raise ValueError(f"runs[{i}] does not match runs[0] (joints or pose/position).")
        columns = [run.times[:, None], run.q, run.q_desired, run.ee_measured, run.ee_desired,
                   run.distance[:, None]]
        if pose:
            columns += [run.quat_measured, run.orientation_error[:, None]]
        rows += [[i + 1, *row, run.status.value] for row in np.hstack(columns).tolist()]
    return csv_text(header, rows, float_format=".10g")


def write_arm_runs(runs: Sequence[ArmRun], folder: str | Path, *, unit: str | None = None,
                   overwrite: bool = False, dpi: int = 120) -> tuple[Path, ...]:
    """Write ``runs.csv`` and the figures of :mod:`stableds.plotting.arm` into ``folder``.

    Every output is made in memory first and all are written as one (:func:`stableds.io.
    write_files`): a figure that fails to draw, a full disk or a killed run leaves none of the
    new files beside old ones, never a CSV without its figures.

    Returns
    -------
    tuple of Path
        The files written, ``runs.csv`` first.

    Raises
    ------
    FileExistsError
        A file to write exists and ``overwrite`` is False.
    WriteError
        A file could not be written (nothing new is left).
    """
    from ..io import check_writable, figure_bytes, write_files
    from ..plotting import (
        plot_arm_paths_3d,
        plot_distance,
        plot_joint_angles,
        plot_orientation_error,
        plot_tracking,
    )

    folder = Path(folder)
    pose = runs[0].orientation_error is not None
    figures = {
        "paths_3d.png": lambda: plot_arm_paths_3d(runs, unit=unit),
        "joint_angles.png": lambda: plot_joint_angles(runs),
        "distance.png": lambda: plot_distance(runs, unit=unit),
        "tracking.png": lambda: plot_tracking(runs, unit=unit),
    }
    if pose:
        figures[ORIENTATION_FIGURE] = lambda: plot_orientation_error(runs)
    for name in ["runs.csv", *figures]:  # refuse before drawing anything
        check_writable(folder / name, overwrite)
    outputs = [(folder / "runs.csv", arm_runs_csv(runs).encode("utf-8"))]
    outputs += [(folder / name, figure_bytes(make(), name, dpi=dpi))
                for name, make in figures.items()]
    return tuple(write_files(outputs, overwrite=overwrite))


def _fmt(values: np.ndarray) -> str:
    return "(" + ", ".join(f"{v:.4g}" for v in np.asarray(values, dtype=float)) + ")"
