"""``stableds bench``: one reproducible benchmark of every method on LASA and the built-ins.

Protocol (also in ``benchmarks/PROTOCOL.md`` and ``stableds bench --help``)
---------------------------------------------------------------------------
* Every 2nd sample of each demonstration.
* ``repro``: train on all demonstrations and score on them; ``gen``: train on demonstrations
  1-4 and score on the others (5-7 for LASA).
* Metrics from :func:`stableds.metrics.evaluate`: velocity RMSE, ė, DTWD, swept error area
  (2-D), Fréchet distance, convergence from the demo starts, and grid convergence over the
  demos' bounding box grown by 50% per side; plus fit time and single-point predict time.
* Seeds are fixed (``random_state=0`` for every model), so two runs give the same numbers but
  for the timings.

Pairs run serially, in parallel on one machine (joblib, ``jobs``), or on a Dask cluster
(``scheduler="tcp://host:port"``, the ``stableds[dask]`` extra). A pair that fails is recorded
with its error and the run goes on.

Output folder, manifest and resume
----------------------------------
The results are staged in a hidden folder beside the output folder (``.<name>.stableds-tmp``,
see :func:`stableds.io.staging_folder`) and moved into place when complete
(:func:`stableds.io.commit_folder`), so the output folder holds either the previous results or
the complete new ones, never a mix; with ``overwrite`` (``--force``) its whole content is
replaced (no file of an earlier run with other methods stays). Every finished pair is saved
at once as ``cells/<method>--<dataset>--<hash>.json`` (its record and fitted model) in the
staging folder. ``manifest.json``, written last, lists every file of the folder with its size
and SHA-256 and every cell.

``resume=True`` (``--resume``) reuses finished cells: those listed in the output folder's
manifest (whose files match their SHA-256) and those a killed run left in the staging folder,
for the same protocol; the other requested pairs are computed, failed pairs again. The new
folder holds the requested methods × datasets only.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import re
import time
import timeit
import traceback
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from .._version import __version__
from ..data import (
    builtin_names,
    lasa_names,
    lasa_single_pattern_names,
    length_unit,
    load_data,
)
from ..demos import Demonstrations, subsample
from ..ds.base import DynamicalSystem
from ..methods import make_model, method_names
from ..metrics import evaluate

PROTOCOLS = ("repro", "gen")
DEFAULT_METHODS = ("gmr", "seds", "lpvds-qlf", "lpvds-pqlf", "lpvds-damm-pqlf")
N_TRAIN_GEN = 4
METRIC_KEYS = ("rmse", "edot", "dtwd", "swept_area", "frechet", "final_distance",
               "converged_fraction", "grid_converged_fraction", "eventual_converged_fraction",
               "grid_eventual_converged_fraction", "time_to_target_ratio_median",
               "time_to_target_ratio_max", "grid_time_to_target_ratio_median",
               "grid_time_to_target_ratio_max", "fit_time", "predict_us")
#: For these metrics larger is better; for every other one smaller is better.
HIGHER_IS_BETTER = ("converged_fraction", "grid_converged_fraction",
                    "eventual_converged_fraction", "grid_eventual_converged_fraction")


@dataclass(frozen=True)
class BenchRecord:
    """The outcome of one method on one dataset."""

    method: str
    dataset: str
    protocol: str
    ok: bool
    metrics: dict[str, float | None] = field(default_factory=dict)
    n_components: int | None = None
    certificate_holds: bool | None = None
    error: str | None = None
    warnings: tuple[str, ...] = ()
    model: dict[str, Any] | None = field(default=None, compare=False, repr=False)

    def to_json(self) -> dict[str, Any]:
        """The record without the fitted model (which goes to the figures only)."""
        out = asdict(self)
        out.pop("model")
        return out

    @classmethod
    def from_json(cls, data: Mapping[str, Any], model: dict[str, Any] | None = None
                  ) -> BenchRecord:
        """The record of :meth:`to_json` (and its model's ``to_dict()``).

        Raises
        ------
        ValueError
            A field is missing or of the wrong type.
        """
        try:
            record = cls(method=str(data["method"]), dataset=str(data["dataset"]),
                         protocol=str(data["protocol"]), ok=bool(data["ok"]),
                         metrics={str(k): None if v is None else float(v)
                                  for k, v in dict(data.get("metrics") or {}).items()},
                         n_components=data.get("n_components"),
                         certificate_holds=data.get("certificate_holds"),
                         error=data.get("error"),
                         warnings=tuple(str(w) for w in data.get("warnings") or ()),
                         model=model)
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"a benchmark record lacks or misspells a field ({exc}).") from None
        return record


def expand_datasets(specs: Sequence[str]) -> list[str]:
    """Turn ``lasa:all``, ``lasa:single``, ``lasa:NAME``, ``builtin:NAME``, paths into a list.

    Raises
    ------
    ValueError
        An unknown dataset (checked before anything runs).
    """
    if not specs:
        raise ValueError("datasets is empty; name at least one, e.g. lasa:Sshape or lasa:all.")
    out: list[str] = []
    for spec in specs:
        if spec == "lasa:all":
            out += [f"lasa:{n}" for n in lasa_names()]
        elif spec == "lasa:single":
            out += [f"lasa:{n}" for n in lasa_single_pattern_names()]
        elif spec == "builtin:all":
            out += [f"builtin:{n}" for n in builtin_names(kind="position")]
        else:
            load_data(spec)  # validates the name now, with the loader's own message
            out.append(spec)
    return _unique(out, "dataset")


def check_methods(methods: Sequence[str]) -> list[str]:
    """Validate method names against :func:`stableds.methods.method_names`."""
    known = method_names()
    if not methods:
        raise ValueError(f"methods is empty; name at least one of {', '.join(known)}.")
    bad = [m for m in methods if m not in known]
    if bad:
        raise ValueError(f"unknown method(s) {', '.join(bad)}; choose from {', '.join(known)}.")
    return _unique(methods, "method")


def _unique(names: Sequence[str], what: str) -> list[str]:
    repeated = sorted({n for n in names if list(names).count(n) > 1})
    if repeated:
        raise ValueError(f"{what}(s) {', '.join(repeated)} given more than once; list each once.")
    return list(names)


def split_protocol(demos: Demonstrations, protocol: str) -> tuple[Demonstrations, Demonstrations]:
    """Training and scoring demonstrations of a protocol (after subsampling by 2)."""
    demos = subsample(demos, 2)
    if protocol == "repro":
        return demos, demos
    if protocol != "gen":
        raise ValueError(f"protocol must be one of {', '.join(PROTOCOLS)}; got {protocol!r}.")
    if demos.n_demos <= N_TRAIN_GEN:
        raise ValueError(
            f"protocol 'gen' trains on demos 1-{N_TRAIN_GEN} and needs more than "
            f"{N_TRAIN_GEN} demos; {demos.name} has {demos.n_demos}."
        )
    n = demos.n_demos
    return demos.subset(range(N_TRAIN_GEN)), demos.subset(range(N_TRAIN_GEN, n))


def run_pair(method: str, dataset: str, protocol: str) -> BenchRecord:
    """Fit and score one method on one dataset; failures become records, not exceptions.

    Warnings raised on the way (e.g. an optimizer that reached its iteration limit) are kept
    in the record, one line each, so that they read the same whether the pair ran here or in
    a worker process.
    """
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        record = _run_pair(method, dataset, protocol)
    lines = tuple(dict.fromkeys(f"{w.category.__name__}: {' '.join(str(w.message).split())}"
                                for w in caught))
    return replace(record, warnings=lines)


def _run_pair(method: str, dataset: str, protocol: str) -> BenchRecord:
    try:
        train, test = split_protocol(load_data(dataset), protocol)
        model = make_model(method, random_state=0)
        t0 = time.perf_counter()
        model.fit(train)
        fit_time = time.perf_counter() - t0
        metrics = evaluate(model, test)
        x = test.X[len(test.X) // 2]
        n = 2000
        metrics["predict_us"] = min(timeit.repeat(lambda: model.predict(x), number=n,
                                                  repeat=3)) / n * 1e6
        metrics["fit_time"] = fit_time
        cert = model.stability_certificate()
        state = model.to_dict()
        DynamicalSystem.from_dict(state)  # the file form must load back (checked per pair)
        clean = {k: (None if v is None else float(v)) for k, v in metrics.items()
                 if isinstance(v, (int, float, np.floating)) or v is None}
        return BenchRecord(method=method, dataset=dataset, protocol=protocol, ok=True,
                           metrics=clean, n_components=int(model.n_components_),
                           certificate_holds=bool(cert.holds), model=state)
    except Exception as exc:  # a failing pair is data, the run goes on
        last = traceback.extract_tb(exc.__traceback__)[-1] if exc.__traceback__ else None
        where = f" ({os.path.basename(last.filename)}:{last.lineno})" if last else ""
        return BenchRecord(method=method, dataset=dataset, protocol=protocol, ok=False,
                           error=f"{type(exc).__name__}: {exc}{where}")


def run_benchmark(methods: Sequence[str], datasets: Sequence[str], *, protocol: str = "repro",
                  jobs: int = 1, scheduler: str | None = None,
                  progress: Callable[[int, int, str], None] | None = None,
                  done: Mapping[tuple[str, str], BenchRecord] | None = None,
                  on_record: Callable[[BenchRecord], None] | None = None
                  ) -> list[BenchRecord]:
    """Run every method × dataset pair and return the records in a fixed order.

    Parameters
    ----------
    jobs : int
        Worker processes on this machine (joblib); ignored with ``scheduler``.
    scheduler : str, optional
        Address of a Dask distributed scheduler (``tcp://host:port``).
    progress : callable, optional
        Called as ``progress(done, total, label)`` after each pair.
    done : mapping, optional
        Records of pairs already finished, by ``(method, dataset)``: kept, not run again.
    on_record : callable, optional
        Called with each new record as soon as it is finished (e.g. to save it).

    Raises
    ------
    ValueError
        Unknown protocol, or a scheduler that cannot be reached.
    """
    if protocol not in PROTOCOLS:
        raise ValueError(f"protocol must be one of {', '.join(PROTOCOLS)}; got {protocol!r}.")
    every = [(m, d) for d in datasets for m in methods]
    kept = {pair: rec for pair, rec in (done or {}).items() if pair in every}
    pairs = [pair for pair in every if pair not in kept]
    total = len(pairs)
    progress = progress or (lambda _i, _n, _l: None)

    def report(i: int, n: int, rec: BenchRecord) -> None:
        if on_record is not None:
            on_record(rec)
        progress(i, n, f"{rec.method} on {rec.dataset}")

    if scheduler:
        new = _run_dask(pairs, protocol, scheduler, report)
    elif jobs == 1:
        new = []
        for i, (m, d) in enumerate(pairs):
            new.append(run_pair(m, d, protocol))
            report(i + 1, total, new[-1])
    else:
        from joblib import Parallel, delayed

        new = []
        outputs = Parallel(n_jobs=jobs, return_as="generator")(
            delayed(run_pair)(m, d, protocol) for m, d in pairs)
        for i, rec in enumerate(outputs):
            new.append(rec)
            report(i + 1, total, rec)
    found = {**kept, **{(r.method, r.dataset): r for r in new}}
    return [found[pair] for pair in every]


def _run_dask(pairs: list[tuple[str, str]], protocol: str, scheduler: str,
              report: Callable[[int, int, BenchRecord], None]) -> list[BenchRecord]:
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise ImportError(
            "--scheduler needs Dask's distributed scheduler: pip install 'stableds[dask]'"
        ) from None
    try:
        client = Client(scheduler, timeout="5s")
    except (OSError, TimeoutError) as exc:
        raise ValueError(
            f"cannot reach the Dask scheduler at {scheduler} ({exc}); check the address or "
            "start one with 'dask scheduler'."
        ) from None
    try:
        futures = [client.submit(run_pair, m, d, protocol, pure=False) for m, d in pairs]
        index = {f.key: i for i, f in enumerate(futures)}
        records: list[BenchRecord | None] = [None] * len(pairs)
        for done, fut in enumerate(as_completed(futures), start=1):
            rec = fut.result()
            records[index[fut.key]] = rec
            report(done, len(pairs), rec)
        return [r for r in records if r is not None]
    finally:
        client.close()


def environment() -> dict[str, Any]:
    """Versions and machine facts stored with the results."""
    import scipy
    import sklearn

    try:
        import cvxpy
        cvxpy_version = cvxpy.__version__
    except ImportError:
        cvxpy_version = None
    return {"stableds": __version__, "numpy": np.__version__, "scipy": scipy.__version__,
            "sklearn": sklearn.__version__, "cvxpy": cvxpy_version, "cpu_count": os.cpu_count(),
            "python": platform.python_version(), "machine": platform.machine()}


def results_document(records: Sequence[BenchRecord], *, command: str, protocol: str
                     ) -> dict[str, Any]:
    """The JSON document written to ``results.json``."""
    return {"command": command, "protocol": protocol, "environment": environment(),
            "records": [r.to_json() for r in records]}


def summarize(records: Sequence[BenchRecord], metric: str) -> dict[str, dict[str, float]]:
    """mean, std and median of a metric per method over the datasets where it succeeded."""
    out: dict[str, dict[str, float]] = {}
    for method in dict.fromkeys(r.method for r in records):
        vals = [r.metrics.get(metric) for r in records if r.method == method and r.ok]
        vals = np.array([v for v in vals if v is not None], dtype=float)
        if len(vals):
            out[method] = {"mean": float(vals.mean()), "std": float(vals.std()),
                           "median": float(np.median(vals)), "n": int(len(vals))}
    return out


def _best(values: dict[str, float], metric: str) -> str | None:
    if not values:
        return None
    pick = max if metric in HIGHER_IS_BETTER else min
    return pick(values, key=values.get)


def results_markdown(records: Sequence[BenchRecord], *, command: str, protocol: str) -> str:
    """Tables per metric: datasets × methods, then mean ± std and median; best marked **bold**."""
    methods = list(dict.fromkeys(r.method for r in records))
    datasets = list(dict.fromkeys(r.dataset for r in records))
    by = {(r.method, r.dataset): r for r in records}
    env = environment()
    lines = [f"Command: `{command}`", "",
             f"Protocol: `{protocol}`; stableds {env['stableds']}, numpy {env['numpy']}, "
             f"scipy {env['scipy']}, scikit-learn {env['sklearn']}, cvxpy {env['cvxpy']}, "
             f"{env['cpu_count']} CPUs.", ""]
    for metric in METRIC_KEYS:
        if not any(r.ok and r.metrics.get(metric) is not None for r in records):
            continue
        lines += [f"### {metric}", "", "| dataset | " + " | ".join(methods) + " |",
                  "|---|" + "---|" * len(methods)]
        for d in datasets:
            vals = {m: by[(m, d)].metrics.get(metric) for m in methods
                    if (m, d) in by and by[(m, d)].ok and by[(m, d)].metrics.get(metric)
                    is not None}
            best = _best(vals, metric)
            cells = []
            for m in methods:
                rec = by.get((m, d))
                if rec is None or not rec.ok:
                    cells.append("failed")
                elif m in vals:
                    text = f"{vals[m]:.4g}"
                    cells.append(f"**{text}**" if m == best else text)
                else:
                    cells.append("–")
            lines.append(f"| {d} | " + " | ".join(cells) + " |")
        summary = summarize(records, metric)
        for stat in ("mean", "median"):
            vals = {m: s[stat] for m, s in summary.items()}
            best = _best(vals, metric)
            cells = []
            for m in methods:
                if m not in summary:
                    cells.append("–")
                    continue
                s = summary[m]
                text = f"{s['mean']:.4g} ± {s['std']:.3g}" if stat == "mean" \
                    else f"{s['median']:.4g}"
                cells.append(f"**{text}**" if m == best else text)
            label = "mean ± std" if stat == "mean" else "median"
            lines.append(f"| *{label}* | " + " | ".join(cells) + " |")
        lines.append("")
    failures = [r for r in records if not r.ok]
    if failures:
        lines += ["### failures", ""]
        lines += [f"- {r.method} on {r.dataset}: {r.error}" for r in failures]
        lines.append("")
    warned = [r for r in records if r.warnings]
    if warned:
        lines += ["### warnings", ""]
        lines += [f"- {r.method} on {r.dataset}: {'; '.join(r.warnings)}" for r in warned]
        lines.append("")
    return "\n".join(lines)


RESULT_FILES = ("results.json", "results.md", "metrics_boxplot.png")
MANIFEST = "manifest.json"
CELLS = "cells"
BENCH_FORMAT = "stableds-bench"
CELL_FORMAT = "stableds-bench-cell"


def field_figure_name(method: str) -> str:
    """The file name of a method's field figure in the output folder."""
    return f"fields_{method}.png"


def cell_file_name(method: str, dataset: str) -> str:
    """``cells/<method>--<dataset>--<hash>.json``: a readable name (the dataset's file name for
    paths) made unique by a hash of the pair."""
    key = hashlib.sha256(f"{method}\0{dataset}".encode()).hexdigest()[:12]
    readable = re.sub(r"[^A-Za-z0-9_.-]+", "_", f"{method}--{Path(dataset).name}")[:60]
    return f"{CELLS}/{readable}--{key}.json"


def cell_text(record: BenchRecord) -> str:
    """The cell file of a finished pair: its record and fitted model (a model-file document,
    validated again when a resumed run reads it)."""
    from ..io import model_to_json

    doc: dict[str, Any] = {"format": CELL_FORMAT, "record": record.to_json()}
    if record.model is not None:
        doc["model"] = json.loads(model_to_json(DynamicalSystem.from_dict(record.model)))
    return json.dumps(doc, indent=1)


def read_cell(path: Any) -> BenchRecord:
    """The record (with its model) of a cell file written by :func:`cell_text`.

    Raises
    ------
    ModelFileError, ValueError, OSError
        Not a readable cell file.
    """
    from ..io import model_from_json, parse_json, read_bytes

    path, data = read_bytes(path, what="benchmark cell file")
    doc = parse_json(data, source=str(path))
    if not isinstance(doc, dict) or doc.get("format") != CELL_FORMAT:
        raise ValueError(f"{path} is not a stableds benchmark cell file.")
    model = doc.get("model")
    state = None if model is None else model_from_json(json.dumps(model),
                                                       source=str(path)).to_dict()
    return BenchRecord.from_json(doc["record"], state)


def write_cell(stage: Any, record: BenchRecord) -> Path:
    """Save a finished pair into the staging folder ``stage`` (atomically)."""
    from ..io import write_text

    return write_text(Path(stage) / cell_file_name(record.method, record.dataset),
                      cell_text(record), overwrite=True)


def read_manifest(out: Any) -> dict[str, Any] | None:
    """The manifest of a benchmark folder, or None where there is none.

    Raises
    ------
    ValueError
        A manifest that is not one of a stableds benchmark.
    """
    from ..io import parse_json, read_bytes

    path = Path(out) / MANIFEST
    if not path.is_file():
        return None
    _, data = read_bytes(path, what="benchmark manifest")
    doc = parse_json(data, source=str(path))
    if not (isinstance(doc, dict) and doc.get("format") == BENCH_FORMAT
            and isinstance(doc.get("files"), list) and isinstance(doc.get("cells"), list)):
        raise ValueError(f"{path} is not the manifest of a stableds benchmark folder; choose "
                         "another folder, or drop --resume and pass overwrite=True to replace "
                         "its content.")
    return doc


def resumable_cells(out: Any, stage: Any, protocol: str) -> dict[tuple[str, str], BenchRecord]:
    """Finished, successful pairs of ``protocol`` that a resumed run keeps: the cells listed
    in ``out``'s manifest whose files match their SHA-256, then the cells in the staging
    folder ``stage`` (left by a run that was killed). Unreadable cells are skipped (their pair
    is computed again)."""
    from ..io import sha256_file

    out, stage = Path(out), Path(stage)
    found: dict[tuple[str, str], BenchRecord] = {}
    try:
        manifest = read_manifest(out) if out.is_dir() else None
    except ValueError:  # not a benchmark manifest (refused earlier unless overwrite)
        manifest = None
    candidates: list[Path] = []
    if manifest is not None:
        digests = {f.get("name"): f.get("sha256") for f in manifest["files"]
                   if isinstance(f, dict)}
        for cell in manifest["cells"]:
            name = cell.get("file") if isinstance(cell, dict) else None
            path = out / str(name)
            if name in digests and path.is_file() and sha256_file(path) == digests[name]:
                candidates.append(path)
    if stage.is_dir() and (stage / CELLS).is_dir():
        candidates += sorted(p for p in (stage / CELLS).glob("*.json"))
    for path in candidates:
        try:
            rec = read_cell(path)
        except (ValueError, OSError):
            continue
        if rec.ok and rec.protocol == protocol and rec.model is not None:
            found[(rec.method, rec.dataset)] = rec
    return found


def check_outputs(out: Any, methods: Sequence[str], *, overwrite: bool = False,
                  resume: bool = False) -> Path:
    """Refuse, before any pair runs, an output folder the results cannot be written to.

    With ``resume``, a folder holding a benchmark manifest may be non-empty, but not hold
    files the manifest does not list (they would be removed) unless ``overwrite``.

    Raises
    ------
    FileExistsError, NotADirectoryError, PermissionError, IsADirectoryError
        See :func:`stableds.io.check_output_folder` and :func:`stableds.io.check_writable`
        (a non-empty folder without ``overwrite``, a file in the folder's place, a folder
        that cannot be written, a folder in a result file's place).
    ValueError
        ``resume`` on a non-empty folder that is not a benchmark folder.
    """
    from ..io import check_output_folder, check_writable

    if resume and not overwrite:
        out = check_output_folder(out, True)
        manifest = read_manifest(out)
        present = {p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()}
        if present and manifest is None:
            raise FileExistsError(f"{out} has no {MANIFEST}, so it is not a benchmark folder "
                                  "to resume; choose another folder, or pass overwrite=True "
                                  "to replace its content.")
        listed = {f.get("name") for f in (manifest or {}).get("files", [])
                  if isinstance(f, dict)} | {MANIFEST}
        extra = sorted(present - listed)
        if extra:
            raise FileExistsError(f"{out} holds files its {MANIFEST} does not list "
                                  f"({', '.join(extra[:3])}{', ...' if len(extra) > 3 else ''}),"
                                  " which resuming would remove; move them, or pass "
                                  "overwrite=True.")
    else:
        out = check_output_folder(out, overwrite)
    for name in (*RESULT_FILES, MANIFEST, *(field_figure_name(m) for m in methods)):
        check_writable(out / name, overwrite or resume)
    return out


def write_outputs(records: Sequence[BenchRecord], out: Any, *, command: str, protocol: str,
                  overwrite: bool = False, resume: bool = False,
                  stage: Any = None) -> list[str]:
    """Write ``results.json``, ``results.md``, the figures, the cells and ``manifest.json``
    into a staging folder, then move it into ``out``'s place (module docstring).

    Parameters
    ----------
    stage : path-like, optional
        The staging folder the run saved its cells into (default: a fresh one).
    overwrite, resume
        As :func:`check_outputs` (either lets the content of an existing ``out`` be replaced).

    Returns
    -------
    list of str
        The names of the files written at the top of ``out``.

    Raises
    ------
    WriteError
        A file or the final move failed; ``out`` keeps its previous content.
    """
    from ..io import (
        commit_folder,
        figure_bytes,
        sha256_file,
        staging_folder,
        write_bytes,
        write_text,
    )
    from ..plotting import plot_field_grid, plot_metric_boxes

    out = check_outputs(out, [], overwrite=overwrite, resume=resume)
    stage = staging_folder(out) if stage is None else Path(stage)
    wanted = {cell_file_name(r.method, r.dataset) for r in records}
    for old in stage.rglob("*"):  # files of another try, cells of pairs not reported
        if old.is_file() and old.relative_to(stage).as_posix() not in wanted:
            old.unlink()
    for r in records:
        write_cell(stage, r)
    written = []
    doc = results_document(records, command=command, protocol=protocol)
    written.append(write_text(stage / "results.json", json.dumps(doc, indent=1),
                              overwrite=True).name)
    written.append(write_text(stage / "results.md", results_markdown(
        records, command=command, protocol=protocol), overwrite=True).name)
    datasets = {r.dataset: None for r in records}
    for method in dict.fromkeys(r.method for r in records):
        panels = []
        for r in records:
            if r.method == method and r.ok and r.model is not None:
                if datasets[r.dataset] is None:
                    datasets[r.dataset] = split_protocol(load_data(r.dataset), protocol)[1]
                demos = datasets[r.dataset]
                panels.append((r.dataset.split(":")[-1], DynamicalSystem.from_dict(r.model),
                               demos))
        if panels:
            fig = plot_field_grid(panels, title=f"{method} ({protocol})")
            name = field_figure_name(method)
            written.append(write_bytes(stage / name, figure_bytes(fig, name, dpi=90),
                                       overwrite=True).name)
    values = {m: {meth: [r.metrics[m] for r in records if r.method == meth and r.ok
                         and r.metrics.get(m) is not None]
                  for meth in dict.fromkeys(r.method for r in records)}
              for m in METRIC_KEYS if m not in ("predict_us",)}
    values = {m: v for m, v in values.items() if any(len(x) for x in v.values())}
    if values:
        units = {length_unit(name) for name in datasets}
        boxes = plot_metric_boxes(values, length_unit=units.pop() if len(units) == 1 else None)
        written.append(write_bytes(stage / RESULT_FILES[2], figure_bytes(
            boxes, RESULT_FILES[2], dpi=100), overwrite=True).name)
    files = sorted(p.relative_to(stage).as_posix() for p in stage.rglob("*") if p.is_file())
    manifest = {"format": BENCH_FORMAT, "version": 1, "command": command, "protocol": protocol,
                "files": [{"name": f, "bytes": (stage / f).stat().st_size,
                           "sha256": sha256_file(stage / f)} for f in files],
                "cells": [{"method": r.method, "dataset": r.dataset, "ok": r.ok,
                           "file": cell_file_name(r.method, r.dataset)} for r in records]}
    written.append(write_text(stage / MANIFEST, json.dumps(manifest, indent=1),
                              overwrite=True).name)
    commit_folder(stage, out)
    return written
