"""Views of a fitted model as JSON: the field on a grid, Gaussians, reproductions, metrics.

Field: ``{"xs": [nx], "ys": [ny], "u": [[ny][nx]], "v": [[ny][nx]], "lyapunov": [[ny][nx]] or
null}`` — row ``j`` holds the points ``(xs[i], ys[j])``. A path: ``{"times", "points",
"status"}``. Everything is computed by the library (``predict``, :func:`stableds.rollout.rollout`,
:func:`stableds.metrics.evaluate`, ``stability_certificate``); nothing is integrated here.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ...demos import Demonstrations
from ...ds.base import DynamicalSystem
from .models import FittedModel

__all__ = ["field_on_grid", "gaussian_ellipses", "rollout_settings", "path_payload",
           "clean_metrics", "lyapunov_matrix", "result_payload", "is_exportable", "metrics_payload",
           "GRID_POINTS"]

#: Grid resolution of the field along the longer side of the box.
GRID_POINTS = 64
#: Rollouts use ``ROLLOUT_STEPS_PER_DEMO`` RK4 steps per longest demo duration ...
ROLLOUT_STEPS_PER_DEMO = 300
#: ... and a horizon of this many longest-demo durations. A rollout stops once it is at the
#: target, so the horizon only bounds starts far from the demonstrations, where a certified but
#: slow field can need many demo durations (a loaded machine drawing sparse strokes makes such
#: fields); 4 durations cut some of those rollouts short of the target.
ROLLOUT_HORIZON_FACTOR = 25.0


def _finite(arr: np.ndarray) -> list:
    """A list for JSON: non-finite values (which JSON cannot hold) become 0."""
    return np.where(np.isfinite(arr), arr, 0.0).tolist()


def field_on_grid(model: DynamicalSystem, lower: np.ndarray, upper: np.ndarray, *,
                  n: int = GRID_POINTS, lyapunov_P: np.ndarray | None = None,
                  with_lyapunov: bool = False) -> dict[str, Any]:
    """f(x) (and V(x) = (x − x*)ᵀP(x − x*) when ``with_lyapunov``) on a grid over the box.

    The longer side gets ``n`` points, the other side proportionally many (at least 8).
    """
    from ...math.lyapunov import lyapunov_value

    span = upper - lower
    nx, ny = (n, max(8, round(n * span[1] / span[0]))) if span[0] >= span[1] \
        else (max(8, round(n * span[0] / span[1])), n)
    xs, ys = np.linspace(lower[0], upper[0], nx), np.linspace(lower[1], upper[1], ny)
    gx, gy = np.meshgrid(xs, ys)
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    vel = model.predict(pts)
    out: dict[str, Any] = {
        "xs": xs.tolist(), "ys": ys.tolist(),
        "u": _finite(vel[:, 0].reshape(ny, nx)), "v": _finite(vel[:, 1].reshape(ny, nx)),
        "lyapunov": None,
    }
    if with_lyapunov:
        own = getattr(model, "lyapunov", None)   # a non-quadratic V (DiffeoDS) draws its own
        V = own(pts)[0] if callable(own) else \
            lyapunov_value(pts, np.asarray(model.attractor_, dtype=float), lyapunov_P)
        out["lyapunov"] = _finite(V.reshape(ny, nx))
    return out


def gaussian_ellipses(model: DynamicalSystem) -> list[dict[str, Any]]:
    """Each Gaussian of a mixture model as an ellipse: mean, 1-σ radii, angle (rad), weight."""
    means = getattr(model, "means_", None)
    covs = getattr(model, "covariances_", None)
    weights = getattr(model, "weights_", None)
    if means is None or covs is None or weights is None:
        return []
    n = int(getattr(model, "n_components_", len(means)))   # learned ones (SEDS's far field last)
    out = []
    for mu, cov, weight in zip(np.asarray(means)[:n], np.asarray(covs)[:n],
                               np.asarray(weights)[:n], strict=True):
        evals, evecs = np.linalg.eigh(cov[:2, :2])
        out.append({"mean": mu[:2].tolist(),
                    "radii": np.sqrt(np.maximum(evals, 0.0)).tolist(),
                    "angle": float(math.atan2(evecs[1, 0], evecs[0, 0])),
                    "weight": float(weight)})
    return out


def rollout_settings(demos: Demonstrations) -> dict[str, float | int]:
    """RK4 step and step count for rollouts: scaled to the longest demonstration's duration."""
    duration = demos.longest_duration
    duration = duration if duration > 0 else 1.0
    return {"dt": duration / ROLLOUT_STEPS_PER_DEMO,
            "max_steps": int(ROLLOUT_STEPS_PER_DEMO * ROLLOUT_HORIZON_FACTOR)}


def path_payload(times: np.ndarray, positions: np.ndarray, status: Any) -> dict[str, Any]:
    return {"times": _finite(times), "points": _finite(positions),
            "status": getattr(status, "value", str(status))}


def clean_metrics(metrics: dict[str, Any]) -> dict[str, float | None]:
    return {k: (float(v) if v is not None and math.isfinite(float(v)) else None)
            for k, v in metrics.items()}



def lyapunov_matrix(model: DynamicalSystem) -> tuple[np.ndarray | None, bool]:
    """P of the model's quadratic certificate (None = identity for QLF), and whether it has one."""
    cert = model.stability_certificate()
    if cert.kind == "none":
        return None, False
    return (None if cert.P is None else np.asarray(cert.P, dtype=float)), True


def certificate_payload(cert: Any, demos: Demonstrations) -> dict[str, Any]:
    """The certificate as the page shows it: holds, kind, message, the guaranteed rate λ (1/s,
    None without one) and the guaranteed time from the demo starts to the arrival tolerance in
    longest-demo durations (None without a rate)."""
    from ...metrics import guaranteed_arrival

    rate = float(getattr(cert, "rate", float("nan")))
    ok = bool(cert.holds) and math.isfinite(rate) and rate > 0
    arrival = guaranteed_arrival(cert, demos)
    return {"holds": bool(cert.holds), "kind": cert.kind, "message": cert.message,
            "rate": rate if ok else None,
            "time_bound_ratio": None if arrival is None else arrival.ratio}


def result_payload(entry: FittedModel, fit_time: float,
                    box: tuple[np.ndarray, np.ndarray]) -> dict[str, Any]:
    from ...rollout import rollout

    model = entry.model
    cert = model.stability_certificate()
    P, with_v = lyapunov_matrix(model)
    rep = rollout(model, entry.demos.starts, method="rk4", **entry.rollout)
    return {
        "model": entry.id,
        "method": entry.method,
        "model_class": type(model).__name__,
        "fit_time": fit_time,
        "n_components": getattr(model, "n_components_", None),
        "certificate": certificate_payload(cert, entry.demos),
        "attractor": np.asarray(model.attractor_, dtype=float).tolist(),
        "gaussians": gaussian_ellipses(model),
        "field": field_on_grid(model, *box, lyapunov_P=P, with_lyapunov=with_v),
        "reproductions": [path_payload(t, p, s) for t, p, s in
                          zip(rep.times, rep.positions, rep.status, strict=True)],
        "yaml": is_exportable(model),
        "rollout": dict(entry.rollout),
    }


def is_exportable(model: DynamicalSystem) -> bool:
    """Whether the lpvDS YAML export takes ``model`` (``formats.EXPORTABLE``: LPV-DS and SEDS)."""
    from ...formats import EXPORTABLE

    return isinstance(model, EXPORTABLE)


def metrics_payload(entry: FittedModel) -> dict[str, float | None]:
    from ...metrics import evaluate

    return clean_metrics(evaluate(entry.model, entry.demos))
