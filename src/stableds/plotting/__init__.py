"""Figures of models, demonstrations and rollouts (the only module that imports matplotlib).

Every function builds a :class:`matplotlib.figure.Figure` without pyplot, so it works with no
display; save it with ``fig.savefig(path)``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ..demos import Demonstrations
from ..math.lyapunov import lyapunov_derivative, lyapunov_value
from ..metrics import METRIC_UNITS
from .arm import (
    plot_arm_paths_3d,
    plot_distance,
    plot_joint_angles,
    plot_orientation_error,
    plot_tracking,
)

__all__ = [
    "plot_model",
    "plot_comparison",
    "plot_rollout",
    "plot_pose_model",
    "plot_pose_errors",
    "plot_perturbations",
    "plot_trajectories_3d",
    "grid_bounds",
    "axis_label",
    "plot_field_grid",
    "plot_metric_boxes",
    "plot_arm_paths_3d",
    "plot_joint_angles",
    "plot_distance",
    "plot_tracking",
    "plot_orientation_error",
]

DEMO_STYLE = {"color": "0.15", "lw": 1.0, "ls": "--"}
REPRO_STYLE = {"color": "tab:red", "lw": 1.6}
STREAM_COLOR = "#4a78b0"
LEVEL_COLOR = "tab:green"
DECREASE_COLOR, INCREASE_COLOR = "#e8f4e8", "#f9d6d5"
#: Box plots switch to a log axis when a metric's positive values span this many decades.
LOG_DECADES = 2.0
_SUBSCRIPTS = "₁₂₃₄₅₆₇₈₉"


def _figure(**kw: Any):
    from matplotlib.figure import Figure

    return Figure(**kw)


def _unit(unit: str | None, demos: Any = None) -> str | None:
    """``unit``, else the demonstrations' own length unit (given with a file), else that
    of the named dataset ``demos`` comes from."""
    if unit is not None or demos is None:
        return unit
    if getattr(demos, "length_unit", None) is not None:
        return demos.length_unit
    from ..data import length_unit

    return length_unit(getattr(demos, "name", None))


def _bracket(unit: str | None) -> str:
    return f" [{unit}]" if unit else ""


def axis_label(i: int, unit: str | None = None) -> str:
    """Label of coordinate ``i`` (0-based): ``"x₁ [mm]"``, or ``"x₁"`` without a unit."""
    sub = _SUBSCRIPTS[i] if i < len(_SUBSCRIPTS) else f"_{i + 1}"
    return f"x{sub}{_bracket(unit)}"


def grid_bounds(demos: Demonstrations | None, model: Any = None, *,
                paths: Sequence[np.ndarray] = (), grow: float = 0.5) -> np.ndarray:
    """Plot limits ``(d, 2)``: the box of the demos (else of ``paths`` and the attractor, else of
    the model's Gaussians) grown by ``grow`` × its width per side, as the grid of starts in
    :func:`stableds.metrics.grid_starts`."""
    from ..metrics import grown_box

    if demos is not None:
        lo, hi = demos.bounding_box()
    else:
        pts = np.vstack([*(p[:, : model.attractor_.shape[0]] for p in paths),
                         *(() if paths else (model.means_,)), model.attractor_[None, :]])
        lo, hi = pts.min(axis=0), pts.max(axis=0)
    return np.stack(grown_box(lo, hi, grow), axis=1)


def _certificate(model: Any):
    try:
        cert = model.stability_certificate()
    except (AttributeError, NotImplementedError):
        return None
    if getattr(cert, "P", None) is None and not callable(getattr(model, "lyapunov", None)):
        return None
    return cert if cert.kind != "none" else None


def _lyapunov_on(model: Any, cert: Any, pts: np.ndarray, vel: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """V and V̇ at points: the model's own ``lyapunov(X) -> (V, V̇)`` when it has one (a
    non-quadratic V, e.g. :class:`~stableds.ds.diffeo.DiffeoDS`), else the certificate's
    quadratic (x − x*)ᵀP(x − x*)."""
    own = getattr(model, "lyapunov", None)
    if callable(own):
        return own(pts)
    target = model.attractor_
    return (lyapunov_value(pts, target, cert.P),
            lyapunov_derivative(pts, vel, target, cert.P))


def _draw_field_2d(ax: Any, model: Any, bounds: np.ndarray, density: int) -> None:
    """Streamlines, and for a certified model V's level sets and the sign of V̇."""
    xs = np.linspace(*bounds[0], density)
    ys = np.linspace(*bounds[1], density)
    gx, gy = np.meshgrid(xs, ys)
    pts = np.c_[gx.ravel(), gy.ravel()]
    vel = model.predict(pts)
    ax.streamplot(xs, ys, vel[:, 0].reshape(gx.shape), vel[:, 1].reshape(gx.shape),
                  color=STREAM_COLOR, density=1.3, linewidth=0.6, arrowsize=0.7)
    # streamlines, contours and filled regions have no legend entry of their own: an empty
    # labelled artist of the same look stands for each (it draws nothing)
    ax.plot([], [], color=STREAM_COLOR, lw=0.8, marker=">", ms=4, label="streamlines of f")
    cert = _certificate(model)
    if cert is None:
        return
    V, V_dot = (v.reshape(gx.shape) for v in _lyapunov_on(model, cert, pts, vel))
    ax.contourf(gx, gy, np.sign(V_dot), levels=[-1.5, 0.0, 1.5],
                colors=[DECREASE_COLOR, INCREASE_COLOR], alpha=0.55, zorder=0)
    levels = np.quantile(V, [0.01, 0.03, 0.08, 0.15, 0.3, 0.5])
    ax.contour(gx, gy, V, levels=np.unique(levels), colors=LEVEL_COLOR, linewidths=0.6,
               alpha=0.8)
    ax.plot([], [], color=LEVEL_COLOR, lw=0.8, label="Lyapunov level sets of V")
    for color, label, present in ((DECREASE_COLOR, "V̇ < 0", np.any(V_dot < 0)),
                                  (INCREASE_COLOR, "V̇ > 0", np.any(V_dot > 0))):
        if present:
            ax.fill([], [], fc=color, ec="0.7", label=label)


def _draw_gaussians_2d(ax: Any, model: Any) -> None:
    """The learned Gaussians as 2σ ellipses with their means."""
    from matplotlib.patches import Ellipse

    means = getattr(model, "means_", None)
    covs = getattr(model, "covariances_", None)
    if means is None or covs is None or means.shape[1] != 2:
        return
    n = int(getattr(model, "n_components_", len(means)))   # learned ones (SEDS's far field last)
    colors = _component_colors(n)
    for k, (mu, cov) in enumerate(zip(means[:n], covs[:n], strict=True)):
        w, V = np.linalg.eigh(cov)
        angle = np.degrees(np.arctan2(V[1, 1], V[0, 1]))
        ell = Ellipse(mu, 4 * np.sqrt(w[1]), 4 * np.sqrt(w[0]), angle=angle, fill=False,
                      ec=colors[k], lw=1.2, label="Gaussians (2σ, + mean)" if k == 0 else None)
        ax.add_patch(ell)
        ax.plot(*mu, "+", color=colors[k], ms=6)


def _component_colors(n: int) -> list:
    from matplotlib import colormaps

    cmap = colormaps["tab10" if n <= 10 else "tab20"]
    return [cmap(k % cmap.N) for k in range(n)]


def _draw_demos_2d(ax: Any, demos: Demonstrations | None, labels: np.ndarray | None) -> None:
    if demos is None:
        return
    if labels is not None and len(labels) == demos.n_samples:
        X = demos.X
        colors = np.array(_component_colors(int(labels.max()) + 1))
        ax.scatter(X[:, 0], X[:, 1], c=colors[labels], s=4, alpha=0.7, lw=0,
                   label="demo points (by component)")
    for k, p in enumerate(demos.positions):
        ax.plot(p[:, 0], p[:, 1], **DEMO_STYLE, label="demonstrations" if k == 0 else None)


def _draw_reproductions_2d(ax: Any, reproductions: Sequence[np.ndarray] | None) -> None:
    for k, path in enumerate(reproductions or ()):
        ax.plot(path[:, 0], path[:, 1], **REPRO_STYLE, label="reproductions" if k == 0 else None)
        ax.plot(*path[0], "o", color="tab:red", ms=3, label="starts" if k == 0 else None)


def plot_model(model: Any, demos: Demonstrations | None = None, *,
               reproductions: Sequence[np.ndarray] | None = None, title: str | None = None,
               bounds: np.ndarray | None = None, density: int = 60,
               show_components: bool = True, labels: np.ndarray | None = None, ax: Any = None,
               unit: str | None = None, legend: bool = True):
    """The learned field with demonstrations and reproductions.

    2-D: streamlines of f, Gaussian components (2σ ellipses), and — for a model with a
    certificate — Lyapunov level sets of V and the sign of V̇ (green: V̇ < 0, red: V̇ > 0),
    each named in the legend; V is the model's own ``lyapunov(X)`` when it has one (curved
    level sets of a diffeomorphic model), else the certificate's quadratic. 3-D and above:
    demos and reproductions in 3-D (first three coordinates).

    Parameters
    ----------
    model : fitted DynamicalSystem
    demos : Demonstrations, optional
    reproductions : sequence of ndarray (T_i, d), optional
    labels : ndarray (n_samples,), optional
        Component of each demo point, to colour the points by component.
    unit : str, optional
        Length unit of the axes (``"mm"``); by default the unit of the named dataset
        ``demos`` comes from (:func:`stableds.data.length_unit`), else none.
    legend : bool, default True
        Draw the legend (beside the axes).

    Returns
    -------
    matplotlib.figure.Figure
    """
    unit = _unit(unit, demos)
    d = model.attractor_.shape[0]
    if d == 1:
        return _plot_model_1d(model, demos, reproductions, title, unit)
    if d != 2:
        if d > 3:
            title = f"{title or type(model).__name__} (first 3 of {d} coordinates)"
        return plot_trajectories_3d(demos, reproductions, attractor=model.attractor_, title=title,
                                    unit=unit)
    fig = None
    if ax is None:
        fig = _figure(figsize=(8.2, 5.6), layout="constrained")
        ax = fig.add_subplot()
    bounds = grid_bounds(demos, model) if bounds is None else bounds
    _draw_field_2d(ax, model, bounds, density)
    if show_components:
        _draw_gaussians_2d(ax, model)
    _draw_demos_2d(ax, demos, labels)
    _draw_reproductions_2d(ax, reproductions)
    ax.plot(*model.attractor_, "k*", ms=12, label="attractor")
    ax.set_xlim(*bounds[0])
    ax.set_ylim(*bounds[1])
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel(axis_label(0, unit))
    ax.set_ylabel(axis_label(1, unit))
    ax.set_title(title or type(model).__name__)
    if legend:
        ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0),
                  fontsize=7, borderaxespad=0.0)
    return fig if fig is not None else ax.figure


def _plot_model_1d(model: Any, demos: Demonstrations | None,
                   reproductions: Sequence[np.ndarray] | None, title: str | None,
                   unit: str | None = None):
    """1-D: the field f(x) with the demonstrated (x, ẋ), and x against time."""
    fig = _figure(figsize=(9.6, 4.2), layout="constrained")
    ax_f, ax_t = fig.subplots(1, 2)
    pts = [model.attractor_[None, :]]
    if demos is not None:
        pts.append(demos.X)
    pts += [np.asarray(r) for r in reproductions or ()]
    lo, hi = float(min(p.min() for p in pts)), float(max(p.max() for p in pts))
    pad = 0.1 * (hi - lo) or 1.0
    xs = np.linspace(lo - pad, hi + pad, 400)
    ax_f.plot(xs, model.predict(xs[:, None])[:, 0], color="tab:blue", label="f(x)")
    ax_f.axhline(0.0, color="0.6", lw=0.8)
    ax_f.plot(model.attractor_[0], 0.0, "k*", ms=12, label="attractor")
    if demos is not None:
        ax_f.plot(demos.X[:, 0], demos.X_dot[:, 0], ".", color="0.3", ms=2, label="demonstrations")
        for k, (p, _, t) in enumerate(demos):
            ax_t.plot(t, p[:, 0], **DEMO_STYLE, label="demonstrations" if k == 0 else None)
    for k, path in enumerate(reproductions or ()):
        ax_t.plot(np.arange(len(path)), path[:, 0], **REPRO_STYLE,
                  label="reproductions (steps)" if k == 0 else None)
    ax_f.set_xlabel(f"x{_bracket(unit)}")
    ax_f.set_ylabel(f"ẋ{_bracket(f'{unit}/s' if unit else None)}")
    ax_t.set_xlabel("t [s] / step")
    ax_t.set_ylabel(f"x{_bracket(unit)}")
    for ax in (ax_f, ax_t):
        ax.legend(loc="best", fontsize=7)
    fig.suptitle(title or type(model).__name__)
    return fig


def plot_trajectories_3d(demos: Demonstrations | None, reproductions: Sequence[np.ndarray] | None,
                         *, attractor: np.ndarray | None = None, title: str | None = None,
                         frames: Sequence[tuple[np.ndarray, np.ndarray]] | None = None,
                         unit: str | None = None):
    """Demos and reproductions in 3-D; optional orientation frames ``(position, R)`` along them.

    ``unit`` labels the axes (default: the unit of the named dataset ``demos`` comes from)."""
    unit = _unit(unit, demos)
    fig = _figure(figsize=(6.4, 5.6), layout="constrained")
    ax = fig.add_subplot(projection="3d")
    if demos is not None:
        for k, p in enumerate(demos.positions):
            ax.plot(p[:, 0], p[:, 1], p[:, 2], **DEMO_STYLE,
                    label="demonstrations" if k == 0 else None)
    for k, path in enumerate(reproductions or ()):
        ax.plot(path[:, 0], path[:, 1], path[:, 2], **REPRO_STYLE,
                label="reproductions" if k == 0 else None)
        ax.scatter(*path[0, :3], color="tab:red", s=8, label="starts" if k == 0 else None)
    if frames:
        scale = _frame_scale(demos, reproductions)
        for i, (pos, R) in enumerate(frames):
            for axis, color, name in zip(R.T, ("tab:red", "tab:green", "tab:blue"), "xyz",
                                         strict=True):
                ax.quiver(*pos, *(axis * scale), color=color, lw=1.0,
                          label=f"orientation {name} axis" if i == 0 else None)
    if attractor is not None:
        ax.scatter(*attractor[:3], color="k", marker="*", s=120, label="attractor")
    ax.set_xlabel(f"x{_bracket(unit)}")
    ax.set_ylabel(f"y{_bracket(unit)}")
    ax.set_zlabel(f"z{_bracket(unit)}")
    ax.set_title(title or "")
    ax.legend(loc="upper left", fontsize=7)
    return fig


def _frame_scale(demos: Demonstrations | None, reproductions: Sequence[np.ndarray] | None
                 ) -> float:
    pts = [p[:, :3] for p in (demos.positions if demos is not None else ())]
    pts += [r[:, :3] for r in reproductions or ()]
    allp = np.vstack(pts)
    return 0.08 * float(np.max(allp.max(axis=0) - allp.min(axis=0)))


def _figure_legend(fig: Any, axes: Sequence[Any], *, ncols: int = 4) -> None:
    """One legend under the figure with the entries of every panel (each label once)."""
    entries: dict[str, Any] = {}
    for ax in axes:
        handles, labels = ax.get_legend_handles_labels()
        for h, label in zip(handles, labels, strict=True):
            entries.setdefault(label, h)
    if entries:
        fig.legend(list(entries.values()), list(entries), loc="outside lower center",
                   ncols=ncols, fontsize=8)


def plot_comparison(models: Mapping[str, Any], demos: Demonstrations,
                    reproductions: Mapping[str, Sequence[np.ndarray]], *,
                    titles: Mapping[str, str] | None = None, unit: str | None = None):
    """Side-by-side fields of several models on the same demonstrations (2-D), one legend.

    ``unit``: length unit of the axes (default: that of the named dataset ``demos`` comes
    from)."""
    n = len(models)
    fig = _figure(figsize=(5.2 * n, 5.6), layout="constrained")
    bounds = grid_bounds(demos)
    axes = []
    for i, (name, model) in enumerate(models.items()):
        ax = fig.add_subplot(1, n, i + 1)
        plot_model(model, demos, reproductions=reproductions.get(name), bounds=bounds,
                   title=(titles or {}).get(name, name), ax=ax, unit=unit, legend=False)
        axes.append(ax)
    _figure_legend(fig, axes)
    return fig


def plot_rollout(result: Any, *, model: Any = None, demos: Demonstrations | None = None,
                 title: str | None = None, events: Sequence[Any] = (), fig: Any = None,
                 unit: str | None = None):
    """A rollout over time: the path (2-D field, or 3-D) and the distance to the target.

    The distance is the state space's own (for poses: the larger of the position error and the
    scaled orientation error), measured to the final — possibly moved — target, on a log axis.
    Perturbation windows (``events``: Push/Force/Hold/MovingTarget) are shaded and labelled.
    ``unit`` is the length unit (default: that of the named dataset ``demos`` comes from).
    """
    unit = _unit(unit, demos)
    fig = _figure(figsize=(12, 4.8), layout="constrained") if fig is None else fig
    paths = list(result.positions)
    d = paths[0].shape[1]
    if d == 2 and model is not None:
        ax = fig.add_subplot(1, 2, 1)
        ax.plot(*result.target[:2], "*", color="tab:orange", ms=12, label="final target")
        plot_model(model, demos, reproductions=paths, ax=ax, title=title or "rollout",
                   bounds=grid_bounds(demos, model, paths=paths), unit=unit)
    else:
        ax = fig.add_subplot(1, 2, 1, projection="3d")
        for k, p in enumerate(paths):
            ax.plot(*p[:, :3].T, **REPRO_STYLE, label="rollouts" if k == 0 else None)
            ax.scatter(*p[0, :3], color="tab:red", s=8, label="starts" if k == 0 else None)
        ax.scatter(*result.target[:3], color="k", marker="*", s=120, label="target")
        for name in "xyz":
            getattr(ax, f"set_{name}label")(f"{name}{_bracket(unit)}")
        ax.legend(loc="upper left", fontsize=7)
        ax.set_title(title or "rollout")
    ax2 = fig.add_subplot(1, 2, 2)
    space = getattr(result, "space", None)
    for i, (t, p) in enumerate(zip(result.times, paths, strict=True)):
        dist = space.distance(p, result.target) if space is not None else \
            np.linalg.norm(p - result.target, axis=1)
        ax2.plot(t, np.maximum(dist, 1e-12), lw=1.2, label=f"start {i}")
    for ev in events:
        start = getattr(ev, "start", getattr(ev, "time", None))
        width = float(getattr(ev, "duration", 0.0))
        name = type(ev).__name__
        if width > 0:
            ax2.axvspan(start, start + width, color="orange", alpha=0.25)
        ax2.axvline(start, color="orange", lw=1.0)
        ax2.annotate(name, (start, 1.0), xycoords=("data", "axes fraction"), fontsize=7,
                     rotation=90, va="top", ha="right", color="tab:orange")
    ax2.axhline(result.tol, color="0.4", ls=":", lw=1.0, label="tolerance")
    ax2.set_yscale("log")
    ax2.set_xlabel("time [s]")
    pose = d == 7
    ax2.set_ylabel("distance to target" + ("" if pose else _bracket(unit)))
    ax2.grid(alpha=0.3)
    ax2.legend(fontsize=7, loc="upper right")
    return fig


def plot_perturbations(model: Any, demos: Demonstrations | None,
                       cases: Mapping[str, tuple[Any, Sequence[Any]]], *, unit: str | None = None):
    """One row per perturbation case: ``cases[name] = (rollout result, perturbations)``."""
    fig = _figure(figsize=(12, 4.6 * len(cases)), layout="constrained")
    rows = fig.subfigures(len(cases), 1) if len(cases) > 1 else [fig]
    for sub, (name, (result, events)) in zip(rows, cases.items(), strict=True):
        plot_rollout(result, model=model, demos=demos, events=events, fig=sub,
                     title=f"{name}: {result.status[0].value}", unit=unit)
    return fig


def plot_pose_model(model: Any, demos: Any = None, *, reproductions: Sequence[np.ndarray] = (),
                    title: str | None = None, n_frames: int = 8, unit: str | None = None):
    """Pose demos and reproductions in 3-D with orientation frames (x red, y green, z blue)
    drawn along each reproduction; ``unit`` labels the position axes (default: that of the
    named dataset ``demos`` comes from)."""
    from ..math.quaternion import to_matrix

    frames = []
    for path in reproductions:
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path[:, :3], axis=0),
                                                              axis=1))])
        idx = np.unique(np.searchsorted(arc, np.linspace(0, arc[-1], n_frames)))
        idx = idx[idx < len(path)]
        frames += [(path[i, :3], to_matrix(path[i, 3:7])) for i in idx]
    pos_demos = demos.position_demos() if demos is not None else None
    return plot_trajectories_3d(pos_demos, [p[:, :3] for p in reproductions],
                                attractor=model.attractor_[:3],
                                title=title or "pose DS", frames=frames,
                                unit=_unit(unit, demos))


def plot_pose_errors(results: Mapping[str, Any], demos: Any = None, *, position_tol: float,
                     angle_tol: float, title: str | None = None, unit: str | None = None):
    """Position error and orientation angle to the target over time, one colour per rollout
    set (e.g. per coupling of a :class:`~stableds.ds.pose.PoseDS`), both on log axes.

    Parameters
    ----------
    results : mapping of str to RolloutResult
        Pose rollouts (7-D), label → result; every start is drawn.
    demos : PoseDemonstrations, optional
        Drawn as grey dashed curves (their errors to their own attractor).
    position_tol, angle_tol : float
        Drawn as dotted lines (data units, rad).
    unit : str, optional
        Length unit (default: that of the named dataset ``demos`` comes from).
    """
    from ..math.quaternion import angle as quat_angle

    unit = _unit(unit, demos)
    fig = _figure(figsize=(12, 4.2), layout="constrained")
    ax_p, ax_o = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    floor = 1e-6
    if demos is not None:
        for m, (t, p, q) in enumerate(zip(demos.times, demos.positions, demos.quaternions,
                                          strict=True)):
            label = "demonstrations" if m == 0 else None
            ax_p.plot(t - t[0], np.maximum(np.linalg.norm(p - demos.attractor_position, axis=1),
                                           floor), **{**DEMO_STYLE, "color": "0.55"},
                      label=label)
            ax_o.plot(t - t[0], np.maximum(quat_angle(demos.attractor_quaternion, q), floor),
                      **{**DEMO_STYLE, "color": "0.55"}, label=label)
    colors = ("tab:red", "tab:blue", "tab:green", "tab:purple")
    styles = ("-", (0, (4, 2)), "-.", ":")
    for k, (name, res) in enumerate(results.items()):
        # later sets dashed and beneath, so that curves they share stay visible
        style = {"color": colors[k % len(colors)], "ls": styles[k % len(styles)],
                 "lw": 1.3 if k == 0 else 1.0, "alpha": 0.9, "zorder": 3 - k * 0.1}
        for i, (t, X) in enumerate(zip(res.times, res.positions, strict=True)):
            label = name if i == 0 else None
            ax_p.plot(t, np.maximum(np.linalg.norm(X[:, :3] - res.target[:3], axis=1), floor),
                      **style, label=label)
            ax_o.plot(t, np.maximum(quat_angle(res.target[3:], X[:, 3:]), floor), **style,
                      label=label)
    for ax, tol, what in ((ax_p, position_tol, f"position error{_bracket(unit)}"),
                          (ax_o, angle_tol, "orientation error [rad]")):
        ax.axhline(tol, color="0.3", ls=":", lw=1.0, label="tolerance")
        ax.set_yscale("log")
        ax.set_xlabel("time [s]")
        ax.set_ylabel(what)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower left")
    if title:
        fig.suptitle(title)
    return fig


def plot_field_grid(panels: Sequence[tuple[str, Any, Demonstrations]], *, title: str = "",
                    columns: int = 6, density: int = 30):
    """Streamline plots of several fitted 2-D models, one panel per ``(label, model, demos)``,
    with one legend under the grid."""
    n = len(panels)
    cols = min(columns, max(n, 1))
    rows = int(np.ceil(n / cols))
    fig = _figure(figsize=(2.8 * cols, 2.7 * rows + 1.0), layout="constrained")
    axes = []
    for i, (label, model, demos) in enumerate(panels):
        ax = fig.add_subplot(rows, cols, i + 1)
        if model.attractor_.shape[0] != 2:
            ax.set_axis_off()
            ax.set_title(f"{label} ({model.attractor_.shape[0]}-D)", fontsize=8)
            continue
        plot_model(model, demos, ax=ax, density=density, title=label, show_components=False,
                   legend=False)
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_xlabel("")
        ax.set_ylabel("")
        ax.title.set_fontsize(8)
        axes.append(ax)
    _figure_legend(fig, axes, ncols=max(2, min(5, cols)))
    if title:
        fig.suptitle(title)
    return fig


def _spans_decades(groups: Sequence[Sequence[float]]) -> bool:
    values = np.concatenate([np.asarray(g, dtype=float) for g in groups]) if groups else \
        np.empty(0)
    values = values[np.isfinite(values)]
    if values.size == 0 or np.any(values <= 0):
        return False
    return bool(np.log10(values.max() / values.min()) >= LOG_DECADES)


def plot_metric_boxes(values: Mapping[str, Mapping[str, Sequence[float]]], *,
                      length_unit: str | None = None):
    """One box plot per metric: ``values[metric][method]`` lists the per-dataset numbers.

    A metric whose (positive) values span ``LOG_DECADES`` decades or more is drawn on a log
    axis, so that one method's outliers (GMR's 1e7 velocity errors off the data) do not
    flatten the others' boxes. Axis labels carry the metric's unit
    (:data:`stableds.metrics.METRIC_UNITS`, with
    ``length_unit`` for lengths, else "length").

    Returns
    -------
    matplotlib.figure.Figure
    """
    metrics = list(values)
    cols = min(3, max(len(metrics), 1))
    rows = int(np.ceil(len(metrics) / cols))
    fig = _figure(figsize=(4.6 * cols, 3.6 * rows), layout="constrained")
    length = length_unit or "length"
    for i, metric in enumerate(metrics):
        ax = fig.add_subplot(rows, cols, i + 1)
        methods = [m for m, v in values[metric].items() if len(v)]
        groups = [values[metric][m] for m in methods]
        ax.boxplot(groups, tick_labels=methods)
        log = _spans_decades(groups)
        if log:
            ax.set_yscale("log")
        unit = METRIC_UNITS.get(metric, "").format(length=length)
        ax.set_ylabel(f"{metric}{_bracket(unit)}" + (" (log)" if log else ""), fontsize=8)
        ax.set_title(metric)
        ax.tick_params(axis="x", labelrotation=30, labelsize=7)
        ax.grid(alpha=0.3, which="both" if log else "major")
    return fig
