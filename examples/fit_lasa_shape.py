"""Fit, evaluate and plot a LASA handwriting shape.

GMR (the unconstrained baseline) and LPV-DS with a P-QLF certificate learn the ``Sshape`` of
the LASA handwriting dataset (positions in mm, attractor at the origin). Both are scored on
the demonstrations with :func:`stableds.metrics.evaluate` (velocity RMSE in mm/s, ė
dimensionless, arrival within 3x the longest demo's duration) and drawn side by side: learned
streamlines, Gaussians, the Lyapunov level sets of the certified model, and its reproductions
from the demo starts.

Needs the ``lasa`` extra (``pip install "stableds[lasa]"``).
"""

import os
from pathlib import Path

import stableds
from stableds.plotting import plot_comparison

out = Path(os.environ.get("STABLEDS_EXAMPLES_OUT", "."))
out.mkdir(parents=True, exist_ok=True)

demos = stableds.demos.subsample(stableds.load_lasa("Sshape"), 4)  # every 4th sample
models = {
    "GMR": stableds.GMRDS(n_components=6, random_state=0).fit(demos),
    "LPV-DS (P-QLF)": stableds.LPVDS(constraint="pqlf", random_state=0).fit(demos),
}
reproductions = {}
for name, model in models.items():
    scores = stableds.metrics.evaluate(model, demos)
    print(f"{name:15s} RMSE {scores['rmse']:.2f} mm/s   edot {scores['edot']:.3f}   "
          f"arrived within 3T {scores['converged_fraction']:.2f}   "
          f"certificate holds: {model.stability_certificate().holds}")
    reproductions[name] = stableds.rollout(model, demos.starts).positions

fig = plot_comparison(models, demos, reproductions, unit="mm")
fig.savefig(out / "fit_lasa_shape.png", dpi=110)
print(f"wrote {out / 'fit_lasa_shape.png'}")
