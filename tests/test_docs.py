"""The documentation site builds with ``mkdocs build --strict`` and fetches nothing when viewed.

The build runs every example for the gallery (``docs/hooks/gallery.py``), so this test also
checks that each gallery page shows the figures its script wrote.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = sorted((ROOT / "examples").glob("*.py"))
#: Attributes that make a browser fetch something (links to other sites, <a href>, are fine).
ASSET_ATTRS = {("script", "src"), ("img", "src"), ("link", "href"), ("iframe", "src"),
               ("source", "src"), ("source", "srcset"), ("video", "src"), ("audio", "src"),
               ("embed", "src"), ("object", "data"), ("image", "href")}
EXTERNAL = re.compile(r"^\s*(https?:)?//", re.I)


class _Assets(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.external: list[str] = []
        self.images: list[str] = []

    def handle_starttag(self, tag, attrs):
        for name, value in attrs:
            if value and (tag, name) in ASSET_ATTRS and EXTERNAL.match(value):
                self.external.append(f"<{tag} {name}={value!r}>")
            if tag == "img" and name == "src" and value:
                self.images.append(value)
            if name == "style" and value and re.search(r"url\(\s*['\"]?(https?:)?//", value):
                self.external.append(f"<{tag} style={value!r}>")


def external_assets_in_css(text: str) -> list[str]:
    return re.findall(r"(?:url\(\s*['\"]?|@import\s+['\"])((?:https?:)?//[^'\")\s]+)", text)


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    pytest.importorskip("mkdocs", reason="the docs extra is not installed: "
                        'pip install -e ".[docs]" (mkdocs, mkdocs-material, mkdocstrings)')
    pytest.importorskip("material", reason="mkdocs-material is not installed (the docs extra)")
    pytest.importorskip("mkdocstrings_handlers.python",
                        reason="mkdocstrings[python] is not installed (the docs extra)")
    base = tmp_path_factory.mktemp("docs")
    env = dict(os.environ, STABLEDS_EXAMPLES_OUT=str(base / "examples"),
               NO_MKDOCS_2_WARNING="1", MPLBACKEND="Agg")
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT / "src"),
                                                      env.get("PYTHONPATH")]))
    env.setdefault("OMP_NUM_THREADS", "1")
    done = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir",
                           str(base / "site")], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=1200)
    assert done.returncode == 0, done.stderr[-4000:]
    return base / "site"


def test_site_pages_exist(site):
    for page in ("index.html", "guide/data.html", "guide/metrics.html", "guide/methods.html",
                 "guide/certificate.html", "guide/cli.html", "api/models.html",
                 "changelog.html", "gallery/index.html"):
        assert (site / page).is_file(), page
    changelog = (site / "changelog.html").read_text(encoding="utf-8")
    assert "0.1.0" in changelog  # CHANGELOG.md is included, not a stub
    api = (site / "api/models.html").read_text(encoding="utf-8")
    assert "stableds.ds.seds.SEDS" in api and "stability_certificate" in api
    assert ":func:`" not in api and ":class:`" not in api  # roles turned into code


def test_generated_tables_come_from_the_code(site):
    from stableds.ds.learners import METHODS
    from stableds.metrics import METRIC_UNITS

    methods = (site / "guide/methods.html").read_text(encoding="utf-8")
    assert all(f"<code>{name}</code>" in methods for name in METHODS)
    metrics = (site / "guide/metrics.html").read_text(encoding="utf-8")
    assert all(f"<code>{name}</code>" in metrics for name in METRIC_UNITS)
    assert "stableds fit" in (site / "guide/cli.html").read_text(encoding="utf-8")


def test_gallery_page_per_example_shows_its_figures(site):
    assert EXAMPLES
    for script in EXAMPLES:
        page = site / "gallery" / f"{script.stem}.html"
        assert page.is_file(), page
        parser = _Assets()
        parser.feed(page.read_text(encoding="utf-8"))
        figures = [src for src in parser.images if src.endswith(".png")]
        assert figures, f"{page.name} shows no figure"
        for src in figures:
            assert (page.parent / src).is_file(), src


def test_no_external_assets(site):
    """Nothing is fetched from the network at view time: no http(s) asset in any HTML page or
    stylesheet (Google Fonts are off: theme.font: false)."""
    found = []
    for html in site.rglob("*.html"):
        parser = _Assets()
        parser.feed(html.read_text(encoding="utf-8"))
        found += [f"{html.relative_to(site)}: {a}" for a in parser.external]
    for css in site.rglob("*.css"):
        found += [f"{css.relative_to(site)}: {u}"
                  for u in external_assets_in_css(css.read_text(encoding="utf-8"))]
    assert found == []
    assert "fonts.googleapis" not in (site / "index.html").read_text(encoding="utf-8")


def test_rst_docstrings_become_markdown():
    """The griffe extension's text conversion (docs/hooks/rst_docstrings.py)."""
    pytest.importorskip("griffe", reason="griffe comes with mkdocstrings[python] (the docs extra)")
    sys.path.insert(0, str(ROOT / "docs" / "hooks"))
    try:
        from rst_docstrings import convert
    finally:
        sys.path.pop(0)
    text = ("See :func:`~stableds.metrics.evaluate` and :class:`stableds.SEDS`.\n"
            "\n"
            "Layout::\n"
            "\n"
            "    name: x\n"
            "\n"
            "``.csv``\n"
            "    One row per sample.\n"
            "``.npy``\n"
            "    An array.\n"
            "\n"
            "Parameters\n"
            "----------\n"
            "x : int\n"
            "    :func:`kept` as numpydoc parses it.\n")
    out = convert(text).splitlines()
    assert out[0] == "See `evaluate` and `stableds.SEDS`."
    assert out[2] == "Layout:" and out[4] == "    name: x"          # still a code block
    assert out[6:11] == ["``.csv``", ":   One row per sample.", "", "``.npy``", ":   An array."]
    assert out[-2:] == ["x : int", "    :func:`kept` as numpydoc parses it."]  # untouched
