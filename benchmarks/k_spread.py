"""K's spread over seeds for the default LPV-DS (EM clustering, K picked by a criterion), issue 16.

For each dataset (every 2nd sample of all demos, the ``repro`` training set of
``stableds bench``) the default ``LPVDS()`` is fitted with ``random_state`` 0..4: K per seed,
K's range, the largest K the criterion's sweep scored (its cap is ``k_max``: "cap" when the
sweep reached it), the training velocity RMSE's and ė's mean and std over the seeds, and the
median fit time (wall clock and CPU: on a shared machine wall time is noisy).
``--n-init`` sets LPVDS's EM restarts per K (the default is the library's), so the effect of
restarts on the spread can be measured; ``--criterion`` / ``--k-max`` set ``n_components`` /
``k_max`` (e.g. ``--criterion heldout``).

    OMP_NUM_THREADS=1 python benchmarks/k_spread.py
    OMP_NUM_THREADS=1 python benchmarks/k_spread.py --datasets builtin:spiral2d --n-init 1
    OMP_NUM_THREADS=1 python benchmarks/k_spread.py --criterion heldout --seeds 1 \
        --datasets lasa:all
    OMP_NUM_THREADS=1 python benchmarks/k_spread.py \
        --datasets builtin:spiral2d,builtin:sshape2d,builtin:thesis3d,lasa:all
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
import warnings

os.environ.setdefault("OMP_NUM_THREADS", "1")

from stableds.app.bench import expand_datasets, load_data, split_protocol  # noqa: E402
from stableds.ds.lpvds import LPVDS  # noqa: E402
from stableds.metrics import cosine_dissimilarity, velocity_rmse  # noqa: E402

DEFAULT_SETS = ("builtin:spiral2d,builtin:sshape2d,builtin:thesis3d,"
                "lasa:Angle,lasa:Sshape,lasa:Snake,lasa:Multi_Models_4")


def spread(dataset: str, seeds: range, n_init: int | None, criterion: str | None = None,
           k_max: int | None = None) -> dict:
    train, _ = split_protocol(load_data(dataset), "repro")
    ks, rmses, edots, scored, times, cpu = [], [], [], [], [], []
    kwargs: dict = {} if n_init is None else {"n_init": n_init}
    if criterion is not None:
        kwargs["n_components"] = criterion
    if k_max is not None:
        kwargs["k_max"] = k_max
    for seed in seeds:
        model = LPVDS(random_state=seed, **kwargs)
        t0, c0 = time.perf_counter(), time.process_time()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model.fit(train)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        ks.append(int(model.n_components_))
        scored.append(max(model.fit_info_["clustering_scores"] or [ks[-1]]))
        pred = model.predict(train.X)
        rmses.append(velocity_rmse(train.X_dot, pred))
        edots.append(cosine_dissimilarity(train.X_dot, pred))
    return {"K": ks, "range": max(ks) - min(ks), "scored": max(scored),
            "rmse_mean": statistics.mean(rmses), "rmse_std": statistics.pstdev(rmses),
            "edot_mean": statistics.mean(edots), "edot_std": statistics.pstdev(edots),
            "fit_s": statistics.median(times), "cpu_s": statistics.median(cpu)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--datasets", default=DEFAULT_SETS)
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--n-init", type=int, default=None)
    parser.add_argument("--criterion", default=None, help="n_components (default: LPVDS's)")
    parser.add_argument("--k-max", type=int, default=None, help="k_max (default: LPVDS's)")
    args = parser.parse_args()
    print("| dataset | K per seed | K range | largest K scored | RMSE mean ± std | "
          "ė mean ± std | median fit wall / CPU (s) |")
    print("|---|---|---|---|---|---|---|")
    for name in expand_datasets(args.datasets.split(",")):
        r = spread(name, range(args.seeds), args.n_init, args.criterion, args.k_max)
        print(f"| {name} | {r['K']} | {r['range']} | {r['scored']} | {r['rmse_mean']:.3f} ± "
              f"{r['rmse_std']:.3f} | {r['edot_mean']:.4f} ± {r['edot_std']:.4f} | "
              f"{r['fit_s']:.1f} / {r['cpu_s']:.1f} |", flush=True)


if __name__ == "__main__":
    main()
