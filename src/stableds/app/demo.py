"""The main job behind ``stableds demo``: learn the thesis' 3-D motion, prove it, show it.

Steps: load the built-in ``thesis3d`` demonstrations; fit the unconstrained GMR baseline and the
project's stable model; evaluate both; roll them out from the demo starts and from 20 new random
starts in the demos' bounding box; write the stable model, a metrics table and figures. The same
comparison runs on a built-in 2-D set, where the field, the Gaussians and the Lyapunov level sets
can be drawn.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ..data import load_builtin
from ..io import (
    check_output_folder,
    commit_folder,
    remove_folder,
    save,
    save_figure,
    staging_folder,
    write_text,
)
from ..methods import make_model
from ..metrics import evaluate
from ..plotting import plot_comparison, plot_trajectories_3d
from ..rollout import Hold, MovingTarget, Push, rollout

STABLE_METHOD = "seds"
BASELINE = "gmr"
N_NEW_STARTS = 20


def _new_starts(demos, n: int, seed: int) -> np.ndarray:
    lo, hi = demos.bounding_box()
    return np.random.default_rng(seed).uniform(lo, hi, size=(n, demos.n_dims))


def run_demo(out: Path, *, progress: Callable[[str], None] = lambda _m: None,
             overwrite: bool = False, seed: int = 0) -> list[str]:
    """Run the demo into folder ``out`` and return the names of the files written.

    The files are written into a staging folder beside ``out`` (:func:`stableds.io.
    staging_folder`) that replaces ``out`` once complete (:func:`stableds.io.commit_folder`):
    an interrupted or failed run leaves the old folder as it was, and ``overwrite`` (``--force``)
    replaces its whole content, so no file of an earlier run stays beside the new ones.
    """
    target = check_output_folder(out, overwrite)  # before the work
    stage = staging_folder(target)
    try:
        written = _run_demo(stage, progress, seed)
        commit_folder(stage, target)
    except BaseException:
        remove_folder(stage)
        raise
    return written


def _run_demo(out: Path, progress: Callable[[str], None], seed: int) -> list[str]:
    overwrite = True  # ``out`` is the run's own staging folder
    written: list[str] = []

    def keep(path: Path) -> None:
        written.append(path.name)

    demos = load_builtin("thesis3d")
    progress(f"thesis3d: {demos.n_demos} demos, {demos.n_samples} points, target "
             f"{demos.attractor.tolist()}")
    models, metrics = {}, {}
    for method in (BASELINE, STABLE_METHOD):
        progress(f"fitting {method} ...")
        models[method] = make_model(method, random_state=seed).fit(demos)
        progress(f"evaluating {method} (demo starts and a grid of starts) ...")
        metrics[method] = evaluate(models[method], demos)
        cert = models[method].stability_certificate()
        metrics[method]["certificate_holds"] = bool(cert.holds)
        metrics[method]["n_components"] = int(models[method].n_components_)
    stable = models[STABLE_METHOD]
    keep(save(stable, out / "model.json", overwrite=overwrite))

    starts = np.vstack([demos.starts, _new_starts(demos, N_NEW_STARTS, seed)])
    runs = {m: rollout(models[m], starts) for m in models}
    for m, run in runs.items():
        metrics[m]["new_starts_converged_fraction"] = float(
            np.mean(run.converged[demos.n_demos:]))
    keep(write_text(out / "metrics.json", json.dumps(metrics, indent=2, sort_keys=True),
                    overwrite=overwrite))
    keep(write_text(out / "metrics.md", _table(metrics), overwrite=overwrite))

    for m, run in runs.items():
        done = int(np.sum(run.converged))
        fig = plot_trajectories_3d(
            demos, run.positions, attractor=demos.attractor,
            title=f"{m.upper()}: {done}/{len(starts)} runs reach the target "
                  f"({demos.n_demos} demo starts + {N_NEW_STARTS} new)")
        path = out / f"reproductions_{m}_3d.png"
        save_figure(fig, path, overwrite=overwrite)
        keep(path)

    progress("2-D comparison on builtin:sshape2d ...")
    path_2d, demos_2d, stable_2d = _comparison_2d(out, seed, overwrite)
    keep(path_2d)
    progress("perturbations: push, hold, moving target ...")
    keep(_perturbations_2d(out, demos_2d, stable_2d, overwrite))
    progress("pose (position + orientation) on builtin:pose6d ...")
    pose_metrics, pose_files = _pose(out, overwrite)
    metrics["pose"] = pose_metrics
    written += pose_files
    keep(write_text(out / "metrics.json", json.dumps(metrics, indent=2, sort_keys=True),
                    overwrite=True))
    return list(dict.fromkeys(written))


def _comparison_2d(out: Path, seed: int, overwrite: bool) -> tuple[Path, Any, Any]:
    demos = load_builtin("sshape2d")
    models = {m: make_model(m, random_state=seed).fit(demos) for m in (BASELINE, STABLE_METHOD)}
    grid = _new_starts(demos, 12, seed + 1)
    repro = {m: rollout(mod, np.vstack([demos.starts, grid])).positions
             for m, mod in models.items()}
    fig = plot_comparison(models, demos, repro, titles={
        BASELINE: "GMR (no stability guarantee)",
        STABLE_METHOD: "SEDS (certified: V̇ < 0 everywhere)",
    })
    path = out / "gmr_vs_seds_2d.png"
    save_figure(fig, path, overwrite=overwrite)
    return path, demos, models[STABLE_METHOD]


def _perturbations_2d(out: Path, demos: Any, model: Any, overwrite: bool) -> Path:
    """One stable 2-D model under each kind of perturbation."""
    from ..plotting import plot_perturbations

    start = demos.starts[0]
    span = float(np.linalg.norm(start - demos.attractor))
    cases = {
        "push": [Push(time=1.0, offset=[0.3 * span, -0.2 * span])],
        "hold": [Hold(start=1.0, duration=1.5)],
        "moving target": [MovingTarget(start=0.5, duration=1.0, offset=[0.25 * span, 0.0])],
    }
    runs = {name: (rollout(model, start, perturbations=p), p) for name, p in cases.items()}
    path = out / "perturbations_2d.png"
    save_figure(plot_perturbations(model, demos, runs), path, overwrite=overwrite)
    return path


def _pose(out: Path, overwrite: bool) -> tuple[dict, list[str]]:
    from ..plotting import plot_pose_model

    demos = load_builtin("pose6d")
    model = make_model("pose").fit(demos)
    metrics = evaluate(model, demos)
    metrics["certificate_holds"] = bool(model.stability_certificate().holds)
    save(model, out / "pose_model.json", overwrite=overwrite)
    run = rollout(model, demos.starts)
    fig = plot_pose_model(model, demos, reproductions=run.positions,
                          title=f"pose DS: {int(np.sum(run.converged))}/{len(run.status)} "
                                "reach position and orientation")
    path = out / "pose_6d.png"
    save_figure(fig, path, overwrite=overwrite)
    return metrics, ["pose_model.json", path.name]


def _table(metrics: dict) -> str:
    keys = ["rmse", "edot", "dtwd", "final_distance", "converged_fraction",
            "grid_converged_fraction", "new_starts_converged_fraction", "n_components",
            "certificate_holds"]
    methods = list(metrics)
    lines = ["| metric | " + " | ".join(methods) + " |",
             "|---|" + "---|" * len(methods)]
    for key in keys:
        cells = []
        for m in methods:
            v = metrics[m].get(key)
            cells.append(f"{v:.4g}" if isinstance(v, float) else str(v))
        lines.append(f"| {key} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
