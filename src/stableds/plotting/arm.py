"""Figures of simulated arm runs (:class:`stableds.sim.ArmRun`), as in the results of the MSc
thesis "Robust Guidance of Robotic Manipulators based on Stable-Estimator for Dynamical Systems".

Every function takes a sequence of runs (or one run) and returns a
:class:`matplotlib.figure.Figure` built without pyplot. Runs keep one colour across all
figures (``tab10`` without its orange, which marks pushes); measured quantities are solid
lines and the desired ones (from the DS through inverse kinematics) dashed. A push window
(:attr:`ArmRun.push`) is shaded orange on the time plots and drawn orange on the paths; the
windows of the other perturbations (force, hold, moving target) are shaded grey and a state
jump (push@, :class:`~stableds.rollout.Push`) is a vertical dotted line.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = [
    "plot_arm_paths_3d",
    "plot_joint_angles",
    "plot_distance",
    "plot_tracking",
    "plot_orientation_error",
]

PUSH_COLOR = "tab:orange"
WINDOW_COLOR = "0.6"
_AXES = ("x", "y", "z")


def _figure(**kw: Any):
    from matplotlib.figure import Figure

    return Figure(**kw)


def _colors(n: int) -> list:
    from matplotlib import colormaps

    cmap = colormaps["tab10"]
    palette = [cmap(i) for i in range(cmap.N) if i != 1]  # orange is the push colour
    return [palette[i % len(palette)] for i in range(n)]


def _as_runs(runs: Any) -> list[Any]:
    """``runs`` as a non-empty list of run objects (one run is accepted as well)."""
    if hasattr(runs, "times") and hasattr(runs, "distance"):
        return [runs]
    if not isinstance(runs, Sequence) or isinstance(runs, str) or len(runs) == 0:
        raise ValueError(
            f"runs must be a non-empty sequence of stableds.sim.ArmRun; got {runs!r:.80}.")
    for i, run in enumerate(runs):
        if not (hasattr(run, "times") and hasattr(run, "distance")):
            raise TypeError(
                f"runs[{i}] must be a stableds.sim.ArmRun; got {type(run).__name__}.")
    return list(runs)


def _unit_label(unit: str | None) -> str:
    return f" [{unit}]" if unit else ""


def _legend_handles(runs: list[Any], colors: list, *, styles: bool = True) -> list:
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles = [Line2D([], [], color=c, lw=1.6, label=f"run {i + 1} ({_status(r)})")
               for i, (r, c) in enumerate(zip(runs, colors, strict=True))]
    if styles:
        handles += [Line2D([], [], color="0.3", lw=1.4, label="measured"),
                    Line2D([], [], color="0.3", lw=1.2, ls="--", label="desired")]
    if any(r.push is not None for r in runs):
        handles.append(Patch(color=PUSH_COLOR, alpha=0.3, label="push"))
    kinds = sorted({type(p).__name__ for r in runs for p in getattr(r, "perturbations", ())
                    if hasattr(p, "duration") and not hasattr(p, "force")})
    if kinds:
        handles.append(Patch(color=WINDOW_COLOR, alpha=0.3, label=", ".join(kinds).lower()))
    if any(not hasattr(p, "duration") for r in runs for p in getattr(r, "perturbations", ())):
        handles.append(Line2D([], [], color="0.2", ls=":", lw=1.2, label="jump (push@)"))
    return handles


def _status(run: Any) -> str:
    return str(getattr(run.status, "value", run.status))


def _shade_pushes(ax: Any, runs: list[Any]) -> None:
    seen = set()
    for run in runs:
        push = run.push
        if push is None or (push.start, push.end) in seen:
            continue
        seen.add((push.start, push.end))
        ax.axvspan(push.start, push.end, color=PUSH_COLOR, alpha=0.25, lw=0)
    for run in runs:
        for p in getattr(run, "perturbations", ()):
            if p is run.push or hasattr(p, "force"):
                continue
            key = (type(p).__name__, p.start if hasattr(p, "start") else p.time, p.end)
            if key in seen:
                continue
            seen.add(key)
            if hasattr(p, "duration") and p.duration > 0:
                ax.axvspan(p.start, p.end, color=WINDOW_COLOR, alpha=0.2, lw=0)
            else:
                ax.axvline(key[1], color="0.2", ls=":", lw=1.2)


def _push_mask(run: Any) -> np.ndarray | None:
    if run.push is None:
        return None
    mask = (run.times >= run.push.start) & (run.times < run.push.end)
    return mask if mask.any() else None


def plot_arm_paths_3d(runs: Any, *, unit: str | None = None, title: str | None = None,
                      show_desired: bool = True):
    """End-effector paths of several runs in 3-D, with their starts and the target.

    Parameters
    ----------
    runs : sequence of ArmRun (or one ArmRun)
    unit : str, optional
        Length unit for the axis labels (``"cm"`` for the thesis arm, ``"m"`` for the Panda).
    title : str, optional
    show_desired : bool, default True
        Also draw the desired paths (dashed).

    Returns
    -------
    matplotlib.figure.Figure

    Raises
    ------
    ValueError, TypeError
        ``runs`` is empty or holds something other than runs.
    """
    runs = _as_runs(runs)
    colors = _colors(len(runs))
    fig = _figure(figsize=(7.2, 6.2), layout="constrained")
    ax = fig.add_subplot(projection="3d")
    for run, color in zip(runs, colors, strict=True):
        p = run.ee_measured
        ax.plot(*p.T, color=color, lw=1.6)
        if show_desired:
            ax.plot(*run.ee_desired.T, color=color, lw=1.0, ls="--")
        mask = _push_mask(run)
        if mask is not None:
            ax.plot(*p[mask].T, color=PUSH_COLOR, lw=2.6)
        ax.scatter(*p[0], color=color, s=36, marker="o", edgecolors="k", linewidths=0.5)
    target = runs[0].target
    ax.scatter(*target, color="k", marker="*", s=180, label="target", depthshade=False)
    from matplotlib.lines import Line2D
    handles = _legend_handles(runs, colors, styles=show_desired)
    handles += [Line2D([], [], color="0.5", marker="o", ls="", markeredgecolor="k",
                       label="starts"),
                Line2D([], [], color="k", marker="*", ls="", ms=12, label="target")]
    ax.legend(handles=handles, loc="upper left", fontsize=7)
    u = _unit_label(unit)
    ax.set_xlabel(f"x{u}")
    ax.set_ylabel(f"y{u}")
    ax.set_zlabel(f"z{u}")
    _equal_3d(ax, np.vstack([r.ee_measured for r in runs] + [target[None, :]]))
    ax.set_title(title or f"end-effector paths ({runs[0].arm}, {len(runs)} run(s))")
    return fig


def _equal_3d(ax: Any, points: np.ndarray) -> None:
    """Equal scale on the three axes (cubic box around ``points``)."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    centre, half = 0.5 * (lo + hi), 0.55 * float(np.max(hi - lo))
    half = half if half > 0 else 1.0
    for setter, c in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), centre, strict=True):
        setter(c - half, c + half)
    ax.set_box_aspect((1, 1, 1))


def plot_joint_angles(runs: Any, *, title: str | None = None, show_limits: bool = True):
    """Measured (solid) and desired (dashed) joint angles over time, one panel per joint.

    Parameters
    ----------
    runs : sequence of ArmRun (or one ArmRun)
    title : str, optional
    show_limits : bool, default True
        Draw a joint's limits (dotted) when a run comes within 0.2 rad of them.

    Returns
    -------
    matplotlib.figure.Figure
    """
    runs = _as_runs(runs)
    colors = _colors(len(runs))
    n = runs[0].q.shape[1]
    cols = 1 if n <= 3 else 2
    rows = int(np.ceil(n / cols))
    fig = _figure(figsize=(7.5 if cols == 1 else 10.5, 1.9 * rows + 0.9), layout="constrained")
    axes = [fig.add_subplot(rows, cols, j + 1) for j in range(n)]
    for j, ax in enumerate(axes):
        for run, color in zip(runs, colors, strict=True):
            ax.plot(run.times, run.q[:, j], color=color, lw=1.4)
            ax.plot(run.times, run.q_desired[:, j], color=color, lw=1.0, ls="--")
        if show_limits:
            _draw_limits(ax, runs, j)
        _shade_pushes(ax, runs)
        ax.set_ylabel(f"q{j + 1} [rad]")
        ax.grid(alpha=0.3)
        if j >= n - cols:
            ax.set_xlabel("time [s]")
    handles = _legend_handles(runs, colors)
    if n % cols:  # an empty cell at the end of the grid holds the legend
        spare = fig.add_subplot(rows, cols, n + 1)
        spare.set_axis_off()
        spare.legend(handles=handles, fontsize=8, loc="center")
    else:
        axes[0].legend(handles=handles, fontsize=7, loc="best")
    fig.suptitle(title or f"joint angles ({runs[0].arm})")
    return fig


def _draw_limits(ax: Any, runs: list[Any], j: int) -> None:
    low, high = runs[0].joint_limits[:, j]
    q_lo = min(float(r.q[:, j].min()) for r in runs)
    q_hi = max(float(r.q[:, j].max()) for r in runs)
    for limit, near in ((low, q_lo - low < 0.2), (high, high - q_hi < 0.2)):
        if near:
            ax.axhline(limit, color="tab:red", ls=":", lw=1.0)


def plot_distance(runs: Any, *, unit: str | None = None, title: str | None = None):
    """Distance of the end effector to the target over time (log scale).

    The stop tolerance of the runs is drawn as a horizontal line and push windows are shaded.

    Parameters
    ----------
    runs : sequence of ArmRun (or one ArmRun)
    unit : str, optional
        Length unit of the distance axis.
    title : str, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    runs = _as_runs(runs)
    colors = _colors(len(runs))
    fig = _figure(figsize=(7.5, 4.4), layout="constrained")
    ax = fig.add_subplot()
    for run, color in zip(runs, colors, strict=True):
        ax.plot(run.times, run.distance, color=color, lw=1.5)
        ax.plot(run.times[-1], run.distance[-1], "o", color=color, ms=4)
    _draw_tolerances(ax, sorted({float(r.tol) for r in runs}), unit)
    _shade_pushes(ax, runs)
    ax.set_yscale("log")
    ax.set_xlabel("time [s]")
    ax.set_ylabel(f"distance to target{_unit_label(unit)}")
    ax.grid(alpha=0.3, which="both")
    handles = _legend_handles(runs, colors, styles=False) + ax.get_legend_handles_labels()[0]
    ax.legend(handles=handles, fontsize=7, loc="best")
    ax.set_title(title or f"distance to target ({runs[0].arm})")
    return fig


def _draw_tolerances(ax: Any, tols: list[float], unit: str | None) -> None:
    for tol in tols:
        ax.axhline(tol, color="k", ls=":", lw=1.0,
                   label=f"tolerance {tol:g}{' ' + unit if unit else ''}")


def plot_tracking(runs: Any, *, unit: str | None = None, title: str | None = None):
    """Measured (solid) vs desired (dashed) end-effector position per axis over time.

    Parameters
    ----------
    runs : sequence of ArmRun (or one ArmRun)
    unit : str, optional
    title : str, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    runs = _as_runs(runs)
    colors = _colors(len(runs))
    fig = _figure(figsize=(7.5, 7.0), layout="constrained")
    axes = [fig.add_subplot(4, 1, i + 1) for i in range(4)]
    for i, ax in enumerate(axes[:3]):
        for run, color in zip(runs, colors, strict=True):
            ax.plot(run.times, run.ee_measured[:, i], color=color, lw=1.4)
            ax.plot(run.times, run.ee_desired[:, i], color=color, lw=1.0, ls="--")
        ax.axhline(runs[0].target[i], color="k", lw=0.8, ls=":")
        ax.set_ylabel(f"{_AXES[i]}{_unit_label(unit)}")
    for run, color in zip(runs, colors, strict=True):
        axes[3].plot(run.times, run.tracking_error, color=color, lw=1.2)
    axes[3].set_ylabel(f"‖measured − desired‖{_unit_label(unit)}", fontsize=8)
    axes[3].set_xlabel("time [s]")
    for ax in axes:
        _shade_pushes(ax, runs)
        ax.grid(alpha=0.3)
    from matplotlib.lines import Line2D

    handles = _legend_handles(runs, colors) + [Line2D([], [], color="k", lw=0.8, ls=":",
                                                      label="target")]
    axes[0].legend(handles=handles, fontsize=7, loc="best")
    fig.suptitle(title or f"end effector: measured vs desired ({runs[0].arm})")
    return fig


def plot_orientation_error(runs: Any, *, title: str | None = None):
    """Angle between the measured and the target orientation over time (log scale, rad).

    Parameters
    ----------
    runs : sequence of ArmRun (or one ArmRun)
        Pose runs (with ``orientation_error``).
    title : str, optional

    Returns
    -------
    matplotlib.figure.Figure

    Raises
    ------
    ValueError
        A run has no orientation (a position-only run).
    """
    runs = _as_runs(runs)
    for i, run in enumerate(runs):
        if run.orientation_error is None:
            raise ValueError(
                f"run {i + 1} has no orientation error (a position-only run); "
                "plot_orientation_error needs runs of a pose DS.")
    colors = _colors(len(runs))
    fig = _figure(figsize=(7.5, 4.4), layout="constrained")
    ax = fig.add_subplot()
    for run, color in zip(runs, colors, strict=True):
        # an exact 0 (start at the target orientation) cannot be drawn on a log axis
        ax.plot(run.times, np.maximum(run.orientation_error, 1e-6), color=color, lw=1.5)
    tols = sorted({float(r.angle_tol) for r in runs if r.angle_tol is not None})
    _draw_tolerances(ax, tols, "rad")
    _shade_pushes(ax, runs)
    ax.set_yscale("log")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("orientation error [rad]")
    ax.grid(alpha=0.3, which="both")
    handles = _legend_handles(runs, colors, styles=False) + ax.get_legend_handles_labels()[0]
    ax.legend(handles=handles, fontsize=7, loc="best")
    ax.set_title(title or f"orientation error to the target ({runs[0].arm})")
    return fig
