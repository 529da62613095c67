"""Sphinx configuration: the user guide (README and the model) and the API reference from the docstrings."""
from __future__ import annotations

import os
import sys

sys.path.insert(0, os.path.abspath(".."))
os.environ.setdefault("MPLBACKEND", "Agg")

project = "kbctrl"
author = "the kbctrl developers"
copyright = "2026, the kbctrl developers"

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "numpydoc",
    "myst_parser",
]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build", "README.md"]

# numpydoc renders the Parameters/Returns sections; no autosummary tables of members.
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
autodoc_member_order = "bysource"
autodoc_typehints = "none"          # numpydoc sections carry the types
myst_heading_anchors = 3
myst_enable_extensions = ["dollarmath"]
# The README links into the repository (configs/, studies/): those are files, not pages.
suppress_warnings = ["myst.xref_missing"]

html_theme = "alabaster"
html_static_path: list[str] = []


# Docstrings write absolute values as |x|, as the equations do; in reStructuredText that
# would be a substitution reference. Escape each bar outside inline literals.
import re  # noqa: E402

_LITERAL = re.compile(r"(``.*?``)")


def _escape_bars(app, what, name, obj, options, lines):
    for i, line in enumerate(lines):
        if "|" not in line or line.lstrip().startswith("|"):
            continue
        parts = _LITERAL.split(line)
        lines[i] = "".join(p if p.startswith("``") else re.sub(r"(?<!\\)\|", r"\\|", p) for p in parts)


def setup(app):
    app.connect("autodoc-process-docstring", _escape_bars)
