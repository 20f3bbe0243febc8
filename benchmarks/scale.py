"""Scale (issue 19): every method on one long recording and on 50-D data.

Usage::

    OMP_NUM_THREADS=1 python benchmarks/scale.py [--section long,highd] [--rows 1000000]
        [--dims 50] [--methods gmr,seds,...] [--timeout 300]

* ``long``: a CSV of ``--rows`` rows (3 demos of a smooth 3-D motion, 10 s each, sampled at
  ~33 kHz for 10⁶ rows), written once; per method, a fresh process reads it with
  :func:`stableds.data.load_data` and fits the method with its defaults (which thin the data by
  :func:`stableds.demos.limit_samples`, ``max_samples`` = 20 000).
* ``highd``: 5 demos of 400 samples of a stable nonlinear system in ``--dims`` dimensions; per
  method, a fresh process fits it and, when the fit succeeds, runs
  :func:`stableds.metrics.evaluate` (its starts above 3-D: the sampled design).

Each run is a child process (its own peak resident memory, ``ru_maxrss``); the table prints
wall and CPU seconds of the read / fit / evaluate steps, the child's peak RSS, and the outcome
(a refusal's first words, e.g. LPV-DS's up-front cost estimate). A child past ``--timeout``
seconds is stopped and reported as such.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

METHODS = ("gmr", "seds", "seds-likelihood", "lpvds-qlf", "lpvds-pqlf", "lpvds-pqlf-joint",
           "lpvds-pcgmm-pqlf", "lpvds-damm-pqlf")


def write_long_csv(path: Path, rows: int, n_demos: int = 3, d: int = 3) -> None:
    """``rows`` rows of ``n_demos`` smooth demos converging to the origin in 10 s each."""
    rng = np.random.default_rng(0)
    per = rows // n_demos
    with path.open("w") as fh:
        fh.write(",".join(["demo", "t"] + [f"x{i}" for i in range(d)]) + "\n")
        for m in range(n_demos):
            s = np.linspace(0.0, 1.0, per if m < n_demos - 1 else rows - per * (n_demos - 1))
            start = 20.0 + 10.0 * rng.normal(size=d)
            bend = np.sin(np.pi * s)[:, None] * np.sin(3.0 * s[:, None] + rng.uniform(0, 3, d))
            X = (1.0 - s)[:, None] * start + 5.0 * bend
            np.savetxt(fh, np.column_stack([np.full(len(s), m), 10.0 * s, X]), delimiter=",",
                       fmt=["%d"] + ["%.6f"] * (d + 1))


def highd_demos(d: int, n_demos: int = 5, n_samples: int = 400, seed: int = 0):
    """ẋ = A x + 0.5 sin(x), A = −I + a skew part: contracting, so every demo reaches 0."""
    from stableds.demos import Demonstrations

    rng = np.random.default_rng(seed)
    Q = rng.normal(size=(d, d))
    A = -np.eye(d) + 0.4 * (Q - Q.T) / np.sqrt(d)
    dt = 0.01
    pos = []
    for _ in range(n_demos):
        x = 10.0 * rng.normal(size=d)
        xs = [x]
        for _ in range(n_samples - 1):
            x = x + dt * (A @ x + 0.5 * np.sin(x))
            xs.append(x)
        pos.append(np.array(xs))
    return Demonstrations.from_arrays(pos, dt=dt, attractor=np.zeros(d), name=f"{d}-D")


def _peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _timed(func):
    w, c = time.perf_counter(), time.process_time()
    out = func()
    return out, time.perf_counter() - w, time.process_time() - c


def worker(section: str, method: str, arg: str) -> dict:
    """One method in this process; returns the figures (printed as JSON by ``--worker``)."""
    from stableds.data import load_data
    from stableds.methods import make_model
    from stableds.metrics import evaluate

    rec: dict = {"method": method}
    if section == "long":
        demos, rec["read_wall"], rec["read_cpu"] = _timed(lambda: load_data(arg))
        rec["read_peak_mb"] = _peak_mb()
    else:
        demos = highd_demos(int(arg))
    rec["n_samples"] = demos.n_samples
    model = make_model(method, random_state=0)
    w, c = time.perf_counter(), time.process_time()
    try:
        model.fit(demos)
    except Exception as exc:  # the table records refusals and failures, and their time
        rec["outcome"] = f"{type(exc).__name__}: {exc}"
        rec["fit_wall"], rec["fit_cpu"] = time.perf_counter() - w, time.process_time() - c
        rec["peak_mb"] = _peak_mb()
        return rec
    rec["fit_wall"], rec["fit_cpu"] = time.perf_counter() - w, time.process_time() - c
    limit = model.fit_info_.get("subsampling")
    rec["n_used"] = limit.n_used if limit is not None else demos.n_samples
    rec["K"] = int(getattr(model, "n_components_", 0))
    rec["certified"] = bool(model.stability_certificate().holds)
    rec["fit_peak_mb"] = _peak_mb()
    if section == "highd":
        metrics, rec["eval_wall"], rec["eval_cpu"] = _timed(lambda: evaluate(model, demos))
        rec["rmse"] = metrics["rmse"]
        rec["grid_eventual"] = metrics["grid_eventual_converged_fraction"]
    rec["outcome"] = "ok"
    rec["peak_mb"] = _peak_mb()
    return rec


def run_child(section: str, method: str, arg: str, timeout: float) -> dict:
    cmd = [sys.executable, __file__, "--worker", section, method, arg]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, _, usage = os.wait4(proc.pid, 0)  # the CPU time it had, on a loaded machine
        proc.stdout.close()
        return {"method": method, "total_wall": time.perf_counter() - t0,
                "outcome": f"stopped after {timeout:.0f} s wall "
                           f"({usage.ru_utime + usage.ru_stime:.0f} s CPU)"}
    rec = json.loads(out.strip().splitlines()[-1]) if proc.returncode == 0 and out.strip() else {
        "method": method, "outcome": f"exit {proc.returncode}"}
    rec["total_wall"] = time.perf_counter() - t0
    return rec


def _f(rec: dict, key: str, fmt: str = "{:.1f}") -> str:
    return fmt.format(rec[key]) if key in rec else "—"


def _outcome(rec: dict) -> str:
    text = rec.get("outcome", "")
    return text if len(text) <= 140 else text[:137] + "..."


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--section", default="long,highd")
    parser.add_argument("--rows", type=int, default=1_000_000)
    parser.add_argument("--dims", type=int, default=50)
    parser.add_argument("--methods", default=",".join(METHODS))
    parser.add_argument("--timeout", type=float, default=300.0)
    parser.add_argument("--worker", nargs=3, metavar=("SECTION", "METHOD", "ARG"))
    args = parser.parse_args()
    if args.worker:
        print(json.dumps(worker(*args.worker)))
        return
    methods = args.methods.split(",")
    sections = args.section.split(",")
    t_all = time.perf_counter()
    if "long" in sections:
        with tempfile.TemporaryDirectory() as folder:
            path = Path(folder) / "long.csv"
            write_long_csv(path, args.rows)
            print(f"\n### {args.rows:,}-row CSV ({path.stat().st_size / 1e6:.0f} MB, 3 demos, "
                  "3-D)\n")
            print("| method | read wall / CPU [s] | fit wall / CPU [s] | samples used | K | "
                  "certified | peak RSS [MB] | process wall [s] | outcome |")
            print("|---|---|---|---|---|---|---|---|---|")
            for method in methods:
                r = run_child("long", method, str(path), args.timeout)
                print(f"| {method} | {_f(r, 'read_wall')} / {_f(r, 'read_cpu')} | "
                      f"{_f(r, 'fit_wall')} / {_f(r, 'fit_cpu')} | "
                      f"{_f(r, 'n_used', '{:,}')} | {_f(r, 'K', '{}')} | "
                      f"{_f(r, 'certified', '{}')} | {_f(r, 'peak_mb', '{:.0f}')} | "
                      f"{_f(r, 'total_wall')} | {_outcome(r)} |", flush=True)
    if "highd" in sections:
        print(f"\n### {args.dims}-D data (5 demos × 400 samples)\n")
        print("| method | fit wall / CPU [s] | evaluate wall / CPU [s] | K | certified | "
              "RMSE | grid eventual | peak RSS [MB] | outcome |")
        print("|---|---|---|---|---|---|---|---|---|")
        for method in methods:
            r = run_child("highd", method, str(args.dims), args.timeout)
            print(f"| {method} | {_f(r, 'fit_wall')} / {_f(r, 'fit_cpu')} | "
                  f"{_f(r, 'eval_wall')} / {_f(r, 'eval_cpu')} | {_f(r, 'K', '{}')} | "
                  f"{_f(r, 'certified', '{}')} | {_f(r, 'rmse', '{:.4g}')} | "
                  f"{_f(r, 'grid_eventual', '{:.2f}')} | {_f(r, 'peak_mb', '{:.0f}')} | "
                  f"{_outcome(r)} |", flush=True)
    print(f"\ntotal {time.perf_counter() - t_all:.0f} s wall")


if __name__ == "__main__":
    main()
