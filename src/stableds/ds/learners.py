"""Named learning methods and the nested learners of composite models.

A method name (``"seds"``, ``"lpvds-pqlf"``, ...) is an alias for a model specification
``{"class": ..., "params": ...}``, the same form model files store; the class is resolved
through the model registry (:func:`stableds.ds.base.model_class`), so this module imports no
estimator. Composite models (:class:`~stableds.ds.quaternion.QuaternionDS`,
:class:`~stableds.ds.pose.PoseDS`) build their parts here from a method name, an unfitted
model or a specification, and require each fitted part to be certified.
"""

from __future__ import annotations

import inspect
from typing import Any

import numpy as np

from ..demos import Demonstrations
from ..math.lyapunov import StabilityCertificate
from .base import DynamicalSystem, LinearMixtureDS, mixture_velocity_single, model_class

__all__ = ["METHODS", "method_model", "make_learner", "learner_spec", "fit_certified",
           "point_function"]

#: Method name -> (model specification, description).
METHODS: dict[str, tuple[dict[str, Any], str]] = {
    "gmr": ({"class": "GMRDS", "params": {}},
            "Gaussian mixture regression (unconstrained baseline, no stability)"),
    "seds": ({"class": "SEDS", "params": {"objective": "mse"}},
             "SEDS, mean-squared-error objective (QLF certificate)"),
    "seds-likelihood": ({"class": "SEDS", "params": {"objective": "likelihood"}},
                        "SEDS, likelihood objective (QLF certificate)"),
    "lpvds-qlf": ({"class": "LPVDS", "params": {"constraint": "qlf", "clustering": "gmm"}},
                  "LPV-DS on an EM+BIC mixture, QLF constraint (O1)"),
    "lpvds-pqlf": ({"class": "LPVDS", "params": {"constraint": "pqlf", "clustering": "gmm"}},
                   "LPV-DS on an EM+BIC mixture, P-QLF constraint (O3)"),
    "lpvds-pqlf-joint": ({"class": "LPVDS",
                          "params": {"constraint": "pqlf-joint", "clustering": "gmm"}},
                         "LPV-DS, P and A estimated jointly (O2)"),
    "lpvds-pcgmm-pqlf": ({"class": "LPVDS",
                          "params": {"constraint": "pqlf", "clustering": "pcgmm"}},
                         "LPV-DS on a PC-GMM mixture, P-QLF"),
    "lpvds-damm-pqlf": ({"class": "LPVDS", "params": {"constraint": "pqlf", "clustering": "damm"}},
                        "LPV-DS on a DAMM mixture, P-QLF"),
    "lpvds-dpgmm-pqlf": ({"class": "LPVDS",
                          "params": {"constraint": "pqlf", "clustering": "dpgmm"}},
                         "LPV-DS on a plain Dirichlet-process GMM (positions only), P-QLF"),
    "diffeo": ({"class": "DiffeoDS", "params": {}},
               "straight-line DS pulled back through a learned diffeomorphism (non-quadratic "
               "Lyapunov function)"),
    "pose": ({"class": "PoseDS", "params": {}},
             "position (LPV-DS P-QLF) + orientation (quaternion LPV-DS QLF), for poses"),
}


def method_model(method: str, *, random_state: int | None = 0, **settings: Any
                 ) -> DynamicalSystem:
    """An unfitted model for a method name.

    Parameters
    ----------
    method : str
        A key of :data:`METHODS`.
    random_state : int or None, default 0
        Passed on to models that take one.
    **settings
        Further constructor settings (e.g. ``n_components``).

    Raises
    ------
    ValueError
        Unknown method.
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(METHODS)}; got {method!r}.")
    spec = METHODS[method][0]
    cls = model_class(spec["class"])
    if "random_state" in inspect.signature(cls).parameters:
        settings["random_state"] = random_state
    return cls(**spec["params"], **settings)


def make_learner(spec: Any, name: str, default: str) -> DynamicalSystem:
    """A fresh unfitted model from a method name, a model instance (copied, never modified) or
    a ``{"class", "params"}`` dict (the form stored in model files).

    Raises
    ------
    ValueError
        Unknown method name (the message starts with ``name``).
    TypeError
        ``spec`` of another type.
    """
    if spec is None:
        spec = default
    if isinstance(spec, str):
        try:
            return method_model(spec)
        except ValueError as exc:
            raise ValueError(f"{name}: {exc}") from None
    if isinstance(spec, DynamicalSystem):
        return type(spec)(**spec.get_params(deep=False))
    if isinstance(spec, dict) and set(spec) == {"class", "params"}:
        return model_class(spec["class"])(**spec["params"])
    raise TypeError(
        f"{name} must be a method name such as {default!r}, an unfitted DynamicalSystem or a "
        f"{{'class': ..., 'params': ...}} dict; got {type(spec).__name__}."
    )


def learner_spec(spec: Any) -> Any:
    """The JSON-ready form of a learner setting (instances become class + settings)."""
    if isinstance(spec, DynamicalSystem):
        return {"class": type(spec).__name__, "params": spec.get_params(deep=False)}
    return spec


def fit_certified(learner: DynamicalSystem, data: Demonstrations | tuple[np.ndarray, ...],
                  attractor: np.ndarray, name: str) -> StabilityCertificate:
    """Fit ``learner`` on Demonstrations or an ``(X, X_dot)`` pair; its certificate must hold.

    Raises
    ------
    ValueError
        The fitted model has no valid stability certificate.
    """
    if isinstance(data, Demonstrations):
        learner.fit(data, attractor=attractor)
    else:
        learner.fit(data[0], data[1], attractor=attractor)
    cert = learner.stability_certificate()
    if not cert.holds:
        raise ValueError(
            f"{name}: the fitted {type(learner).__name__} has no valid stability certificate "
            f"({cert.message}); use a certified learner such as 'lpvds-qlf', 'lpvds-pqlf' or "
            "'seds'."
        )
    return cert


def point_function(model: DynamicalSystem) -> Any:
    """``x (d,) -> f(x) (d,)`` with the fewest numpy calls (real-time single evaluations):
    :func:`~stableds.ds.base.mixture_velocity_single` for linear mixtures, else the model's
    own ``_predict`` on one row."""
    if type(model)._predict is LinearMixtureDS._predict:
        cache = model._cache
        return lambda x: mixture_velocity_single(x, cache)
    f = model._predict
    return lambda x: f(x[None, :])[0]
