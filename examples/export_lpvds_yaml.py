"""Export a learned LPV-DS to the lpvDS-lib YAML layout and read it back.

lpvDS-lib is the C++ runtime that evaluates LPV-DS models on robots; its YAML file holds the
mixture (priors, means, covariances), the matrices A_k and the attractor
(:mod:`stableds.formats`). An LPV-DS fitted to the built-in 2-D ``sshape2d`` set is written
with :func:`stableds.formats.export_lpvds_yaml`, loaded back with
:func:`stableds.formats.load_lpvds_yaml` (the certificate is recomputed from the file's
parameters) and compared with the original on a grid around the demonstrations. The figure
shows both fields.
"""

import os
from pathlib import Path

import numpy as np

import stableds
from stableds.formats import export_lpvds_yaml, load_lpvds_yaml
from stableds.metrics import grid_starts
from stableds.plotting import plot_comparison

out = Path(os.environ.get("STABLEDS_EXAMPLES_OUT", "."))
out.mkdir(parents=True, exist_ok=True)

demos = stableds.demos.subsample(stableds.load_builtin("sshape2d"), 4)
# off_data="mixture": lpvDS-lib's file holds the mixture only, not the default off-data blend.
model = stableds.LPVDS(constraint="pqlf", off_data="mixture", random_state=0).fit(demos)
path = export_lpvds_yaml(model, out / "sshape2d_lpvds.yml", name="sshape2d",
                         x0_all=demos.starts, dt=float(np.median(np.diff(demos.times[0]))),
                         overwrite=True)
print(f"wrote {path}:")
for line in path.read_text().splitlines()[:4]:
    print("   ", line if len(line) <= 76 else line[:72] + " ...")

loaded = load_lpvds_yaml(path)
grid = grid_starts(demos, n_per_dim=25)
diff = np.max(np.abs(loaded.predict(grid) - model.predict(grid)))
print(f"{loaded.n_components_} components read back; certificate holds: "
      f"{loaded.stability_certificate().holds}; largest velocity difference on a 25 x 25 grid: "
      f"{diff:.3g}")

paths = {name: stableds.rollout(m, demos.starts).positions
         for name, m in (("fitted", model), ("read from YAML", loaded))}
fig = plot_comparison({"fitted": model, "read from YAML": loaded}, demos, paths)
fig.savefig(out / "export_lpvds_yaml.png", dpi=100)
print(f"wrote {out / 'export_lpvds_yaml.png'}")
