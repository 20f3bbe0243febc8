"""Choose SEDS' number of Gaussians with scikit-learn's GridSearchCV.

Every stableds model is a scikit-learn estimator (``get_params``/``set_params``, ``clone``,
``fit(X, y)`` with positions X and velocities y, ``score`` = the velocity R²), so the usual
model-selection tools apply. Two things are specific to demonstrations:

* **A time-aware split.** Samples of one trajectory are strongly correlated in time: a
  K-fold split of the stacked samples would train on most of every demonstration and test on
  the samples in between, which rewards memorizing the trajectories. ``GroupKFold`` with the
  demonstration index as the group (``Demonstrations.demo_ids``) keeps every demonstration
  whole: each fold is scored on demonstrations it never saw.
* **The attractor.** Stacked arrays carry no demonstration ends to infer the target from, so
  it is passed as a fit parameter, which the search hands to every fit. (Without the
  demonstrations' times the default stability margin estimates their duration from the data's
  scales, see ``stableds.ds.base.duration_margin``.)

Run it as ``python examples/grid_search_seds.py``; it prints the cross-validated score of
each K and the chosen one, and draws the score against K beside the chosen model's field
(``grid_search_seds.png`` in ``$STABLEDS_EXAMPLES_OUT``, default the current folder).
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import matplotlib.pyplot as plt
from sklearn.model_selection import GridSearchCV, GroupKFold

from stableds import SEDS, load_data
from stableds.data import length_unit
from stableds.demos import subsample
from stableds.plotting import plot_model


def main() -> GridSearchCV:
    demos = subsample(load_data("builtin:sshape2d"), 8)  # 6 demos x 50 samples
    X, y, groups = demos.X, demos.X_dot, demos.demo_ids

    # A short iteration budget keeps the example fast (13 fits); the grid is what matters.
    search = GridSearchCV(SEDS(max_iter=150), {"n_components": [1, 2, 3, 4]},
                          cv=GroupKFold(n_splits=3))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # max_iter is low on purpose
        search.fit(X, y, groups=groups, attractor=demos.attractor)

    print(f"{demos.n_demos} demonstrations, {len(X)} samples, 3 folds of whole demos")
    print("K   velocity R² (mean ± std over folds)")
    results = search.cv_results_
    for k, mean, std in zip(results["param_n_components"], results["mean_test_score"],
                            results["std_test_score"], strict=True):
        print(f"{k:<3} {mean:.3f} ± {std:.3f}")
    best = search.best_estimator_
    print(f"best: {best!r}; its certificate holds: {best.stability_certificate().holds}; "
          f"R² on all demos {best.score(demos):.3f}")

    out = Path(os.environ.get("STABLEDS_EXAMPLES_OUT", "."))
    out.mkdir(parents=True, exist_ok=True)
    fig, (ax_score, ax_field) = plt.subplots(1, 2, figsize=(10, 4.2))
    ks = [int(k) for k in results["param_n_components"]]
    ax_score.errorbar(ks, results["mean_test_score"], yerr=results["std_test_score"],
                      marker="o", capsize=4)
    ax_score.set(xlabel="number of Gaussians K", ylabel="velocity R² on held-out demos",
                 xticks=ks, title="GridSearchCV, GroupKFold(3) by demo")
    plot_model(best, demos, ax=ax_field, title=f"chosen: K = {best.n_components}",
               unit=length_unit(demos.name))
    fig.tight_layout()
    fig.savefig(out / "grid_search_seds.png", dpi=110)
    print(f"wrote {out / 'grid_search_seds.png'}")
    return search


if __name__ == "__main__":
    main()
