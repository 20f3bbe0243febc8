"""SEDS on the LASA handwriting shapes: accuracy, grid convergence and fit time.

For each single-pattern shape (all 7 demos, every 2nd sample, ``stableds.load_lasa``) SEDS
is fitted with its defaults (K = 16, per-component margins) and measured on the training
points with the project's own metrics (:mod:`stableds.metrics`):

* RMSE = ``velocity_rmse(demos.X_dot, model.predict(demos.X))`` (mm/s);
* ė = ``cosine_dissimilarity`` (points with a ~zero velocity skipped);
* grid = ``grid_convergence(model, demos)``: fraction of the 10x10 starts over the demo
  bounding box grown by 50% per side that reach the target (rollout defaults: RK4,
  dt=0.01, max_steps=20000, tol=1e-3 of the largest start distance).

Fit wall and CPU time are both reported (BLAS is pinned to one thread; the machine is shared,
so wall times are noisy).

Usage::

    python benchmarks/bench_seds.py [--shapes Sshape,Angle] [--objective mse] [--out t.md]
        [--set key=value ...]   # override SEDS settings, e.g. --set k_range=(1,8)

``--fit-time`` only times the fits: for every shape and method (``--methods``, default
``seds,seds-likelihood``, built by ``stableds.methods.make_model(method, random_state=0)``
as ``stableds bench`` builds them) it prints the CPU seconds (``time.process_time``) of
``fit`` alone, best of ``--repeat`` fits, with K, the iterations and the training RMSE so
that two trees' fits can be checked to be the same fits. It imports nothing newer than the
code before issue 14, so one copy of this script times an old checkout like-for-like::

    OMP_NUM_THREADS=1 PYTHONPATH=/path/to/old/src python benchmarks/bench_seds.py --fit-time
"""

from __future__ import annotations

import argparse
import ast
import time
import warnings

import numpy as np
from threadpoolctl import threadpool_limits

from stableds import SEDS
from stableds.data import lasa_single_pattern_names, load_lasa
from stableds.io import write_text
from stableds.metrics import cosine_dissimilarity, grid_convergence, velocity_rmse


def measure(name: str, settings: dict) -> dict:
    demos = load_lasa(name, subsample=2)
    model = SEDS(**settings)
    t0, c0 = time.perf_counter(), time.process_time()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model.fit(demos)
    fit_s, cpu_s = time.perf_counter() - t0, time.process_time() - c0
    pred = model.predict(demos.X)
    grid, _ = grid_convergence(model, demos)
    return {
        "shape": name, "K": model.n_components_, "iter": model.n_iter_, "fit_s": fit_s,
        "cpu_s": cpu_s, "rmse": velocity_rmse(demos.X_dot, pred),
        "edot": cosine_dissimilarity(demos.X_dot, pred), "grid": grid,
        "cert": model.stability_certificate().holds, "warnings": len(caught),
    }


def run(shapes: list[str], settings: dict) -> list[dict]:
    rows = []
    for name in shapes:
        r = measure(name, settings)
        rows.append(r)
        print(f"{name:18s} K={r['K']:2d} it={r['iter']:4d} fit={r['fit_s']:6.2f}s "
              f"cpu={r['cpu_s']:6.2f}s RMSE={r['rmse']:7.3f} edot={r['edot']:6.4f} "
              f"grid={r['grid']:.2f} cert={r['cert']} warn={r['warnings']}", flush=True)
    return rows


def markdown(rows: list[dict], settings: dict) -> str:
    lines = [f"SEDS {settings} on LASA (7 demos, every 2nd sample)", "",
             "| shape | K | iterations | fit wall (s) | fit CPU (s) | RMSE | ė | grid converged |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['shape']} | {r['K']} | {r['iter']} | {r['fit_s']:.2f} | "
                     f"{r['cpu_s']:.2f} | {r['rmse']:.3f} | {r['edot']:.4f} | "
                     f"{100 * r['grid']:.0f}% |")
    arr = {k: np.array([r[k] for r in rows], dtype=float)
           for k in ("K", "iter", "fit_s", "cpu_s", "rmse", "edot", "grid")}
    for label, fn in (("mean", np.mean), ("median", np.median)):
        lines.append(f"| **{label}** | {fn(arr['K']):.1f} | {fn(arr['iter']):.0f} | "
                     f"{fn(arr['fit_s']):.2f} | {fn(arr['cpu_s']):.2f} | {fn(arr['rmse']):.3f} | "
                     f"{fn(arr['edot']):.4f} | {100 * fn(arr['grid']):.0f}% |")
    n_full = int(np.sum(arr["grid"] == 1.0))
    n_cert = sum(bool(r["cert"]) for r in rows)
    lines += ["", f"shapes with 100% grid convergence: {n_full}/{len(rows)}; "
              f"certificates holding: {n_cert}/{len(rows)}"]
    return "\n".join(lines)


FIT_TIME_SHAPES = ("Sshape", "Angle", "BendedLine", "CShape", "Khamesh", "NShape", "Leaf_1",
                   "Multi_Models_1")


def fit_times(shapes: list[str], methods: list[str], repeat: int) -> list[dict]:
    """Time ``fit`` alone (CPU seconds, best of ``repeat``) for every shape and method."""
    from stableds.methods import make_model  # the name every tree since issue 13 has

    rows = []
    for name in shapes:
        demos = load_lasa(name, subsample=2)
        for method in methods:
            cpu = []
            for _ in range(repeat):
                model = make_model(method, random_state=0)
                c0 = time.process_time()
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    model.fit(demos)
                cpu.append(time.process_time() - c0)
            rmse = velocity_rmse(demos.X_dot, model.predict(demos.X))
            row = {"shape": name, "method": method, "cpu_s": min(cpu), "K": model.n_components_,
                   "iter": model.n_iter_, "rmse": rmse}
            rows.append(row)
            print(f"{name:16s} {method:16s} cpu={row['cpu_s']:7.2f}s K={row['K']:2d} "
                  f"it={row['iter']:4d} RMSE={rmse:7.3f}", flush=True)
    for method in methods:
        cpu = np.array([r["cpu_s"] for r in rows if r["method"] == method])
        print(f"{method:16s} total={cpu.sum():7.2f}s median={np.median(cpu):6.2f}s", flush=True)
    return rows


def _names(text: str) -> list[str]:
    return [s.strip() for s in text.split(",") if s.strip()]


def _parse_settings(items: list[str]) -> dict:
    out = {}
    for item in items:
        key, _, value = item.partition("=")
        try:
            out[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            out[key] = value
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--shapes", default=None,
                        help="comma-separated LASA shape names (default: the 26 single shapes; "
                             "with --fit-time the 8 of FIT_TIME_SHAPES)")
    parser.add_argument("--objective", default="mse", choices=("mse", "likelihood"))
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                        help="extra SEDS settings (Python literals)")
    parser.add_argument("--out", default=None, help="write the markdown table to this file")
    parser.add_argument("--fit-time", action="store_true",
                        help="only time the fits (CPU seconds per shape and method)")
    parser.add_argument("--methods", default="seds,seds-likelihood",
                        help="--fit-time: comma-separated method names")
    parser.add_argument("--repeat", type=int, default=1,
                        help="--fit-time: fits per shape and method (the fastest is printed)")
    args = parser.parse_args()
    if args.fit_time:
        shapes = _names(args.shapes) if args.shapes else list(FIT_TIME_SHAPES)
        with threadpool_limits(limits=1):
            fit_times(shapes, _names(args.methods), max(1, args.repeat))
        return
    shapes = _names(args.shapes) if args.shapes else lasa_single_pattern_names()
    settings = {"objective": args.objective, **_parse_settings(args.set)}
    with threadpool_limits(limits=1):
        rows = run(shapes, settings)
    table = markdown(rows, settings)
    print()
    print(table)
    if args.out:
        write_text(args.out, table + "\n", overwrite=True)


if __name__ == "__main__":
    main()
