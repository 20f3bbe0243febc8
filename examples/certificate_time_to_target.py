"""The stability certificate and its guaranteed time to target, against measured arrivals.

An LPV-DS with a P-QLF certificate is fitted to the built-in 2-D ``sshape2d`` set. Its
certificate proves that ``V(x) = (x − x*)ᵀ P (x − x*)`` decreases at a rate λ
(``V̇ ≤ −λV``), which bounds the time any start needs to come within a tolerance of the
attractor (:meth:`stableds.StabilityCertificate.time_to_reach`). Rollouts from the demo starts
and from a grid around the demonstrations measure the actual arrival times
(:func:`stableds.metrics.arrival_times`). Left: the distance to the attractor over time (log
axis). Right: each start's guaranteed arrival time against its measured one; every point lies
above the diagonal — the bound holds, and is conservative.
"""

import os
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

import stableds
from stableds.metrics import arrival_times, grid_starts, target_tolerance

out = Path(os.environ.get("STABLEDS_EXAMPLES_OUT", "."))
out.mkdir(parents=True, exist_ok=True)

demos = stableds.demos.subsample(stableds.load_builtin("sshape2d"), 4)
model = stableds.LPVDS(constraint="pqlf", random_state=0).fit(demos)
cert = model.stability_certificate()
print(cert.message)
print(f"guaranteed rate λ = {cert.rate:.3g} 1/s (V̇ ≤ −λV); the longest demo lasts "
      f"{demos.longest_duration:.2f} s")

tol = target_tolerance(demos)                      # 1% of the demos' bounding-box diagonal
starts = np.vstack([demos.starts, grid_starts(demos, n_per_dim=4)])
bound = cert.time_to_reach(starts, tol)            # seconds, one per start
run = stableds.rollout(model, starts, tol=tol, dt=0.01)
measured = arrival_times(run, tol)
print(f"tolerance {tol:.3g}: measured arrival {np.max(measured):.2f} s at most, "
      f"guaranteed {np.max(bound):.2f} s at most; every start within its bound: "
      f"{bool(np.all(measured <= bound))}")

fig = Figure(figsize=(11, 4.6), layout="constrained")
ax, ax_b = fig.subplots(1, 2, width_ratios=(1.5, 1))
for t, path in zip(run.times, run.positions, strict=True):
    ax.plot(t, np.linalg.norm(path - model.attractor_, axis=1), lw=1.1)
ax.axhline(tol, color="k", ls=":", lw=1.0, label=f"tolerance {tol:.3g}")
ax.set_yscale("log")
ax.set_xlabel("time [s]")
ax.set_ylabel("distance to the attractor ‖x − x*‖")
ax.set_title(f"{len(starts)} rollouts (demo starts and a 4 × 4 grid)")
ax.legend(handles=[Line2D([], [], color="0.3", lw=1.1, label="rollout from one start"),
                   *ax.get_legend_handles_labels()[0]], fontsize=8, loc="upper right")
ax.grid(alpha=0.3, which="both")

n_demo = len(demos.starts)
ax_b.loglog(measured[:n_demo], bound[:n_demo], "o", color="tab:red", label="demo starts")
ax_b.loglog(measured[n_demo:], bound[n_demo:], "s", color="tab:blue", ms=4,
            label="grid starts")
lim = [min(measured.min(), bound.min()) * 0.7, max(measured.max(), bound.max()) * 1.4]
ax_b.plot(lim, lim, color="0.4", lw=0.8, ls="--", label="bound = measured")
ax_b.set_xlim(lim)
ax_b.set_ylim(lim)
ax_b.set_xlabel("measured arrival time [s]")
ax_b.set_ylabel("guaranteed arrival time [s]")
ax_b.set_title(f"bound from λ = {cert.rate:.3g} 1/s")
ax_b.legend(fontsize=8, loc="lower right")
ax_b.grid(alpha=0.3, which="both")
fig.suptitle("LPV-DS (P-QLF) on sshape2d: guaranteed vs measured time to target")
fig.savefig(out / "certificate_time_to_target.png", dpi=110)
print(f"wrote {out / 'certificate_time_to_target.png'}")
