"""Exchange formats of other LPV-DS tools: the lpvDS-lib (C++ runtime) YAML layout.

Layout (keys as read by lpvDS-lib and written by ds-opt)::

    name: "Sshape"
    K: 7                     # number of components
    M: 2                     # dimension
    Priors: [π_1, …, π_K]
    Mu: [...]                # M×K matrix (means as columns) flattened column-major,
                             # i.e. μ_1 then μ_2 … (K·M numbers)
    Sigma: [...]             # the K covariances, each M×M flattened column-major,
                             # concatenated (K·M·M numbers)
    A: [...]                 # the K matrices A_k, each flattened column-major, concatenated
    attractor: [x*_1, …, x*_M]
    x0_all: [...]            # optional: demo starts, M×n_demos column-major
    dt: 0.01                 # optional: sampling period
    P: [...]                 # stableds extra (ignored by lpvDS-lib): Lyapunov matrix, M×M
    margin: 0.0012           # stableds extra: certified stability margin
    constraint: "pqlf"       # stableds extra

b_k is not stored: the runtime uses b_k = −A_k x*. Floats are written with Python's ``repr``
(shortest round-trip form), so reading a file back gives bit-identical parameters.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import yaml

from .ds.lpvds import LPVDS, attractor_offsets
from .exceptions import ModelFileError
from .io import check_writable, current_limits, limit_error, read_bytes, write_text
from .optim.lpv import LPV_CONSTRAINTS

__all__ = ["lpvds_yaml_text", "export_lpvds_yaml", "load_lpvds_yaml", "REQUIRED_KEYS"]

REQUIRED_KEYS = ("K", "M", "Priors", "Mu", "Sigma", "A", "attractor")


def _floats(arr: Any) -> list[float]:
    return [float(v) for v in np.asarray(arr, dtype=float).ravel(order="F")]


def lpvds_yaml_text(model: LPVDS, *, name: str | None = None, x0_all: Any = None,
                    dt: float | None = None) -> str:
    """A fitted LPV-DS as the text of an lpvDS-lib YAML file (see the module docstring).

    Parameters
    ----------
    model : LPVDS
        Fitted model (b_k = −A_k x* holds by construction).
    name : str, optional
        Default: ``"stableds LPVDS"``.
    x0_all : array-like (n_demos, M), optional
        Demonstration starts, stored M×n_demos column-major.
    dt : float, optional

    Raises
    ------
    TypeError
        ``model`` is not an LPVDS.
    """
    if not isinstance(model, LPVDS):
        raise TypeError(f"model must be a fitted LPVDS; got {type(model).__name__}.")
    d = model.n_dims_
    doc: dict[str, Any] = {
        "name": str(name) if name is not None else "stableds LPVDS",
        "K": int(model.n_components_),
        "M": int(d),
        "Priors": _floats(model.weights_),
        "Mu": _floats(np.asarray(model.means_).T),
        "Sigma": [v for S in model.covariances_ for v in _floats(S)],
        "A": [v for A in model.A_ for v in _floats(A)],
        "attractor": _floats(model.attractor_),
    }
    if x0_all is not None:
        x0 = np.asarray(x0_all, dtype=float).reshape(-1, d)
        doc["x0_all"] = _floats(x0.T)
    if dt is not None:
        doc["dt"] = float(dt)
    doc["P"] = _floats(model.P_)
    doc["margin"] = float(model.margin_)
    doc["constraint"] = str(model.constraint)
    return yaml.safe_dump(doc, sort_keys=False, default_flow_style=None)


def export_lpvds_yaml(model: LPVDS, path: str | Path, *, name: str | None = None,
                      overwrite: bool = False, x0_all: Any = None, dt: float | None = None
                      ) -> Path:
    """Write :func:`lpvds_yaml_text` to ``path``.

    Raises
    ------
    TypeError
        ``model`` is not an LPVDS.
    FileExistsError
        ``path`` exists and ``overwrite`` is False.
    """
    if not isinstance(model, LPVDS):
        raise TypeError(f"model must be a fitted LPVDS; got {type(model).__name__}.")
    path = check_writable(path, overwrite)
    return write_text(path, lpvds_yaml_text(model, name=name, x0_all=x0_all, dt=dt),
                      overwrite=overwrite)


def _array(doc: dict, key: str, size: int, path: Path, what: str) -> np.ndarray:
    try:
        arr = np.asarray(doc[key], dtype=float).ravel()
    except (TypeError, ValueError):
        raise ModelFileError(f"{path}: {key} must be a list of numbers ({what}).") from None
    if arr.size != size:
        raise ModelFileError(
            f"{path}: {key} has {arr.size} numbers; K={doc['K']}, M={doc['M']} need {size} "
            f"({what}).")
    if not np.all(np.isfinite(arr)):
        raise ModelFileError(f"{path}: {key} contains NaN or infinite values.")
    return arr


def load_lpvds_yaml(path: str | Path) -> LPVDS:
    """Read an lpvDS-lib YAML file into a fitted :class:`LPVDS`.

    b_k = −A_k x* is recomputed; P is read from the extra key ``P`` when present (the model
    is then certified as P-QLF), else the identity (QLF). The certificate is recomputed from
    the parameters by :meth:`LPVDS.stability_certificate`.

    Raises
    ------
    FileNotFoundError
        No file at ``path``.
    IsADirectoryError
        ``path`` is a folder.
    ModelFileError
        Not YAML, a missing key, or a list whose size does not match K and M.
    """
    path, data = read_bytes(path, what="lpvDS YAML file")
    try:
        doc = yaml.safe_load(data.decode("utf-8"))
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise ModelFileError(f"{path} is not a valid YAML file ({exc}).") from None
    except RecursionError:
        raise ModelFileError(f"{path} nests too deeply to be an lpvDS YAML file.") from None
    if not isinstance(doc, dict):
        raise ModelFileError(f"{path} does not hold a YAML mapping of lpvDS keys.")
    missing = [k for k in REQUIRED_KEYS if k not in doc]
    if missing:
        raise ModelFileError(f"{path} lacks the key(s) {', '.join(missing)}; an lpvDS file needs "
                             f"{', '.join(REQUIRED_KEYS)}.")
    K, M = doc["K"], doc["M"]
    for key, val in (("K", K), ("M", M)):
        if isinstance(val, bool) or not isinstance(val, int) or val < 1:
            raise ModelFileError(f"{path}: {key} must be a positive integer; got {val!r}.")
    limits = current_limits()
    for key, val, field in (("K", K, "max_components"), ("M", M, "max_dims")):
        if val > getattr(limits, field):
            raise limit_error(str(path), f"{key} (components)" if key == "K" else
                              f"{key} (dimensions)", val, field, getattr(limits, field))
    weights = _array(doc, "Priors", K, path, "K priors")
    means = _array(doc, "Mu", K * M, path, "M×K means, column-major").reshape(K, M)
    covs = _array(doc, "Sigma", K * M * M, path, "K M×M covariances, column-major")
    covs = np.stack([c.reshape(M, M, order="F") for c in covs.reshape(K, M * M)])
    A = _array(doc, "A", K * M * M, path, "K M×M matrices, column-major")
    A = np.stack([a.reshape(M, M, order="F") for a in A.reshape(K, M * M)])
    attractor = _array(doc, "attractor", M, path, "M coordinates")
    has_P = "P" in doc
    P = _array(doc, "P", M * M, path, "M×M").reshape(M, M, order="F") if has_P else np.eye(M)
    constraint = doc.get("constraint", "pqlf" if has_P else "qlf")
    if constraint not in LPV_CONSTRAINTS:
        raise ModelFileError(f"{path}: constraint must be one of {LPV_CONSTRAINTS}; got "
                             f"{constraint!r}.")
    try:
        margin = float(doc.get("margin", 0.0))
    except (TypeError, ValueError):
        raise ModelFileError(f"{path}: margin must be a number.") from None
    model = LPVDS(constraint=constraint)
    model.P_ = P
    model.margin_ = margin
    (model.weights_, model.means_, model.covariances_, model.A_, model.b_,
     model.attractor_) = (weights, means, covs, A, attractor_offsets(A, attractor), attractor)
    try:  # every field validated as for a model file (the class's own checks)
        model._check_state()
    except ModelFileError as exc:
        raise ModelFileError(f"{path}: {exc} (YAML keys: Priors = weights_, Mu = means_, "
                             "Sigma = covariances_, A = A_, attractor = attractor_)") from None
    model._after_load()
    return model
