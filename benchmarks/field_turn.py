"""Smoothness of the learned fields: how far the direction turns over a 1 mm step along the
demonstrations (issue 17 item 5).

For every method and data set the model is fitted with its defaults (``random_state=0``),
each demonstration is resampled at 1 mm of arc length and the angle between the field's
directions at consecutive samples is measured (:func:`stableds.metrics.field_turn_along`).
Samples within 2 mm of the target are left out (the field vanishes there and its direction
is undefined). The check: no turn above 20 degrees. Prints, per method, the largest turn over
each data set, the number of 1 mm steps turning > 20 degrees, and PASS/FAIL.

Data: five LASA shapes (the lead runs the full 30), builtin:thesis3d (centimetres: 1 mm is
0.1 units) and the positions of builtin:pose6d (metres: 1 mm is 0.001).

Run: python benchmarks/field_turn.py [--methods gmr,seds,...] [--shapes Angle,Sshape,...]
"""

from __future__ import annotations

import argparse
import warnings

import numpy as np

from stableds.data import load_builtin, load_lasa
from stableds.methods import make_model
from stableds.metrics import field_turn_along

LIMIT_DEG = 20.0
STEP_MM = 1.0
EXCLUDE_MM = 2.0
SHAPES = ("Angle", "CShape", "Sshape", "Snake", "Worm")
METHODS = ("gmr", "seds", "lpvds-pqlf", "lpvds-damm-pqlf")


def _datasets(shapes: list[str]):
    for name in shapes:
        yield f"lasa:{name}", load_lasa(name, subsample=2), 1.0  # LASA: millimetres
    yield "builtin:thesis3d", load_builtin("thesis3d"), 0.1    # centimetres
    pose = load_builtin("pose6d")
    yield "builtin:pose6d (position)", pose.position_demos(), 1e-3  # metres


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--methods", default=",".join(METHODS))
    parser.add_argument("--shapes", default=",".join(SHAPES))
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    methods = args.methods.split(",")
    data = list(_datasets(args.shapes.split(",")))
    print(f"largest turn of the field direction over a {STEP_MM:g} mm step along the demos "
          f"[deg] (steps > {LIMIT_DEG:g} deg); within {EXCLUDE_MM:g} mm of the target left out")
    print(f"{'method':<18}" + "".join(f"{name:>28}" for name, _, _ in data) + "   check")
    for method in methods:
        cells, worst = [], 0.0
        for _, demos, mm in data:
            model = make_model(method).fit(demos)
            turns = np.concatenate([
                field_turn_along(model, demo, step=STEP_MM * mm,
                                 exclude_radius=EXCLUDE_MM * mm)[0]
                for demo in demos.positions])
            peak = float(np.nanmax(turns))
            over = int(np.sum(turns > LIMIT_DEG))
            worst = max(worst, peak)
            cells.append(f"{peak:8.2f} ({over:4d} of {np.sum(np.isfinite(turns)):5d})")
        print(f"{method:<18}" + "".join(f"{c:>28}" for c in cells)
              + ("   PASS" if worst <= LIMIT_DEG else "   FAIL"))


if __name__ == "__main__":
    main()
