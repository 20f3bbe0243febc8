"""Speed of ``predict`` (single point and batches) and of GMM fitting.

Run: python benchmarks/bench_predict.py
Targets (issue 2): single-point predict <= 20 µs, batch >= 5e6 points/s for K <= 10, d <= 3;
(issue 15) DiffeoDS single-point predict <= 50 µs (wall and CPU time, the one-point path).

Issue 14, the off-data blend of SEDS / LPV-DS (CPU time, fitted models, with and without
the blend): python benchmarks/bench_predict.py --section off-data --models DIR
(``--models`` keeps the fitted models as JSON, so that another tree can time the same files:
the section uses only the public API).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
import timeit

import numpy as np

from stableds import GMRDS, Demonstrations, DiffeoDS
from stableds.data import load_builtin, load_lasa
from stableds.io import model_from_json, model_to_json
from stableds.methods import method_model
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


# -- issue 14: the off-data weight on the predict path ---------------------------------------
OFF_DATA_SETS = ("lasa:Khamesh", "lasa:Sshape", "lasa:NShape", "builtin:thesis3d")
OFF_DATA_METHODS = ("seds", "lpvds-pqlf")


def load_set(name: str) -> Demonstrations:
    kind, _, shape = name.partition(":")
    return load_lasa(shape) if kind == "lasa" else load_builtin(shape)


def without_off_data(text: str) -> str:
    """The same model file with the mixture's own field everywhere (``off_data="mixture"``)."""
    doc = json.loads(text)
    doc["params"]["off_data"] = "mixture"
    doc["state"].update(off_data_points_=[], off_data_widths_=[], off_data_rate_=0.0)
    doc.pop("certificate", None)       # recomputed on load
    return json.dumps(doc)


def full_sum_copy(model):
    """The model with its off-data kernel sum evaluated over every support point and blended
    after the mixture (the cost of β as it was before the truncation, the same values within
    OFF_DATA_TOLERANCE). None on a tree without the truncated sum."""
    cache = getattr(model, "_cache", {})
    index = cache.get("off_data", (None,))[0]
    if getattr(index, "grid", None) is None:
        return None
    copy = model_from_json(model_to_json(model))
    copy._cache = dict(cache, one_point=None,
                       off_data=(dataclasses.replace(index, grid=None), *cache["off_data"][1:]))
    return copy


def off_data_section(models_dir: str | None, sets: list[str], methods: list[str],
                     repeats: int = 7) -> None:
    """CPU time of ``predict`` with and without the off-data blend, on fitted models.

    One point (a demo sample in the middle of the data) and batches of 500: training points
    ("on data") and uniform points in the demos' box grown by 50 % ("box"). Models are fitted
    once and kept in ``--models`` (JSON), so that the same files can be timed by another tree.
    The variants of one model are timed in turn, ``repeats`` times, and the least CPU time of
    each is printed (the machine is shared: interleaving keeps the comparison fair).
    """
    print(f"{'set':<18} {'method':<11} {'M':>5} {'field':<9} {'1 pt [us]':>10} "
          f"{'500 on data [ms]':>17} {'500 box [ms]':>13}")
    for name in sets:
        demos = load_set(name)
        rng = np.random.default_rng(0)
        on = demos.X[np.linspace(0, len(demos.X) - 1, 500).round().astype(int)]
        lo, hi = demos.X.min(axis=0), demos.X.max(axis=0)
        box = lo - 0.25 * (hi - lo) + rng.random((500, demos.X.shape[1])) * 1.5 * (hi - lo)
        x = demos.X[len(demos.X) // 2]
        for method in methods:
            path = (os.path.join(models_dir, f"{name.replace(':', '_')}_{method}.json")
                    if models_dir else None)
            if path and os.path.exists(path):
                with open(path, encoding="utf-8") as f:
                    text = f.read()
            else:
                text = model_to_json(method_model(method, random_state=0).fit(demos))
                if path:
                    with open(path, "w", encoding="utf-8") as f:
                        f.write(text)
            blended = model_from_json(text)
            variants = [("mixture", model_from_json(without_off_data(text))),
                        ("blend", blended)]
            full = full_sum_copy(blended)
            if full is not None:
                variants.append(("full sum", full))
            M = len(getattr(blended, "off_data_points_", ()))
            cpu = time.process_time
            best = {label: [np.inf] * 3 for label, _ in variants}
            for _ in range(repeats):
                for label, model in variants:
                    times = (best_of(lambda m=model: m.predict(x), 2000, repeat=1, timer=cpu),
                             best_of(lambda m=model: m.predict(on), 20, repeat=1, timer=cpu),
                             best_of(lambda m=model: m.predict(box), 20, repeat=1, timer=cpu))
                    best[label] = [min(a, b) for a, b in zip(best[label], times, strict=True)]
            for label, _ in variants:
                one, b_on, b_box = best[label]
                print(f"{name:<18} {method:<11} {M:>5} {label:<9} {one * 1e6:>10.1f} "
                      f"{b_on * 1e3:>17.3f} {b_box * 1e3:>13.3f}", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--batch", type=int, default=100_000)
    parser.add_argument("--section", choices=("all", "gmr", "off-data"), default="all")
    parser.add_argument("--models", help="folder for the off-data section's fitted models")
    parser.add_argument("--sets", default=",".join(OFF_DATA_SETS))
    parser.add_argument("--methods", default=",".join(OFF_DATA_METHODS))
    args = parser.parse_args()
    if args.section in ("all", "off-data"):
        off_data_section(args.models, args.sets.split(","), args.methods.split(","))
        if args.section == "off-data":
            return
        print()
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
