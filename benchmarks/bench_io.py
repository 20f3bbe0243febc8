"""CSV loading speed: long-form CSVs of 3,000 and 30,000 demos (3 rows each, columns demo,t,x,y).

Usage: python benchmarks/bench_io.py [--demos 3000,30000]
Writes the files to a temporary folder and prints the file size and the best of 3 CPU times
(time.process_time) of :func:`stableds.data.load_demos`. The rows of each demo are interleaved
with the others' (demo 0, 1, ..., then 0, 1, ... again), the worst case for grouping by demo.
"""

from __future__ import annotations

import argparse
import tempfile
import time
import timeit
from pathlib import Path

import numpy as np

from stableds.data import load_demos
from stableds.io import write_text


def write_csv(path: Path, n_demos: int, rows_per_demo: int = 3) -> None:
    rng = np.random.default_rng(0)
    lines = ["demo,t,x,y"]
    for j in range(rows_per_demo):
        xy = rng.normal(size=(n_demos, 2)) + j
        lines += [f"{m},{j * 0.01!r},{x!r},{y!r}" for m, (x, y) in enumerate(xy.tolist())]
    write_text(path, "\n".join(lines) + "\n", overwrite=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--demos", default="3000,30000")
    sizes = [int(v) for v in parser.parse_args().demos.split(",")]
    with tempfile.TemporaryDirectory() as folder:
        for n in sizes:
            path = Path(folder) / f"demos_{n}.csv"
            write_csv(path, n)
            seconds = min(timeit.repeat(lambda p=path: load_demos(p, attractor=[0.0, 0.0]),
                                        repeat=3, number=1, timer=time.process_time))
            print(f"{n:>6} demos ({path.stat().st_size / 1e6:.2f} MB): load_demos "
                  f"{seconds:.2f} s CPU")


if __name__ == "__main__":
    main()
