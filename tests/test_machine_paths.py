"""No absolute machine path in the project (the brief: the LASA copy is found relative to the root).

Benchmark records and notes are written by runs on one machine; a command copied into them with
its absolute output folder (a scratch folder under the root) or a checkout's absolute path would not
reproduce anywhere else.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: A path that starts at a machine's root folder for scratch, homes or checkouts.
MACHINE_PATH = re.compile(r"(?<![\w.~-])/(?:work|tmp|home|root|Users|mnt)/")
TEXT_SUFFIXES = {".py", ".md", ".json", ".toml", ".cfg", ".txt", ".yml", ".yaml", ".html",
                 ".js", ".css", ".csv", ".sh", ""}


def _tracked_files() -> list[Path]:
    try:
        out = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True,
                             check=True).stdout.decode()
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    return [ROOT / name for name in out.split("\0") if name]


def test_no_tracked_file_names_an_absolute_machine_path():
    found = []
    for path in _tracked_files():
        if path.suffix not in TEXT_SUFFIXES or not path.is_file():
            continue
        text = path.read_text(encoding="utf-8", errors="ignore")
        for number, line in enumerate(text.splitlines(), 1):
            if MACHINE_PATH.search(line):
                found.append(f"{path.relative_to(ROOT)}:{number}: {line.strip()[:100]}")
    assert not found, "absolute machine paths (use a relative path):\n" + "\n".join(found)


def test_the_pattern_sees_the_paths_it_is_for():
    # built from parts, so that this file holds no such path itself
    root = "/".join
    assert MACHINE_PATH.search("stableds bench -o " + root(["", "tmp", "x", "bench"]))
    assert MACHINE_PATH.search("PYTHONPATH=" + root(["", "work", "main", "src"]))
    assert not MACHINE_PATH.search("-o bench and ../shared/data/lasa, docs/work/x, a/tmp/b")
