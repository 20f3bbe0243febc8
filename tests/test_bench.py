"""stableds bench: protocol splits, records, outputs, failures, and Dask against serial."""

import json

import pytest

from stableds.app.bench import (
    check_methods,
    expand_datasets,
    results_markdown,
    run_benchmark,
    run_pair,
    split_protocol,
    write_outputs,
)
from stableds.app.cli import main
from stableds.data import load_builtin


def comparable(records):
    """Records without the timings, which differ between runs."""
    out = []
    for r in records:
        d = r.to_json()
        d["metrics"] = {k: v for k, v in d["metrics"].items()
                        if k not in ("fit_time", "predict_us")}
        out.append(d)
    return out


def test_protocol_splits():
    demos = load_builtin("spiral2d")
    train, test = split_protocol(demos, "gen")
    assert train.n_demos == 4 and test.n_demos == demos.n_demos - 4
    assert len(train.positions[0]) == (len(demos.positions[0]) + 1) // 2  # every 2nd sample
    same, again = split_protocol(demos, "repro")
    assert same.n_demos == again.n_demos == demos.n_demos


def test_unknown_names_are_rejected_up_front():
    with pytest.raises(ValueError, match="unknown method"):
        check_methods(["gmr", "magic"])
    with pytest.raises(ValueError, match="nope"):
        expand_datasets(["builtin:nope"])
    assert len(expand_datasets(["lasa:single"])) == 26
    assert len(expand_datasets(["lasa:all"])) == 30
    # the pose sets (pose6d, the RoboTasks recordings) are not position benchmarks
    assert expand_datasets(["builtin:all"]) == ["builtin:spiral2d", "builtin:sshape2d",
                                                "builtin:thesis3d"]


def test_failure_is_recorded_and_run_goes_on():
    rec = run_pair("gmr", "builtin:thesis3d", "gen")  # 9 demos: fine
    assert rec.ok
    bad = run_pair("gmr", "/no/such/file.csv", "repro")
    assert not bad.ok and "file.csv does not exist" in bad.error


def test_warnings_are_recorded_per_pair(monkeypatch, tmp_path, capsys):
    import stableds.app.bench as bench
    from stableds import SEDS

    monkeypatch.setattr(bench, "make_model",
                        lambda method, **kw: SEDS(n_components=2, max_iter=2, **kw))
    rec = run_pair("seds", "builtin:spiral2d", "repro")
    assert rec.ok and len(rec.warnings) == 1
    assert rec.warnings[0].startswith("ConvergenceWarning: SEDS (K=2) reached max_iter=2")
    md = results_markdown([rec], command="x", protocol="repro")
    assert "### warnings" in md and "- seds on builtin:spiral2d: ConvergenceWarning" in md
    assert main(["bench", "--methods", "seds", "--datasets", "builtin:spiral2d", "-o",
                 str(tmp_path / "w")]) in (0, None)
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["stableds: warning: 1 pair(s) raised warnings, listed under 'warnings' in "
                   "results.json; first: seds on builtin:spiral2d: ConvergenceWarning: SEDS "
                   "(K=2) reached max_iter=2 before converging (L-BFGS-B status 1: STOP: TOTAL "
                   "NO. OF ITERATIONS REACHED LIMIT); increase max_iter."]
    doc = json.loads((tmp_path / "w" / "results.json").read_text())
    assert doc["records"][0]["warnings"] == list(rec.warnings)


def test_serial_equals_dask_local_cluster():
    distributed = pytest.importorskip("distributed", reason="needs stableds[dask]")
    methods, datasets = ["gmr"], ["builtin:spiral2d", "builtin:sshape2d"]
    serial = run_benchmark(methods, datasets, protocol="gen")
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                       dashboard_address=None)
    try:
        remote = run_benchmark(methods, datasets, protocol="gen",
                               scheduler=cluster.scheduler_address)
    finally:
        cluster.close()
    assert comparable(remote) == comparable(serial)


def test_outputs_and_cli(tmp_path, capsys):
    records = run_benchmark(["gmr"], ["builtin:spiral2d"], protocol="repro")
    md = results_markdown(records, command="x", protocol="repro")
    assert "### rmse" in md and "**" in md and "mean ± std" in md
    files = write_outputs(records, tmp_path / "out", command="x", protocol="repro")
    assert {"results.json", "results.md", "fields_gmr.png", "metrics_boxplot.png"} <= set(files)
    doc = json.loads((tmp_path / "out" / "results.json").read_text())
    assert {"stableds", "numpy", "scipy", "sklearn", "cvxpy", "cpu_count"} <= set(
        doc["environment"])
    # existing folder without --force, unknown method, unreachable scheduler: one-line errors
    for argv, message in [
        (["bench", "--methods", "gmr", "--datasets", "builtin:spiral2d", "-o",
          str(tmp_path / "out")], "already exists"),
        (["bench", "--methods", "magic", "-o", str(tmp_path / "new")], "unknown method"),
        (["bench", "--methods", "gmr", "--datasets", "builtin:spiral2d", "--scheduler",
          "tcp://127.0.0.1:9", "-o", str(tmp_path / "new2")], "cannot reach the Dask"),
    ]:
        with pytest.raises(SystemExit) as exc:
            main(argv)
        assert exc.value.code == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and message in err[0]


def test_cli_exits_nonzero_when_every_pair_failed(tmp_path, capsys):
    """Issue 20: a run where nothing succeeded is an error (results are still written)."""
    data = tmp_path / "two.csv"
    rows = [f"{m},{(m + 1) * (1 - s / 19) ** 2},{(1 - s / 19)}" for m in range(2)
            for s in range(20)]
    data.write_text("demo,x,y\n" + "\n".join(rows) + "\n")
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as exc:
        main(["bench", "--methods", "gmr", "--datasets", str(data), "--protocol", "gen",
              "-o", str(out)])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "every pair failed (1 of 1)" in err[0]
    assert "needs more than 4 demos" in err[0]
    doc = json.loads((out / "results.json").read_text())
    assert [r["ok"] for r in doc["records"]] == [False]


def test_output_folder_is_checked_before_any_pair_runs(tmp_path, capsys, monkeypatch):
    import stableds.app.bench as bench

    def must_not_run(*_a, **_k):
        raise AssertionError("a pair ran before the output folder was checked")

    monkeypatch.setattr(bench, "run_benchmark", must_not_run)
    blocker = tmp_path / "file"
    blocker.write_text("x")
    (tmp_path / "taken").mkdir()
    (tmp_path / "taken" / "results.json").mkdir()  # a folder where a result file goes
    for out, message in [(blocker, "is a file"), (blocker / "sub", "is a file, not a folder"),
                         (tmp_path / "taken", "is a folder")]:
        with pytest.raises(SystemExit) as exc:
            main(["bench", "--methods", "gmr", "--datasets", "builtin:spiral2d", "--force",
                  "-o", str(out)])
        assert exc.value.code == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and message in err[0], err
