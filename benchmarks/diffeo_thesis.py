"""The thesis' 3-D set with the diffeomorphic learner (issue 15): shape fidelity and arrival.

Run: OMP_NUM_THREADS=1 python benchmarks/diffeo_thesis.py [--methods diffeo,seds] [--arm]

Fits each method on ``builtin:thesis3d`` (every 2nd sample, defaults), rolls out from the 9
demo starts and reports the Fréchet distance of each reproduction to its demonstration, per
shape group (linear, circular, sinusoidal: demos 1-3, 4-6, 7-9), and the point-rollout arrival
time to 0.5 cm from those starts and from (30,10,20), (-20,25,-10), (5,-40,30) (issue 14's
thesis arm criterion: every one within 20 s). ``--arm`` also drives the thesis arm
(:class:`stableds.sim.ThesisArm`, :func:`stableds.sim.simulate_arm`, the measured-state loop
of ``stableds simulate … --robot arm3``, dt = 1 ms, stop within 0.5 cm, limit 30 s) from the
same 12 starts and reports each run's arrival time and status, and the CPU time of the runs.
"""

from __future__ import annotations

import argparse
import ast
import time

import numpy as np
from time_to_target import THESIS_EXTRA, rollout_arrival

from stableds import rollout
from stableds.data import load_builtin
from stableds.demos import subsample
from stableds.methods import method_model
from stableds.metrics import frechet_distance

GROUPS = {"linear": (0, 1, 2), "circular": (3, 4, 5), "sinusoidal": (6, 7, 8)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--methods", default="diffeo,seds")
    p.add_argument("--arm", action="store_true", help="also drive the thesis arm (arm3)")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="a setting of the diffeo model (Python literal), e.g. bandwidth=0.35")
    args = p.parse_args()
    settings = {k: ast.literal_eval(v) for k, v in (item.split("=", 1) for item in args.set)}
    demos = subsample(load_builtin("thesis3d"), 2)
    starts = np.vstack([demos.starts, np.array(THESIS_EXTRA)])
    for m in args.methods.split(","):
        model = method_model(m)
        if m == "diffeo":
            model.set_params(**settings)
        t0 = time.process_time()
        model.fit(demos)
        fit_cpu = time.process_time() - t0
        rep = rollout(model, demos.starts, dt=demos.dt, max_steps=20_000, tol=0.05)
        fr = [frechet_distance(d, r) for d, r in zip(demos.positions, rep.positions,
                                                      strict=True)]
        groups = " ".join(f"{g}={np.mean([fr[i] for i in idx]):.2f}"
                          for g, idx in GROUPS.items())
        t = rollout_arrival(model, starts, tol=0.5, horizon=60.0, dt=demos.dt)
        print(f"thesis3d {m:8s} fit_cpu={fit_cpu:.1f}s frechet(cm) {groups} "
              f"mean={np.mean(fr):.2f} | arrival(s) {' '.join(f'{v:.2f}' for v in t)} "
              f"max={t.max():.2f} over20s={int(np.sum(t > 20.0))}", flush=True)
        if args.arm:
            arm_runs(m, model, starts)


def arm_runs(name: str, model, starts: np.ndarray) -> None:
    """The thesis arm from each start: arrival time (s) and status, one line."""
    from stableds.sim import ThesisArm, simulate_arm

    arm = ThesisArm()
    t0 = time.process_time()
    runs = [simulate_arm(model, arm, s, t_max=30.0, tol=0.5) for s in starts]
    cpu = time.process_time() - t0
    times = np.array([r.duration if r.status.value == "converged" else np.inf for r in runs])
    print(f"thesis3d {name:8s} arm3 arrival(s) {' '.join(f'{v:.2f}' for v in times)} "
          f"max={times.max():.2f} over20s={int(np.sum(times > 20.0))} "
          f"status={','.join(sorted({r.status.value for r in runs}))} cpu={cpu:.1f}s",
          flush=True)


if __name__ == "__main__":
    main()
