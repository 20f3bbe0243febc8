"""Requests to data and data to JSON: the studio's payload layouts.

Demonstrations ``{"demos": [{"points": [[x, y], ...], "times": [t, ...]}, ...],
"attractor": [x, y] (optional), "smooth": bool (optional)}``: times in seconds (drawn strokes
carry ``performance.now()`` stamps), optional ``"velocities"`` per demo (kept from loaded
datasets). The attractor defaults to the mean of the demos' last points.

A box is ``[[xmin, ymin], [xmax, ymax]]``; K is ``None``/``"auto"``, ``"bic"``, ``"aic"`` or
1..20.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..._validation import as_float_array
from ...demos import Demonstrations, smooth, subsample
from ...exceptions import DataError
from .errors import RequestError

__all__ = ["require", "shown", "floats", "parse_demos", "demos_payload", "demos_csv",
           "parse_box", "default_box", "parse_components", "MAX_POINTS_PER_DEMO",
           "MAX_REQUEST_POINTS", "MAX_NAME_CHARS"]

#: Loaded datasets are subsampled to at most this many samples per demonstration.
MAX_POINTS_PER_DEMO = 200
#: Most points of one request (all demos together).
MAX_REQUEST_POINTS = 50_000
#: Longest name of a set of demonstrations.
MAX_NAME_CHARS = 200


def shown(value: Any, limit: int = 60) -> str:
    """``repr(value)`` cut to ``limit`` characters, for messages that quote a request."""
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."


def require(payload: Any, key: str, kind: type | tuple[type, ...], what: str) -> Any:
    """``payload[key]``, which must be a ``kind``.

    Raises
    ------
    RequestError
        ``payload`` is not a JSON object, lacks ``key`` or holds something else there.
    """
    if not isinstance(payload, dict):
        raise RequestError(f"the request body must be a JSON object; got {type(payload).__name__}.")
    if key not in payload:
        raise RequestError(f"the request lacks the field {key!r} ({what}).")
    value = payload[key]
    if not isinstance(value, kind):
        raise RequestError(f"{key!r} must be {what}; got {type(value).__name__}.")
    return value


def floats(value: Any, what: str, *, ndim: int) -> np.ndarray:
    """A request's numbers as a float array (:func:`stableds._validation.as_float_array`).

    Raises
    ------
    RequestError
        Not numbers (text, objects, ragged lists): a malformed request.
    DataError
        Numbers the library refuses (NaN, infinite, wrong shape).
    """
    try:
        return as_float_array(value, what, ndim=ndim)
    except TypeError as exc:
        raise RequestError(str(exc)) from None
    except ValueError as exc:
        if isinstance(exc, DataError):
            raise
        raise RequestError(f"{what} must be a list of numbers of equal length; {exc}") from None


def parse_demos(payload: Any) -> Demonstrations:
    """Demonstrations from a request (layout in the module docstring).

    Raises
    ------
    RequestError
        Missing or mistyped fields, no demonstration, too many points.
    DataError
        Data the library refuses (NaN, a demo with fewer than 3 points, times that do not
        increase, ...); the message says which demo.
    """
    demos = require(payload, "demos", list, "a list of demonstrations")
    if not demos:
        raise RequestError("there are no demonstrations: draw at least one stroke on the canvas "
                           "or load a dataset, then press Fit.")
    positions, times, velocities = [], [], []
    for m, demo in enumerate(demos):
        points = require(demo, "points", list, f"the [x, y] points of demonstration {m}")
        if len(points) < 3:
            raise DataError(f"demonstration {m + 1} has {len(points)} point(s); each needs at "
                            "least 3. Draw a longer stroke or undo this one.")
        positions.append(floats(points, f"demos[{m}].points", ndim=2))
        stamps = demo.get("times")
        times.append(None if stamps is None else floats(stamps, f"demos[{m}].times", ndim=1))
        vel = demo.get("velocities")
        velocities.append(None if vel is None
                          else floats(vel, f"demos[{m}].velocities", ndim=2))
    n_points = sum(len(p) for p in positions)
    if n_points > MAX_REQUEST_POINTS:
        raise RequestError(f"the demonstrations have {n_points} points; the studio accepts at "
                           f"most {MAX_REQUEST_POINTS}. Subsample them first.")
    if any(t is None for t in times) and not all(t is None for t in times):
        raise RequestError("give 'times' for every demonstration or for none.")
    if any(v is None for v in velocities) and not all(v is None for v in velocities):
        raise RequestError("give 'velocities' for every demonstration or for none.")
    attractor = payload.get("attractor")
    name = payload.get("name") or "drawn"
    if not isinstance(name, str) or len(name) > MAX_NAME_CHARS:
        raise RequestError(f"'name' must be a text of at most {MAX_NAME_CHARS} characters; got "
                           f"{type(name).__name__} of length {len(name)}."
                           if isinstance(name, str) else
                           f"'name' must be a text; got {type(name).__name__}.")
    out = Demonstrations.from_arrays(
        positions, None if velocities[0] is None else velocities,
        None if times[0] is None else times, dt=payload.get("dt"),
        attractor=None if attractor is None else floats(attractor, "attractor", ndim=1),
        name=name)
    if out.n_dims != 2:
        raise DataError(f"the studio works with 2-D demonstrations; these are {out.n_dims}-D.")
    return smooth(out) if payload.get("smooth") else out


def demos_payload(demos: Demonstrations, *, max_points: int = MAX_POINTS_PER_DEMO
                  ) -> dict[str, Any]:
    """The JSON form of demonstrations, subsampled to at most ``max_points`` per demo.

    Raises
    ------
    DataError
        Demonstrations that are not 2-D.
    """
    if demos.n_dims != 2:
        raise DataError(f"{demos.name or 'this dataset'} is {demos.n_dims}-D; the studio draws "
                        "2-D demonstrations only. Pick a 2-D dataset.")
    longest = max(len(p) for p in demos.positions)
    step = max(1, math.ceil(longest / max_points))
    thin = subsample(demos, step) if step > 1 else demos
    lower, upper = thin.bounding_box()
    return {
        "name": demos.name,
        "subsample": step,
        "demos": [{"points": p.tolist(), "times": t.tolist(), "velocities": v.tolist()}
                  for p, v, t in zip(thin.positions, thin.velocities, thin.times,
                                     strict=True)],
        "attractor": thin.attractor.tolist(),
        "box": [lower.tolist(), upper.tolist()],
    }


def demos_csv(demos: Demonstrations) -> str:
    """Long-form CSV ``demo,t,x,y`` (readable by :func:`stableds.data.load_demos`)."""
    from ...io import csv_text

    return csv_text(["demo", "t", "x", "y"],
                    ([m, t, x, y] for m, (pos, _, tim) in enumerate(demos)
                     for t, (x, y) in zip(tim.tolist(), pos.tolist(), strict=True)))


def parse_box(value: Any) -> tuple[np.ndarray, np.ndarray]:
    """``[[xmin, ymin], [xmax, ymax]]`` from a request.

    Raises
    ------
    RequestError
        Not two 2-D corners with lower < upper.
    """
    try:
        box = as_float_array(value, "box", ndim=2)
    except (TypeError, ValueError) as exc:
        raise RequestError(f"'box' must be [[xmin, ymin], [xmax, ymax]]: {exc}") from None
    if box.shape != (2, 2):
        raise RequestError(f"'box' must be [[xmin, ymin], [xmax, ymax]]; got an array of shape "
                           f"{box.shape}.")
    if not np.all(box[1] > box[0]):
        raise RequestError(f"'box' must be [[xmin, ymin], [xmax, ymax]] with xmin < xmax and "
                           f"ymin < ymax; got {box.tolist()}.")
    return box[0], box[1]


def default_box(demos: Demonstrations, pad: float = 0.12) -> tuple[np.ndarray, np.ndarray]:
    """The demonstrations' bounding box (attractor included), grown by ``pad`` per side."""
    lower, upper = demos.bounding_box()
    margin = np.maximum((upper - lower) * pad, 1e-6 * np.maximum(1.0, np.abs(upper)))
    return lower - margin, upper + margin



def parse_components(value: Any) -> int | str | None:
    """K from a request: None / "" / "auto" (the method's default), "bic", "aic" or 1..20.

    Raises
    ------
    RequestError
        Anything else.
    """
    if value is None or value in ("", "auto"):
        return None
    if value in ("bic", "aic"):
        return value
    try:
        k = int(value)
    except (TypeError, ValueError, OverflowError):  # OverflowError: int(inf)
        k = 0
    if isinstance(value, bool) or k < 1 or k > 20 or (isinstance(value, float) and k != value):
        raise RequestError(f"'k' must be 'auto', 'bic', 'aic' or an integer from 1 to 20; "
                           f"got {shown(value)}.")
    return k
