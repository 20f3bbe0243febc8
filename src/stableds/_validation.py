"""Input checks shared by every public entry point.

Each check raises a :class:`~stableds.exceptions.DataError` (a ``ValueError``) or a
``TypeError`` whose message names the argument, what was expected, what was received and how to
fix it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .exceptions import DataError, NotFittedError


def as_float_array(value: Any, name: str, *, ndim: int | tuple[int, ...] | None = None,
                   allow_empty: bool = False) -> np.ndarray:
    """Convert ``value`` to a finite float64 array, checking its number of dimensions."""
    if np.iscomplexobj(value):
        raise TypeError(
            f"{name} must hold real numbers; got complex values. Pass the real part explicitly "
            "(np.real) if the imaginary part is meaningless."
        )
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TypeError(
            f"{name} must be a numeric array; got {type(value).__name__} that cannot be "
            f"converted to floats ({exc}). Pass a list or numpy array of numbers."
        ) from None
    if ndim is not None:
        allowed = (ndim,) if isinstance(ndim, int) else ndim
        if arr.ndim not in allowed:
            want = " or ".join(f"{n}-D" for n in allowed)
            raise DataError(
                f"{name} must be a {want} array; got shape {arr.shape}. "
                "Reshape it, e.g. positions as (n_samples, n_dims)."
            )
    if not allow_empty and arr.size == 0:
        raise DataError(f"{name} is empty (shape {arr.shape}); pass at least one sample.")
    finite = np.count_nonzero(np.isfinite(arr))
    if finite != arr.size:
        bad = int(arr.size - finite)
        raise DataError(
            f"{name} contains {bad} NaN or infinite value(s); remove or interpolate them "
            "before fitting."
        )
    return arr


def as_points(value: Any, name: str, n_dims: int | None = None) -> tuple[np.ndarray, bool]:
    """Return ``value`` as an ``(n, d)`` array and whether it was a single ``(d,)`` point."""
    arr = as_float_array(value, name, ndim=(1, 2))
    single = arr.ndim == 1
    points = arr[None, :] if single else arr
    if n_dims is not None and points.shape[1] != n_dims:
        raise DataError(
            f"{name} must have {n_dims} columns (the model's dimension); got shape "
            f"{arr.shape}. Pass points as (n_points, {n_dims}) or a single ({n_dims},) point."
        )
    return points, single


def check_positive_int(value: Any, name: str, *, minimum: int = 1) -> int:
    """Check that ``value`` is an integer ``>= minimum``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} must be an integer >= {minimum}; got {value!r}.")
    if value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}; got {value}.")
    return int(value)


def check_positive_float(value: Any, name: str, *, allow_zero: bool = False) -> float:
    """Check that ``value`` is a finite float ``> 0`` (or ``>= 0``)."""
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a number; got {value!r}.") from None
    ok = np.isfinite(out) and (out >= 0 if allow_zero else out > 0)
    if not ok:
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} must be a finite number {bound}; got {value!r}.")
    return out


def check_option(value: Any, name: str, options: tuple[str, ...]) -> str:
    """Check that ``value`` is one of the string ``options``."""
    if not isinstance(value, str) or value not in options:
        raise ValueError(
            f"{name} must be one of {', '.join(repr(o) for o in options)}; got {value!r}."
        )
    return value


def is_auto(value: Any, name: str, *, otherwise: str = "a positive number") -> bool:
    """Whether a setting that takes ``"auto"`` or a value is ``"auto"``.

    Every such setting (``margin``, ``rate``, ``n_layers``, ``bandwidth``, ``gap`` ...) is
    read with this one check, so that a misspelt rule gets the same message everywhere; the
    caller validates a value that is not a string itself.

    Parameters
    ----------
    value : Any
        The setting as given.
    name : str
        Its name, for the message.
    otherwise : str, default "a positive number"
        What the setting takes besides ``"auto"``, for the message.

    Returns
    -------
    bool
        True for ``"auto"``, False for anything that is not a string.

    Raises
    ------
    ValueError
        If ``value`` is any other string.
    """
    if not isinstance(value, str):
        return False
    if value == "auto":
        return True
    raise ValueError(f"{name} must be 'auto' or {otherwise}; got {value!r}.")


def check_random_state(seed: Any) -> np.random.Generator:
    """Turn ``None``, an int or a Generator into a :class:`numpy.random.Generator`."""
    if isinstance(seed, np.random.Generator):
        return seed
    if seed is None or isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
        return np.random.default_rng(seed)
    raise TypeError(f"random_state must be None, an int or a numpy Generator; got {seed!r}.")


def check_is_fitted(model: Any, attributes: tuple[str, ...] = ("attractor_",)) -> None:
    """Raise :class:`NotFittedError` unless ``model`` has every learned attribute."""
    state = getattr(model, "__dict__", {})
    if not all(map(state.__contains__, attributes)) and not all(
            hasattr(model, a) for a in attributes):
        raise NotFittedError(
            f"This {type(model).__name__} is not fitted yet; call fit(demos) before using it."
        )
