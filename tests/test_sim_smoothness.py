"""Smoothness measures of issue 17 item 5: the field's turning angle along a path
(:func:`stableds.metrics.field_turn_along`) and the peak jerk of arm runs."""

from __future__ import annotations

import numpy as np
import pytest

from stableds.exceptions import DataError
from stableds.metrics import field_turn_along


class _Rotation:
    """v = (−y, x): the direction turns by exactly the arc angle s/R along a circle."""

    attractor_ = np.zeros(2)

    def predict(self, X):
        X = np.atleast_2d(X)
        return np.column_stack([-X[:, 1], X[:, 0]])


class _Linear:
    attractor_ = np.array([1.0, 2.0])

    def predict(self, X):
        return -(np.atleast_2d(X) - self.attractor_)


def test_turn_along_a_circle_is_the_arc_angle():
    theta = np.linspace(0.0, np.pi, 2000)
    circle = 10.0 * np.column_stack([np.cos(theta), np.sin(theta)])
    angles, points = field_turn_along(_Rotation(), circle, step=0.1)
    assert np.allclose(np.linalg.norm(np.diff(points, axis=0), axis=1)[:-1], 0.1, rtol=1e-3)
    np.testing.assert_allclose(angles[:-1], np.degrees(0.1 / 10.0), rtol=1e-3)


def test_straight_approach_does_not_turn_and_the_target_is_left_out():
    line = np.linspace([11.0, 2.0], [1.0, 2.0], 50)  # ends at the attractor
    angles, points = field_turn_along(_Linear(), line, step=0.5, exclude_radius=1.0)
    finite = np.isfinite(angles)
    assert finite.sum() == len(angles) - 2 and np.nanmax(angles) < 1e-6
    near = np.linalg.norm(points - _Linear.attractor_, axis=1) < 1.0
    assert np.all(np.isnan(angles[near[:-1] | near[1:]]))
    # a kink of the field: a 90° turn shows up as one large step
    class _Kink(_Linear):
        def predict(self, X):
            X = np.atleast_2d(X)
            return np.where(X[:, :1] > 6.0, [[-1.0, 0.0]], [[0.0, -1.0]])
    angles, _ = field_turn_along(_Kink(), line, step=0.5)
    assert np.nanmax(angles) == pytest.approx(90.0) and np.sum(angles > 20) == 1


def test_field_turn_input_errors():
    with pytest.raises(ValueError, match="step"):
        field_turn_along(_Linear(), np.zeros((3, 2)) + [[0, 0], [1, 0], [2, 0]], step=0.0)
    with pytest.raises(DataError, match="two distinct points"):
        field_turn_along(_Linear(), np.zeros((3, 2)), step=0.1)


def test_peak_jerk_of_an_arm_run_leaves_push_jumps_out():
    from stableds.rollout import Push, RolloutStatus
    from stableds.sim import ArmRun
    dt = 1e-2
    t = dt * np.arange(201)
    ee = np.column_stack([0.5 * t**3, np.zeros_like(t), np.zeros_like(t)])  # jerk 3 m/s^3
    k = 100
    ee[k:, 1] += 0.2  # the push's jump at t = 1 s
    q = np.zeros((len(t), 3))

    def run(perturbations, unit):
        return ArmRun(arm="test", status=RolloutStatus.MAX_STEPS, times=t, q=q, qd=q,
                      q_desired=q, qd_desired=q, tau=q, ee_measured=ee / unit,
                      ee_desired=ee / unit, target=np.zeros(3), distance=np.ones(len(t)),
                      joint_limits=np.array([[-3.0] * 3, [3.0] * 3]), tol=0.1, dt=dt,
                      perturbations=perturbations, settings={"length_unit": unit})

    pushed = run((Push(time=1.0, offset=[0.0, 20.0, 0.0]),), 0.01)  # centimetres
    assert pushed.jerk.shape == (len(t) - 3,)
    assert np.isnan(pushed.jerk[k - 3:k]).all()
    assert pushed.peak_jerk == pytest.approx(3.0, rel=1e-6)
    assert run((), 0.01).peak_jerk > 1e4  # the same jump, not declared as a Push
