"""The MuJoCo Panda driven by learned DSs (issue 17, item 3): arrival and speed.

1. Arrival: a pose DS fitted on ``builtin:pose6d`` and a position DS fitted on
   ``builtin:thesis3d`` mapped into the Panda's workspace (x ↦ (0.5, 0, 0.45) m + 0.004 · x,
   :func:`stableds.sim.to_panda_workspace`) each run from up to 10 starts on their
   demonstrations (:func:`~stableds.sim.reachable_starts`), every run on
   ``make_arm("panda-mujoco")`` through :func:`~stableds.sim.simulate_arm` (the loop the CLI's
   ``stableds simulate --robot panda-mujoco`` runs) with a 30 N push along +x on [1.0, 1.2) s
   and a 0.5 s hold from 1.6 s, measured loop, 1 kHz; target 1 mm (and 0.01 rad for the pose
   DS), time limit 20 s.
2. Speed: 10 simulated seconds at 1 kHz (10 001 control steps, stop tolerance off), pose DS
   and position DS; target ≤ 10 s wall on the 2-core machine. Wall and CPU (process) time
   are printed with the machine's load average (other work shares the cores).

Every run saturates the torque at the Panda's motor limits (87 N·m joints 1–4, 12 N·m
joints 5–7; ``--torque-limits ignore`` switches that off); the arrival lines report the peak
|τ| sent to the arm and how many control steps were saturated.

Run: OMP_NUM_THREADS=1 python benchmarks/bench_mujoco.py [--starts 10] [--repeats 1]
     [--skip-arrival] [--skip-speed] [--t-max 20] [--figures DIR]
     [--torque-limits enforce|ignore]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
import warnings
from pathlib import Path

import numpy as np

import stableds
from stableds.data import load_builtin
from stableds.demos import subsample
from stableds.rollout import Hold, RolloutStatus, Wrench
from stableds.sim import (
    MuJoCoPandaArm,
    make_arm,
    reachable_starts,
    simulate_arm,
    to_panda_workspace,
)

PERTURBATIONS = (Wrench(1.0, 0.2, [30.0, 0.0, 0.0]), Hold(1.6, 0.5))
NEVER = 1e-12


def _models():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pose_demos = load_builtin("pose6d")
        pose = stableds.PoseDS(
            position_learner=stableds.LPVDS(constraint="qlf", n_components=3),
            orientation_learner=stableds.LPVDS(constraint="qlf", n_components=3)
        ).fit(pose_demos)
        pos_demos = to_panda_workspace(load_builtin("thesis3d"))
        pos = stableds.LPVDS(constraint="qlf", n_components=4).fit(subsample(pos_demos, 4))
    return {"pose DS (builtin:pose6d)": (pose, pose_demos),
            "position DS (builtin:thesis3d, mapped)": (pos, pos_demos)}


def _figures(runs: list, folder: Path, stem: str) -> None:
    from stableds.plotting import plot_arm_paths_3d, plot_distance, plot_orientation_error
    folder.mkdir(parents=True, exist_ok=True)
    figures = {"paths_3d": plot_arm_paths_3d(runs, unit="m"),
               "distance": plot_distance(runs, unit="m")}
    if runs[0].orientation_error is not None:
        figures["orientation_error"] = plot_orientation_error(runs)
    for name, fig in figures.items():
        fig = getattr(fig, "figure", fig)
        fig.savefig(folder / f"{stem}_{name}.png", dpi=100)


def arrival(panda: MuJoCoPandaArm, models: dict, n_starts: int, t_max: float,
            figures: Path | None = None, torque_limits: str = "enforce") -> None:
    print(f"arrival: {n_starts} starts, 30 N push [1.0, 1.2) s, hold [1.6, 2.1) s, "
          f"tol 1 mm / 0.01 rad, t_max {t_max:g} s, torque limits {torque_limits}")
    for label, (model, demos) in models.items():
        starts = reachable_starts(panda, demos, n_starts)
        c0 = time.process_time()
        runs = [simulate_arm(model, panda, s, dt=1e-3, t_max=t_max, tol=1e-3, angle_tol=0.01,
                             perturbations=PERTURBATIONS, torque_limits=torque_limits)
                for s in starts]
        cpu = time.process_time() - c0
        ok = sum(r.status is RolloutStatus.CONVERGED for r in runs)
        dist = max(r.final_distance for r in runs)
        angle = max((r.orientation_error[-1] for r in runs if r.orientation_error is not None),
                    default=float("nan"))
        times = [r.duration for r in runs]
        tau = max(r.peak_torque for r in runs)
        tau_small = max(float(np.abs(r.tau[:, 4:]).max()) for r in runs)
        saturated = [r.saturated_steps for r in runs]
        if figures is not None:
            _figures(runs, figures, "pose" if runs[0].orientation_error is not None
                     else "position")
        print(f"  {label:<40} starts={len(starts):2d} converged={ok:2d}/{len(starts)}  "
              f"max final distance={1e3 * dist:.3f} mm  max final angle={angle:.4f} rad  "
              f"arrival {min(times):.2f}-{max(times):.2f} s (median "
              f"{statistics.median(times):.2f})  peak |tau|={tau:.1f} N m "
              f"(joints 5-7: {tau_small:.1f})  saturated steps per run: max "
              f"{max(saturated)}, total {sum(saturated)}  cpu {cpu:.1f} s")


def speed(panda: MuJoCoPandaArm, models: dict, repeats: int,
          torque_limits: str = "enforce") -> None:
    print(f"speed: 10 s at 1 kHz, load average before: {os.getloadavg()[0]:.1f} "
          f"({os.cpu_count()} cores)")
    for label, (model, demos) in models.items():
        start = reachable_starts(panda, demos, 1)[0]
        walls, cpus = [], []
        for _ in range(repeats):
            w0, c0 = time.perf_counter(), time.process_time()
            run = simulate_arm(model, panda, start, dt=1e-3, t_max=10.0, tol=NEVER,
                               angle_tol=NEVER, perturbations=PERTURBATIONS,
                               torque_limits=torque_limits)
            walls.append(time.perf_counter() - w0)
            cpus.append(time.process_time() - c0)
        med = statistics.median(walls)
        print(f"  {label:<40} steps={len(run.times)} wall median={med:.2f}s "
              f"cpu median={statistics.median(cpus):.2f}s  "
              f"{1e6 * statistics.median(cpus) / len(run.times):.0f} us/step CPU  "
              f"target <= 10 s wall: {'PASS' if med <= 10.0 else 'FAIL'}  "
              f"(load average now {os.getloadavg()[0]:.1f})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--starts", type=int, default=10)
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--skip-arrival", action="store_true")
    parser.add_argument("--skip-speed", action="store_true")
    parser.add_argument("--t-max", type=float, default=20.0, help="arrival time limit (s)")
    parser.add_argument("--figures", type=Path, default=None,
                        help="write the arrival runs' figures (paths, distance, angle) here")
    parser.add_argument("--torque-limits", choices=["enforce", "ignore"], default="enforce",
                        help="saturate the torque at the Panda's 87/12 N m (default) or not")
    args = parser.parse_args()
    panda = make_arm("panda-mujoco")
    models = _models()
    if not args.skip_speed:
        speed(panda, models, args.repeats, args.torque_limits)
    if not args.skip_arrival:
        arrival(panda, models, args.starts, args.t_max, args.figures, args.torque_limits)


if __name__ == "__main__":
    main()
