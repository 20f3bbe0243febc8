"""The method table, the nested learners of composite models, and the pose metrics."""

from __future__ import annotations

import ast
import inspect
from pathlib import Path

import numpy as np
import pytest

import stableds
from stableds.ds import base
from stableds.ds.learners import METHODS, learner_spec, make_learner, method_model
from stableds.ds.lpvds import LPVDS
from stableds.exceptions import DataError
from stableds.math import quaternion as quat
from stableds.methods import make_model
from stableds.metrics import pose_errors

DS_DIR = Path(stableds.__file__).parent / "ds"
#: What stableds.ds may import from the package: the rows below it (and itself).
BELOW_DS = ("_validation", "_version", "_progress", "demos", "pose", "exceptions", "math",
            "mixture", "optim", "ds")


def _package_imports(source: str, module: str) -> list[tuple[int, str]]:
    """(line, first package-level module) of every import of stableds in the source of
    ``module`` (e.g. ``"ds.quaternion"``), lazy imports inside functions included."""
    parts = module.split(".")
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                pkg = ["stableds", *parts[:len(parts) - node.level]]
                name = ".".join(pkg + ([node.module] if node.module else []))
                names = [name] if node.module else [f"{name}.{a.name}" for a in node.names]
            else:
                names = [node.module or ""]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        else:
            continue
        found += [(node.lineno, n.split(".")[1]) for n in names
                  if n.startswith("stableds.") and n.count(".") >= 1]
    return found


def test_ds_imports_only_from_rows_below_it():
    offending = [f"{path.name}:{line} imports stableds.{mod}"
                 for path in sorted(DS_DIR.glob("*.py"))
                 for line, mod in _package_imports(path.read_text(encoding="utf-8"),
                                                   f"ds.{path.stem}")
                 if mod not in BELOW_DS]
    assert offending == []


def test_the_import_checker_sees_lazy_relative_and_absolute_imports():
    source = ("import numpy\nimport stableds.rollout\n\ndef f():\n"
              "    from ..methods import make_model\n    from . import base\n")
    assert sorted(_package_imports(source, "ds.x")) == [(2, "rollout"), (5, "methods"),
                                                         (6, "ds")]


@pytest.mark.parametrize("method", list(METHODS))
def test_every_method_builds_the_model_of_its_spec(method):
    spec = METHODS[method][0]
    model = make_model(method, random_state=7)
    assert type(model) is base.model_class(spec["class"])
    params = model.get_params()
    assert {k: params[k] for k in spec["params"]} == spec["params"]
    if "random_state" in inspect.signature(type(model)).parameters:
        assert params["random_state"] == 7
    assert method_model(method).get_params() == make_model(method).get_params()


def test_method_model_rejects_unknown_names():
    with pytest.raises(ValueError, match=r"method must be one of gmr, seds, .*; got 'sed'"):
        method_model("sed")
    with pytest.raises(ValueError, match=r"learner: method must be one of"):
        make_learner("sed", "learner", "lpvds-qlf")


def test_make_learner_forms_give_fresh_unfitted_models():
    template = LPVDS(constraint="qlf", n_components=2)
    copy = make_learner(template, "learner", "lpvds-pqlf")
    assert copy is not template and copy.get_params() == template.get_params()
    from_spec = make_learner(learner_spec(template), "learner", "lpvds-pqlf")
    assert type(from_spec) is LPVDS and from_spec.get_params() == template.get_params()
    default = make_learner(None, "learner", "lpvds-pqlf")
    assert default.get_params() == make_model("lpvds-pqlf").get_params()
    assert learner_spec("seds") == "seds"
    with pytest.raises(TypeError, match=r"position_learner must be a method name such as "
                                        r"'lpvds-pqlf'.*; got int"):
        make_learner(3, "position_learner", "lpvds-pqlf")


def test_pose_errors_values_and_sign_invariance():
    target = np.array([1.0, 2.0, 3.0, 1.0, 0.0, 0.0, 0.0])
    q = quat.exp(np.array([0.0, 0.0, 0.25]))          # rotation by 0.5 rad about z
    X = np.array([[4.0, 6.0, 3.0, *q], [1.0, 2.0, 3.0, *(-q)]])
    pos, ang = pose_errors(X, target)
    assert np.allclose(pos, [5.0, 0.0]) and np.allclose(ang, [0.5, 0.5])
    pos_rows, ang_rows = pose_errors(X, np.vstack([target, X[0]]))
    assert np.allclose(pos_rows, [5.0, 5.0]) and np.allclose(ang_rows, [0.5, 0.0], atol=1e-7)
    p1, a1 = pose_errors(X[0], target)
    assert np.ndim(p1) == 0 and float(p1) == pytest.approx(5.0) and float(a1) == pytest.approx(0.5)


def test_pose_errors_checks_shapes_and_keeps_nan():
    target = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    with pytest.raises(DataError, match=r"X must be poses \(n, 7\).*got shape \(2, 6\)"):
        pose_errors(np.zeros((2, 6)), target)
    with pytest.raises(DataError, match=r"target must be one pose \(7,\) or one per row of X "
                                        r"\(2, 7\); got shape \(3, 7\)"):
        pose_errors(np.tile(target, (2, 1)), np.tile(target, (3, 1)))
    X = np.vstack([target, np.full(7, np.nan)])
    pos, ang = pose_errors(X, target)
    assert pos[0] == 0.0 and np.isnan(pos[1]) and np.isnan(ang[1])


def test_every_auto_or_value_setting_refuses_a_misspelt_rule_with_one_message():
    from stableds import SEDS, DiffeoDS, load_builtin
    from stableds._validation import is_auto

    assert is_auto("auto", "margin") and not is_auto(0.5, "margin") and not is_auto(None, "gap")
    with pytest.raises(ValueError, match=r"^margin must be 'auto' or a positive number; "
                                         r"got 'big'\.$"):
        is_auto("big", "margin")
    demos = load_builtin("sshape2d")
    for model, name in ((SEDS(margin="Auto"), "margin"), (LPVDS(margin="fast"), "margin"),
                        (DiffeoDS(rate="quick"), "rate")):
        with pytest.raises(ValueError, match=rf"^{name} must be 'auto' or a positive number"):
            model.fit(demos)
