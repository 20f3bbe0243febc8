"""Time to target of the certified methods (issue 14): accuracy, guaranteed rate, arrival times.

For each LASA shape (all 7 demos, every 2nd sample, ``stableds.load_lasa``, as in
``PROTOCOL.md``) and each method (``stableds.methods.method_model``, defaults unless ``--set``)
it prints

* ``rmse``, ``edot``: :func:`stableds.metrics.velocity_rmse` / ``cosine_dissimilarity`` on the
  training points;
* ``rate*T``: the certificate's guaranteed rate λ (V̇ ≤ −λV) times the longest demo duration T;
* ``bound``: the certificate's worst time bound (``StabilityCertificate.time_to_reach``) over
  every demo and grid start, divided by T;
* ``demo`` / ``grid``: the largest measured time to come within ``--tol`` (1 mm) of the target
  from every demo start / every grid start (:func:`stableds.metrics.grid_starts`, 15 × 15, the
  demos' box grown by 50%), divided by T, from point rollouts (:func:`stableds.rollout.rollout`,
  RK4, dt = the demos' period, horizon ``--horizon`` × T; a start that has not arrived by then
  counts as ``inf``), and ``grid_med`` their median.

The measured times come from :func:`stableds.metrics.arrival_times`, the function behind
``metrics.evaluate``'s time-to-target figures.

``--thesis`` instead fits ``builtin:thesis3d`` and reports the point-rollout arrival time
within 0.5 cm from the 9 thesis demo starts and (30,10,20), (-20,25,-10), (5,-40,30) (the
thesis arm criterion: every one within 20 s).

``--set METHOD:off_data=mixture`` measures a method without the off-data field
(:class:`stableds.ds.base.OffDataField`), the field before it was added.

Usage::

    python benchmarks/time_to_target.py --methods seds,lpvds-pqlf [--shapes Sshape,heee]
        [--set seds:n_components=bic] [--tol 1.0] [--horizon 10] [--thesis]
"""

from __future__ import annotations

import argparse
import ast
import time
import warnings

import numpy as np
from threadpoolctl import threadpool_limits

from stableds import rollout
from stableds.data import lasa_names, load_builtin, load_lasa
from stableds.demos import Demonstrations, subsample
from stableds.methods import method_model
from stableds.metrics import arrival_times, cosine_dissimilarity, grid_starts, velocity_rmse

CERTIFIED = ("seds", "seds-likelihood", "lpvds-qlf", "lpvds-pqlf", "lpvds-pqlf-joint",
             "lpvds-pcgmm-pqlf", "lpvds-damm-pqlf")
DIVERSE = ("Sshape", "heee", "Snake", "CShape", "Worm", "DoubleBendedLine", "Leaf_1",
           "BendedLine")
THESIS_EXTRA = ((30.0, 10.0, 20.0), (-20.0, 25.0, -10.0), (5.0, -40.0, 30.0))


def rollout_arrival(model, starts: np.ndarray, *, tol: float, horizon: float, dt: float
                    ) -> np.ndarray:
    """:func:`stableds.metrics.arrival_times` of point rollouts from ``starts`` (inf if never
    within ``tol`` during ``horizon``), shape (n_starts,)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # StepSizeWarning for slow models: the point here
        res = rollout(model, starts, dt=dt, max_steps=int(np.ceil(horizon / dt)), tol=tol)
    return arrival_times(res, tol)


def measure(model, demos: Demonstrations, *, tol: float, horizon: float, n_grid: int) -> dict:
    T = demos.longest_duration
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model.fit(demos)
    fit_s = time.perf_counter() - t0
    pred = model.predict(demos.X)
    cert = model.stability_certificate()
    grid = grid_starts(demos, n_per_dim=n_grid)
    t_demo = rollout_arrival(model, demos.starts, tol=tol, horizon=horizon * T, dt=demos.dt)
    t_grid = rollout_arrival(model, grid, tol=tol, horizon=horizon * T, dt=demos.dt)
    bound = cert.time_to_reach(np.vstack([demos.starts, grid]), tol)
    return {"rmse": velocity_rmse(demos.X_dot, pred),
            "edot": cosine_dissimilarity(demos.X_dot, pred),
            "rateT": cert.rate * T, "bound": float(bound.max()) / T,
            "demo": float(t_demo.max()) / T, "grid": float(t_grid.max()) / T,
            "grid_med": float(np.median(t_grid)) / T, "cert": cert.holds,
            "K": len(getattr(model, "A_", [])), "fit_s": fit_s, "warnings": len(caught)}


def parse_settings(items: list[str]) -> dict[str, dict]:
    out: dict[str, dict] = {}
    for item in items:
        method, _, kv = item.partition(":")
        key, _, value = kv.partition("=")
        try:
            val = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            val = value
        out.setdefault(method, {})[key] = val
    return out


def lasa(methods: list[str], shapes: list[str], settings: dict, args) -> None:
    rows: dict[str, list[dict]] = {m: [] for m in methods}
    for name in shapes:
        demos = load_lasa(name, subsample=2)
        for m in methods:
            r = measure(method_model(m, **settings.get(m, {})), demos, tol=args.tol,
                        horizon=args.horizon, n_grid=args.grid)
            rows[m].append(r)
            print(f"{name:18s} {m:17s} K={r['K']:2d} rmse={r['rmse']:6.3f} "
                  f"edot={r['edot']:.4f} rate*T={r['rateT']:7.3f} bound={r['bound']:8.2f} "
                  f"demo={r['demo']:5.2f} grid={r['grid']:5.2f} grid_med={r['grid_med']:5.2f} "
                  f"fit={r['fit_s']:5.2f}s cert={r['cert']} warn={r['warnings']}", flush=True)
    print(f"\nmeans over {len(shapes)} shapes (tol {args.tol}, grid {args.grid}x{args.grid}, "
          f"horizon {args.horizon} T)")
    print("| method | rmse | edot | rate·T (min) | demo max | grid max | grid median (max) |")
    print("|---|---|---|---|---|---|---|")
    for m in methods:
        a = {k: np.array([r[k] for r in rows[m]]) for k in rows[m][0]}
        print(f"| {m} | {a['rmse'].mean():.3f} | {a['edot'].mean():.5f} | {a['rateT'].min():.3f} "
              f"| {a['demo'].max():.2f} | {a['grid'].max():.2f} | {a['grid_med'].max():.2f} |")


def thesis(methods: list[str], settings: dict, args) -> None:
    demos = subsample(load_builtin("thesis3d"), 2)
    starts = np.vstack([demos.starts, np.array(THESIS_EXTRA)])
    for m in methods:
        model = method_model(m, **settings.get(m, {}))
        model.fit(demos)
        cert = model.stability_certificate()
        t = rollout_arrival(model, starts, tol=0.5, horizon=60.0, dt=demos.dt)
        late = int(np.sum(t > 20.0))
        print(f"thesis3d {m:12s} K={len(model.A_):2d} rate={cert.rate:.4f}/s "
              f"T={demos.longest_duration:.2f}s times(s)="
              f"{' '.join(f'{v:.2f}' for v in t)} max={t.max():.2f}s over20s={late}", flush=True)


def recordings(methods: list[str], settings: dict, args) -> None:
    """The positions of the two shipped RoboTasks recordings (real Panda demonstrations, m):
    every 2nd sample, time to 1 mm (``--tol`` is in mm here), a grid of ``--grid``³ starts."""
    for name in ("robottasks-pouring", "robottasks-openbox"):
        demos = subsample(load_builtin(name).position_demos(), 2)
        for m in methods:
            r = measure(method_model(m, **settings.get(m, {})), demos, tol=args.tol * 1e-3,
                        horizon=args.horizon, n_grid=args.grid)
            print(f"{name:20s} {m:17s} K={r['K']:2d} demo={r['demo']:5.2f} grid={r['grid']:5.2f} "
                  f"grid_med={r['grid_med']:5.2f} fit={r['fit_s']:5.2f}s cert={r['cert']}",
                  flush=True)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--methods", default="seds,lpvds-pqlf")
    p.add_argument("--shapes", default=",".join(DIVERSE), help="comma list, or 'all'")
    p.add_argument("--set", action="append", default=[], metavar="METHOD:KEY=VALUE")
    p.add_argument("--tol", type=float, default=1.0)
    p.add_argument("--horizon", type=float, default=10.0)
    p.add_argument("--grid", type=int, default=15)
    p.add_argument("--thesis", action="store_true")
    p.add_argument("--recordings", action="store_true",
                   help="the RoboTasks recordings' positions instead of LASA (use --grid 5)")
    args = p.parse_args()
    methods = args.methods.split(",")
    unknown = sorted(set(methods) - set(CERTIFIED))
    if unknown:
        p.error(f"--methods: {unknown} are not certified methods ({', '.join(CERTIFIED)})")
    settings = parse_settings(args.set)
    with threadpool_limits(limits=1):
        if args.thesis:
            thesis(methods, settings, args)
        elif args.recordings:
            recordings(methods, settings, args)
        else:
            shapes = lasa_names() if args.shapes == "all" else args.shapes.split(",")
            lasa(methods, shapes, settings, args)


if __name__ == "__main__":
    main()
