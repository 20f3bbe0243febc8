"""One-point ``DiffeoDS.predict`` CPU time (issue 15: ≤ 50 µs), on a LASA fit and synthetic demos.

Run: OMP_NUM_THREADS=1 python benchmarks/diffeo_predict.py
     (PYTHONPATH=<another checkout>/src for the same numbers from another version, back to back)

Prints the best-of-7 CPU time (``time.process_time``) of ``model.predict(x)`` for one point
x of shape (d,) on lasa:Sshape and the synthetic 2-D / 3-D demos of ``bench_predict.py``
(defaults but ``max_iter=50``: the cost depends on the layers, bumps and support points, not on
how far the fit went), and the CPU time of a 100-iteration pure-Python loop as a gauge of the
machine's load (about 2.5 µs on an idle core of the project's machine).
"""

from __future__ import annotations

import time
import timeit

from bench_predict import synthetic_demos

from stableds import DiffeoDS
from stableds.app.bench import load_data


def best(fn, number: int = 2000, repeat: int = 7) -> float:
    """Best CPU seconds per call."""
    return min(timeit.repeat(fn, number=number, repeat=repeat, timer=time.process_time)) / number


def gauge() -> float:
    def loop() -> float:
        x = 0.5
        for _ in range(100):
            x = x * 1.0000001 + 0.1
        return x
    return best(loop, 5000, 5)


def main() -> None:
    rows = []
    for name in ("lasa:Sshape", "synthetic 2-D", "synthetic 3-D"):
        demos = load_data(name) if name.startswith("lasa") else synthetic_demos(int(name[-3]))
        model = DiffeoDS(max_iter=50).fit(demos)
        x = demos.X[17].copy()
        rows.append(f"{name} {best(lambda: model.predict(x)) * 1e6:.1f} µs")
    print(" | ".join(rows), f"| 100-iteration loop {gauge() * 1e6:.2f} µs")


if __name__ == "__main__":
    main()
