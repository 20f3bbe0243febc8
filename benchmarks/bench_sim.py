"""Speed of the closed-loop arm simulations (stableds.sim), 10 simulated seconds at 1 kHz.

Targets (issue "Robot arms driven by the learned DS"): the 3-joint thesis arm ≤ 5 s wall per
10-s run, the 7-joint Panda with a pose DS ≤ 20 s. The stop tolerance is set to zero so that
every run simulates the full 10 s (10 001 control steps). Wall and CPU (process) time are both
printed: on a shared machine wall time includes waiting for the CPU.

``--section perturb`` (issue 17): the thesis arm from the first demo start under each
perturbation kind of ``--perturb`` (push, force, hold, target, wrench), in the measured loop
(the default) and the desired loop: status, arrival time, peak jerk, and one figure per
perturbation (distance to the target over time, both loops) in benchmarks/sim/; then the
1 kg unmodelled payload with and without the disturbance observer (final distance at rest).

``--section mujoco``: 10 s at 1 kHz of the pose DS on the MuJoCo Panda (MuJoCoPandaArm, plant
stepped by mj_step, target <= 10 s wall) and on the DH Panda back to back, with a 30 N push
and a 0.5 s hold, stop tolerance off.

Run: python benchmarks/bench_sim.py [--repeats N] [--section timing|perturb|mujoco|all]
"""

from __future__ import annotations

import argparse
import statistics
import time
import warnings
from pathlib import Path

import numpy as np

from stableds.data import load_builtin
from stableds.data.pose import make_pose_dataset
from stableds.demos import subsample
from stableds.ds.lpvds import LPVDS
from stableds.ds.pose import PoseDS
from stableds.rollout import Force, Hold, MovingTarget, Push, Wrench
from stableds.sim import Gains, PandaArm, ThesisArm, simulate_arm

FIGURES = Path(__file__).resolve().parent / "sim"

T_SIM = 10.0
DT = 1e-3
NEVER = 1e-12  # stop tolerance that is never met: the run lasts t_max


def _time(fn, repeats: int) -> tuple[list[float], list[float], object]:
    walls, cpus, out = [], [], None
    for _ in range(repeats):
        w0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        walls.append(time.perf_counter() - w0)
        cpus.append(time.process_time() - c0)
    return walls, cpus, out


def _report(label: str, walls: list[float], cpus: list[float], run, target: float) -> None:
    steps = len(run.times)
    best, med = min(walls), statistics.median(walls)
    ok = "PASS" if med <= target else "FAIL"
    print(f"{label:<46} steps={steps:6d} wall best={best:6.2f}s median={med:6.2f}s "
          f"cpu median={statistics.median(cpus):6.2f}s  {1e6 * med / steps:6.0f} us/step  "
          f"target <= {target:g}s: {ok}  peak jerk {run.peak_jerk:.3g} m/s^3")


def perturbations_section() -> None:
    from stableds.io import save_figure
    from stableds.plotting import plot_distance

    demos = load_builtin("thesis3d")
    model = LPVDS(constraint="qlf", n_components=4).fit(subsample(demos, 4))
    arm = ThesisArm()
    start = demos.starts[0]
    calm = simulate_arm(model, arm, start, t_max=30.0, reference="desired")
    k = int(round(1.0 / calm.dt))
    toward = demos.attractor - calm.ee_measured[k]
    toward = toward / np.linalg.norm(toward)
    cases = {
        "none": [],
        "wrench": [Wrench(start=1.0, duration=0.2, force=60.0 * toward)],
        "push": [Push(time=1.0, offset=[4.0, -3.0, 2.0])],
        "force": [Force(start=1.0, duration=0.5, velocity=[0.0, 0.0, 10.0])],
        "hold": [Hold(start=1.0, duration=1.0)],
        "target": [MovingTarget(start=1.0, duration=1.0, offset=[5.0, 0.0, 3.0])],
    }
    FIGURES.mkdir(exist_ok=True)
    print(f"{'perturbation':<12} {'loop':<9} {'status':<10} {'arrival [s]':>11} "
          f"{'final [cm]':>10} {'peak jerk [m/s^3]':>18}")
    for name, perts in cases.items():
        runs = []
        for reference in ("measured", "desired"):
            run = simulate_arm(model, arm, start, t_max=30.0, reference=reference,
                               perturbations=perts)
            runs.append(run)
            print(f"{name:<12} {reference:<9} {run.status.value:<10} {run.duration:11.3f} "
                  f"{run.final_distance:10.3f} {run.peak_jerk:18.3g}")
        fig = plot_distance(runs, unit="cm", title=f"thesis arm, {name}: run 1 measured loop, "
                                                   "run 2 desired loop")
        save_figure(fig, FIGURES / f"arm3_{name}.png", overwrite=True, dpi=110)
    print(f"figures in {FIGURES}/")
    start4 = demos.starts[4]
    for reference in ("measured", "desired"):
        for label, gains in (("observer", Gains()), ("no observer", Gains(observer=0.0))):
            run = simulate_arm(model, arm, start4, t_max=20.0, tol=1e-12, payload=1.0,
                               reference=reference, gains=gains)
            print(f"arm3 1 kg payload, {reference:<8} loop, {label:<11}: final distance "
                  f"{10 * run.final_distance:8.4f} mm after 20 s")
    pose_demos = make_pose_dataset(n_demos=4, n_samples=60)
    model7 = PoseDS(position_learner=LPVDS(constraint="qlf", n_components=2),
                    orientation_learner=LPVDS(constraint="qlf", n_components=2)).fit(pose_demos)
    start7 = np.concatenate([pose_demos.positions[0][0], pose_demos.quaternions[0][0]])
    for label, gains in (("observer", Gains()), ("no observer", Gains(observer=0.0))):
        run = simulate_arm(model7, PandaArm(), start7, t_max=10.0, tol=1e-12, payload=1.0,
                           gains=gains)
        print(f"panda 1 kg payload, measured loop, {label:<11}: final distance "
              f"{1000 * run.final_distance:8.4f} mm, orientation "
              f"{np.degrees(run.orientation_error[-1]):.4f} deg after 10 s")


def mujoco_section(repeats: int) -> None:
    from stableds.sim.mujoco_arm import MuJoCoPandaArm

    pose_demos = make_pose_dataset(n_demos=4, n_samples=60)
    model7 = PoseDS(position_learner=LPVDS(constraint="qlf", n_components=2),
                    orientation_learner=LPVDS(constraint="qlf", n_components=2)).fit(pose_demos)
    start7 = np.concatenate([pose_demos.positions[0][0], pose_demos.quaternions[0][0]])
    perts = [Wrench(start=1.0, duration=0.2, force=[0.0, 30.0, 0.0]), Hold(2.0, 0.5)]
    for label, arm in (("MuJoCo Panda (mj_step), pose DS, push + hold", MuJoCoPandaArm()),
                       ("DH Panda (rtb), pose DS, push + hold", PandaArm())):
        arm.inverse_kinematics(start7)
        walls, cpus, run = _time(lambda arm=arm: simulate_arm(
            model7, arm, start7, dt=DT, t_max=T_SIM, tol=NEVER, perturbations=perts), repeats)
        _report(label, walls, cpus, run, 10.0)
        print(f"    final distance {1000 * run.final_distance:.3f} mm, orientation "
              f"{np.degrees(run.orientation_error[-1]):.4f} deg")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--section", choices=["timing", "perturb", "mujoco", "all"],
                        default="all")
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    if args.section in ("mujoco", "all"):
        mujoco_section(args.repeats)
    if args.section == "mujoco":
        return
    if args.section in ("perturb", "all"):
        perturbations_section()
    if args.section == "perturb":
        return

    demos = load_builtin("thesis3d")
    model3 = LPVDS(constraint="qlf", n_components=4).fit(subsample(demos, 4))
    arm3 = ThesisArm()
    arm3.inverse_kinematics(demos.starts[0])  # builds the robot (imports roboticstoolbox)
    start3 = demos.starts[4]
    for label, kw in [("arm3 LPVDS, semi-implicit Euler", {}),
                      ("arm3 LPVDS, RK4", {"integrator": "rk4"})]:
        walls, cpus, run = _time(lambda kw=kw: simulate_arm(
            model3, arm3, start3, dt=DT, t_max=T_SIM, tol=NEVER, **kw), args.repeats)
        _report(label, walls, cpus, run, 5.0)
        print(f"    final distance {run.final_distance:.3f} cm, max tracking error "
              f"{run.tracking_error.max():.3f} cm")

    pose_demos = make_pose_dataset(n_demos=4, n_samples=60)
    model7 = PoseDS(position_learner=LPVDS(constraint="qlf", n_components=2),
                    orientation_learner=LPVDS(constraint="qlf", n_components=2)).fit(pose_demos)
    panda = PandaArm()
    start7 = np.concatenate([pose_demos.positions[0][0], pose_demos.quaternions[0][0]])
    push = Wrench(start=1.0, duration=0.2, force=[0.0, 30.0, 0.0])
    for label, kw in [("panda PoseDS + push, semi-implicit Euler", {"perturbations": [push]}),
                      ("panda PoseDS, 1 kg unmodelled payload", {"payload": 1.0})]:
        walls, cpus, run = _time(lambda kw=kw: simulate_arm(
            model7, panda, start7, dt=DT, t_max=T_SIM, tol=NEVER, **kw), args.repeats)
        _report(label, walls, cpus, run, 20.0)
        print(f"    final distance {1000 * run.final_distance:.2f} mm, final orientation error "
              f"{np.degrees(run.orientation_error[-1]):.3f} deg")


if __name__ == "__main__":
    main()
