"""Default margins of the certified methods depend only on the demonstrations (issue 14).

The rule (``stableds.ds.base.duration_margin``): the certificate's guaranteed rate λ is at
least RATE_PER_DURATION / T, T the longest demo's duration. A dataset rescaled in space or in
time must give the same λ·T and the same arrival times measured in demo durations.
"""

from __future__ import annotations

import numpy as np
import pytest

from stableds import LPVDS, SEDS, rollout
from stableds.data import load_builtin
from stableds.demos import Demonstrations
from stableds.ds.base import DURATION_PER_RATE, RATE_PER_DURATION, duration_margin
from stableds.ds.seds import SEDS_RATE_PER_DURATION


def _rescaled(demos: Demonstrations, space: float, time: float) -> Demonstrations:
    return Demonstrations.from_arrays(
        [p * space for p in demos.positions], [v * space / time for v in demos.velocities],
        times=[t * time for t in demos.times], attractor=demos.attractor * space)


def _duration(demos: Demonstrations) -> float:
    return demos.longest_duration


def _ratios(demos: Demonstrations) -> tuple[float, float, np.ndarray, float]:
    """SEDS's default margin·T and λ·T, the arrival times (within 1% of the start distance, in
    demo durations) of a small default LPV-DS QLF (a convex fit: reproducible under rescaling),
    and one rollout step / T."""
    T = _duration(demos)
    seds = SEDS(n_components=2).fit(demos)
    lpv = LPVDS(constraint="qlf", n_components=2).fit(demos)
    starts = demos.starts
    tol = 0.01 * float(np.linalg.norm(starts - demos.attractor, axis=1).max())
    res = rollout(lpv, starts, dt=demos.dt, max_steps=int(20 * T / demos.dt), tol=tol)
    assert res.converged.all()
    times = np.array([t[-1] for t in res.times]) / T
    return (seds.margin_ * T, seds.stability_certificate().rate * T,
            lpv.stability_certificate().rate * T, times, demos.dt / T)


@pytest.fixture(scope="module")
def base_demos() -> Demonstrations:
    demos = load_builtin("sshape2d")
    return demos.subset(range(min(3, demos.n_demos)))


@pytest.fixture(scope="module")
def base_ratios(base_demos):
    return _ratios(base_demos)


@pytest.mark.parametrize(("space", "time"), [(1e-3, 1.0), (1e3, 1.0), (1.0, 0.1), (1.0, 10.0)])
def test_defaults_invariant_to_units_and_duration(base_demos, base_ratios, space, time):
    margin_T, seds_rate_T, lpv_rate_T, times, step = base_ratios
    margin_T2, seds_rate_T2, lpv_rate_T2, times2, _ = _ratios(
        _rescaled(base_demos, space, time))
    # The default margin is a rule of the data alone: exactly invariant.
    assert margin_T2 == pytest.approx(margin_T, rel=1e-9)
    # SEDS's fitted rate depends on a non-convex L-BFGS path that rounding moves; it always
    # keeps the guaranteed floor.
    assert min(seds_rate_T, seds_rate_T2) >= SEDS_RATE_PER_DURATION["mse"] * (1 - 1e-9)
    assert lpv_rate_T2 == pytest.approx(lpv_rate_T, rel=1e-3)
    np.testing.assert_allclose(times2, times, rtol=1e-2, atol=2.5 * step)


def test_default_rate_is_at_least_one_per_duration(base_demos, base_ratios):
    _, seds_rate_T, lpv_rate_T, _, _ = base_ratios
    assert seds_rate_T >= SEDS_RATE_PER_DURATION["mse"] * (1 - 1e-9)
    # QLF: V = ‖e‖², so the rate is at least the margin itself.
    assert lpv_rate_T >= RATE_PER_DURATION * (1 - 1e-6)


def test_explicit_margins_are_kept(base_demos):
    seds = SEDS(n_components=2, margin=0.05).fit(base_demos)
    assert seds.margin_ == 0.05
    lpv = LPVDS(constraint="qlf", n_components=2, margin=0.05).fit(base_demos)
    assert lpv.fit_info_["margin_scaled"] == 0.05


def test_duration_margin_without_times_estimates_duration():
    X = np.array([[3.0, 0.0], [2.0, 0.0], [1.0, 0.0]])
    X_dot = np.array([[-1.0, 0.0], [-1.0, 0.0], [-1.0, 0.0]])
    s_x = np.sqrt(np.mean(np.sum(X ** 2, axis=1)))
    expected = RATE_PER_DURATION / (DURATION_PER_RATE * s_x / 1.0)
    assert duration_margin(X, X_dot, np.zeros(2)) == pytest.approx(expected)
    demos = Demonstrations.from_arrays([X], [X_dot], times=[np.array([0.0, 1.0, 4.0])],
                                       attractor=np.zeros(2))
    assert duration_margin(X, X_dot, np.zeros(2), demos) == pytest.approx(RATE_PER_DURATION / 4.0)


@pytest.mark.parametrize(("space", "time"), [(1e-3, 10.0), (1e3, 0.1)])
def test_off_data_field_depends_only_on_the_demonstrations(base_demos, space, time):
    """ρ·T, the support (in units of the data) and the widths scale with the data."""
    def field(demos):
        return LPVDS(constraint="qlf", n_components=2).fit(demos).off_data_field_
    far, far2 = field(base_demos), field(_rescaled(base_demos, space, time))
    T, T2 = _duration(base_demos), _duration(_rescaled(base_demos, space, time))
    assert far2.rate * T2 == pytest.approx(far.rate * T, rel=1e-9)
    assert far.rate * T >= 10 * RATE_PER_DURATION * (1 - 1e-12)   # OFF_DATA_RATE × floor
    np.testing.assert_allclose(far2.points, far.points * space, rtol=1e-9)
    np.testing.assert_allclose(far2.widths, far.widths * space, rtol=1e-9)
