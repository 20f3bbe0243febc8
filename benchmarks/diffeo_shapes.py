"""DiffeoDS on a few LASA shapes (issue 15): velocity errors split into direction and speed.

Run: OMP_NUM_THREADS=1 python benchmarks/diffeo_shapes.py [--protocol repro|gen]
         [--shapes Sshape,Leaf_1] [--set speed_model='ratio'] [--set n_layers=8] [--grid]

For each shape (``stableds bench``'s split: every 2nd sample; ``repro`` trains and scores on all
demos, ``gen`` trains on demos 1-4 and scores on 5-7) it fits ``DiffeoDS`` (defaults, then the
``--set`` settings, Python literals) and prints on the scored demos, without rollouts:

* ``rmse``, ``edot``: :func:`stableds.metrics.velocity_rmse` / ``cosine_dissimilarity``;
* ``rmse_dir``: the RMSE with the demonstrated speed put on the model's direction (what a
  perfect speed factor would leave: the direction's share);
* ``rmse_speed``: the RMS of ‖f(x)‖ − ‖ẋ‖ (the speed's share);
* ``fit_cpu``: CPU seconds of the fit, and the matching's iterations;
* with ``--grid``: rollouts from ``stableds bench``'s grid starts (:func:`stableds.metrics.evaluate`
  on the scored demos, default rollout settings): ``grid3T`` the fraction of grid starts
  within the tolerance by 3 T, ``grid_max`` the largest grid time to target / T (what
  ``stableds bench`` reports as ``grid_converged_fraction`` / ``grid_time_to_target_ratio_max``).
"""

from __future__ import annotations

import argparse
import ast
import time

import numpy as np

from stableds import DiffeoDS
from stableds.app.bench import load_data, split_protocol
from stableds.metrics import cosine_dissimilarity, evaluate, velocity_rmse

SHAPES = "Sshape,Leaf_1,NShape,Snake,DoubleBendedLine,BendedLine"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--protocol", default="repro", choices=["repro", "gen"])
    p.add_argument("--shapes", default=SHAPES)
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE")
    p.add_argument("--grid", action="store_true", help="also roll out from the grid starts")
    args = p.parse_args()
    settings = {k: ast.literal_eval(v) for k, v in (item.split("=", 1) for item in args.set)}
    rows = []
    for shape in args.shapes.split(","):
        train, test = split_protocol(load_data(f"lasa:{shape}"), args.protocol)
        model = DiffeoDS(**settings)
        t0 = time.process_time()
        model.fit(train)
        fit_cpu = time.process_time() - t0
        pred, vel = model.predict(test.X), test.X_dot
        speed, pred_speed = np.linalg.norm(vel, axis=1), np.linalg.norm(pred, axis=1)
        on_direction = pred / np.maximum(pred_speed, 1e-300)[:, None] * speed[:, None]
        row = (velocity_rmse(vel, pred), cosine_dissimilarity(vel, pred),
               velocity_rmse(vel, on_direction),
               float(np.sqrt(np.mean((pred_speed - speed) ** 2))), fit_cpu)
        grid = ""
        if args.grid:
            m = evaluate(model, test)
            row += (m["grid_converged_fraction"], m["grid_time_to_target_ratio_max"] or np.inf)
            grid = f" grid3T={row[5]:.2f} grid_max={row[6]:.2f}T"
        rows.append(row)
        print(f"{shape:<18} rmse={row[0]:.2f} edot={row[1]:.4f} rmse_dir={row[2]:.2f} "
              f"rmse_speed={row[3]:.2f} fit_cpu={fit_cpu:.1f}s "
              f"iterations={model.fit_info_['n_iter']}{grid}", flush=True)
    a = np.array(rows)
    print(f"{args.protocol} {settings} mean rmse={a[:, 0].mean():.3f} edot={a[:, 1].mean():.4f} "
          f"rmse_dir={a[:, 2].mean():.2f} rmse_speed={a[:, 3].mean():.2f} "
          f"fit_cpu median={np.median(a[:, 4]):.1f}s"
          + (f" grid3T min={a[:, 5].min():.2f} grid_max={a[:, 6].max():.2f}T" if args.grid
             else ""))


if __name__ == "__main__":
    main()
