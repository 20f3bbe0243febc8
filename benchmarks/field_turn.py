"""Smoothness of the learned fields: how far the direction turns over a 1 mm step along the
demonstrations (issue 17 item 5).

For every method and data set the model is fitted with its defaults (``random_state=0``),
each demonstration is resampled at 1 mm of arc length and the angle between the field's
directions at consecutive samples is measured (:func:`stableds.metrics.field_turn_along`).
Samples within 2 mm of the target are left out (the field vanishes there and its direction
is undefined). The demonstrations' own turn over the same 1 mm steps is measured too
(:func:`stableds.metrics.path_turn`, row "demos"): where a drawn shape has a corner, a field
that follows it must turn as much. The check: no 1 mm step of the field turns more than 20
degrees where the demonstration itself stays at or below 20 degrees within 2 mm (steps at a
corner of the demonstration are exempt). Prints, per method, the largest turn over each data
set, the 1 mm steps turning > 20 degrees (all / outside the demos' corners), the learned
temperatures τ of the scheduling weights, and PASS/FAIL.

Data: five LASA shapes (the lead runs the full 30), builtin:thesis3d and the positions of
builtin:pose6d. 1 mm in data units comes from the length unit the data carry
(``Demonstrations.length_unit``: LASA mm, thesis3d cm, pose6d m).

Run: python benchmarks/field_turn.py [--methods gmr,seds,...] [--shapes Angle,Sshape,...]
     [--temperatures default,1,auto]
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np

from stableds.data import load_builtin, load_lasa
from stableds.demos import LENGTH_UNITS
from stableds.ds.base import TURN_LIMIT_DEG, corner_steps
from stableds.methods import make_model
from stableds.metrics import field_turn_along, path_turn

LIMIT_DEG = TURN_LIMIT_DEG
STEP_MM = 1.0
EXCLUDE_MM = 2.0
CORNER_STEPS = 2  # steps of STEP_MM
SHAPES = ("Angle", "CShape", "Sshape", "Snake", "Worm")
METHODS = ("gmr", "seds", "lpvds-pqlf", "lpvds-damm-pqlf")


def _datasets(shapes: list[str]):
    sets = [(f"lasa:{name}", load_lasa(name, subsample=2)) for name in shapes]
    sets += [("builtin:thesis3d", load_builtin("thesis3d")),
             ("builtin:pose6d (position)", load_builtin("pose6d").position_demos())]
    for name, demos in sets:
        yield name, demos, 1e-3 / LENGTH_UNITS[demos.length_unit]  # 1 mm in data units


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--methods", default=",".join(METHODS))
    parser.add_argument("--shapes", default=",".join(SHAPES))
    parser.add_argument("--temperatures", default="default",
                        help="comma list: 'default' (the method's), a number ≥ 1 or 'auto'")
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    data = list(_datasets(args.shapes.split(",")))
    print(f"largest turn over a {STEP_MM:g} mm step along the demos [deg] (steps > "
          f"{LIMIT_DEG:g} deg: all / outside the demos' own corners); within {EXCLUDE_MM:g} mm "
          "of the target left out")
    print(f"{'row':<26}" + "".join(f"{name:>30}" for name, _, _ in data) + "   check")
    demo_turns, cells, worst = [], [], 0.0
    for _, demos, mm in data:
        turns = [path_turn(p, step=STEP_MM * mm, target=demos.attractor,
                           exclude_radius=EXCLUDE_MM * mm) for p in demos.positions]
        demo_turns.append(turns)
        t = np.concatenate(turns)
        worst = max(worst, float(np.nanmax(t)))
        cells.append(f"{np.nanmax(t):8.2f} ({int(np.sum(t > LIMIT_DEG)):4d} of "
                     f"{int(np.sum(np.isfinite(t))):5d})")
    print(f"{'demos':<26}" + "".join(f"{c:>30}" for c in cells)
          + ("   ≤ 20" if worst <= LIMIT_DEG else "   corners > 20"))
    for method in args.methods.split(","):
        for setting in args.temperatures.split(","):
            cells, taus, fails, t0 = [], [], 0, time.process_time()
            for (_, demos, mm), dturns in zip(data, demo_turns, strict=True):
                model = make_model(method)
                if setting != "default":
                    model.set_params(temperature=setting if setting == "auto"
                                     else float(setting))
                model.fit(demos)
                taus.append(float(getattr(model, "temperature_", 1.0)))
                turns, outside = [], []
                for demo, dt in zip(demos.positions, dturns, strict=True):
                    a = field_turn_along(model, demo, step=STEP_MM * mm,
                                         exclude_radius=EXCLUDE_MM * mm)[0]
                    turns.append(a)
                    corner = corner_steps(dt, len(a), window=CORNER_STEPS)
                    outside.append(np.where(corner, np.nan, a))
                turns, outside = np.concatenate(turns), np.concatenate(outside)
                over_out = int(np.sum(outside > LIMIT_DEG))
                fails += over_out
                cells.append(f"{np.nanmax(turns):7.2f} ({int(np.sum(turns > LIMIT_DEG)):3d}/"
                             f"{over_out:3d} of {int(np.sum(np.isfinite(turns))):5d})")
            name = method if setting == "default" else f"{method} τ={setting}"
            print(f"{name:<26}" + "".join(f"{c:>30}" for c in cells)
                  + ("   PASS" if fails == 0 else "   FAIL")
                  + f"   τ {min(taus):.3g}–{max(taus):.3g}, CPU {time.process_time() - t0:.0f} s",
                  flush=True)


if __name__ == "__main__":
    main()
