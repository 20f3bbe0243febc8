"""The command line: each command end to end, and one-line errors with exit status 2."""

import json
import subprocess
import sys

import numpy as np
import pytest

from stableds.app.cli import main, parse_perturbation
from stableds.data import load_demos


def run(capsys, *argv):
    try:
        code = main(list(argv))
    except SystemExit as exc:
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


def expect_error(capsys, message, *argv):
    code, _, err = run(capsys, *argv)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("stableds: error: "), err
    assert message in lines[0]
    assert "Traceback" not in err


@pytest.fixture(scope="module")
def gmr_model(tmp_path_factory):
    path = tmp_path_factory.mktemp("cli") / "gmr.json"
    assert main(["fit", "builtin:sshape2d", "--method", "gmr", "-k", "4", "-o", str(path)]) == 0
    return path


def test_fit_evaluate_json(gmr_model, capsys):
    code, out, _ = run(capsys, "evaluate", str(gmr_model), "builtin:sshape2d", "--json")
    assert code == 0
    metrics = json.loads(out)
    for key in ("rmse", "edot", "dtwd", "final_distance", "converged_fraction",
                "grid_converged_fraction"):
        assert isinstance(metrics[key], float)
    assert 0.0 <= metrics["grid_converged_fraction"] <= 1.0


def test_plot_and_simulate(gmr_model, tmp_path, capsys):
    fig = tmp_path / "fig.png"
    code, out, _ = run(capsys, "plot", str(gmr_model), "builtin:sshape2d", "-o", str(fig))
    assert code == 0 and fig.stat().st_size > 10_000
    traj = tmp_path / "traj.csv"
    code, out, _ = run(capsys, "simulate", str(gmr_model), "--start", "10,10", "--start",
                       "-5,3", "-o", str(traj), "--perturb", "hold@0.2+0.3")
    assert code == 0 and "start 1:" in out
    rows = traj.read_text().splitlines()
    assert rows[0] == "demo,t,x0,x1,dx0,dx1,status"
    starts = {r.split(",")[0] for r in rows[1:]}
    assert starts == {"0", "1"}
    back = load_demos(traj)  # the rollout reads back as demonstrations (one per start)
    assert back.n_demos == 2 and np.allclose(back.positions[0][0], [10, 10])


def test_datasets_lists_sources(capsys):
    code, out, _ = run(capsys, "datasets")
    assert code == 0 and "builtin:thesis3d" in out and "lasa:Sshape" in out and "seds" in out
    assert "builtin:robottasks-pouring" in out and "builtin:robottasks-openbox" in out


def test_errors_are_one_line(gmr_model, tmp_path, capsys):
    expect_error(capsys, "none.csv does not exist; check the path", "fit",
                 str(tmp_path / "none.csv"), "-o", str(tmp_path / "m.json"))
    expect_error(capsys, "already exists", "fit", "builtin:sshape2d", "--method", "gmr", "-o",
                 str(gmr_model))
    expect_error(capsys, "invalid choice", "fit", "builtin:sshape2d", "--method", "magic",
                 "-o", str(tmp_path / "m.json"))
    expect_error(capsys, "builtin", "fit", "builtin:nope", "-o", str(tmp_path / "m.json"))
    bad = tmp_path / "nan.csv"
    bad.write_text("demo,x,y\n0,1,2\n0,nan,3\n0,4,5\n")
    expect_error(capsys, "NaN", "fit", str(bad), "-o", str(tmp_path / "m.json"))
    short = tmp_path / "short.csv"
    short.write_text("demo,x,y\n0,1,2\n0,2,3\n")
    expect_error(capsys, "at least 3", "fit", str(short), "-o", str(tmp_path / "m.json"))
    empty = tmp_path / "empty.csv"
    empty.write_text("")
    expect_error(capsys, "empty", "fit", str(empty), "-o", str(tmp_path / "m.json"))
    expect_error(capsys, "-k must be a positive integer", "fit", "builtin:sshape2d", "-k",
                 "zero", "-o", str(tmp_path / "m.json"))
    expect_error(capsys, "must have 2 columns", "simulate", str(gmr_model), "--start", "1,2,3",
                 "-o", str(tmp_path / "t.csv"))
    expect_error(capsys, "--perturb kind must be one of", "simulate", str(gmr_model),
                 "--start", "1,2", "--perturb", "kick@1:1,1", "-o", str(tmp_path / "t.csv"))
    corrupt = tmp_path / "corrupt.json"
    corrupt.write_text("{not json")
    expect_error(capsys, "not valid JSON", "evaluate", str(corrupt), "builtin:sshape2d")


def test_perturbation_syntax():
    push = parse_perturbation("push@1.5:2,-3")
    assert push.time == 1.5 and np.allclose(push.offset, [2, -3])
    hold = parse_perturbation("hold@0.5+1.0")
    assert hold.start == 0.5 and hold.duration == 1.0
    target = parse_perturbation("target@2+0:10,0")
    assert target.duration == 0.0 and np.allclose(target.offset, [10, 0])
    with pytest.raises(ValueError, match="comma-separated numbers"):
        parse_perturbation("push@1:a,b")


def test_entry_point_exit_status(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "stableds.app.cli", "fit", "builtin:nope", "-o",
                           str(tmp_path / "m.json")], capture_output=True, text=True)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1


def test_pose_fit_evaluate_plot(tmp_path, capsys):
    model = tmp_path / "pose.json"
    code, out, _ = run(capsys, "fit", "builtin:pose6d", "--method", "pose", "-o", str(model))
    assert code == 0 and "certificate: holds" in out and "guaranteed rate: V ≤ V₀·exp(−" in out
    code, out, _ = run(capsys, "evaluate", str(model), "builtin:pose6d", "--json")
    metrics = json.loads(out)
    assert metrics["converged_fraction"] == 1.0
    assert metrics["final_orientation_error"] < 0.05 and metrics["angular_rmse"] > 0
    fig = tmp_path / "pose.png"
    code, _, _ = run(capsys, "plot", str(model), "builtin:pose6d", "-o", str(fig))
    assert code == 0 and fig.stat().st_size > 10_000
    traj = tmp_path / "pose.csv"
    code, out, _ = run(capsys, "simulate", str(model), "--start", "0.2,0.3,0.4,1,0,0,0",
                       "--perturb", "push@1.0:0.1,0,0,0.5,0,0", "-o", str(traj),
                       "--figure", str(tmp_path / "run.png"))
    assert code == 0 and "start 0: converged" in out


@pytest.mark.slow
def test_demo_writes_models_metrics_and_figures(tmp_path, capsys):
    out_dir = tmp_path / "demo"
    code, out, _ = run(capsys, "demo", "-o", str(out_dir))
    assert code == 0
    metrics = json.loads((out_dir / "metrics.json").read_text())
    assert metrics["seds"]["certificate_holds"] and not metrics["gmr"]["certificate_holds"]
    # Certified: every demo start converges; arrival within 3x the demo duration is the
    # stricter converged_fraction (issue 14), reported but not yet 1 on this set.
    assert metrics["seds"]["eventual_converged_fraction"] == 1.0
    assert metrics["seds"]["converged_fraction"] >= 0.8
    assert metrics["seds"]["new_starts_converged_fraction"] == 1.0
    assert metrics["pose"]["converged_fraction"] == 1.0
    for name in ("model.json", "metrics.md", "reproductions_seds_3d.png", "gmr_vs_seds_2d.png",
                 "perturbations_2d.png", "pose_6d.png"):
        assert (out_dir / name).stat().st_size > 0
    code, _, err = run(capsys, "demo", "-o", str(out_dir))
    assert code == 2 and "--force" in err


def test_export_lpvds_yaml_round_trip(gmr_model, tmp_path, capsys):
    from stableds.formats import load_lpvds_yaml
    from stableds.io import load

    model = tmp_path / "lpv.json"
    # The default off-data blend has no lpvDS-lib form (the mixture is written, see
    # tests/test_formats.py); a model without it is exported exactly.
    assert run(capsys, "fit", "builtin:sshape2d", "--method", "lpvds-pqlf", "-k", "3", "--set",
               "off_data=mixture", "-o", str(model))[0] == 0
    yml = tmp_path / "lpv.yml"
    assert run(capsys, "export", str(model), "--format", "lpvds-yaml", "-o", str(yml))[0] == 0
    X = np.random.default_rng(0).normal(size=(50, 2)) * 20
    # The tempered weights (temperature "auto") are written as the equal plain mixture
    # (π', τΣ): the same field up to rounding.
    np.testing.assert_allclose(load(model).predict(X), load_lpvds_yaml(yml).predict(X),
                               rtol=1e-10, atol=1e-12)
    expect_error(capsys, "already exists", "export", str(model), "-o", str(yml))
    expect_error(capsys, "must be a fitted LPVDS", "export", str(gmr_model), "-o",
                 str(tmp_path / "g.yml"))


def test_bnp_fit_shows_one_sampler_bar_and_evaluate_reports_consistency(tmp_path, capsys,
                                                                      monkeypatch):
    monkeypatch.setenv("STABLEDS_PROGRESS", "1")
    model = tmp_path / "damm.json"
    code, _, err = run(capsys, "fit", "builtin:spiral2d", "--method", "lpvds-damm-pqlf", "-o",
                       str(model))
    # one updating tqdm bar (carriage returns), not a printed line per sweep
    assert code == 0 and "DAMM sampler" in err and "DAMM sweep" not in err
    assert err.count("\n") <= 3 and err.count("\r") > 3
    monkeypatch.delenv("STABLEDS_PROGRESS")
    code, out, _ = run(capsys, "evaluate", str(model), "builtin:spiral2d", "--json")
    spread = json.loads(out)["direction_spread"]
    from stableds.data import load_builtin
    from stableds.io import load
    from stableds.metrics import component_direction_spread
    from stableds.mixture.consistency import direction_spread

    demos = load_builtin("spiral2d")
    assert spread == pytest.approx(component_direction_spread(load(model), demos))
    one_component = direction_spread(demos.X_dot, np.zeros(demos.n_samples, dtype=int))
    assert spread < 0.5 * one_component


def test_bad_inputs_found_by_the_audit(gmr_model, tmp_path, capsys):
    """Each case once crashed with a traceback or did work it then could not save."""
    fake = tmp_path / "fake.mat"
    fake.write_bytes(b"not a mat file at all")
    expect_error(capsys, "cannot be read as a MATLAB .mat file", "fit", str(fake), "-o",
                 str(tmp_path / "m.json"))
    cplx = tmp_path / "c.npy"
    np.save(cplx, np.ones((5, 2), dtype=complex))
    expect_error(capsys, "expected numbers", "fit", str(cplx), "-o", str(tmp_path / "m.json"))
    under = tmp_path / "u.csv"
    under.write_text("demo,x,y\n0,1,2\n0,3_0,3\n0,4,5\n0,5,6\n")
    expect_error(capsys, "'3_0' is not a number", "fit", str(under), "-o",
                 str(tmp_path / "m.json"))
    out = tmp_path / "r.csv"
    expect_error(capsys, "has extension '.xyz'", "simulate", str(gmr_model), "--start", "1,2",
                 "-o", str(out), "--figure", str(tmp_path / "f.xyz"))
    assert not out.exists()  # refused before any work, so a rerun is not blocked
    expect_error(capsys, "dpi must be an integer from 1 to 2400", "plot", str(gmr_model),
                 "-o", str(tmp_path / "p.png"), "--dpi", "100000")
    expect_error(capsys, "holds positions, not poses", "fit", "builtin:sshape2d", "--kind",
                 "pose", "-o", str(tmp_path / "m.json"))
    expect_error(capsys, "--seed must be a non-negative integer; got '-1'", "fit",
                 "builtin:sshape2d", "--seed", "-1", "-o", str(tmp_path / "m.json"))
    expect_error(capsys, "methods is empty", "bench", "--methods", "", "--datasets",
                 "builtin:sshape2d", "-o", str(tmp_path / "b"))
    expect_error(capsys, "given more than once", "bench", "--methods", "gmr,gmr",
                 "--datasets", "builtin:sshape2d", "-o", str(tmp_path / "b"))


def test_one_dimensional_model_plots(tmp_path, capsys):
    data = tmp_path / "oned.csv"
    t = np.linspace(0, 1, 60)
    rows = [f"{m},{5 * (m + 1) * (1 - s) ** 2}" for m in range(2) for s in t]
    data.write_text("demo,x\n" + "\n".join(rows) + "\n")
    model = tmp_path / "m1.json"
    assert run(capsys, "fit", str(data), "--method", "lpvds-qlf", "-o", str(model))[0] == 0
    for args in ((str(model), str(data)), (str(model),)):
        fig = tmp_path / f"p{len(args)}.png"
        code, _, err = run(capsys, "plot", *args, "-o", str(fig))
        assert code == 0 and fig.stat().st_size > 5_000, err


def _unwritable_folder(tmp_path):
    """A folder no file can be created in (None when this user can write anyway, e.g. root)."""
    folder = tmp_path / "read-only"
    folder.mkdir()
    folder.chmod(0o555)
    try:
        (folder / "probe").write_text("x")
    except PermissionError:
        return folder
    (folder / "probe").unlink()
    return None


@pytest.mark.parametrize("command", ["fit", "simulate", "bench", "demo", "plot", "export"])
def test_unwritable_outputs_are_refused_before_any_work(command, tmp_path, capsys,
                                                        monkeypatch, gmr_model):
    """Issue 20: an output that cannot be written is refused before the fit/rollout/bench runs.

    A path below a file is unwritable for every user, root included; a read-only folder is
    tried too where this user is refused by it.
    """
    import importlib

    def must_not_run(*_a, **_k):
        raise AssertionError("work started before the outputs were checked")

    for module, name in [("methods", "make_model"), ("rollout", "rollout"),
                         ("app.bench", "run_benchmark"), ("app.demo", "run_demo"), ("io", "load")]:
        monkeypatch.setattr(importlib.import_module(f"stableds.{module}"), name, must_not_run)
    blocker = tmp_path / "file"
    blocker.write_text("x")
    targets = [(blocker / "sub", "is a file, not a folder")]
    folder = _unwritable_folder(tmp_path)
    if folder is not None:
        targets.append((folder / "sub", "cannot write into"))
    for base, message in targets:
        argv = {
            "fit": ["fit", "builtin:sshape2d", "--method", "gmr", "-o", str(base / "m.json")],
            "simulate": ["simulate", str(gmr_model), "--start", "1,2", "-o",
                         str(tmp_path / "r.csv"), "--figure", str(base / "f.png")],
            "bench": ["bench", "--methods", "gmr", "--datasets", "builtin:spiral2d", "-o",
                      str(base / "bench")],
            "demo": ["demo", "-o", str(base / "demo")],
            "plot": ["plot", str(gmr_model), "-o", str(base / "p.png")],
            "export": ["export", str(gmr_model), "-o", str(base / "m.yaml")],
        }[command]
        expect_error(capsys, message, *argv)
    assert not (tmp_path / "r.csv").exists()


def test_fit_prints_the_guaranteed_arrival_bound_and_rollouts_keep_it(tmp_path, capsys):
    import re

    from stableds.data import load_data
    from stableds.io import load
    from stableds.metrics import arrival_times, target_tolerance
    from stableds.rollout import rollout

    path = tmp_path / "m.json"
    code, out, _ = run(capsys, "fit", "builtin:sshape2d", "--method", "lpvds-qlf", "-o",
                       str(path))
    found = re.search(r"within ([0-9.e+-]+) of the target after at most ([0-9.e+-]+) s", out)
    assert code == 0 and found, out
    tol, bound = float(found.group(1)), float(found.group(2))
    model, demos = load(path), load_data("builtin:sshape2d")
    assert tol == pytest.approx(target_tolerance(demos), rel=1e-2)
    times = arrival_times(rollout(model, demos.starts, dt=0.01, max_steps=int(bound / 0.01) + 10,
                                  tol=tol / 10), tol)
    assert np.all(np.isfinite(times)) and times.max() <= bound * 1.01


def _spread_csv(path):
    """Three 2-D demos (no time column) that stop short of the origin in three directions:
    their ends spread, so the attractor cannot be inferred from them."""
    rows = ["demo,x,y"]
    for m, ang in enumerate((0.3, 1.2, 2.4)):
        s = np.linspace(0.0, 0.65, 30)[:, None]
        start = 10.0 * np.array([np.cos(ang), np.sin(ang)])
        bend = 3.0 * np.array([-np.sin(ang), np.cos(ang)])
        p = start * (1 - s) ** 1.5 + bend * np.sin(np.pi * s) * (1 - s)
        rows += [f"{m},{float(a)!r},{float(b)!r}" for a, b in p]
    path.write_text("\n".join(rows) + "\n")
    return path


def test_set_changes_any_estimator_setting_and_names_the_valid_ones(tmp_path, capsys):
    from stableds.io import load

    out = tmp_path / "seds.json"
    code, _, err = run(capsys, "fit", "builtin:sshape2d", "--subsample", "4", "-k", "2",
                       "--set", "max_iter=5", "--set", "far_field=false", "--set",
                       "margin=auto", "--set", "k_range=[1, 3]", "--no-progress",
                       "-o", str(out))
    assert code == 0
    model = load(out)
    assert (model.max_iter, model.far_field, model.margin) == (5, False, "auto")
    assert list(model.k_range) == [1, 3] and model.n_iter_ <= 5
    # the library's advice names the flag too
    assert "increase max_iter (--set max_iter=N)" in err
    expect_error(capsys, "--set nope=3: SEDS has no setting 'nope'; valid settings are "
                 "covariance_floor, far_field, k_range, margin, max_iter,", "fit",
                 "builtin:sshape2d", "--set", "nope=3", "-o", str(tmp_path / "x.json"))
    expect_error(capsys, "LPVDS has no setting 'max_iter'", "fit", "builtin:sshape2d",
                 "--method", "lpvds-qlf", "--set", "max_iter=3", "-o", str(tmp_path / "x.json"))
    expect_error(capsys, "--set must look like NAME=VALUE", "fit", "builtin:sshape2d", "--set",
                 "max_iter", "-o", str(tmp_path / "x.json"))
    expect_error(capsys, "max_iter must be an integer >= 1; got 'abc'", "fit",
                 "builtin:sshape2d", "--set", "max_iter=abc", "-o", str(tmp_path / "x.json"))
    assert not (tmp_path / "x.json").exists()


def test_attractor_flag_fits_demos_whose_ends_spread(tmp_path, capsys):
    from stableds.io import load

    data = _spread_csv(tmp_path / "spread.csv")
    out = tmp_path / "m.json"
    expect_error(capsys, "cannot infer the attractor", "fit", str(data), "--method", "gmr",
                 "-o", str(out))
    code, _, err = run(capsys, "fit", str(data), "--method", "gmr", "-k", "2", "-o", str(out))
    assert code == 2 and "Pass --attractor X,Y[,Z...]" in err
    code, _, _ = run(capsys, "fit", str(data), "--method", "gmr", "-k", "2", "--attractor",
                     "-0.3,0.2", "-o", str(out))
    assert code == 0
    np.testing.assert_array_equal(load(out).attractor_, [-0.3, 0.2])
    expect_error(capsys, "attractor must have shape (2,); got (3,)", "fit", str(data),
                 "--attractor", "0,0,1", "-o", str(out), "--force")
    expect_error(capsys, "--attractor must be comma-separated numbers", "fit", str(data),
                 "--attractor", "a,b", "-o", str(out), "--force")


def test_dt_flag_is_the_sampling_period_of_files_without_times(tmp_path, capsys):
    from stableds.app.cli import _load_data

    data = _spread_csv(tmp_path / "spread.csv")
    slow, fast = _load_data(str(data), 1), _load_data(str(data), 1, dt=0.05)
    assert slow.dt == 1.0 and fast.dt == pytest.approx(0.05)
    np.testing.assert_allclose(fast.X_dot, 20.0 * slow.X_dot)
    code, _, _ = run(capsys, "fit", str(data), "--method", "gmr", "-k", "2", "--attractor",
                     "0,0", "--dt", "0.05", "-o", str(tmp_path / "m.json"))
    assert code == 0
    expect_error(capsys, "carries its own times. Drop --dt", "fit", "builtin:sshape2d",
                 "--dt", "0.1", "-o", str(tmp_path / "x.json"))
    expect_error(capsys, "--dt must be a positive number", "evaluate",
                 str(tmp_path / "m.json"), str(data), "--dt", "-1")


def test_progress_flags_override_the_terminal_default(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("STABLEDS_PROGRESS", "1")
    args = ["fit", "builtin:sshape2d", "--subsample", "4", "-k", "2", "--set", "max_iter=30"]
    code, _, err = run(capsys, *args, "--no-progress", "-o", str(tmp_path / "a.json"))
    assert code == 0 and "fitting" not in err and "SEDS K=2" not in err  # warnings only
    monkeypatch.delenv("STABLEDS_PROGRESS")
    code, _, err = run(capsys, *args, "--progress", "-o", str(tmp_path / "b.json"))
    assert code == 0 and "fitting seds" in err and "SEDS K=2" in err and "it/s" in err
    code, _, err = run(capsys, *args, "-o", str(tmp_path / "c.json"))  # stderr not a TTY
    assert code == 0 and "SEDS K=2" not in err and "fitting" not in err


def test_k_heldout_picks_lpvds_k_on_held_out_demonstrations(tmp_path, capsys):
    from stableds.io import load

    out = tmp_path / "lpv.json"
    code, _, err = run(capsys, "fit", "builtin:sshape2d", "--method", "lpvds-pqlf",
                       "--subsample", "8", "-k", "heldout", "--no-progress", "-o", str(out))
    assert code == 0, err
    assert load(out).n_components == "heldout"
    # GMR has no demonstration folds in its criterion: one line naming the valid choices.
    expect_error(capsys, "n_components must be one of 'bic', 'aic'", "fit", "builtin:sshape2d",
                 "--method", "gmr", "-k", "heldout", "-o", str(tmp_path / "g.json"))
