"""SEDS' smoothing inside the solve (issue 17 item 5): every candidate that
``SEDS(covariance_floor="auto")`` judges, per data set.

A fit whose field fails the turn check is solved again under the covariance floors of
``stableds.ds.seds.SMOOTH_FLOORS``; :func:`stableds.ds.base.smoothest_field` keeps the first
that passes within the error budget. This script wraps that search (it is called unchanged)
and prints, for each candidate it builds, the mean training velocity error relative to the
fit without a floor, the steps turning more than 20° outside the demonstrations' corners and
the largest checked turn, then the fit's CPU time.

Data: LASA shapes (every 2nd sample), builtin:thesis3d and the positions of builtin:pose6d.

Run: python benchmarks/seds_smoothing.py [--sets lasa:Angle,lasa:CShape,...]
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np

import stableds.ds.seds as seds_module
from stableds.data import load_builtin, load_lasa
from stableds.ds.base import (
    checked_steps,
    field_turn_excess,
    mixture_velocity,
    resample_by_arc_length,
    turn_step,
)

SETS = ("lasa:Angle", "lasa:CShape", "lasa:Sshape", "lasa:Snake", "lasa:Worm",
        "builtin:thesis3d", "builtin:pose6d")


def _load(name: str):
    kind, _, shape = name.partition(":")
    if kind == "lasa":
        return load_lasa(shape, subsample=2)
    demos = load_builtin(shape)
    return demos.position_demos() if shape == "pose6d" else demos


def _judged(search):
    """``smoothest_field`` with every candidate it consumes printed."""
    def wrapped(candidates, X, X_dot, attractor, demos, *, default):
        paths = [np.asarray(p, dtype=float) for p in demos.positions]
        step = turn_step(paths, demos.length_unit)
        paths = [resample_by_arc_length(p, step) for p in paths]
        keep = checked_steps(paths, attractor)
        labels = ["no floor"] + [f"{c:g} steps" + (", held" if held else "")
                                 for c, held in seds_module.SMOOTH_FLOORS]

        def printed():
            reference = None
            for label, (key, cache) in zip(labels, candidates, strict=False):
                error = float(np.mean(np.linalg.norm(mixture_velocity(X, cache) - X_dot,
                                                     axis=1)))
                reference = error if reference is None else reference
                n_over, worst = field_turn_excess(lambda P, c=cache: mixture_velocity(P, c),
                                                  paths, attractor, keep=keep)
                print(f"  {label:<16} error {error / reference - 1:+7.1%}  steps > 20°: "
                      f"{n_over:3d}  largest {worst:6.1f}°", flush=True)
                yield key, cache
        return search(printed(), X, X_dot, attractor, demos, default=default)
    return wrapped


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--sets", default=",".join(SETS))
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    seds_module.smoothest_field = _judged(seds_module.smoothest_field)
    for name in args.sets.split(","):
        demos = _load(name)
        print(name, flush=True)
        t0 = time.process_time()
        model = seds_module.SEDS(covariance_floor="auto").fit(demos)
        print(f"  fit CPU {time.process_time() - t0:.1f} s, K = {model.n_components_}, "
              f"τ = {model.temperature_:g}, certificate holds: "
              f"{model.stability_certificate().holds}", flush=True)


if __name__ == "__main__":
    main()
