"""Exchange formats of other LPV-DS tools: the lpvDS-lib (C++ runtime) YAML layout.

lpvDS-lib (Figueroa & Billard 2018, "A Physically-Consistent Bayesian Non-Parametric Mixture
Model for Dynamical System Learning", CoRL) evaluates f(x) = (Σ_k γ_k(x) A_k)(x − x*) with
γ_k ∝ π_k N(x | μ_k, Σ_k). Any :class:`~stableds.ds.base.LinearMixtureDS` whose offsets are
b_k = −A_k x* has exactly that form: LPV-DS and SEDS (whose A_k = Σ^k_ẋx (Σ^k_x)⁻¹ and
b_k = μ^k_ẋ − A_k μ^k_x = −A_k x* by its constraint (a)) are both exported.

Layout (keys as read by lpvDS-lib and written by ds-opt)::

    name: "Sshape"
    K: 7                     # number of components (lpvDS-lib's files write 7.0)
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
    source_class: "SEDS"     # stableds extra: the class that was exported
    far_field: false         # stableds extra: the last component is the export's far field

b_k is not stored: the runtime uses b_k = −A_k x*. Floats are written with Python's ``repr``
(shortest round-trip form), so reading a file back gives bit-identical parameters. Files are
read with YAML 1.2 number rules, so the forms MATLAB and Java write (``K: 7.0``, ``1.0e-03``,
``8.6E-4``, ``1e-3``) are numbers; K and M may be floats with an integer value.

Arithmetic of the runtime
-------------------------
stableds evaluates γ_k in log space; lpvDS-lib multiplies π_k by densities computed without
logarithms and, where their sum is below ``LPVDS_LIB_UNDERFLOW`` = 1e-100, uses equal weights
γ_k = 1/K. Away from the data the deployed field is therefore (Σ_k A_k / K)(x − x*), where
stableds' field follows the component with the largest log-weight. Both fields are certified
(the QLF / P-QLF conditions hold for every convex combination of the A_k, equal weights
included), but they differ. :func:`lpvds_lib_predict` (with :func:`lpvds_lib_weights`)
reproduces the runtime's arithmetic so that the deployed field can be checked before it runs
on a robot, and the export option
``far_field=True`` (:func:`far_field_component`) appends a component that removes the
difference: lpvDS-lib's field then equals stableds' field of the written file everywhere
(``benchmarks/README.md``, "lpvDS-lib arithmetic (issue 18)", measures both).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ._validation import as_points
from ._version import __version__
from .ds.base import LinearMixtureDS
from .ds.lpvds import LPVDS, attractor_offsets
from .ds.seds import SEDS
from .exceptions import ModelFileError
from .io import check_writable, current_limits, limit_error, read_bytes, write_text
from .math.gaussian import tempered_mixture
from .optim.lpv import LPV_CONSTRAINTS

__all__ = ["lpvds_yaml_text", "export_lpvds_yaml", "load_lpvds_yaml", "model_from_lpvds_yaml",
           "lpvds_lib_predict", "lpvds_lib_weights", "far_field_component", "REQUIRED_KEYS",
           "EXPORTABLE", "LPVDS_LIB_UNDERFLOW"]

REQUIRED_KEYS = ("K", "M", "Priors", "Mu", "Sigma", "A", "attractor")
#: The classes written in the lpvDS form (b_k = −A_k x*).
EXPORTABLE = (LPVDS, SEDS)
#: lpvDS-lib falls back to equal weights where Σ_k π_k N(x | k) is below this.
LPVDS_LIB_UNDERFLOW = 1e-100
#: lpvDS-lib's guard added to det Σ_k in the density's normalization.
_LPVDS_LIB_DET_GUARD = 1e-50
#: ``far_field=True``: prior of the appended far-field component ...
FAR_WEIGHT = 1e-12
#: ... and its spread, in RMS distances of the mixture to the attractor (wide and faint, so
#: that near the data it moves the field by ~1e-12 relative, and its density only underflows
#: some 2000 RMS distances away).
FAR_SPREAD = 100.0
#: Priors summing to 1 within this are kept as written (bit-exact round trips).
_PRIOR_SUM_TOL = 1e-9
#: Largest relative ‖b_k + A_k x*‖ accepted as b_k = −A_k x* (rounding of the fit's products).
_OFFSET_RTOL = 1e-9


class _Loader(yaml.SafeLoader):
    """PyYAML's safe loader with YAML 1.2 floats (``1e-3``, ``1E5`` are numbers, not text)."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][-+]?[0-9]+)?$"),
    list("-+0123456789."))


def _floats(arr: Any) -> list[float]:
    return [float(v) for v in np.asarray(arr, dtype=float).ravel(order="F")]


def _check_exportable(model: Any) -> None:
    if not isinstance(model, EXPORTABLE):
        raise TypeError(f"model must be a fitted LPVDS or SEDS (the lpvDS form f(x) = Σ γ_k(x) "
                        f"A_k (x − x*)); got {type(model).__name__}.")
    A, b, att = (np.asarray(v, dtype=float) for v in (model.A_, model.b_, model.attractor_))
    scale = max(float(np.max(np.abs(attractor_offsets(A, att)))), float(np.max(np.abs(b))),
                1e-300)
    gap = float(np.max(np.abs(b - attractor_offsets(A, att))))
    if gap > _OFFSET_RTOL * scale:
        raise ValueError(f"the model's offsets are not b_k = −A_k x* (max deviation {gap:.3g}); "
                         "lpvDS-lib recomputes them from the attractor, so its field would "
                         "differ. Refit the model.")


def _header(model: Any, far_field: bool) -> str:
    head = (
        f"# lpvDS-lib model written by stableds {__version__} from a {type(model).__name__}.\n"
        "# f(x) = (sum_k gamma_k(x) A_k) (x - attractor); matrices flattened column-major.\n"
        "# lpvDS-lib computes the densities without logarithms and uses equal weights\n"
        f"# gamma_k = 1/K where sum_k Priors_k N(x|k) < {LPVDS_LIB_UNDERFLOW:g}.\n")
    if getattr(model, "off_data_field_", None) is not None:
        head += ("# The stableds model blends into x_dot = -rho (x - attractor) off the\n"
                 "# demonstrations (off_data='contract'); this file holds its mixture, the same\n"
                 "# field on the demonstrations (certified too). Fit with off_data='mixture'\n"
                 "# for a model whose field is this file's everywhere.\n")
    if far_field:
        return head + (
            f"# The last component is a far field (prior {FAR_WEIGHT:g}, A = mean of the others): "
            "with it\n"
            "# lpvDS-lib's field equals stableds' field of this file everywhere.\n")
    return head + (
        "# Away from the data lpvDS-lib's field therefore differs from stableds' predict (both\n"
        "# are certified); export with far_field=True to remove the difference, or check the\n"
        "# deployed field with\n"
        "# stableds.formats.lpvds_lib_predict(text, X).\n")


def far_field_component(weights: np.ndarray, means: np.ndarray, covariances: np.ndarray,
                        A: np.ndarray, attractor: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The mixture with one far-field component appended, for lpvDS-lib's equal-weight fallback.

    The component has prior ``FAR_WEIGHT`` (the others scaled by 1 − ``FAR_WEIGHT``), mean x*,
    covariance (``FAR_SPREAD`` · s)² I with s² the mixture's mean squared distance to x* per
    axis, and A_far = (1/K) Σ_k A_k. Far from the data it carries the largest log-weight, so the
    field is A_far (x − x*); where even its density underflows lpvDS-lib's equal weights over
    the K + 1 components give (Σ_k A_k + A_far)/(K + 1) = A_far too, so stableds' field of the
    extended mixture and lpvDS-lib's agree everywhere. A_far is a convex combination of the
    A_k, so every QLF / P-QLF condition the A_k meet holds for it as well.

    Parameters
    ----------
    weights : ndarray (K,)
    means : ndarray (K, d)
    covariances, A : ndarray (K, d, d)
    attractor : ndarray (d,)

    Returns
    -------
    (weights (K+1,), means (K+1, d), covariances (K+1, d, d), A (K+1, d, d))
    """
    d = attractor.shape[0]
    offset = means - attractor
    second = np.einsum("k,kij->ij", weights, covariances + np.einsum("ki,kj->kij", offset, offset))
    spread2 = FAR_SPREAD ** 2 * float(np.trace(second)) / d
    return (np.append((1.0 - FAR_WEIGHT) * weights, FAR_WEIGHT),
            np.vstack([means, attractor]),
            np.concatenate([covariances, spread2 * np.eye(d)[None]]),
            np.concatenate([A, A.mean(axis=0)[None]]))


def lpvds_yaml_text(model: LinearMixtureDS, *, name: str | None = None, x0_all: Any = None,
                    dt: float | None = None, far_field: bool = False) -> str:
    """A fitted LPV-DS or SEDS as the text of an lpvDS-lib YAML file (see the module docstring).

    The text starts with ``#`` comment lines naming the exporter and the runtime's arithmetic
    (equal weights where the densities underflow, see :func:`lpvds_lib_predict`).

    Parameters
    ----------
    model : LPVDS or SEDS
        Fitted model with b_k = −A_k x* (LPV-DS by construction, SEDS by its constraint).
        A SEDS is written with P = I, its set-wide ``margin_`` and ``constraint: "qlf"`` (its
        certificate V = ‖x − x*‖²); SEDS' far-field component, when it has one, is written as
        one more component. Tempered scheduling weights (``temperature_`` τ > 1) are written
        as the equal plain mixture (π', τΣ) of :func:`~stableds.math.gaussian.tempered_mixture`.
        one more component. The off-data blend (``off_data="contract"``,
        :class:`~stableds.ds.base.OffDataField`) has no lpvDS-lib form: the file holds the
        mixture (the model's field on the demonstrations, certified by the same conditions)
        and its header says so.
    name : str, optional
        Default: ``"stableds <class>"``.
    x0_all : array-like (n_demos, M), optional
        Demonstration starts, stored M×n_demos column-major.
    dt : float, optional
    far_field : bool, default False
        Append the component of :func:`far_field_component`: the field lpvDS-lib runs then
        equals stableds' field of the written file everywhere (:func:`load_lpvds_yaml`; on
        the data it moves from the model's by about ``FAR_WEIGHT`` relative), where without
        it lpvDS-lib's equal-weight fallback differs from the model away from the data.

    Raises
    ------
    TypeError
        ``model`` is not an LPVDS or SEDS.
    ValueError
        The model's offsets are not b_k = −A_k x*.
    """
    _check_exportable(model)
    d = model.n_dims_
    cls = type(model).__name__
    weights, means, covs, A = (np.asarray(v, dtype=float) for v in (
        model.weights_, model.means_, model.covariances_, model.A_))
    # lpvDS-lib has no temperature: the equal plain mixture (π', τΣ) is written.
    weights, covs = tempered_mixture(weights, covs, float(model.temperature_))
    if far_field:
        weights, means, covs, A = far_field_component(weights, means, covs, A,
                                                      np.asarray(model.attractor_, dtype=float))
    doc: dict[str, Any] = {
        "name": str(name) if name is not None else f"stableds {cls}",
        "K": int(len(weights)),
        "M": int(d),
        "Priors": _floats(weights),
        "Mu": _floats(means.T),
        "Sigma": [v for S in covs for v in _floats(S)],
        "A": [v for Ak in A for v in _floats(Ak)],
        "attractor": _floats(model.attractor_),
    }
    if x0_all is not None:
        x0 = np.asarray(x0_all, dtype=float).reshape(-1, d)
        doc["x0_all"] = _floats(x0.T)
    if dt is not None:
        doc["dt"] = float(dt)
    if isinstance(model, LPVDS):
        doc["P"] = _floats(model.P_)
        doc["constraint"] = str(model.constraint)
    else:
        doc["P"] = _floats(np.eye(d))
        doc["constraint"] = "qlf"
    doc["margin"] = float(model.margin_)
    doc["source_class"] = cls
    doc["far_field"] = bool(far_field)
    return _header(model, far_field) + yaml.safe_dump(doc, sort_keys=False,
                                                      default_flow_style=None)


def export_lpvds_yaml(model: LinearMixtureDS, path: str | Path, *, name: str | None = None,
                      overwrite: bool = False, x0_all: Any = None, dt: float | None = None,
                      far_field: bool = False) -> Path:
    """Write :func:`lpvds_yaml_text` to ``path`` (``far_field`` as there).

    Raises
    ------
    TypeError
        ``model`` is not an LPVDS or SEDS.
    ValueError
        The model's offsets are not b_k = −A_k x*.
    FileExistsError
        ``path`` exists and ``overwrite`` is False.
    """
    _check_exportable(model)
    path = check_writable(path, overwrite)
    return write_text(path, lpvds_yaml_text(model, name=name, x0_all=x0_all, dt=dt,
                                            far_field=far_field), overwrite=overwrite)


def _array(doc: dict, key: str, size: int, source: str, what: str, K: int, M: int
           ) -> np.ndarray:
    try:
        arr = np.asarray(doc[key], dtype=float).ravel()
    except (TypeError, ValueError):
        raise ModelFileError(f"{source}: {key} must be a list of numbers ({what}).") from None
    if arr.size != size:
        raise ModelFileError(
            f"{source}: {key} has {arr.size} numbers; K={K}, M={M} need {size} ({what}).")
    if not np.all(np.isfinite(arr)):
        raise ModelFileError(f"{source}: {key} contains NaN or infinite values.")
    return arr


def _count(value: Any, key: str, source: str) -> int:
    """K or M: a positive integer, also written as a float with an integer value (``7.0``)."""
    ok = (not isinstance(value, bool) and isinstance(value, (int, float))
          and float(value).is_integer() and value >= 1)
    if not ok:
        raise ModelFileError(f"{source}: {key} must be a positive integer (7 or 7.0); got "
                             f"{value!r}.")
    return int(value)


def _parse(text: str, source: str) -> dict[str, Any]:
    """The parameters of an lpvDS YAML text as arrays (covariances not yet checked)."""
    try:
        doc = yaml.load(text, Loader=_Loader)  # a SafeLoader subclass: no Python objects
    except yaml.YAMLError as exc:
        raise ModelFileError(f"{source} is not a valid YAML file ({exc}).") from None
    except RecursionError:
        raise ModelFileError(f"{source} nests too deeply to be an lpvDS YAML file.") from None
    if not isinstance(doc, dict):
        raise ModelFileError(f"{source} does not hold a YAML mapping of lpvDS keys.")
    missing = [k for k in REQUIRED_KEYS if k not in doc]
    if missing:
        raise ModelFileError(f"{source} lacks the key(s) {', '.join(missing)}; an lpvDS file "
                             f"needs {', '.join(REQUIRED_KEYS)}.")
    K, M = _count(doc["K"], "K", source), _count(doc["M"], "M", source)
    limits = current_limits()
    for key, val, field in (("K", K, "max_components"), ("M", M, "max_dims")):
        if val > getattr(limits, field):
            raise limit_error(source, f"{key} (components)" if key == "K" else
                              f"{key} (dimensions)", val, field, getattr(limits, field))
    out: dict[str, Any] = {"K": K, "M": M}
    out["weights"] = _array(doc, "Priors", K, source, "K priors", K, M)
    out["means"] = _array(doc, "Mu", K * M, source, "M×K means, column-major", K, M
                          ).reshape(K, M)
    for key, what in (("Sigma", "K M×M covariances, column-major"),
                      ("A", "K M×M matrices, column-major")):
        flat = _array(doc, key, K * M * M, source, what, K, M)
        out[key] = np.stack([c.reshape(M, M, order="F") for c in flat.reshape(K, M * M)])
    out["attractor"] = _array(doc, "attractor", M, source, "M coordinates", K, M)
    has_P = "P" in doc
    out["P"] = (_array(doc, "P", M * M, source, "M×M", K, M).reshape(M, M, order="F")
                if has_P else np.eye(M))
    constraint = doc.get("constraint", "pqlf" if has_P else "qlf")
    if constraint not in LPV_CONSTRAINTS:
        raise ModelFileError(f"{source}: constraint must be one of {LPV_CONSTRAINTS}; got "
                             f"{constraint!r}.")
    out["constraint"] = constraint
    margin = doc.get("margin", 0.0)
    if isinstance(margin, bool) or not isinstance(margin, (int, float)):
        raise ModelFileError(f"{source}: margin must be a number; got {margin!r}.")
    out["margin"] = float(margin)
    return out


def model_from_lpvds_yaml(text: str, *, source: str = "lpvDS YAML text") -> LPVDS:
    """An lpvDS-lib YAML text as a fitted :class:`LPVDS`.

    b_k = −A_k x* is recomputed; P is read from the extra key ``P`` when present (the model
    is then certified as P-QLF unless ``constraint`` says otherwise), else the identity
    (QLF). The certificate is recomputed from the parameters by
    :meth:`LPVDS.stability_certificate`. Priors that do not sum to 1 (lpvDS-lib's own files
    hold priors summing to 1/2 or 1/3) are normalized: the field is the same, since both
    stableds and lpvDS-lib normalize the weights γ_k.

    Parameters
    ----------
    text : str
    source : str
        The file as messages name it.

    Raises
    ------
    ModelFileError
        Not YAML, a missing key, K or M not a positive integer, a list whose size does not
        match K and M, negative priors, or a covariance that is not symmetric positive
        definite.
    """
    p = _parse(text, source)
    weights = p["weights"]
    if np.any(weights < 0) or not weights.sum() > 0:
        raise ModelFileError(f"{source}: Priors must be non-negative with a positive sum; got "
                             f"{np.array2string(weights, precision=3)}.")
    if abs(float(weights.sum()) - 1.0) > _PRIOR_SUM_TOL:
        weights = weights / weights.sum()
    model = LPVDS(constraint=p["constraint"], off_data="mixture")  # lpvDS-lib's field
    for name, value in LPVDS.OFF_DATA_LEGACY.items():
        setattr(model, name, value)
    model.P_ = p["P"]
    model.margin_ = p["margin"]
    model.temperature_ = 1.0
    model.length_unit_ = None  # lpvDS-lib files carry no length unit
    for name, value in (("weights_", weights), ("means_", p["means"]),
                        ("covariances_", p["Sigma"]), ("A_", p["A"]),
                        ("b_", attractor_offsets(p["A"], p["attractor"])),
                        ("attractor_", p["attractor"])):
        setattr(model, name, value)
    try:
        model._check_state()
        model._after_load()
    except ModelFileError as exc:
        raise ModelFileError(f"{source}: {exc}") from None
    except np.linalg.LinAlgError:
        raise ModelFileError(f"{source}: a covariance in Sigma is not positive definite.") \
            from None
    return model


def load_lpvds_yaml(path: str | Path) -> LPVDS:
    """Read an lpvDS-lib YAML file into a fitted :class:`LPVDS` (:func:`model_from_lpvds_yaml`).

    Raises
    ------
    FileNotFoundError, IsADirectoryError
        No file at ``path``, or a folder there (:func:`stableds.io.read_bytes`).
    ModelFileError
        Not UTF-8 YAML, or as in :func:`model_from_lpvds_yaml`.
    """
    path, data = read_bytes(path, what="lpvDS YAML file")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ModelFileError(f"{path} is not a valid YAML file ({exc}).") from None
    return model_from_lpvds_yaml(text, source=str(path))


def lpvds_lib_weights(text: str, X: Any) -> tuple[np.ndarray, np.ndarray]:
    """lpvDS-lib's scheduling weights γ_k(x) for the model in ``text``, and where it falls back.

    A re-implementation of the runtime's arithmetic (not of its code): for every point,
    p_k = exp(−|½ (x − μ_k)ᵀ Σ_k⁻¹ (x − μ_k)|) / sqrt((2π)^M (det Σ_k + 1e-50)) without
    logarithms, γ_k = π_k p_k / Σ_j π_j p_j, or γ_k = 1/K where Σ_j π_j p_j <
    ``LPVDS_LIB_UNDERFLOW`` (γ = 1 for K = 1).

    Parameters
    ----------
    text : str
        lpvDS YAML text (:func:`lpvds_yaml_text`, or a file lpvDS-lib ships).
    X : array-like (n, M)

    Returns
    -------
    gamma : ndarray (n, K)
    fallback : ndarray of bool (n,)
        Points where the equal weights are used.

    Raises
    ------
    ModelFileError
        As in :func:`model_from_lpvds_yaml`.
    DataError
        ``X`` of the wrong shape.
    """
    return _lib_weights(_parse(text, "lpvDS YAML text"), X)


def _lib_weights(p: dict[str, Any], X: Any) -> tuple[np.ndarray, np.ndarray]:
    pts, _ = as_points(X, "X", p["M"])
    if p["K"] == 1:
        return np.ones((len(pts), 1)), np.zeros(len(pts), dtype=bool)
    with np.errstate(over="ignore", under="ignore", divide="ignore", invalid="ignore"):
        inv, det = np.linalg.inv(p["Sigma"]), np.linalg.det(p["Sigma"])
        det = np.where(det < 0, 0.0, det)
        diff = pts[:, None, :] - p["means"][None]                           # (n, K, M)
        quad = np.abs(0.5 * np.einsum("nki,kij,nkj->nk", diff, inv, diff))
        dens = np.exp(-quad) / np.sqrt((2.0 * np.pi) ** p["M"] * (det + _LPVDS_LIB_DET_GUARD))
        gamma = p["weights"] * dens
        total = gamma.sum(axis=1, keepdims=True)
        fallback = total[:, 0] < LPVDS_LIB_UNDERFLOW
        gamma = np.where(fallback[:, None], 1.0 / p["K"],
                         gamma / np.where(fallback[:, None], 1.0, total))
    return gamma, fallback


def lpvds_lib_predict(text: str, X: Any, *, attractor: Any = None) -> np.ndarray:
    """The velocities lpvDS-lib's ``compute_f`` returns for the model in ``text``.

    f(x) = (Σ_k γ_k A_k)(x − x*) with lpvDS-lib's weights (:func:`lpvds_lib_weights`: no
    logarithms, equal weights where the densities underflow). Where they do not underflow it
    equals :meth:`LPVDS.predict` of the same file up to rounding.

    Parameters
    ----------
    text : str
        lpvDS YAML text (:func:`lpvds_yaml_text`, or a file lpvDS-lib ships).
    X : array-like (n, M) or (M,)
    attractor : array-like (M,), optional
        The attractor passed to ``compute_f``; default the file's ``attractor``.

    Returns
    -------
    ndarray, same shape as ``X``

    Raises
    ------
    ModelFileError
        As in :func:`model_from_lpvds_yaml`.
    DataError
        ``X`` or ``attractor`` of the wrong shape.
    """
    p = _parse(text, "lpvDS YAML text")
    pts, single = as_points(X, "X", p["M"])
    att = p["attractor"] if attractor is None else as_points(attractor, "attractor",
                                                             p["M"])[0][0]
    gamma, _ = _lib_weights(p, pts)
    A = np.einsum("nk,kij->nij", gamma, p["A"])
    out = np.einsum("nij,nj->ni", A, pts - att)
    return out[0] if single else out
