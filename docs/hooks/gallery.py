"""mkdocs hook: the gallery (one page per ``examples/*.py``) and the metric-units table.

Every example runs once per build in its own folder under ``$STABLEDS_EXAMPLES_OUT`` (default
``build/gallery`` in the project root), with ``STABLEDS_EXAMPLES_OUT`` pointing there; it is
rerun only when the script is newer than its last output. Its page shows the docstring, the
command, what it printed, every figure it wrote and its source. A failing example fails the
build. Pages and figures are generated files: nothing is written into ``docs/``.

Tables that the code defines are generated, not copied: in a page, ``<!-- metric-units -->``
becomes the table of :data:`stableds.metrics.METRIC_UNITS`, ``<!-- methods-table -->`` the
method registry (:data:`stableds.ds.learners.METHODS`) and ``<!-- cli-help -->`` the help of
every ``stableds`` command (its own parser).
"""

from __future__ import annotations

import ast
import logging
import os
import subprocess
import sys
from pathlib import Path

from mkdocs.exceptions import PluginError
from mkdocs.structure.files import File

sys.path.insert(0, str(Path(__file__).resolve().parent))
from rst_docstrings import convert  # noqa: E402  (the sibling griffe extension's converter)

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "examples"
STAMP = "stdout.txt"
log = logging.getLogger("mkdocs.hooks.gallery")


def _examples() -> list[Path]:
    return sorted(EXAMPLES.glob("*.py"))


def _out_root() -> Path:
    return Path(os.environ.get("STABLEDS_EXAMPLES_OUT") or ROOT / "build" / "gallery")


def _run(script: Path) -> Path:
    """Run ``script`` (unless its outputs are newer than it) and return its output folder."""
    out = _out_root().resolve() / script.stem
    stamp = out / STAMP
    if stamp.is_file() and stamp.stat().st_mtime >= script.stat().st_mtime:
        return out
    out.mkdir(parents=True, exist_ok=True)
    for old in out.glob("*.png"):
        old.unlink()
    env = dict(os.environ, STABLEDS_EXAMPLES_OUT=str(out), MPLBACKEND="Agg")
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT / "src"),
                                                      env.get("PYTHONPATH")]))
    log.info("gallery: running examples/%s", script.name)
    done = subprocess.run([sys.executable, str(script)], cwd=out, env=env, capture_output=True,
                          text=True, timeout=900)
    if done.returncode != 0:
        raise PluginError(f"examples/{script.name} failed (exit {done.returncode}):\n"
                          f"{done.stderr[-3000:]}")
    stamp.write_text(done.stdout, encoding="utf-8")
    return out


def _title_and_text(script: Path) -> tuple[str, str]:
    doc = ast.get_docstring(ast.parse(script.read_text(encoding="utf-8"))) or script.stem
    title, _, rest = doc.partition("\n")
    return title.strip().rstrip("."), rest.strip()


def _page(script: Path, out: Path) -> tuple[str, list[Path]]:
    title, text = _title_and_text(script)
    figures = sorted(out.glob("*.png"))
    parts = [f"# {title}", "", convert(text), "", "```bash", f"python examples/{script.name}",
             "```", ""]
    # the output folder of this build is the reader's current folder
    printed = (out / STAMP).read_text(encoding="utf-8").strip().replace(f"{out}{os.sep}", "")
    if printed:
        parts += ["## Output", "", "```text", printed, "```", ""]
    if figures:
        parts += ["## Figures", ""]
        parts += [f"![{f.stem}]({script.stem}/{f.name})" for f in figures] + [""]
    parts += ["## Source", "", "```python", script.read_text(encoding="utf-8").rstrip(), "```",
              ""]
    return "\n".join(parts), figures


def on_config(config, **kwargs):
    """Give the gallery entry of the nav one page per example."""
    pages = [{"Overview": "gallery/index.md"}]
    pages += [{_title_and_text(s)[0]: f"gallery/{s.stem}.md"} for s in _examples()]
    for i, item in enumerate(config["nav"] or ()):
        if isinstance(item, dict) and "Gallery" in item:
            config["nav"][i] = {"Gallery": pages}
    return config


def on_files(files, config, **kwargs):
    """Run the examples and add their pages and figures to the site."""
    rows = []
    for script in _examples():
        out = _run(script)
        page, figures = _page(script, out)
        files.append(File.generated(config, f"gallery/{script.stem}.md", content=page))
        for fig in figures:
            files.append(File.generated(config, f"gallery/{script.stem}/{fig.name}",
                                        abs_src_path=str(fig)))
        title, text = _title_and_text(script)
        rows.append(f"- [{title}]({script.stem}.md) — `examples/{script.name}`")
    index = ["# Gallery", "",
             "Each page is one script of `examples/`, run when this site was built; the "
             "figures are the ones it wrote. Every script runs with no arguments and writes its "
             "figures into the folder named by `STABLEDS_EXAMPLES_OUT` (default: the current "
             "folder); `tests/test_examples.py` runs them all.", "", *rows, ""]
    files.append(File.generated(config, "gallery/index.md", content="\n".join(index)))
    return files


def _stableds():
    """The stableds of this source tree (``src/`` first on the path)."""
    if str(ROOT / "src") not in sys.path:
        sys.path.insert(0, str(ROOT / "src"))
    import stableds

    return stableds


def _units_table() -> str:
    _stableds()
    from stableds.metrics import METRIC_UNITS

    rows = ["| metric | unit |", "|---|---|"]
    rows += [f"| `{name}` | {unit.format(length='length') or '— (dimensionless)'} |"
             for name, unit in METRIC_UNITS.items()]
    return "\n".join(rows)


def _methods_table() -> str:
    _stableds()
    from stableds.ds.learners import METHODS

    rows = ["| method | model | settings | what |", "|---|---|---|---|"]
    for name, (spec, text) in METHODS.items():
        params = ", ".join(f"`{k}={v!r}`" for k, v in spec.get("params", {}).items()) or "—"
        rows.append(f"| `{name}` | `{spec['class']}` | {params} | {text} |")
    return "\n".join(rows)


def _cli_help() -> str:
    import argparse

    _stableds()
    from stableds.app.cli import build_parser

    os.environ.setdefault("COLUMNS", "96")
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    parts = []
    for name, command in sub.choices.items():
        parts += [f"### stableds {name}", "", "```text", command.format_help().rstrip(), "```",
                  ""]
    return "\n".join(parts)


_GENERATED = {"<!-- metric-units -->": _units_table, "<!-- methods-table -->": _methods_table,
              "<!-- cli-help -->": _cli_help}


def on_page_markdown(markdown, page, config, files, **kwargs):
    for marker, make in _GENERATED.items():
        if marker in markdown:
            markdown = markdown.replace(marker, make())
    return markdown
