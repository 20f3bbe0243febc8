"""Compare one method's `stableds bench` run with the published per-shape records.

Run: python benchmarks/compare_bench.py RUN/results.json benchmarks/lasa/results.json
     [--single-pattern]

Prints, per file and method (a method both files hold gets two rows, "run" and
"published"), the mean RMSE and ė, the median DTW distance, the smallest grid
convergence fraction and the median fit time over the shapes both files hold
(``--single-pattern``: the 26 shapes without ``Multi_Models``).
"""

from __future__ import annotations

import argparse
import json

import numpy as np


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run")
    p.add_argument("published")
    p.add_argument("--single-pattern", action="store_true")
    args = p.parse_args()
    records = []
    for label, path in (("run", args.run), ("published", args.published)):
        with open(path) as fh:
            records += [dict(r, source=label) for r in json.load(fh)["records"] if r["ok"]]
    keys = list(dict.fromkeys((r["source"], r["method"]) for r in records))
    shapes = set.intersection(*({r["dataset"] for r in records
                                 if (r["source"], r["method"]) == key} for key in keys))
    if args.single_pattern:
        shapes = {s for s in shapes if "Multi_Models" not in s}
    print(f"{len(shapes)} shapes")
    print(f"{'source':9s} {'method':18s} {'rmse':>7} {'edot':>8} {'dtwd med':>9} "
          f"{'grid min':>8} {'grid3T min':>10} {'fit med':>7}")
    for source, m in keys:
        rs = [r["metrics"] for r in records
              if (r["source"], r["method"]) == (source, m) and r["dataset"] in shapes]

        def col(key: str, rows: list = rs) -> np.ndarray:
            return np.array([np.nan if r.get(key) is None else r[key] for r in rows], float)

        grid = np.min(col("grid_eventual_converged_fraction"))
        print(f"{source:9s} {m:18s} {np.mean(col('rmse')):7.3f} {np.mean(col('edot')):8.4f} "
              f"{np.median(col('dtwd')):9.1f} {grid:8.3f} "
              f"{np.min(col('grid_converged_fraction')):10.3f} {np.median(col('fit_time')):7.2f}")

if __name__ == "__main__":
    main()
