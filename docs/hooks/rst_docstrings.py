"""Griffe extension: the docstrings' reStructuredText habits, as Markdown for mkdocstrings.

The docstrings are numpydoc with Sphinx roles; mkdocstrings renders their text as Markdown.
Before parsing, outside the structured numpydoc sections (Parameters, Returns, Raises, ...):

- ``:func:`~stableds.x.f``` and the other roles become code spans (``f``; the full name
  without ``~``);
- a literal-block marker ``text::`` becomes ``text:`` (the indented block after it is a code
  block in Markdown too);
- a definition-list entry, a line followed directly by an indented line, gets the Markdown
  ``def_list`` form (``:   `` on the first indented line), so its indented paragraphs and
  bullet lists stay with it instead of turning into a code block.
"""

from __future__ import annotations

import re
from typing import Any

from griffe import Extension

ROLE = re.compile(r":(?:py:)?(?:func|class|meth|mod|data|attr|obj|exc|const|term|math|ref)"
                  r":`(~?)([^`]+)`")
HEADER = re.compile(r"^\s*-{3,}\s*$")
STRUCTURED = {"parameters", "other parameters", "returns", "yields", "receives", "raises",
              "warns", "attributes", "methods", "functions", "classes", "modules",
              "see also"}


def _role(match: re.Match) -> str:
    short, target = match.groups()
    target = target.split("<")[-1].rstrip(">").strip()  # "text <target>" form
    return f"`{target.rsplit('.', 1)[-1] if short else target}`"


def _indent(line: str) -> int:
    return len(line) - len(line.lstrip(" "))


def convert(text: str) -> str:
    """The docstring ``text`` with the conversions of the module docstring applied."""
    lines = text.splitlines()
    out: list[str] = []
    structured = False
    for i, line in enumerate(lines):
        nxt = lines[i + 1] if i + 1 < len(lines) else ""
        if line.strip() and HEADER.match(nxt):          # a section title
            structured = line.strip().lower() in STRUCTURED
            out.append(line)
            continue
        if structured or HEADER.match(line):
            out.append(line)
            continue
        line = ROLE.sub(_role, line)
        if line.rstrip().endswith("::") and not line.strip().startswith(".."):
            line = line.rstrip()[:-1]
        prev = out[-1] if out else ""
        if (line.strip() and prev.strip() and _indent(line) >= _indent(prev) + 4
                and not prev.lstrip().startswith(("*", "-", ":")) and _is_term(prev, out)):
            base = " " * _indent(prev)
            line = f"{base}:   {line.strip()}"
            if len(out) > 1 and out[-2].strip() and not HEADER.match(out[-2]):
                out.insert(len(out) - 1, "")   # a new entry, not the last one's paragraph
        out.append(line)
    return "\n".join(out)


def _is_term(prev: str, out: list[str]) -> bool:
    """``prev`` starts a definition-list entry: it follows a blank line, a section title's
    underline or another entry."""
    if len(out) < 2:
        return True
    before = out[-2]
    return (not before.strip() or bool(HEADER.match(before)) or _indent(before) > _indent(prev)
            or before[_indent(prev):].startswith(":   "))


class RstDocstrings(Extension):
    """Apply :func:`convert` to every docstring once the object tree is loaded."""

    def on_object(self, *, obj: Any, **kwargs: Any) -> None:
        if obj.docstring is not None:
            obj.docstring.value = convert(obj.docstring.value)
