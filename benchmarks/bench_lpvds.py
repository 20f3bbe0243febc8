"""LPV-DS on LASA: fit time (step 1 / step 2), accuracy and grid convergence per constraint.

Protocol: every 2nd sample of all 7 demos, attractor at the origin, library defaults
(``LPVDS(constraint=c, clustering="gmm")``), scored on the training demos with
``stableds.metrics.evaluate`` (RMSE, ė, DTWD, 10 × 10 grid over the bounding box grown by
50% per side). BLAS is limited to one thread (the matrices are tiny; on a shared 2-core machine
multi-threaded BLAS inside EM only adds contention).

    python benchmarks/bench_lpvds.py                      # all 30 shapes × 3 constraints
    python benchmarks/bench_lpvds.py --shapes Sshape,Snake --constraints qlf,pqlf --out r.md
    python benchmarks/bench_lpvds.py --shapes builtin:thesis3d   # any stableds.data source
"""

from __future__ import annotations

import argparse
import os
import statistics
import warnings

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from stableds.data import lasa_names, load_data, load_lasa  # noqa: E402
from stableds.demos import subsample  # noqa: E402
from stableds.ds.lpvds import LPVDS  # noqa: E402
from stableds.io import write_text  # noqa: E402
from stableds.metrics import evaluate  # noqa: E402

CONSTRAINTS = ("qlf", "pqlf", "pqlf-joint")
COLUMNS = ("shape", "constraint", "K", "step1_s", "step2_s", "fit_s", "rmse", "edot", "dtwd",
           "grid", "cert")


def _load(name: str):
    if ":" in name:
        return subsample(load_data(name), 2)
    return load_lasa(name, subsample=2)


class _Fixed:
    """A clustering 'object with fit(X, X_dot)' replaying a step-1 result already computed.

    The GMM (step 1) does not depend on the constraint, so it is fitted once per shape with
    the library's default settings and its time is reported as step 1 of every constraint.
    """

    def __init__(self, model: LPVDS) -> None:
        self.weights_, self.means_ = model.weights_, model.means_
        self.covariances_, self.labels_ = model.covariances_, model.labels_

    def fit(self, X, X_dot):
        return self


def run_shape(name: str, constraints: list[str]) -> list[dict]:
    demos = _load(name)
    rows = []
    first = None
    for constraint in constraints:
        model = LPVDS(constraint=constraint,
                      **({} if first is None else {"clustering": _Fixed(first)}))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model.fit(demos)
        info = model.fit_info_
        if first is None:
            first, step1 = model, info["clustering_time_s"]
        scores = evaluate(model, demos)
        step2 = info["optimization_time_s"]
        rows.append({"shape": name, "constraint": constraint, "K": model.n_components_,
                     "step1_s": step1, "step2_s": step2, "fit_s": step1 + step2,
                     "rmse": scores["rmse"], "edot": scores["edot"], "dtwd": scores["dtwd"],
                     "grid": scores["grid_converged_fraction"],
                     "cert": model.stability_certificate().holds})
    return rows


def _fmt(v) -> str:
    if isinstance(v, bool):
        return "yes" if v else "NO"
    if isinstance(v, float):
        return f"{v:.3f}" if abs(v) < 100 else f"{v:.1f}"
    return str(v)


def table(rows: list[dict]) -> list[str]:
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(_fmt(r[c]) for c in COLUMNS) + " |" for r in rows]
    return lines


def medians(rows: list[dict], constraints: list[str]) -> list[str]:
    keys = ("step1_s", "step2_s", "fit_s", "rmse", "edot", "dtwd", "grid")
    lines = ["| constraint | " + " | ".join(f"median {k}" for k in keys) + " | all grid = 1 |",
             "|" + "---|" * (len(keys) + 2)]
    for c in constraints:
        sub = [r for r in rows if r["constraint"] == c]
        if not sub:
            continue
        meds = [statistics.median(r[k] for r in sub) for k in keys]
        full = all(r["grid"] == 1.0 for r in sub)
        lines.append(f"| {c} | " + " | ".join(_fmt(float(m)) for m in meds) +
                     f" | {'yes' if full else 'NO'} |")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--shapes", default="all",
                        help="comma-separated LASA names or stableds.data sources; 'all'")
    parser.add_argument("--constraints", default=",".join(CONSTRAINTS))
    parser.add_argument("--out", default=None, help="write the tables as markdown here")
    args = parser.parse_args()
    shapes = lasa_names() if args.shapes == "all" else args.shapes.split(",")
    constraints = args.constraints.split(",")
    rows = []
    for name in shapes:
        for row in run_shape(name, constraints):
            rows.append(row)
            print(" ".join(f"{k}={_fmt(row[k])}" for k in COLUMNS), flush=True)
    out = table(rows) + [""] + medians(rows, constraints)
    curved = [r for r in rows if r["shape"] in ("Sshape", "Snake", "Leaf_1")]
    if curved:
        out += ["", "Curved shapes, RMSE (QLF vs P-QLF):"]
        for name in ("Sshape", "Snake", "Leaf_1"):
            by = {r["constraint"]: r["rmse"] for r in curved if r["shape"] == name}
            if by:
                out.append(f"- {name}: " + ", ".join(f"{c} {v:.3f}" for c, v in by.items()))
    print("\n".join(out))
    if args.out:
        write_text(args.out, "\n".join(out) + "\n", overwrite=True)
    print(f"\nnumpy {np.__version__}; {os.cpu_count()} CPUs; timings are noisy on a shared machine")


if __name__ == "__main__":
    main()
