"""One name per concept: the README's glossary and the public API agree (issue 13, item 7)."""

import inspect
import re
from pathlib import Path

import pytest

from stableds import LPVDS, SEDS, Demonstrations
from stableds.data.pose import POSE_ATTRACTOR, load_pose_demos
from stableds.math.lyapunov import StabilityCertificate, time_to_tolerance_bound
from stableds.mixture import DAMM, PCGMM, MixtureParams
from stableds.plotting import plot_trajectories_3d
from stableds.pose import PoseDemonstrations
from stableds.rollout import rollout
from stableds.sim.simulate import simulate_arm, simulate_many

README = Path(__file__).resolve().parents[1] / "README.md"


def _params(fn):
    return set(inspect.signature(fn).parameters)


def test_glossary_has_one_line_per_term():
    text = README.read_text(encoding="utf-8").split("## Glossary", 1)[1].split("\n## ", 1)[0]
    terms = re.findall(r"^- \*\*(.+?)\*\* — ", text, flags=re.MULTILINE)
    assert terms == ["attractor", "margin", "weights_", "rate", "tolerance", "demonstrations",
                     "start", "certificate", "component", "progress", "schema version"]


@pytest.mark.parametrize("fn, names, stale", [
    (SEDS, {"margin", "tol", "max_iter", "random_state"}, {"epsilon"}),
    (LPVDS, {"margin", "random_state"}, {"eps"}),
    (PCGMM, {"n_iter", "random_state"}, {"n_sweeps"}),
    (DAMM, {"n_iter", "random_state"}, {"n_sweeps"}),
    (rollout, {"starts", "tol", "attractor"}, {"x0"}),
    (StabilityCertificate.time_to_reach, {"starts", "tol"}, {"start", "tolerance"}),
    (time_to_tolerance_bound, {"tol"}, {"tolerance"}),
    (PoseDemonstrations.from_arrays, {"attractor"}, {"target"}),
    (PoseDemonstrations.from_poses, {"attractor"}, {"target"}),
    (Demonstrations.from_arrays, {"attractor"}, {"target"}),
    (load_pose_demos, {"attractor"}, {"target"}),
    (plot_trajectories_3d, {"attractor"}, {"target"}),
    (simulate_arm, {"start", "tol", "angle_tol"}, {"x0", "orientation_tol"}),
    (simulate_many, {"starts"}, {"x0"}),
    (SEDS.fit, {"X", "y", "attractor", "progress"}, {"X_dot", "demos", "callback"}),
    (LPVDS.fit, {"X", "y", "attractor", "progress"}, {"X_dot", "demos", "callback"}),
])
def test_public_signatures_use_the_glossary_names(fn, names, stale):
    params = _params(fn)
    assert names <= params and not stale & params


def test_attributes_use_the_glossary_names():
    fields = {f for f in PoseDemonstrations.__dataclass_fields__}
    assert {"attractor_position", "attractor_quaternion"} <= fields
    assert isinstance(PoseDemonstrations.attractor, property)
    assert "weights" in MixtureParams.__dataclass_fields__
    assert "weights_" in LPVDS._state_attributes and "priors_" not in SEDS._state_attributes
    assert {"margin_", "margins_"} <= set(SEDS._state_attributes)
    assert POSE_ATTRACTOR.shape == (7,)
