"""Speed of ``predict`` (single point and batches) and of GMM fitting.

Run: python benchmarks/bench_predict.py
Targets (issue 2): single-point predict <= 20 µs, batch >= 5e6 points/s for K <= 10, d <= 3;
(issue 15) DiffeoDS single-point predict <= 50 µs (wall and CPU time, the one-point path).
"""

from __future__ import annotations

import argparse
import os
import time
import timeit

import numpy as np

from stableds import GMRDS, Demonstrations, DiffeoDS
from stableds.mixture import fit_gmm


def synthetic_demos(d: int, seed: int = 0) -> Demonstrations:
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, 400)
    pos = []
    for _ in range(5):
        start = rng.normal(size=d) * 10
        bend = rng.normal(size=d) * 5
        pos.append(np.outer(1 - t, start) + np.outer(np.sin(np.pi * t), bend))
    return Demonstrations.from_arrays(pos, dt=0.01, attractor=np.zeros(d))


def best_of(fn, number: int, repeat: int = 5, timer=time.perf_counter) -> float:
    return min(timeit.repeat(fn, number=number, repeat=repeat, timer=timer)) / number


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--batch", type=int, default=100_000)
    args = parser.parse_args()
    print(f"CPU count: {os.cpu_count()}")
    print(f"{'K':>3} {'d':>2} {'single [us]':>12} {'batch [Mpts/s]':>15}")
    for d in (2, 3):
        demos = synthetic_demos(d)
        for K in (1, 5, 10):
            model = GMRDS(n_components=K, n_init=1).fit(demos)
            x = demos.X[17]
            X = np.random.default_rng(1).normal(size=(args.batch, d)) * 10
            single = best_of(lambda: model.predict(x), 20_000)
            batch = best_of(lambda: model.predict(X), 10)
            print(f"{K:>3} {d:>2} {single * 1e6:>12.2f} {args.batch / batch / 1e6:>15.2f}")
    print()
    print(f"{'DiffeoDS (issue 15)':<20} {'d':>2} {'single [us]':>12} {'CPU [us]':>9} "
          f"{'4 pts [us]':>11} {'batch [Mpts/s]':>15}")
    for d in (2, 3):
        demos = synthetic_demos(d)
        for layers in (8, 12):
            # the cost depends on the layers and bumps, not on how far the fit went
            model = DiffeoDS(n_layers=layers, max_iter=50).fit(demos)
            x = demos.X[17]
            X = np.random.default_rng(1).normal(size=(args.batch // 10, d)) * 10
            single = best_of(lambda: model.predict(x), 2_000)
            cpu = best_of(lambda: model.predict(x), 2_000, timer=time.process_time)
            few = best_of(lambda: model.predict(X[:4]), 500)
            batch = best_of(lambda: model.predict(X), 3)
            print(f"{f'{layers} layers x 64':<20} {d:>2} {single * 1e6:>12.2f} {cpu * 1e6:>9.2f} "
                  f"{few * 1e6:>11.2f} {len(X) / batch / 1e6:>15.3f}")
    print()
    print(f"{'GMM fit':<28} {'time [ms]':>10}")
    for d in (2, 3):
        demos = synthetic_demos(d)
        data = np.hstack([demos.X, demos.X_dot])
        for spec in (5, "bic"):
            t = best_of(lambda: fit_gmm(data, spec, k_max=8, n_init=1), 1, repeat=3)
            print(f"{f'joint {2 * d}-D, N={len(data)}, K={spec}':<28} {t * 1e3:>10.1f}")


if __name__ == "__main__":
    main()
