"""Where lpvDS-lib's field differs from stableds': the share of a grid's points per model.

Usage: python benchmarks/lpvds_lib_arithmetic.py [--data builtin:thesis3d]
    [--methods lpvds-pqlf,seds] [--n-per-dim 20] [--grow 0.5]

Fits each method on the data, exports it with :func:`stableds.formats.lpvds_yaml_text` and
evaluates both fields on a ``n_per_dim``^d grid over the demonstrations' bounding box grown by
``grow`` widths on every side (:func:`stableds.metrics.grid_starts`, the grid of the
convergence metric): stableds' ``predict`` of the model read back from the YAML, and
:func:`stableds.formats.lpvds_lib_predict` (lpvDS-lib's arithmetic: densities without
logarithms, equal weights where their sum is below 1e-100). Prints the share of grid points in
lpvDS-lib's fallback region and the shares where lpvDS-lib's field differs from stableds' field
of the written file and of the fitted model by more than 1e-6 of the local speed (plus 1e-9 of
the demonstrations' median speed), for the default export and for ``far_field=True``, and how
much the written file's field moved from the model's on the data.
"""

from __future__ import annotations

import argparse
import warnings

import numpy as np

from stableds.data import load_data
from stableds.formats import (
    lpvds_lib_predict,
    lpvds_lib_weights,
    lpvds_yaml_text,
    model_from_lpvds_yaml,
)
from stableds.methods import make_model
from stableds.metrics import grid_starts


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default="builtin:thesis3d")
    parser.add_argument("--methods", default="lpvds-pqlf,seds")
    parser.add_argument("--n-per-dim", type=int, default=20)
    parser.add_argument("--grow", type=float, default=0.5)
    args = parser.parse_args()
    demos = load_data(args.data)
    X = grid_starts(demos, n_per_dim=args.n_per_dim, grow=args.grow)
    print(f"{args.data}: {len(X)} grid points, box grown by {args.grow} widths")
    print("| method | export | K in file | fallback region | lpvDS-lib ≠ file | "
          "lpvDS-lib ≠ model | "
          "max rel. change on data |")
    print("|---|---|---|---|---|---|---|")
    atol = 1e-9 * float(np.median(np.linalg.norm(demos.X_dot, axis=1)))

    def share(a: np.ndarray, b: np.ndarray) -> float:
        return float(np.mean(np.linalg.norm(a - b, axis=1) > 1e-6 * np.linalg.norm(a, axis=1)
                             + atol))

    for method in args.methods.split(","):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model = make_model(method).fit(demos)
        for far in (False, True):
            text = lpvds_yaml_text(model, far_field=far)
            lib = lpvds_lib_predict(text, X)
            written = model_from_lpvds_yaml(text)
            on = model.predict(demos.X)
            change = np.linalg.norm(written.predict(demos.X) - on, axis=1) / np.maximum(
                np.linalg.norm(on, axis=1), atol)
            print(f"| {method} | {'far_field=True' if far else 'default'} | "
                  f"{len(written.weights_)} | {lpvds_lib_weights(text, X)[1].mean():.1%} | "
                  f"{share(written.predict(X), lib):.1%} | {share(model.predict(X), lib):.1%} | "
                  f"{change.max():.1e} |")


if __name__ == "__main__":
    main()
