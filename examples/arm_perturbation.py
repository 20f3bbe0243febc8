"""A simulated arm driven by a learned DS, pushed off its path, recovers.

An LPV-DS learned from the built-in 3-D ``thesis3d`` set (nine demonstrations in cm, from the
MSc thesis "Robust Guidance of Robotic Manipulators based on Stable-Estimator for Dynamical
Systems") generates the desired end-effector motion of the thesis' 3-joint arm
(:class:`stableds.sim.ThesisArm`) under a computed-torque controller. At t = 1 s a 30 N push
(:class:`stableds.rollout.Wrench`) acts on the end effector for 0.2 s; the DS replans from
wherever the arm is and it still reaches the target. Figures: the end-effector path in 3-D and
the distance to the target over time (cm, log axis; the push shaded).

Needs the ``robot`` extra (``pip install "stableds[robot]"``).
"""

import os
from pathlib import Path

import stableds
from stableds.plotting import plot_arm_paths_3d, plot_distance
from stableds.rollout import Wrench
from stableds.sim import ThesisArm, simulate_arm

out = Path(os.environ.get("STABLEDS_EXAMPLES_OUT", "."))
out.mkdir(parents=True, exist_ok=True)

demos = stableds.demos.subsample(stableds.load_builtin("thesis3d"), 4)
model = stableds.LPVDS(constraint="pqlf", random_state=0).fit(demos)
print(model.stability_certificate().message)

arm = ThesisArm()
push = Wrench(start=1.0, duration=0.2, force=[0.0, 30.0, 0.0])   # N, base frame
run = simulate_arm(model, arm, demos.starts[0], dt=2e-3, t_max=8.0, perturbations=[push])
print(f"{run.status.value} after {run.times[-1]:.2f} s, final distance "
      f"{run.distance[-1]:.3g} cm (tolerance {run.tol:g} cm)")

plot_arm_paths_3d([run], unit="cm").savefig(out / "arm_perturbation_paths.png", dpi=100)
plot_distance([run], unit="cm").savefig(out / "arm_perturbation_distance.png", dpi=100)
print(f"wrote {out / 'arm_perturbation_paths.png'} and {out / 'arm_perturbation_distance.png'}")
