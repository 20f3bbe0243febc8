"""A global diffeomorphism of ℝᵈ from additive coupling layers, and a DS pulled back through it.

The map
-------
φ = c_L ∘ … ∘ c_1 acts on normalized coordinates u = (x − x*) / ℓ. Layer l conditions on one
coordinate k = k_l and shifts all the others by a smooth function of it (an additive coupling
layer, Dinh, Krueger & Bengio 2015, "NICE: Non-linear Independent Components Estimation",
ICLR workshop; with random-Fourier-feature conditioners as in Rana et al. 2020,
"Euclideanizing Flows: Diffeomorphic Reduction for Learning Stable Dynamical Systems", L4DC,
after Rahimi & Recht 2007, "Random Features for Large-Scale Kernel Machines", NeurIPS):

    c_l(u) = u + t_l(u_k),   t_l(s) = √(2/M) Σ_m θ_lm cos(ω_lm s + β_lm),   (θ_lm)_k = 0.

Why φ is a global diffeomorphism of ℝᵈ onto ℝᵈ: c_l leaves u_k unchanged, so it has the
explicit inverse c_l⁻¹(y) = y − t_l(y_k), defined on all of ℝᵈ; both are C^∞, and
J_{c_l} = I + t_l'(u_k) e_kᵀ is unit triangular (t_l' has a zero k-th entry), so det J = 1
everywhere. A composition of such maps is a C^∞ diffeomorphism with det J_φ = 1, whatever the
weights θ: invertibility holds by construction, and the certificate checks only that the stored
parameters have this structure (the k-th column of every θ_l is zero, all finite). Since
‖t_l'‖ ≤ b_l = √(2/M) Σ_m |ω_lm| ‖θ_lm‖ (a closed form of the parameters),
‖J_{c_l}⁻¹‖ = ‖I − t_l' e_kᵀ‖ ≤ 1 + b_l and Lip(φ⁻¹) ≤ Π_l (1 + b_l).

The dynamical system
--------------------
f(x) = ℓ s(u) J_φ(u)⁻¹ g(φ(u)), g(z) = −a (z − z*), z* = φ(0), a > 0, and a speed factor
s(u) = s_floor + exp(σ(u)) μ(u) > 0, σ(u) = σ₀ + Σ_j η_j ρ(‖u − p_j‖ / r_j), s_floor ≥ 0 a
stored constant, μ(u) = ‖φ(u) − z*‖ / ‖J_φ(u)⁻¹(φ(u) − z*)‖ (:func:`distance_multiplier`;
μ ≡ 1 in the former "ratio" form) and ρ Wendland's compactly supported C² function
(Wendland 1995, "Piecewise polynomial, positive definite and compactly supported radial
functions of minimal degree", Advances in Computational Mathematics). With μ the speed is
ℓa(s_floor ‖J_φ⁻¹E‖ + e^σ ‖E‖), E = φ(u) − z*: its free part is set by σ and the latent
distance to the target (the remaining arc length along the unrolled path), not by the
stretching of J_φ⁻¹, which varies fast off the demonstrations. The trajectories of f
are φ⁻¹ of the straight lines of g to z*, run through at the speed set by s. V(x) =
‖φ(u) − z*‖² is a Lyapunov function with V̇ = 2(z − z*)ᵀ J_φ u̇ = −2a s(u) V ≤ −λ V,
λ = 2a s_min, s_min a certain lower bound of s (:func:`speed_lower_bound`, at least s_floor
since exp(σ) μ > 0 whatever σ: the floor is a parameter of its own, so meeting it constrains
nothing else of the speed profile); V is radially
unbounded since ‖u‖ ≤ Lip(φ⁻¹)‖φ(u) − z*‖, so x* is globally exponentially stable and
V ≥ ‖x − x*‖² / (ℓ Lip(φ⁻¹))² (the constant :func:`distance_constant` used by the time bound).
f is C^∞ away from x* and Lipschitz at x* (μ depends on the direction of approach there).
Any further term ≥ 0 added to s (the learner's off-data floor, ``extra`` of
:func:`point_velocity`) keeps V̇ = −2a s V ≤ −λ V with the same λ.

Matching
--------
φ is fitted as Perrin & Schlehuber-Caissier 2016 ("Fast diffeomorphic matching to learn
globally asymptotically stable nonlinear dynamical systems", Systems & Control Letters) fit
theirs: the demonstrations' mean path is matched onto a straight line ending at the
attractor, each point at its remaining arc length (:func:`line_targets`, an isometric
unrolling, so φ need not stretch the curve), by L-BFGS on the squared distance with the
analytic gradient of :func:`matching_loss`, optionally plus a multiple of the field's mean
direction error at the training points (:func:`direction_loss`, the velocity directions
that Rana et al. 2020 match with their pulled-back field, without its speed, which σ sets
afterwards: the path matching fixes φ along the mean path only, and the demos that stray
from it are matched by their directions); then σ is fitted by penalized least squares of
the velocity error along the field's direction (:func:`fit_speed`). Neumann & Steil
2015 ("Learning robot motions with stable dynamical systems under diffeomorphic
transformations", Robotics and Autonomous Systems) learn the same kind of pull-back of a
stable latent system.
"""

from __future__ import annotations

import math
import struct
from array import array
from dataclasses import dataclass, replace
from operator import mul

import numpy as np

__all__ = [
    "wendland",
    "CouplingMaps",
    "random_couplings",
    "layer_tables",
    "coupling_forward",
    "coupling_inverse",
    "coupling_structure_error",
    "layer_slope_bounds",
    "inverse_lipschitz_bound",
    "matching_loss",
    "direction_loss",
    "fit_couplings",
    "latent_pullback",
    "distance_multiplier",
    "pullback_velocity",
    "TABLE_STEP",
    "TABLE_MARGIN",
    "PointField",
    "point_field",
    "point_velocity",
    "speed_field",
    "speed_lower_bound",
    "fit_speed",
    "cover_centers",
    "resampled_paths",
    "mean_path",
    "line_targets",
    "direction_points",
]


#: 0-d constants: numpy takes them as they are, where a Python float is converted on every
#: call (a quarter of a small array operation's cost on the one-point path).
_ZERO, _ONE, _FOUR = np.array(0.0), np.array(1.0), np.array(4.0)


def wendland(u: np.ndarray) -> np.ndarray:
    """ρ(u) = (1 − u)⁴(4u + 1) for 0 ≤ u < 1, 0 for u ≥ 1 (values in [0, 1], ρ(0) = 1)."""
    s = np.maximum(_ONE - u, _ZERO)
    s *= s
    s *= s
    t = _FOUR * u
    t += _ONE
    s *= t
    return s


@dataclass(frozen=True)
class CouplingMaps:
    """Parameters of φ: L additive coupling layers with M random features each.

    Attributes
    ----------
    conditioners : ndarray (L,) of int
        The coordinate k_l each layer conditions on.
    frequencies : ndarray (L, M)
    phases : ndarray (L, M)
    weights : ndarray (L, M, d)
        θ_l; column k_l of each θ_l is zero.
    """

    conditioners: np.ndarray
    frequencies: np.ndarray
    phases: np.ndarray
    weights: np.ndarray


def random_couplings(n_dims: int, n_layers: int, n_features: int, bandwidth: float,
                     rng: np.random.Generator) -> CouplingMaps:
    """Layers conditioning on coordinates 0, 1, …, d − 1 in turn, with frequencies
    ω ~ N(0, 1/bandwidth²) and phases β ~ U[0, 2π) (a Gaussian kernel of that length scale),
    and zero weights (φ = identity)."""
    return CouplingMaps(
        conditioners=np.arange(n_layers) % n_dims,
        frequencies=rng.normal(size=(n_layers, n_features)) / bandwidth,
        phases=rng.uniform(0.0, 2.0 * np.pi, size=(n_layers, n_features)),
        weights=np.zeros((n_layers, n_features, n_dims)),
    )


def _features(s: np.ndarray, omega: np.ndarray, phase: np.ndarray, derivative: bool = False
              ) -> tuple[np.ndarray, np.ndarray | None]:
    """√(2/M) cos(ω s + β) (n, M) and, optionally, its derivative in s."""
    c0 = np.sqrt(2.0 / omega.shape[0])
    arg = np.multiply.outer(s, omega) + phase
    F = c0 * np.cos(arg)
    dF = -c0 * np.sin(arg) * omega if derivative else None
    return F, dF


def layer_tables(maps: CouplingMaps) -> list[tuple[int, np.ndarray, np.ndarray, np.ndarray,
                                                    np.ndarray]]:
    """Per layer (k, ω, β, √(2/M) θ, −√(2/M) ω θ): t(s) = cos(ω s + β) @ the 4th and
    t'(s) = sin(ω s + β) @ the 5th, precomputed once for repeated evaluations."""
    c0 = np.sqrt(2.0 / max(maps.frequencies.shape[-1], 1))
    return [(int(k), om, ph, c0 * th, -c0 * om[:, None] * th) for k, om, ph, th in zip(
        maps.conditioners, maps.frequencies, maps.phases, maps.weights, strict=True)]


def coupling_forward(U: np.ndarray, maps: CouplingMaps | list, *, jacobian: bool = False
                     ) -> tuple[np.ndarray, np.ndarray | None]:
    """φ(u) and, optionally, J_φ(u) for points (n, d).

    Parameters
    ----------
    U : ndarray (n, d)
    maps : CouplingMaps, or its :func:`layer_tables`
    jacobian : bool, default False

    Returns
    -------
    Z : ndarray (n, d)
    J : ndarray (n, d, d) or None
    """
    tables = layer_tables(maps) if isinstance(maps, CouplingMaps) else maps
    Y = np.array(U, dtype=float)
    n, d = Y.shape
    J = np.broadcast_to(np.eye(d), (n, d, d)).copy() if jacobian else None
    for k, omega, phase, shift, slope in tables:
        arg = np.multiply.outer(Y[:, k], omega)
        arg += phase
        if jacobian:
            # J ← (I + t' e_kᵀ) J = J + t' (row k of J)
            J += (np.sin(arg) @ slope)[:, :, None] * J[:, k][:, None, :]
        Y += np.cos(arg) @ shift
    return Y, J


def coupling_inverse(Z: np.ndarray, maps: CouplingMaps) -> np.ndarray:
    """φ⁻¹(z) for points (n, d): the layers undone in reverse order, y − t_l(y_k)."""
    Y = np.array(Z, dtype=float)
    for k, omega, phase, theta in reversed(list(zip(
            maps.conditioners, maps.frequencies, maps.phases, maps.weights, strict=True))):
        Y -= _features(Y[:, k], omega, phase)[0] @ theta
    return Y


def coupling_structure_error(maps: CouplingMaps) -> str | None:
    """Why the parameters do not define a composition of coupling layers, or None.

    Checks shapes, finite values, conditioners in [0, d) and the zero k_l-th column of every
    θ_l (without it a layer is no longer triangular and may not be invertible).
    """
    th = np.asarray(maps.weights)
    if th.ndim != 3:
        return f"weights must have shape (L, M, d); got {th.shape}"
    L, M, d = th.shape
    k = np.asarray(maps.conditioners)
    for name, arr, shape in (("conditioners", k, (L,)), ("frequencies", maps.frequencies, (L, M)),
                             ("phases", maps.phases, (L, M))):
        if np.shape(arr) != shape:
            return f"{name} must have shape {shape}; got {np.shape(arr)}"
    for name, arr in (("weights", th), ("frequencies", maps.frequencies),
                      ("phases", maps.phases)):
        if not np.all(np.isfinite(arr)):
            return f"{name} holds NaN or infinite values"
    if L and (np.any(k != np.round(k)) or k.min() < 0 or k.max() >= d):
        return f"conditioners must be integers in [0, {d}); got {k.tolist()}"
    k = k.astype(int)
    bad = [int(l_) for l_ in range(L) if np.any(th[l_, :, k[l_]] != 0.0)]
    if bad:
        return (f"layers {bad} shift the coordinate they condition on (their weights' column "
                "k_l is not zero), so they are not coupling layers")
    return None


def layer_slope_bounds(maps: CouplingMaps) -> np.ndarray:
    """b_l = √(2/M) Σ_m |ω_lm| ‖θ_lm‖ ≥ sup ‖t_l'‖, shape (L,)."""
    M = maps.frequencies.shape[1] if maps.frequencies.ndim == 2 else 1
    return np.sqrt(2.0 / M) * np.einsum(
        "lm,lm->l", np.abs(maps.frequencies), np.linalg.norm(maps.weights, axis=2))


def inverse_lipschitz_bound(maps: CouplingMaps) -> float:
    """Lip(φ⁻¹) ≤ Π_l (1 + b_l) (module notes)."""
    return float(np.exp(np.sum(np.log1p(layer_slope_bounds(maps)))))


def matching_loss(maps: CouplingMaps, U: np.ndarray, targets: np.ndarray, ridge: float
                  ) -> tuple[float, np.ndarray]:
    """½Σ‖φ(u_n) − q_n‖² + ½ ridge ‖θ‖² and its gradient in θ (L, M, d), by back-propagation.

    With y^l the input of layer l and λ = ∂loss/∂y^{l+1}: ∂loss/∂θ_l = F_l(y^l_k)ᵀ λ, and
    ∂loss/∂y^l = λ + e_k (F_l'(y^l_k) θ_l λ) (the shift depends on y^l_k only).
    """
    Y = np.array(U, dtype=float)
    inputs, features = [], []
    for k, omega, phase, theta in zip(maps.conditioners, maps.frequencies, maps.phases,
                                      maps.weights, strict=True):
        inputs.append(Y[:, k].copy())
        features.append(_features(Y[:, k], omega, phase)[0])
        Y += features[-1] @ theta
    R = Y - targets
    th = maps.weights
    loss = 0.5 * float(np.sum(R * R)) + 0.5 * ridge * float(np.sum(th * th))
    lam = R
    grad = np.empty_like(th)
    c0 = np.sqrt(2.0 / max(maps.frequencies.shape[-1], 1))
    for layer in range(len(inputs) - 1, -1, -1):
        k = maps.conditioners[layer]
        omega = maps.frequencies[layer]
        F = features[layer]
        dF = -c0 * np.sin(np.multiply.outer(inputs[layer], omega) + maps.phases[layer]) * omega
        grad[layer] = F.T @ lam
        lam[:, k] += np.einsum("nm,nm->n", dF, lam @ th[layer].T)
    grad += ridge * th
    for layer, k in enumerate(maps.conditioners):
        grad[layer, :, k] = 0.0
    return loss, grad


def direction_loss(maps: CouplingMaps, U: np.ndarray, V: np.ndarray
                   ) -> tuple[float, np.ndarray]:
    """Mean over the points of 1 − cos∠(v_n, −J_φ(u_n)⁻¹(φ(u_n) − φ(0))) and its gradient in θ.

    −J_φ⁻¹(φ(u) − φ(0)) is the direction of the pulled-back field at u (whatever the speed
    factor), so the loss is the field's mean direction error ė at the points: 0 where it
    points along v, 2 where it runs against it. It is measured in the data space, not in
    latent space, because J_φ⁻¹ can turn a small latent angle into a large one.

    Parameters
    ----------
    maps : CouplingMaps
    U : ndarray (n, d)
        Normalized points, none at the attractor.
    V : ndarray (n, d)
        Velocities there (only their directions matter), none zero.

    Returns
    -------
    loss : float
    grad : ndarray (L, M, d)
        By back-propagation: with w = J⁻¹E, E = φ(u) − φ(0), and g = ∂loss/∂w,
        dloss = pᵀ(dE − dJ w) with p = J⁻ᵀg, i.e. the gradient of the linear loss
        pᵀφ(u) − (Σp)ᵀφ(0) − pᵀ(J w) at fixed p and w. Layer l maps (y, v) to
        (y + t_l(y_k), v + t_l'(y_k) v_k), so with λ, ν = ∂/∂(y, v) after it,
        ∂/∂θ_l = Fᵀλ + (v_k F')ᵀν, ∂/∂y_k gains F'θ_l λ + v_k F''θ_l ν and ∂/∂v_k gains
        F'θ_l ν (F the layer's features of y_k).
    """
    n, d = U.shape
    Y = np.vstack([U, np.zeros((1, d))])
    J = np.broadcast_to(np.eye(d), (n, d, d)).copy()
    layers = []
    for k, omega, phase, theta in zip(maps.conditioners, maps.frequencies, maps.phases,
                                      maps.weights, strict=True):
        F, dF = _features(Y[:, k], omega, phase, derivative=True)
        slope = dF[:n] @ theta                    # t_l'(y_k) at the points (n, d)
        J += slope[:, :, None] * J[:, k][:, None, :]
        Y += F @ theta
        layers.append((F, dF, slope))
    E = Y[:n] - Y[n]
    W = np.linalg.solve(J, E[:, :, None])[:, :, 0]
    nw = np.maximum(np.sqrt(np.einsum("nd,nd->n", W, W)), 1e-300)
    vhat = V / np.maximum(np.sqrt(np.einsum("nd,nd->n", V, V)), 1e-300)[:, None]
    c = np.einsum("nd,nd->n", vhat, W) / nw      # cos∠(v, w) = −cos∠(v, field)
    loss = float(np.mean(1.0 + c))
    g = (vhat - c[:, None] * W / nw[:, None]) / (nw[:, None] * n)
    P = np.linalg.solve(np.swapaxes(J, 1, 2), g[:, :, None])[:, :, 0]
    # the tangent w through the layers (its k-th entry at each layer's input)
    T = W.copy()
    tangents = []
    for (k, (_, _, slope)) in zip(maps.conditioners, layers, strict=True):
        tangents.append(T[:, k].copy())
        T += slope * T[:, k][:, None]
    lam = np.vstack([P, -P.sum(axis=0, keepdims=True)])
    nu = -P
    th = maps.weights
    grad = np.empty_like(th)
    for layer in range(len(layers) - 1, -1, -1):
        k = maps.conditioners[layer]
        F, dF, _ = layers[layer]
        vk = tangents[layer]
        grad[layer] = F.T @ lam + (dF[:n] * vk[:, None]).T @ nu
        a = lam @ th[layer].T                     # (n + 1, M)
        b = nu @ th[layer].T                      # (n, M)
        lam[:, k] += np.einsum("nm,nm->n", dF, a)
        lam[:n, k] -= vk * np.einsum("nm,nm->n", F[:n] * maps.frequencies[layer] ** 2, b)
        nu[:, k] += np.einsum("nm,nm->n", dF[:n], b)
    for layer, k in enumerate(maps.conditioners):
        grad[layer, :, k] = 0.0
    return loss, grad


def fit_couplings(U: np.ndarray, targets: np.ndarray, maps: CouplingMaps, *, ridge: float,
                  max_iter: int, tol: float = 1e-10,
                  directions: tuple[np.ndarray, np.ndarray] | None = None,
                  direction_weight: float = 0.0) -> tuple[CouplingMaps, dict]:
    """θ minimizing :func:`matching_loss` (relative to its value at φ = identity) plus
    ``direction_weight`` × :func:`direction_loss` at ``directions`` = (points, velocities),
    by L-BFGS-B (scipy) from ``maps.weights``.

    Returns
    -------
    maps : CouplingMaps
        With the fitted weights.
    info : dict
        ``loss`` (final, the matching's share relative to the loss of φ = identity),
        ``direction_loss`` (final mean 1 + cos, nan without ``directions``), ``n_iter``,
        ``status``.
    """
    from scipy.optimize import minimize

    shape = maps.weights.shape
    base = 0.5 * float(np.sum((U - targets) ** 2)) or 1.0
    use_dir = directions is not None and direction_weight > 0.0

    def fun(flat: np.ndarray) -> tuple[float, np.ndarray]:
        m = CouplingMaps(maps.conditioners, maps.frequencies, maps.phases,
                         flat.reshape(shape))
        loss, grad = matching_loss(m, U, targets, ridge)
        loss, grad = loss / base, grad / base
        if use_dir:
            dl, dg = direction_loss(m, *directions)
            loss, grad = loss + direction_weight * dl, grad + direction_weight * dg
        return loss, grad.ravel()

    res = minimize(fun, maps.weights.ravel(), jac=True, method="L-BFGS-B",
                   options={"maxiter": int(max_iter), "ftol": tol, "gtol": 1e-12})
    theta = res.x.reshape(shape).copy()
    for layer, k in enumerate(maps.conditioners):
        theta[layer, :, k] = 0.0
    fitted = CouplingMaps(maps.conditioners, maps.frequencies, maps.phases, theta)
    match = matching_loss(fitted, U, targets, ridge)[0] / base
    dl = direction_loss(fitted, *directions)[0] if use_dir else float("nan")
    return fitted, {"loss": float(match), "direction_loss": float(dl), "n_iter": int(res.nit),
                    "status": str(res.message)}


def latent_pullback(U: np.ndarray, maps: CouplingMaps | list, latent_target: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    """E = φ(u) − z* and W = J_φ(u)⁻¹ E for normalized points (n, d); each (n, d).

    The pulled-back field is u̇ = −a s(u) W (:func:`pullback_velocity`).
    """
    Z, J = coupling_forward(U, maps, jacobian=True)
    E = Z - latent_target
    return E, np.linalg.solve(J, E[:, :, None])[:, :, 0]


def distance_multiplier(E: np.ndarray, W: np.ndarray) -> np.ndarray:
    """μ = ‖E‖ / ‖W‖ (n,), 1 where E = 0 (the attractor).

    With the speed factor s = s_floor + e^σ μ the field's speed is ℓa(s_floor‖W‖ + e^σ‖E‖):
    its free part is set by σ and the latent distance ‖φ(u) − z*‖ (the remaining arc length
    along the unrolled path), not by how much J_φ⁻¹ stretches (which varies quickly off the
    demonstrations and does not carry over to nearby paths). μ ≥ 1/‖J_φ⁻¹‖ ≥ 1/Lip(φ⁻¹).
    """
    e = np.sqrt(np.einsum("nd,nd->n", E, E))
    w = np.sqrt(np.einsum("nd,nd->n", W, W))
    out = np.ones(len(e))
    np.divide(e, w, out=out, where=w > 0)
    return out


def capped_floor(extra: float, cap: float, w_norm: float | np.ndarray) -> float | np.ndarray:
    """min(``extra``, ``cap`` / ‖W‖): a term ≥ 0 added to the speed factor s whose own
    share of the speed, ℓa·extra·‖W‖ (W = J_φ⁻¹(φ(u) − z*)), stays below ℓa·``cap``.

    ``cap`` ≤ 0 means no cap; where ‖W‖ = 0 (the attractor) ``extra`` is kept. ``w_norm`` is
    one float (the one-point path, no array round trip) or an array (n,) (the batch path);
    the result has its form. Used for the learner's off-data floor (``DiffeoDS``).
    """
    if isinstance(w_norm, float):
        return cap / w_norm if cap > 0.0 and extra * w_norm > cap else extra
    out = np.full(np.shape(w_norm), float(extra))
    if cap > 0.0:
        np.divide(cap, w_norm, out=out, where=extra * w_norm > cap)
    return out


def pullback_velocity(U: np.ndarray, maps: CouplingMaps | list, latent_target: np.ndarray,
                      gain: float, speed: np.ndarray | None = None) -> np.ndarray:
    """u̇ = s(u) J_φ(u)⁻¹ (−a (φ(u) − z*)) for normalized points (n, d).

    Parameters
    ----------
    U : ndarray (n, d)
    maps : CouplingMaps, or its :func:`layer_tables`
    latent_target : ndarray (d,)
        z* = φ(0).
    gain : float
        a > 0.
    speed : ndarray (n,), optional
        s(u) > 0 at the points (:func:`speed_field`); 1 when omitted.
    """
    _, W = latent_pullback(U, maps, latent_target)
    W *= -gain
    if speed is not None:
        W *= speed[:, None]
    return W


#: The one-point path reads each layer's shift t_l and slope t_l' from cubic Hermite tables
#: with nodes h apart, ω_max h = TABLE_STEP (ω_max the layer's largest |ω|): the error of
#: either is at most (ω_max h)⁴ / 384 ≈ 3e-11 times its bound √(2/M) Σ_m |ω_m|^j ‖θ_m‖ ...
TABLE_STEP = 0.01
#: ... over the range of the conditioning coordinate that the given points reach, widened by
#: this (normalized units) on each side; outside it the layer is evaluated exactly.
TABLE_MARGIN = 2.0
#: One interval's 8 Hermite coefficients (of t_j, then of t_j') read from a table's bytes at
#: an offset, as floats, in one call.
_EIGHT_FLOATS = struct.Struct("8d").unpack_from


@dataclass(frozen=True)
class PointField:
    """The pulled-back field prepared for one point at a time (:func:`point_velocity`).

    Attributes
    ----------
    layers : tuple of (int, tuple of int, ndarray (2, 2M), ndarray (2M, 2d), tuple or None)
        Per layer (k, the other coordinates, A, W, table): with a = sin((s, 1) A), a @ W is
        (t(s), t'(s)); A stacks ω‖ω over (β + π/2)‖β, so one sine gives cos and sin
        (cos x = sin(x + π/2)), and W = [[√(2/M) θ, 0], [0, −√(2/M) ω θ]]. ``table`` is
        (s₀, 1/h, n, rows): on [s₀, s₀ + n h) row i (8(d − 1) floats of the flat array
        ``rows``, from 8(d − 1)i) holds, for each other coordinate j in turn, the 4 cubic
        Hermite coefficients of t_j and then the 4 of t_j', on [s₀ + ih, s₀ + (i+1)h] in
        f = (s − s₀)/h − i (:data:`TABLE_STEP`); None: the layer is always evaluated exactly.
    latent_target : tuple of float
        z* = φ(0).
    gain : float
    bump_table : ndarray (P, d + 2)
        [−2p_j/r_j², ‖p_j‖²/r_j², 1/r_j²]: q_j² = ‖u − p_j‖²/r_j² is bump_table @ (u, 1, ‖u‖²).
    weights : ndarray (P,)
    offset, floor : float
    distance : bool
        Whether s carries the multiplier μ of :func:`distance_multiplier`.
    """

    layers: tuple
    latent_target: tuple
    gain: float
    bump_table: np.ndarray
    weights: np.ndarray
    offset: float
    floor: float
    distance: bool

    @property
    def planar(self) -> tuple:
        """The 2-D loop's per-layer (k, s₀, 1/h, n, rows, A, W) (n = 0 without a table)."""
        return self._flat()[0]

    @property
    def flat_layers(self) -> tuple:
        """The d-D loop's per-layer (k, others, s₀, 1/h, n, rows, 64(d − 1), A, W) (a table
        row's width in bytes)."""
        return self._flat()[1]

    @property
    def reversed_layers(self) -> tuple:
        """(k_l, its other coordinates reversed) for l = L, …, 1."""
        return self._flat()[2]

    def _flat(self) -> tuple:
        cached = self.__dict__.get("_flat_cache")
        if cached is None:
            no_table = (0.0, 0.0, 0, array("d"))
            planar = tuple((k, *(t if t is not None else no_table), A, W)
                           for k, _, A, W, t in self.layers)
            flat = tuple((k, others, *(t if t is not None else no_table), 64 * len(others), A, W)
                         for k, others, A, W, t in self.layers)
            cached = (planar, flat,
                      tuple((k, others[::-1]) for k, others, *_ in reversed(self.layers)))
            object.__setattr__(self, "_flat_cache", cached)
        return cached


def _hermite_rows(values: np.ndarray, slopes: np.ndarray, h: float) -> np.ndarray:
    """Cubic Hermite coefficients (a, b, c, e) of p(f) = a + bf + cf² + ef³ on each interval
    of nodes h apart, from the values (n + 1, q) and derivatives (n + 1, q): shape (n, q, 4)."""
    y0, y1, m0, m1 = values[:-1], values[1:], h * slopes[:-1], h * slopes[1:]
    return np.stack([y0, m0, 3.0 * (y1 - y0) - 2.0 * m0 - m1, 2.0 * (y0 - y1) + m0 + m1],
                    axis=-1)


def _layer_table(omega: np.ndarray, phase: np.ndarray, theta: np.ndarray,
                 others: tuple[int, ...], lo: float, hi: float) -> tuple | None:
    """(s₀, 1/h, n, rows) of :class:`PointField` for one layer on [lo, hi]."""
    w_max = float(np.max(np.abs(omega), initial=0.0))
    if not others or w_max == 0.0 or not hi > lo:
        return None
    h = TABLE_STEP / w_max
    n = max(int(np.ceil((hi - lo) / h)), 1)
    nodes = lo + h * np.arange(n + 1)
    c0 = np.sqrt(2.0 / len(omega))
    arg = np.multiply.outer(nodes, omega) + phase
    cos, sin = c0 * np.cos(arg), c0 * np.sin(arg)
    th = theta[:, list(others)]
    t, t1 = cos @ th, -(sin * omega) @ th              # t, t'
    t2 = -(cos * omega ** 2) @ th                      # t''
    # per row: for each other coordinate the 4 coefficients of t, then the 4 of t'
    rows = np.concatenate([_hermite_rows(t, t1, h), _hermite_rows(t1, t2, h)],
                          axis=2).reshape(n, -1)
    return (float(lo), 1.0 / h, n, array("d", rows.ravel()))   # 8 bytes a coefficient


def point_field(maps: CouplingMaps, latent_target: np.ndarray, gain: float,
                centers: np.ndarray, radius: float | np.ndarray, weights: np.ndarray,
                offset: float, floor: float = 0.0, *, distance: bool = False,
                span: np.ndarray | None = None) -> PointField:
    """Precompute :class:`PointField` from φ's layers and the speed factor's parameters.

    ``span`` (n, d): normalized points whose path through the layers sets each layer's
    table range (widened by :data:`TABLE_MARGIN`); None: no tables (every layer exact).
    With tables, z* is φ(0) as the tables give it (``latent_target`` is then not used), so
    that the attractor stays an exact equilibrium of the one-point field.
    """
    M = maps.frequencies.shape[1] if maps.frequencies.ndim == 2 else 1
    d = maps.weights.shape[2]
    c0 = np.sqrt(2.0 / max(M, 1))
    Y = None if span is None or len(span) == 0 else np.array(span, dtype=float).reshape(-1, d)
    layers = []
    for k, omega, phase, theta in zip(maps.conditioners, maps.frequencies, maps.phases,
                                      maps.weights, strict=True):
        k = int(k)
        others = tuple(j for j in range(d) if j != k)
        A = np.vstack([np.concatenate([omega, omega]),
                       np.concatenate([phase + 0.5 * np.pi, phase])])
        W = np.zeros((2 * M, 2 * d))
        W[:M, :d] = c0 * theta
        W[M:, d:] = -c0 * omega[:, None] * theta
        table = None
        if Y is not None:
            table = _layer_table(omega, phase, theta, others, float(Y[:, k].min()) -
                                 TABLE_MARGIN, float(Y[:, k].max()) + TABLE_MARGIN)
            Y += c0 * np.cos(np.multiply.outer(Y[:, k], omega) + phase) @ theta
        layers.append((k, others, A, W, table))
    C = np.asarray(centers, dtype=float).reshape(-1, d)
    r2 = np.broadcast_to(np.asarray(radius, dtype=float), (len(C),)) ** 2
    bump_table = np.column_stack([-2.0 * C / r2[:, None], np.sum(C * C, axis=1) / r2,
                                  1.0 / r2]) if len(C) else np.zeros((0, d + 2))
    field = PointField(layers=tuple(layers),
                       latent_target=tuple(float(v) for v in latent_target), gain=float(gain),
                       bump_table=bump_table, weights=np.asarray(weights, dtype=float),
                       offset=float(offset), floor=float(floor), distance=bool(distance))
    if Y is None:
        return field
    # z* as the tables give it, so that the attractor stays an exact equilibrium
    zero = replace(field, latent_target=(0.0,) * d)
    z_star = (_planar_pullback if d == 2 else _pullback)(zero, [0.0] * d)[1]
    return replace(field, latent_target=tuple(z_star))


def point_velocity(field: PointField, u: list[float], *, extra: float = 0.0,
                   extra_cap: float = 0.0, bumps: np.ndarray | None = None) -> list[float]:
    """u̇ = −a s(u) J_φ(u)⁻¹ (φ(u) − z*) at one normalized point, as a list of d floats.

    The same field as :func:`pullback_velocity` with :func:`speed_field` (equal up to
    rounding, or to the tables' ~1e-10 where a layer reads its table), computed without
    forming J_φ: J_φ = J_L ⋯ J_1 with J_l = I + t_l' e_kᵀ, and since t_l' has a zero k-th
    entry, J_l⁻¹ = I − t_l' e_kᵀ, so J_φ⁻¹ E is E with w ← w − t_l' w_k applied for
    l = L, …, 1 (in 2-D, J_φ⁻¹ = J_1⁻¹ ⋯ J_L⁻¹ is instead accumulated as a 2 × 2 matrix
    during the forward pass). Each layer's t_l and t_l' come from its cubic Hermite table
    (pure Python) or, outside it, from one sine call and two small products; the speed
    factor's bumps from one product with :attr:`PointField.bump_table` and :func:`wendland`.

    Parameters
    ----------
    field : PointField
    u : list of float (d,)
        (x − x*) / ℓ; not modified.
    extra : float, default 0
        A term ≥ 0 added to s at this point (the learner's off-data floor).
    extra_cap : float, default 0
        If > 0, ``extra`` is lowered to at most ``extra_cap`` / ‖J_φ⁻¹E‖, so that the speed
        it adds, a ``extra`` ‖J_φ⁻¹E‖, stays below a ``extra_cap`` (still ≥ 0).
    bumps : ndarray (P,), optional
        q_j² = :attr:`PointField.bump_table` @ (u, 1, ‖u‖²), where the caller took it in one
        product with rows of its own; computed here when omitted. Overwritten.
    """
    if len(u) == 2:
        w, e = _planar_pullback(field, u)
    else:
        w, e = _pullback(field, u)
    return _speed_times(field, u, w, e, extra, extra_cap, bumps)


def _planar_pullback(field: PointField, u: list[float]) -> tuple[list[float], list[float]]:
    """(J_φ⁻¹E, E) at one point in 2-D: :func:`_pullback` with the two coordinates in
    locals (each layer shifts the one it does not condition on), and J_φ⁻¹ = J_1⁻¹ ⋯ J_L⁻¹
    accumulated as a 2 × 2 matrix m during the same pass (m ← m J_l⁻¹: with
    J_l⁻¹ = I − t_l' e_kᵀ, column k of m loses t_l' times the other column)."""
    y0, y1 = u
    m00 = m11 = 1.0
    m01 = m10 = 0.0
    coefficients = _EIGHT_FLOATS
    for k, s0, inv_h, n, rows, A, W in field.planar:
        s = y1 if k else y0
        x = (s - s0) * inv_h
        if 0.0 <= x < n:
            i = int(x)
            x -= i
            a0, a1, a2, a3, c0, c1, c2, c3 = coefficients(rows, 64 * i)
            t = a0 + x * (a1 + x * (a2 + x * a3))
            v = c0 + x * (c1 + x * (c2 + x * c3))
        else:
            a = np.array((s, 1.0)).dot(A)
            np.sin(a, out=a)
            r = a.dot(W).tolist()
            t, v = (r[0], r[2]) if k else (r[1], r[3])
        if k:
            y0 += t
            m01 -= v * m00
            m11 -= v * m10
        else:
            y1 += t
            m00 -= v * m01
            m10 -= v * m11
    z0, z1 = field.latent_target
    e0, e1 = y0 - z0, y1 - z1
    return [m00 * e0 + m01 * e1, m10 * e0 + m11 * e1], [e0, e1]


def _pullback(field: PointField, u: list[float]) -> tuple[list[float], list[float]]:
    """(J_φ⁻¹E, E), E = φ(u) − z*, at one point (d floats each)."""
    y = list(u)
    d = len(y)
    slopes = []
    push = slopes.append
    coefficients = _EIGHT_FLOATS
    for k, others, s0, inv_h, n, rows, width, A, W in field.flat_layers:
        x = (y[k] - s0) * inv_h
        if 0.0 <= x < n:
            i = int(x)
            x -= i
            b = width * i
            for j in others:
                a0, a1, a2, a3, c0, c1, c2, c3 = coefficients(rows, b)
                b += 64
                y[j] += a0 + x * (a1 + x * (a2 + x * a3))
                push(c0 + x * (c1 + x * (c2 + x * c3)))
            continue
        a = np.array((y[k], 1.0)).dot(A)
        np.sin(a, out=a)
        r = a.dot(W).tolist()
        for j in others:
            y[j] += r[j]
            push(r[d + j])
    e = [yj - zj for yj, zj in zip(y, field.latent_target, strict=True)]
    w = list(e)
    pop = slopes.pop
    for k, others in field.reversed_layers:
        wk = w[k]
        for j in others:
            w[j] -= pop() * wk
    return w, e


def _speed_times(field: PointField, u: list[float], w: list[float], e: list[float],
                 extra: float, extra_cap: float, q: np.ndarray | None) -> list[float]:
    """−a s(u) w for the pulled-back w = J_φ⁻¹E at one point (:func:`point_velocity`)."""
    # speed factor s(u) = floor + exp(σ₀ + Σ η_j ρ(‖u − p_j‖ / r_j)) μ
    sigma = field.offset
    weights = field.weights
    if len(weights):
        if q is None:
            q = field.bump_table.dot([*u, 1.0, sum(map(mul, u, u))])
        np.maximum(q, _ZERO, out=q)
        np.sqrt(q, out=q)
        sigma += float(wendland(q).dot(weights))
    mu = 1.0
    if field.distance or extra_cap > 0.0:
        nw = math.sqrt(sum(map(mul, w, w)))
        if nw > 0:
            if field.distance:
                mu = math.sqrt(sum(map(mul, e, e))) / nw
            extra = capped_floor(extra, extra_cap, nw)
    c = -field.gain * (field.floor + math.exp(sigma) * mu + extra)
    return [c * v for v in w]


def _speed_features(U: np.ndarray, centers: np.ndarray, radius: float | np.ndarray
                    ) -> np.ndarray:
    diff = U[:, None, :] - centers[None, :, :]
    return wendland(np.sqrt(np.einsum("nmd,nmd->nm", diff, diff)) / radius)


def speed_field(U: np.ndarray, centers: np.ndarray, radius: float | np.ndarray,
                weights: np.ndarray, offset: float, floor: float = 0.0,
                multiplier: np.ndarray | None = None) -> np.ndarray:
    """s(u) = s_floor + exp(σ₀ + Σ_j η_j ρ(‖u − p_j‖ / r_j)) μ(u) for points (n, d), shape (n,).

    ``radius`` is one r for every bump or one per bump (P,); ``multiplier`` is μ at the
    points (:func:`distance_multiplier`), 1 when omitted. A positive scalar factor changes how
    fast the trajectories are run through, not where they go, and keeps V̇ = −2a s(u) V ≤
    −2a s_min V (:func:`speed_lower_bound`).
    """
    e = np.exp(offset + _speed_features(U, centers, radius) @ weights)
    if multiplier is not None:
        e *= multiplier
    return floor + e


def speed_lower_bound(centers: np.ndarray, radius: float | np.ndarray, weights: np.ndarray,
                      offset: float, floor: float = 0.0, multiplier_min: float = 1.0) -> float:
    """A certain lower bound of :func:`speed_field` over ℝᵈ, at least ``floor``.

    At any u only the bumps whose ball contains u contribute, and each of them meets the ball
    of any one of them, m (‖p_j − p_m‖ < r_j + r_m); since 0 ≤ ρ ≤ 1, Σ_j η_j ρ_j(u) ≥
    min_m Σ_{j : ball j meets ball m} min(η_j, 0); outside every ball the sum is 0. The
    bound is s_floor plus exp of σ₀ plus that sum, times ``multiplier_min`` ≤ μ (exp is
    increasing, and positive, so s ≥ s_floor holds exactly).
    """
    eta = np.asarray(weights, dtype=float)
    if len(eta) == 0:
        return float(floor + np.exp(offset) * multiplier_min)
    C = np.asarray(centers, dtype=float)
    r = np.broadcast_to(np.asarray(radius, dtype=float), (len(C),))
    dist = np.linalg.norm(C[:, None, :] - C[None, :, :], axis=2)
    neg = (dist < r[:, None] + r[None, :]) @ np.minimum(eta, 0.0)
    return float(floor + np.exp(offset + min(0.0, float(neg.min()))) * multiplier_min)


def fit_speed(U: np.ndarray, target: np.ndarray, centers: np.ndarray,
              radius: float | np.ndarray, *, ridge: float, weights: np.ndarray | None = None,
              floor: float = 0.0, multiplier: np.ndarray | None = None, max_iter: int = 300
              ) -> tuple[np.ndarray, float]:
    """Weights η (P,) and offset σ₀ of s = floor + exp(σ₀ + F η) μ fitted to s(u_n) ≈ target_n.

    Minimizes Σ w_n (s(u_n) − target_n)² / Σ w_n target_n² + ridge' ‖η‖² by L-BFGS-B (scipy,
    analytic gradient), started from the weighted ridge solve of σ against
    log(max(target − floor, target / 20) / μ). With target_n = ûₙ·ẋₙ / ‖ûₙ‖² and w_n = ‖ûₙ‖²
    (û the field at s = 1) the loss is the squared velocity error along the field's
    direction, so the fit minimizes the velocity RMSE itself; where the wanted speed is
    below the floor, s tends to the floor. The floor holds whatever η and σ₀
    (:func:`speed_lower_bound`), so nothing is shrunk to meet it.

    Parameters
    ----------
    U : ndarray (N, d)
    target : ndarray (N,)
        Wanted speed factor at each point.
    centers : ndarray (P, d)
    radius : float or ndarray (P,)
    ridge : float
        Penalty on ‖η‖² relative to the mean squared (centred) feature.
    weights : ndarray (N,), optional
        Non-negative sample weights (uniform when omitted).
    floor : float, default 0
        s_floor ≥ 0.
    multiplier : ndarray (N,), optional
        μ > 0 at the points (:func:`distance_multiplier`); 1 when omitted.
    max_iter : int, default 300
        L-BFGS-B iterations.
    """
    from scipy.optimize import minimize

    F = _speed_features(U, centers, radius)
    r = np.asarray(target, dtype=float)
    mu = np.ones(len(r)) if multiplier is None else np.asarray(multiplier, dtype=float)
    w = np.ones(len(r)) if weights is None else np.asarray(weights, dtype=float)
    w = w / w.sum()
    mean = w @ F
    Fc = F - mean
    G = Fc.T @ (w[:, None] * Fc)
    lam = ridge * max(float(np.trace(G)) / max(len(G), 1), 1e-12)
    tiny = 1e-9 * max(float(np.max(np.abs(r))), 1e-300)
    y0 = np.log((np.maximum(r - floor, np.abs(r) / 20.0) + tiny) / mu)
    ym = float(w @ y0)
    eta = np.linalg.solve(G + lam * np.eye(len(G)), Fc.T @ (w * (y0 - ym)))
    offset = float(ym - mean @ eta)
    scale = float(w @ (r * r)) or 1.0

    def fun(p: np.ndarray) -> tuple[float, np.ndarray]:
        e = np.exp(p[0] + F @ p[1:]) * mu
        res = floor + e - r
        g = w * res * e / scale                   # d/dh of ½ w res² / scale, h = σ
        loss = 0.5 * float(w @ (res * res)) / scale + 0.5 * lam * float(p[1:] @ p[1:])
        return loss, np.concatenate([[g.sum()], F.T @ g + lam * p[1:]])

    res = minimize(fun, np.concatenate([[offset], eta]), jac=True, method="L-BFGS-B",
                   options={"maxiter": int(max_iter)})
    return res.x[1:].copy(), float(res.x[0])


def cover_centers(X: np.ndarray, spacing: float) -> np.ndarray:
    """Points of X such that every point of X lies within ``spacing`` of one (farthest-point
    order from X[0]), shape (M, d)."""
    centers = [X[0]]
    d2 = np.einsum("nd,nd->n", X - X[0], X - X[0])
    while True:
        far = int(np.argmax(d2))
        if d2[far] <= spacing * spacing:
            return np.array(centers)
        centers.append(X[far])
        d2 = np.minimum(d2, np.einsum("nd,nd->n", X - X[far], X - X[far]))


def resampled_paths(positions: list[np.ndarray], times: list[np.ndarray], n_points: int
                    ) -> np.ndarray:
    """Each demonstration read at ``n_points`` equal fractions of its duration, (M, n, d)."""
    u = np.linspace(0.0, 1.0, n_points)
    out = []
    for p, t in zip(positions, times, strict=True):
        frac = (t - t[0]) / (t[-1] - t[0])
        out.append(np.column_stack([np.interp(u, frac, p[:, i]) for i in range(p.shape[1])]))
    return np.array(out)


def mean_path(positions: list[np.ndarray], times: list[np.ndarray], n_points: int
              ) -> np.ndarray:
    """The demonstrations averaged at equal fractions of their durations, shape (n_points, d)."""
    return resampled_paths(positions, times, n_points).mean(axis=0)


def line_targets(path: np.ndarray, attractor: np.ndarray) -> np.ndarray:
    """Where the matching takes each point of a path (n, d): the straight line from the
    attractor towards the path's start, each point at its remaining arc length (the path
    unrolled without stretching), shape (n, d)."""
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    remaining = np.concatenate([np.cumsum(seg[::-1])[::-1], [0.0]])
    start = path[0] - attractor
    norm = float(np.linalg.norm(start))
    direction = start / norm if norm > 0 else np.eye(len(attractor))[0]
    return attractor + remaining[:, None] * direction


def direction_points(U: np.ndarray, V: np.ndarray, n_max: int, *, zero_fraction: float = 1e-3
                     ) -> tuple[np.ndarray, np.ndarray]:
    """The points and unit velocities :func:`direction_loss` is taken over.

    Drops the points at the attractor and those whose speed is at most ``zero_fraction`` of
    the top speed (no direction there: the rest that ends each demonstration), then keeps at
    most ``n_max`` of the rest, evenly spaced in their order (deterministic).

    Parameters
    ----------
    U, V : ndarray (n, d)
        Normalized points and their velocities.
    n_max : int

    Returns
    -------
    points, directions : ndarray (m, d), m ≤ n_max
    """
    speed = np.sqrt(np.einsum("nd,nd->n", V, V))
    keep = np.flatnonzero((speed > zero_fraction * float(speed.max(initial=0.0)))
                          & (np.einsum("nd,nd->n", U, U) > 0.0))
    if len(keep) > n_max:
        keep = keep[np.unique(np.linspace(0, len(keep) - 1, n_max).round().astype(int))]
    return U[keep], V[keep] / speed[keep, None]
