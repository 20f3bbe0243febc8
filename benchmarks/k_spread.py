"""K's spread over seeds for the default LPV-DS (EM + BIC clustering), issue 16.

For each dataset (every 2nd sample of all demos, the ``repro`` training set of
``stableds bench``) the default ``LPVDS()`` is fitted with ``random_state`` 0..4: K per seed,
K's range, the training velocity RMSE's mean and std over the seeds, and the median fit time
(wall clock and CPU: on a shared machine wall time is noisy).
``--n-init`` sets LPVDS's EM restarts per K (the default is the library's), so the effect of
restarts on the spread can be measured.

    OMP_NUM_THREADS=1 python benchmarks/k_spread.py
    OMP_NUM_THREADS=1 python benchmarks/k_spread.py --datasets builtin:spiral2d --n-init 1
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
import warnings

os.environ.setdefault("OMP_NUM_THREADS", "1")

from stableds.app.bench import load_data, split_protocol  # noqa: E402
from stableds.ds.lpvds import LPVDS  # noqa: E402
from stableds.metrics import velocity_rmse  # noqa: E402

DEFAULT_SETS = ("builtin:spiral2d,builtin:sshape2d,builtin:thesis3d,"
                "lasa:Angle,lasa:Sshape,lasa:Snake,lasa:Multi_Models_4")


def spread(dataset: str, seeds: range, n_init: int | None) -> dict:
    train, _ = split_protocol(load_data(dataset), "repro")
    ks, rmses, times, cpu = [], [], [], []
    for seed in seeds:
        kwargs = {} if n_init is None else {"n_init": n_init}
        model = LPVDS(random_state=seed, **kwargs)
        t0, c0 = time.perf_counter(), time.process_time()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model.fit(train)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        ks.append(int(model.n_components_))
        rmses.append(velocity_rmse(train.X_dot, model.predict(train.X)))
    return {"K": ks, "range": max(ks) - min(ks), "rmse_mean": statistics.mean(rmses),
            "rmse_std": statistics.pstdev(rmses), "fit_s": statistics.median(times),
            "cpu_s": statistics.median(cpu)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--datasets", default=DEFAULT_SETS)
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--n-init", type=int, default=None)
    args = parser.parse_args()
    print("| dataset | K per seed | K range | RMSE mean ± std | median fit wall / CPU (s) |")
    print("|---|---|---|---|---|")
    for name in args.datasets.split(","):
        r = spread(name, range(args.seeds), args.n_init)
        print(f"| {name} | {r['K']} | {r['range']} | {r['rmse_mean']:.2f} ± {r['rmse_std']:.2f} "
              f"| {r['fit_s']:.1f} / {r['cpu_s']:.1f} |", flush=True)


if __name__ == "__main__":
    main()
