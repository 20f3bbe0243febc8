"""GMR against the certified models on LASA shapes: the figure the seeds predict.

Run: python benchmarks/gmr_vs_stable_lasa.py --shapes Sshape,Snake -o benchmarks/figures
Writes one PNG per shape (GMR | SEDS | LPV-DS P-QLF) and prints how many reproductions from
the demo starts and from the 10 x 10 grid reach the target.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import stableds
from stableds.io import save_figure
from stableds.methods import make_model
from stableds.metrics import grid_convergence
from stableds.plotting import plot_comparison

METHODS = ("gmr", "seds", "lpvds-pqlf")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--shapes", default="Sshape")
    parser.add_argument("-o", "--output", default="benchmarks/figures")
    args = parser.parse_args()
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    print(f"{'shape':<12} {'method':<12} {'demo starts':>12} {'grid':>6}")
    for shape in args.shapes.split(","):
        demos = stableds.load_lasa(shape, subsample=2)
        models = {m: make_model(m).fit(demos) for m in METHODS}
        runs = {m: stableds.rollout(model, demos.starts, dt=demos.dt)
                for m, model in models.items()}
        titles = {}
        for m, model in models.items():
            grid, _ = grid_convergence(model, demos)
            done = int(np.sum(runs[m].converged))
            titles[m] = f"{m}: {done}/{demos.n_demos} demos, grid {grid:.0%}"
            print(f"{shape:<12} {m:<12} {done:>9}/{demos.n_demos} {grid:>6.0%}")
        fig = plot_comparison(models, demos, {m: r.positions for m, r in runs.items()},
                              titles=titles)
        save_figure(fig, out / f"lasa_{shape}_gmr_vs_stable.png", overwrite=True, dpi=80)


if __name__ == "__main__":
    main()
