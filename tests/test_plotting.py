"""Figures name what they draw: axis labels with units, a legend entry for every kind of
artist (demos, Gaussians, level sets, streamlines, attractor), log axes where values span
decades."""

from dataclasses import replace

import numpy as np
import pytest

import stableds
from stableds.data import length_unit
from stableds.metrics import METRIC_UNITS
from stableds.plotting import (
    axis_label,
    plot_comparison,
    plot_metric_boxes,
    plot_model,
    plot_trajectories_3d,
)


@pytest.fixture(scope="module")
def demos():
    d = stableds.demos.subsample(stableds.load_builtin("sshape2d"), 8)
    return replace(d, name="lasa:Sshape-like")  # a LASA name: positions in mm


@pytest.fixture(scope="module")
def lpv(demos):
    return stableds.LPVDS(constraint="qlf", n_components=3, random_state=0).fit(demos)


@pytest.fixture(scope="module")
def gmr(demos):
    return stableds.GMRDS(n_components=3, random_state=0).fit(demos)


def legend_texts(fig):
    legends = [ax.get_legend() for ax in fig.axes if ax.get_legend()] + list(fig.legends)
    return [t.get_text() for leg in legends for t in leg.texts]


def test_length_unit_of_named_datasets():
    assert length_unit("lasa:Sshape") == "mm"
    assert length_unit("builtin:thesis3d") == "cm"
    assert length_unit("builtin:pose6d") == "m"
    assert length_unit("builtin:sshape2d") is None
    assert length_unit("demos") is None and length_unit(None) is None


def test_axis_label():
    assert axis_label(0, "mm") == "x₁ [mm]"
    assert axis_label(1) == "x₂"


def test_certified_field_names_every_artist(lpv, demos):
    fig = plot_model(lpv, demos, reproductions=stableds.rollout(lpv, demos.starts).positions)
    ax = fig.axes[0]
    assert ax.get_xlabel() == "x₁ [mm]" and ax.get_ylabel() == "x₂ [mm]"  # unit from the name
    texts = legend_texts(fig)
    for entry in ("streamlines of f", "Gaussians (2σ, + mean)", "Lyapunov level sets of V",
                  "V̇ < 0", "demonstrations", "reproductions", "starts", "attractor"):
        assert entry in texts
    assert "V̇ > 0" not in texts  # a certified field decreases V everywhere drawn
    assert len(texts) == len(set(texts))  # each entry once


def test_uncertified_field_has_no_lyapunov_entries(gmr, demos):
    fig = plot_model(gmr, demos, unit="cm", show_components=False)
    texts = legend_texts(fig)
    assert "streamlines of f" in texts and "attractor" in texts
    assert not any("Lyapunov" in t or "V̇" in t for t in texts)
    assert "Gaussians (2σ, + mean)" not in texts
    assert fig.axes[0].get_xlabel() == "x₁ [cm]"


def test_comparison_has_one_legend(gmr, lpv, demos):
    fig = plot_comparison({"GMR": gmr, "LPV-DS": lpv}, demos, {})
    assert all(ax.get_legend() is None for ax in fig.axes)
    texts = legend_texts(fig)
    assert len(fig.legends) == 1 and "Lyapunov level sets of V" in texts
    assert texts.count("attractor") == 1


def test_trajectories_3d_units():
    demos = stableds.load_builtin("thesis3d")
    fig = plot_trajectories_3d(demos, None, attractor=demos.attractor)
    ax = fig.axes[0]
    assert (ax.get_xlabel(), ax.get_ylabel(), ax.get_zlabel()) == ("x [cm]", "y [cm]", "z [cm]")
    assert {"demonstrations", "attractor"} <= set(legend_texts(fig))


def test_metric_boxes_log_axis_when_values_span_decades():
    values = {
        "dtwd": {"gmr": [1e3, 2e3, 1.2e7], "seds": [800.0, 1500.0, 900.0]},
        "rmse": {"gmr": [2.0, 3.0, 4.0], "seds": [3.0, 3.5, 5.0]},
        "edot": {"gmr": [0.0, 0.02, 0.1], "seds": [0.03, 0.05, 0.07]},  # a zero: no log axis
    }
    fig = plot_metric_boxes(values, length_unit="mm")
    scales = {ax.get_title(): ax.get_yscale() for ax in fig.axes}
    assert scales == {"dtwd": "log", "rmse": "linear", "edot": "linear"}
    labels = {ax.get_title(): ax.get_ylabel() for ax in fig.axes}
    assert labels["dtwd"] == "dtwd [mm] (log)"
    assert labels["rmse"] == "rmse [mm/s]" and labels["edot"] == "edot"
    assert plot_metric_boxes({"rmse": values["rmse"]}).axes[0].get_ylabel() == \
        "rmse [length/s]"


def test_metric_units_cover_the_bench_metrics():
    from stableds.app.bench import METRIC_KEYS

    assert set(METRIC_KEYS) <= set(METRIC_UNITS)
    assert np.all([isinstance(u, str) for u in METRIC_UNITS.values()])
