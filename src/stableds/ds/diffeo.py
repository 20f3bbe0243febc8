"""A stable DS through a learned diffeomorphism: a straight-line latent system pulled back.

f(x) = ℓ s(u) J_φ(u)⁻¹ (−a (φ(u) − φ(0))), u = (x − x*)/ℓ, with φ a composition of additive
coupling layers (a global diffeomorphism of ℝᵈ by construction) and s = s_floor + exp(σ(u)) μ(u)
a speed factor whose floor s_floor > 0 is stored on its own (the certified rate 2a·s_floor
costs nothing elsewhere of the speed profile) and whose free part sets the speed from σ and
the latent distance to the target (μ, ``speed_model="distance"``); off the demonstrations
(``off_data="contract"``) s gets the floor β(x) ρ/a of the certified mixtures' off-data blend
(:class:`~stableds.ds.base.OffDataField`: β ≈ 0 on the training points, → 1 away from them),
so that no start crawls where the learned speed is small; the construction, the Lyapunov
function V(x) = ‖φ(u) − φ(0)‖² and the matching are described
in :mod:`stableds.math.diffeo` (Perrin & Schlehuber-Caissier 2016, "Fast diffeomorphic
matching to learn globally asymptotically stable nonlinear dynamical systems"; Rana et al.
2020, "Euclideanizing Flows: Diffeomorphic Reduction for Learning Stable Dynamical Systems";
Neumann & Steil 2015, "Learning robot motions with stable dynamical systems under
diffeomorphic transformations"). Unlike the QLF / P-QLF learners, V is not quadratic, so the
model can follow demonstrations that turn around the attractor.
"""

from __future__ import annotations

import time
from operator import mul
from typing import Any, ClassVar

import numpy as np

from .._validation import (
    as_points,
    check_is_fitted,
    check_option,
    check_positive_float,
    check_positive_int,
    check_random_state,
    is_auto,
)
from ..demos import Demonstrations
from ..exceptions import ModelFileError
from ..math.diffeo import (
    CouplingMaps,
    capped_floor,
    coupling_forward,
    coupling_structure_error,
    cover_centers,
    direction_points,
    distance_multiplier,
    fit_couplings,
    fit_speed,
    inverse_lipschitz_bound,
    latent_pullback,
    layer_tables,
    line_targets,
    point_field,
    point_velocity,
    random_couplings,
    resampled_paths,
    speed_field,
    speed_lower_bound,
)
from ..math.kernel_sum import kernel_sums, truncated_sum
from ..math.lyapunov import StabilityCertificate
from .base import (
    CHUNK,
    OFF_DATA_MODES,
    DynamicalSystem,
    LinearMixtureDS,
    check_convergent_data,
    check_off_data_state,
    duration_margin,
    off_data_beta,
    off_data_field,
    off_data_index,
    state_array,
)

__all__ = ["BANDWIDTH_2D", "DIRECTION_POINTS", "DIRECTION_WEIGHT", "DiffeoDS",
           "LAYERS_PER_COORDINATE", "OFF_DATA_SPEED", "OFF_DATA_TUBE", "PATH_SPREAD",
           "POINT_BATCH"]

#: ``predict`` evaluates batches of at most this many points one point at a time
#: (:func:`~stableds.math.diffeo.point_velocity`, without numpy's per-call cost of the
#: batch path); larger batches go through the vectorized batch path.
POINT_BATCH = 4

#: ``paths="auto"`` unrolls each demo on its own line when one strays farther than this
#: fraction of the data's bounding-box diagonal from the mean path (at equal fractions of
#: their durations): demos of different shapes, or from far-apart starts (on LASA the
#: single-pattern shapes spread 0.07-0.36, the Multi_Models sets 0.43-0.52, thesis3d 0.48).
PATH_SPREAD = 0.4

#: The speed factor's bumps of radius r cover the data at spacing SPEED_SPACING · r.
SPEED_SPACING = 0.3

#: ``off_data="contract"``: width of the data-support tube of the off-data speed floor,
#: relative to the distance to x* (:func:`~stableds.ds.base.support_points`): wider than the
#: mixtures' ``OFF_DATA_WIDTH`` (0.05), so that paths near the demonstrations (the ``gen``
#: protocol's held-out demos) keep the learned speed and only starts well off them get the
#: floor; it also keeps the support small (about 50 points on LASA) for ``predict``.
OFF_DATA_TUBE = 0.2

#: ``off_data="contract"``: the floor's own physical speed ℓ a β ρ/a ‖J_φ⁻¹E‖ is capped at
#: β times this multiple of the demonstrations' top speed (``off_data_speed_``): where φ⁻¹
#: stretches far from the data the uncapped floor drives tens of times the demonstrated
#: speeds, and a fixed-step integrator leaves the path.
OFF_DATA_SPEED = 1.0


#: The matching's direction term (``direction_weight``) is taken over at most this many
#: training points (:func:`~stableds.math.diffeo.direction_points`).
DIRECTION_POINTS = 100

#: ``direction_weight="auto"``: the weight when each demo is unrolled on its own line.
DIRECTION_WEIGHT = 0.01


#: ``n_layers="auto"``: coupling layers per coordinate (12 in 2-D, 18 in 3-D).
LAYERS_PER_COORDINATE = 6

#: ``bandwidth="auto"``: the features' length scale in 2-D, in units of ℓ; in d-D it is
#: BANDWIDTH_2D · √(2/d), the same relative to one coordinate's RMS spread ℓ/√d.
BANDWIDTH_2D = 0.7


def _check_radii(value: Any) -> tuple[float, ...]:
    """``speed_radius`` as a non-empty tuple of positive floats."""
    values = (value,) if np.ndim(value) == 0 else tuple(value)
    if not values:
        raise ValueError("speed_radius must be a positive number or a non-empty sequence of "
                         "them; got an empty sequence.")
    return tuple(check_positive_float(v, "speed_radius") for v in values)


class DiffeoDS(DynamicalSystem):
    """Diffeomorphic DS: demonstrations unrolled onto a straight line by a learned φ.

    Parameters
    ----------
    n_layers : int or "auto", default "auto"
        Coupling layers of φ (each conditions on one coordinate, in turn). ``"auto"``:
        ``LAYERS_PER_COORDINATE`` (6) per coordinate, 6d (12 in 2-D, 18 in 3-D): each layer
        is a function of one coordinate, so a fixed count spreads thinner as d grows.
    n_features : int, default 64
        Random Fourier features per layer.
    bandwidth : float or "auto", default "auto"
        Length scale of the features, in units of ℓ (the RMS distance of the data to the
        attractor): smaller follows sharper turns, larger generalizes more smoothly.
        ``"auto"``: ``BANDWIDTH_2D`` · √(2/d) (0.7 in 2-D, 0.57 in 3-D), the same length
        relative to one coordinate's RMS spread ℓ/√d, which is what each layer's features
        see.
    paths : {"auto", "mean", "each"}, default "auto"
        What is unrolled onto straight lines: the demonstrations' mean path (one pattern,
        demos that may cross each other), each demonstration onto its own line (demos of
        different shapes or from far-apart starts), or ``"auto"``: ``"each"`` when some
        demo strays more than ``PATH_SPREAD`` of the data's diagonal from the mean path.
    n_path_points : int, default 200
        Points of each matched path.
    max_iter : int, default 500
        L-BFGS iterations of the matching.
    ridge : float, default 1e-4
        Penalty on the squared feature weights of the matching.
    direction_weight : float or "auto", default "auto"
        Weight of the matching's direction term: the field's mean direction error
        1 − cos∠(ẋ, f(x)) over up to ``DIRECTION_POINTS`` training points
        (:func:`~stableds.math.diffeo.direction_loss`), added to the path matching (whose
        loss is relative to its value at φ = identity); 0: the path matching alone. The
        path matching leaves the direction free wherever the demos stray from the matched
        paths. ``"auto"``: ``DIRECTION_WEIGHT`` (0.01) when each demo is unrolled on its
        own line (``paths`` "each", resolved), where the demos are different motions that
        meet or start near one another and the term sets the direction where their lines
        conflict; 0 with one mean path, where the demos' strays from it are variations of
        one motion: fitting them follows the training demos more closely but the field
        then generalizes worse to new demonstrations of the same motion.
    speed_model : {"distance", "ratio"}, default "distance"
        How the speed factor s = s_floor + e^σ μ scales the unit field −a J_φ⁻¹(φ(u) − z*):
        ``"distance"``: μ = ‖φ(u) − z*‖ / ‖J_φ⁻¹(φ(u) − z*)‖, so the free part of the speed
        is ℓa e^σ ‖φ(u) − z*‖, set by σ and the latent distance to the target (the remaining
        arc length along the unrolled path) rather than by the stretching of J_φ⁻¹, which
        varies fast off the demonstrations; ``"ratio"``: μ = 1 (model files written before
        this setting existed load with it).
    speed_radius : float or sequence of float, default (0.5, 0.15)
        Radii of the speed factor's bumps, in units of ℓ: one set of bumps per radius, each
        covering the data at spacing ``SPEED_SPACING`` × its radius (coarse bumps carry the
        speed to nearby paths, fine ones follow it along the demonstrations).
    speed_ridge : float, default 1e-2
    off_data : {"contract", "mixture"}, default "contract"
        ``"contract"``: off the demonstrations the latent speed gets a floor, s + β(x) ρ/a,
        with β the data-support weight of the certified mixtures' off-data blend
        (:func:`~stableds.ds.base.off_data_weight`, ≈ 0 on the training points, → 1 a few
        tube widths from them; the tube ``OFF_DATA_TUBE`` = 0.2 × the distance to x*
        wide) and ρ the blend's rate
        (:func:`~stableds.ds.base.off_data_field`, at least 3 / T), so a start off the data
        approaches in latent space at rate ≥ ρ β instead of crawling where μ is small;
        ``"mixture"``: the learned speed everywhere (the name the SEDS / LPV-DS setting
        uses; model files written before this setting load with it).
    rate : float or "auto", default "auto"
        Guaranteed rate λ (1/time) of V̇ ≤ −λV. ``"auto"``:
        :func:`~stableds.ds.base.duration_margin` (0.3 / the longest demo's duration, the
        floor every certified method uses).
    random_state : int, default 0
        Seed of the random features.

    Learned attributes
    ------------------
    attractor_ : ndarray (d,)
    scale_ : float
        ℓ.
    conditioners_ : ndarray (L,)
    frequencies_, phases_ : ndarray (L, M)
    weights_ : ndarray (L, M, d)
    gain_ : float
        a, the latent system's gain (1 / the longest demo's duration).
    speed_centers_ : ndarray (P, d)
        Bump centres of s, in normalized coordinates.
    speed_radius_ : ndarray (P,) or float
        Radius of each bump (one float in files written before per-bump radii).
    speed_weights_ : ndarray (P,)
    off_data_points_, off_data_widths_, off_data_rate_ : ndarray (M, d), (M,), float
        Support points, widths and rate ρ of the off-data speed floor (M = 0:
        ``off_data="mixture"``).
    off_data_speed_ : float
        v_cap: the floor's physical speed is at most β v_cap (``OFF_DATA_SPEED`` × the
        demonstrations' top speed; 0: no cap, files written before it).
    speed_offset_ : float
        η and σ₀ of σ(u) = σ₀ + Σ_j η_j ρ(‖u − p_j‖ / r).
    speed_floor_ : float
        s_floor, with s = s_floor + exp(σ): (1 + 1e-9) margin_ / (2 gain_).
    margin_ : float
        The rate the certificate must reach (the ``rate`` setting, resolved).
    fit_info_ : dict
        Matching loss, iterations, timings (not saved).
    """

    _needs_paths: ClassVar[bool] = True
    _legacy_params: ClassVar[dict[str, Any]] = {"speed_model": "ratio", "off_data": "mixture"}
    #: The mixtures' off-data fields but the near rate: the floor here is a latent speed
    #: β(x)ρ/a, not a blend towards −ρ(x)(x − x*), and ``off_data_speed_`` caps its physical
    #: speed (0, files written before the cap: no cap).
    OFF_DATA_STATE: ClassVar[tuple[str, ...]] = (
        "off_data_points_", "off_data_widths_", "off_data_rate_", "off_data_speed_")
    _legacy_state: ClassVar[dict[str, Any]] = {
        name: LinearMixtureDS.OFF_DATA_LEGACY[name] for name in OFF_DATA_STATE}
    _state_attributes: ClassVar[tuple[str, ...]] = (
        "attractor_", "scale_", "conditioners_", "frequencies_", "phases_", "weights_",
        "gain_", "speed_centers_", "speed_radius_", "speed_weights_", "speed_offset_",
        "speed_floor_", "margin_", *OFF_DATA_STATE)

    def __init__(self, *, n_layers: int | str = "auto", n_features: int = 64,
                 bandwidth: float | str = "auto",
                 paths: str = "auto", n_path_points: int = 200, max_iter: int = 500,
                 ridge: float = 1e-4, direction_weight: float | str = "auto",
                 speed_model: str = "distance",
                 speed_radius: float | tuple[float, ...] = (0.5, 0.15),
                 speed_ridge: float = 1e-2, off_data: str = "contract",
                 rate: float | str = "auto", random_state: int | None = 0) -> None:
        self.n_layers = n_layers
        self.n_features = n_features
        self.bandwidth = bandwidth
        self.paths = paths
        self.n_path_points = n_path_points
        self.max_iter = max_iter
        self.ridge = ridge
        self.direction_weight = direction_weight
        self.speed_model = speed_model
        self.speed_radius = speed_radius
        self.speed_ridge = speed_ridge
        self.off_data = off_data
        self.rate = rate
        self.random_state = random_state

    @property
    def n_components_(self) -> int:
        """Number of coupling layers."""
        check_is_fitted(self, self._state_attributes)
        return int(len(self.conditioners_))

    # -- learning ----------------------------------------------------------------------------
    def _fit(self, X: np.ndarray, X_dot: np.ndarray, attractor: np.ndarray,
             demos: Demonstrations | None) -> None:
        d = X.shape[1]
        n_layers = (LAYERS_PER_COORDINATE * d
                    if is_auto(self.n_layers, "n_layers", otherwise="a positive int")
                    else check_positive_int(self.n_layers, "n_layers"))
        n_features = check_positive_int(self.n_features, "n_features")
        n_path = check_positive_int(self.n_path_points, "n_path_points", minimum=2)
        check_option(self.paths, "paths", ("auto", "mean", "each"))
        max_iter = check_positive_int(self.max_iter, "max_iter")
        bandwidth = (BANDWIDTH_2D * np.sqrt(2.0 / d) if is_auto(self.bandwidth, "bandwidth")
                     else check_positive_float(self.bandwidth, "bandwidth"))
        ridge = check_positive_float(self.ridge, "ridge", allow_zero=True)
        auto_direction = is_auto(self.direction_weight, "direction_weight",
                                 otherwise="a number ≥ 0")
        if not auto_direction:
            check_positive_float(self.direction_weight, "direction_weight", allow_zero=True)
        speed_model = check_option(self.speed_model, "speed_model", ("distance", "ratio"))
        radii = _check_radii(self.speed_radius)
        speed_ridge = check_positive_float(self.speed_ridge, "speed_ridge", allow_zero=True)
        off_mode = check_option(self.off_data, "off_data", OFF_DATA_MODES)
        if not is_auto(self.rate, "rate"):
            check_positive_float(self.rate, "rate")
        rng = check_random_state(self.random_state)
        check_convergent_data(X, X_dot, attractor, demos)
        t0 = time.perf_counter()
        T = demos.longest_duration
        margin = (duration_margin(X, X_dot, attractor, demos) if self.rate == "auto"
                  else float(self.rate))
        scale = float(np.sqrt(np.mean(np.sum((X - attractor) ** 2, axis=1))))
        each = resampled_paths(demos.positions, demos.times, n_path)
        mean = each.mean(axis=0)
        lo, hi = demos.bounding_box()
        spread = float(np.max(np.linalg.norm(each - mean, axis=2)) / np.linalg.norm(hi - lo))
        mode = self.paths if self.paths != "auto" else \
            ("each" if spread > PATH_SPREAD else "mean")
        chosen = each if mode == "each" else mean[None]
        direction_weight = ((DIRECTION_WEIGHT if mode == "each" else 0.0) if auto_direction
                            else float(self.direction_weight))
        path = np.vstack([(p - attractor) / scale for p in chosen])
        targets = np.vstack([line_targets((p - attractor) / scale, np.zeros(d))
                             for p in chosen])
        maps = random_couplings(d, n_layers, n_features, bandwidth, rng)
        if d > 1:
            maps, info = fit_couplings(
                path, targets, maps, ridge=ridge, max_iter=max_iter,
                directions=direction_points((X - attractor) / scale, X_dot, DIRECTION_POINTS),
                direction_weight=direction_weight)
        else:   # one coordinate has nothing to condition on: φ stays the identity
            info = {"loss": 1.0, "n_iter": 0, "status": "one-dimensional data: φ = identity"}
        t1 = time.perf_counter()
        gain = 1.0 / T
        U = (X - attractor) / scale
        z_star = coupling_forward(np.zeros((1, d)), maps)[0][0]
        E, W = latent_pullback(U, maps, z_star)
        unit = -gain * scale * W                       # the field at s = 1
        unit2 = np.einsum("nd,nd->n", unit, unit)
        ok = unit2 > 0
        wanted = np.einsum("nd,nd->n", unit[ok], X_dot[ok]) / unit2[ok]
        mu = distance_multiplier(E[ok], W[ok]) if speed_model == "distance" else None
        covers = [cover_centers(U[ok], SPEED_SPACING * r) for r in radii]
        centers = np.vstack(covers)
        radius = np.concatenate([np.full(len(c), r) for c, r in zip(covers, radii, strict=True)])
        floor = (1.0 + 1e-9) * margin / (2.0 * gain)
        eta, offset = fit_speed(U[ok], wanted, centers, radius, ridge=speed_ridge,
                                weights=unit2[ok], floor=floor, multiplier=mu)
        self.attractor_ = np.asarray(attractor, dtype=float)
        self.scale_ = scale
        self.conditioners_ = np.asarray(maps.conditioners, dtype=float)
        self.frequencies_ = maps.frequencies
        self.phases_ = maps.phases
        self.weights_ = maps.weights
        self.gain_ = float(gain)
        self.speed_centers_ = centers
        self.speed_radius_ = radius
        self.speed_weights_ = eta
        self.speed_offset_ = float(offset)
        self.speed_floor_ = float(floor)
        self.margin_ = float(margin)
        off = (off_data_field(X, X_dot, attractor, margin=margin, demos=demos,
                              width=OFF_DATA_TUBE) if off_mode == "contract" else None)
        self.off_data_points_ = np.zeros((0, d)) if off is None else off.points
        self.off_data_widths_ = np.zeros(0) if off is None else off.widths
        self.off_data_rate_ = 0.0 if off is None else float(off.rate)
        self.off_data_speed_ = 0.0 if off is None else \
            OFF_DATA_SPEED * float(np.sqrt(np.max(np.einsum("nd,nd->n", X_dot, X_dot))))
        self._after_load()
        self.fit_info_ = {"paths": mode, "path_spread": spread, "matching_loss": info["loss"],
                          "direction_weight": direction_weight,
                          "direction_loss": info.get("direction_loss", float("nan")),
                          "n_iter": info["n_iter"],
                          "status": info["status"], "matching_time_s": t1 - t0,
                          "speed_time_s": time.perf_counter() - t1}

    # -- queries -----------------------------------------------------------------------------
    def _maps(self) -> CouplingMaps:
        return CouplingMaps(self.conditioners_.astype(int), self.frequencies_, self.phases_,
                            self.weights_)

    def _after_load(self) -> None:
        self._cached_maps = layer_tables(self._maps())
        d = len(self.attractor_)
        self._latent_target = coupling_forward(np.zeros((1, d)), self._cached_maps)[0][0]
        self._radii = np.broadcast_to(np.asarray(self.speed_radius_, dtype=float),
                                      (len(self.speed_centers_),))
        self._point_field = point_field(
            self._maps(), self._latent_target, self.gain_, self.speed_centers_, self._radii,
            self.speed_weights_, self.speed_offset_, self.speed_floor_,
            distance=self.speed_model == "distance", span=self.speed_centers_)
        # the off-data floor β(x) ρ/a, β evaluated on normalized points (the same weight)
        self._off_index = None
        if len(self.off_data_points_):
            pts = (self.off_data_points_ - self.attractor_) / self.scale_
            self._off_index = off_data_index(pts, self.off_data_widths_ / self.scale_)
        # predict's one point: a single product with (u, 1, ‖u‖²) gives the bumps' q² and the
        # exponents of β's kernel sum (KernelSumIndex.rows, its last two columns swapped);
        # the support is small (50–120 points here), so all of it is evaluated (the same S_c)
        self._origin = self.attractor_.tolist()
        self._point_rows = self._point_field.bump_table
        if self._off_index is not None:
            self._point_rows = np.vstack([self._point_rows,
                                          self._off_index.rows[:, [*range(d), d + 1, d]]])
        self._off_speed = self.off_data_rate_ / self.gain_
        # v_cap / (ℓ a): the floor adds at most this over ‖J_φ⁻¹E‖ to s (0: no cap)
        self._off_cap = self.off_data_speed_ / (self.scale_ * self.gain_)

    def _off_speed_at(self, U: np.ndarray, W: np.ndarray) -> np.ndarray | float:
        """The off-data floor β(x) min(ρ/a, v_cap / (ℓ a ‖W‖)) at normalized points (n, d)
        with W = J_φ⁻¹(φ(u) − z*) (n, d), shape (n,) (0.0 without an off-data floor)."""
        if self._off_index is None:
            return 0.0
        beta = off_data_beta(kernel_sums(U, self._off_index))
        if self._off_cap <= 0.0:
            return self._off_speed * beta
        return beta * capped_floor(self._off_speed, self._off_cap,
                                   np.sqrt(np.einsum("nd,nd->n", W, W)))

    def _field(self, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """s(u) (n,) and J_φ⁻¹(φ(u) − z*) (n, d) at normalized points (n, d)."""
        E, W = latent_pullback(U, self._cached_maps, self._latent_target)
        mu = distance_multiplier(E, W) if self.speed_model == "distance" else None
        s = speed_field(U, self.speed_centers_, self._radii, self.speed_weights_,
                        self.speed_offset_, self.speed_floor_, mu)
        return s + self._off_speed_at(U, W), W

    def _predict(self, X: np.ndarray) -> np.ndarray:
        if len(X) <= POINT_BATCH:
            scale, field, index = self.scale_, self._point_field, self._off_index
            table, n_bumps, origin = self._point_rows, len(field.weights), self._origin
            rows = []
            for x in X.tolist():
                u = [(xi - ai) / scale for xi, ai in zip(x, origin, strict=True)]
                z = table.dot([*u, 1.0, sum(map(mul, u, u))])
                beta = 0.0 if index is None else off_data_beta(truncated_sum(z[n_bumps:], index))
                rows.append([scale * v for v in point_velocity(
                    field, u, extra=self._off_speed * beta, extra_cap=self._off_cap * beta,
                    bumps=z[:n_bumps])])
            return np.array(rows)
        out = np.empty_like(X)
        for start in range(0, len(X), CHUNK):
            s, W = self._field((X[start:start + CHUNK] - self.attractor_) / self.scale_)
            out[start:start + CHUNK] = (-self.gain_ * self.scale_) * s[:, None] * W
        return out

    def latent(self, X: Any) -> np.ndarray:
        """Latent coordinates z = φ((x − x*)/ℓ), shape of ``X``.

        Not named ``transform``: scikit-learn would then take the model for a transformer.
        """
        check_is_fitted(self, self._state_attributes)
        pts, single = as_points(X, "X", self.attractor_.shape[0])
        Z = coupling_forward((pts - self.attractor_) / self.scale_, self._cached_maps)[0]
        return Z[0] if single else Z

    def lyapunov(self, X: Any) -> tuple[np.ndarray, np.ndarray]:
        """V(x) = ‖φ(u) − φ(0)‖² and V̇(x) = −2a s(u) V(x) at points (n, d); each (n,)."""
        check_is_fitted(self, self._state_attributes)
        pts, _ = as_points(X, "X", self.attractor_.shape[0])
        return self._lyapunov_value(pts), self._lyapunov_rate(pts)

    def _lyapunov_value(self, X: np.ndarray) -> np.ndarray:
        Z = coupling_forward((X - self.attractor_) / self.scale_, self._cached_maps)[0]
        E = Z - self._latent_target
        return np.einsum("nd,nd->n", E, E)

    def _lyapunov_rate(self, X: np.ndarray) -> np.ndarray:
        s, _ = self._field((X - self.attractor_) / self.scale_)
        return -2.0 * self.gain_ * s * self._lyapunov_value(X)

    # -- certificate -------------------------------------------------------------------------
    def stability_certificate(self) -> StabilityCertificate:
        """The diffeomorphism and rate argument of :mod:`stableds.math.diffeo`, recomputed.

        Holds when the stored layers are coupling layers (triangular, so φ is a global
        diffeomorphism with det J_φ = 1), the latent gain a and the scale ℓ are positive,
        and the rate λ = 2a s_min is at least ``margin_``, s_min the certain lower bound
        of s = s_floor + exp(σ) μ (:func:`~stableds.math.diffeo.speed_lower_bound`: s_floor plus
        exp of σ's neighbour-sum bound times μ's bound 1 / Lip(φ⁻¹) (1 with
        ``speed_model="ratio"``), so at least the stored floor whatever η and σ₀).
        The off-data floor β(x) ρ/a (``off_data="contract"``) is ≥ 0 (β ∈ [0, 1], ρ > 0)
        and only adds to s, so V̇ = −2a s V ≤ −2a s_min V holds with it unchanged; the
        certificate does not count it (β is small on the data).
        ``min_eig_P`` is c = 1/(ℓ Lip(φ⁻¹))², with V ≥ c‖x − x*‖².
        """
        check_is_fitted(self, self._state_attributes)
        why = []
        structure = coupling_structure_error(self._maps())
        if structure is not None:
            why.append(structure)
        radii = np.asarray(self.speed_radius_, dtype=float)
        if not (self.gain_ > 0 and self.scale_ > 0 and np.all(radii > 0)):
            why.append(f"gain a = {self.gain_:.3g}, scale ℓ = {self.scale_:.3g} and speed "
                       f"radii (smallest {radii.min(initial=np.inf):.3g}) must be positive")
        lip = inverse_lipschitz_bound(self._maps()) if structure is None else float("inf")
        # μ = ‖E‖ / ‖J⁻¹E‖ ≥ 1 / ‖J_φ⁻¹‖ ≥ 1 / Lip(φ⁻¹)
        mu_min = 1.0 if self.speed_model == "ratio" else (
            1.0 / lip if np.isfinite(lip) and lip > 0 else 0.0)
        s_min = speed_lower_bound(self.speed_centers_, self._radii, self.speed_weights_,
                                  self.speed_offset_, self.speed_floor_, mu_min)
        rate = 2.0 * self.gain_ * s_min if not why else float("nan")
        if not why and not rate >= self.margin_ * (1.0 - 1e-9):
            why.append(f"the guaranteed rate 2a·s_min = {rate:.4g} is below the required "
                       f"{self.margin_:.4g} 1/s")
        c = 1.0 / (self.scale_ * lip) ** 2 if np.isfinite(lip) and self.scale_ > 0 else 0.0
        lyap = "V(x) = ‖φ((x - x*)/ℓ) - φ(0)‖²"
        holds = not why
        if holds:
            msg = (f"{lyap} decreases along every trajectory: φ is a composition of "
                   f"{self.n_components_} coupling layers (a global diffeomorphism, det J = 1) "
                   f"and V̇ = -2a·s(x)·V ≤ -{rate:.4g}·V; V decays at rate ≥ {rate:.4g} 1/s.")
        else:
            msg = "Certificate fails: " + "; ".join(why) + "."
        return StabilityCertificate(
            kind="diffeo", holds=holds, lyapunov=lyap, P=None, min_eig_P=c,
            max_eigs=np.array([-rate]) if np.isfinite(rate) else np.array([np.nan]),
            margin=float(self.margin_), attractor_residual=0.0, message=msg,
            details={"n_layers": self.n_components_, "inverse_lipschitz_bound": lip,
                     "speed_min": s_min, "speed_floor": float(self.speed_floor_),
                     "gain": float(self.gain_)},
            rate=rate, attractor=np.array(self.attractor_, dtype=float),
            value=self._lyapunov_value if holds else None)

    # -- file form ---------------------------------------------------------------------------
    def _check_state(self) -> None:
        d = state_array(self, "attractor_", ndim=1).shape[0]
        L = state_array(self, "conditioners_", ndim=1).shape[0]
        M = state_array(self, "frequencies_", ndim=2).shape[1]
        state_array(self, "phases_", shape=(L, M))
        state_array(self, "frequencies_", shape=(L, M))
        state_array(self, "weights_", shape=(L, M, d))
        P = state_array(self, "speed_centers_", ndim=2).shape[0]
        state_array(self, "speed_centers_", shape=(P, d))
        state_array(self, "speed_weights_", shape=(P,))
        if np.ndim(self.speed_radius_) == 0:     # files written before per-bump radii
            self.speed_radius_ = float(state_array(self, "speed_radius_", shape=()))
        else:
            state_array(self, "speed_radius_", shape=(P,))
        for name in ("scale_", "gain_", "speed_offset_", "speed_floor_", "margin_",
                     "off_data_speed_"):
            setattr(self, name, float(state_array(self, name, shape=())))
        check_off_data_state(self, d)
        if self.off_data_speed_ < 0:
            raise ModelFileError("DiffeoDS field 'off_data_speed_' must be ≥ 0 (0: no cap on "
                                 f"the off-data floor's speed); got {self.off_data_speed_:.6g}. "
                                 "The file was edited; re-create it with 'stableds fit'.")
        error = coupling_structure_error(self._maps_unchecked())
        if error is not None:
            raise ModelFileError(f"DiffeoDS layers are inconsistent: {error}. The file was "
                                 "edited or is corrupted; re-create it with 'stableds fit'.")

    def _maps_unchecked(self) -> CouplingMaps:
        k = np.asarray(self.conditioners_, dtype=float)
        if np.any(k != np.round(k)):
            raise ModelFileError("DiffeoDS field 'conditioners_' must hold integers; got "
                                 f"{k.tolist()}.")
        return CouplingMaps(k.astype(int), self.frequencies_, self.phases_, self.weights_)
