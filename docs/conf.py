"""Sphinx configuration of the usd_somigliana documentation.

Build (what CI runs; warnings are errors):

    pip install ".[docs]"
    python -m sphinx -W --keep-going -b html docs docs/_build/html

The pages are Markdown (MyST). ``cli.md`` is rendered from the argparse parser by the local
extension ``_ext/cli_reference.py``; ``api.md`` from the numpydoc docstrings by autodoc.
"""

from __future__ import annotations

import os
import re
import sys

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "_ext"))

import usd_somigliana

project = "usd_somigliana"
author = "the usd_somigliana authors"
copyright = "the usd_somigliana authors"
release = usd_somigliana.__version__
version = release

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "numpydoc",
    "cli_reference",
]

# .rst too: numpydoc loads autosummary, which warns when the suffixes leave it out.
source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
root_doc = "index"
exclude_patterns = ["_build", "_ext", "Thumbs.db", ".DS_Store"]

# MyST: heading anchors, so that links such as schema.md#compressed-bindings-formatversion-2
# resolve as they do on GitHub.
myst_heading_anchors = 3
myst_enable_extensions = ["deflist"]
# Option names such as --tolerance stay two hyphens, quotes stay straight.
smartquotes = False

# autodoc and numpydoc: the public names (__all__) of usd_somigliana and usd_somigliana.usd.
autodoc_member_order = "bysource"
autodoc_typehints = "none"          # the numpydoc type lines say it (shape first)
autodoc_default_options = {"members": True, "show-inheritance": False}
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False

html_theme = "alabaster"
html_title = f"usd_somigliana {release}"
html_static_path: list[str] = []


# The docstrings write norms and determinants as plain text (``|r|``, ``|det F|``), which
# reStructuredText would read as substitution references. After numpydoc has turned a
# docstring into reST, escape every bar outside inline literals, literal blocks and doctests.
_INLINE_LITERAL = re.compile(r"(``.+?``)")


def _escape_bars(app, what, name, obj, options, lines):
    literal_indent = None      # the indentation a literal block's lines exceed, while in one
    doctest = False
    for i, line in enumerate(lines):
        stripped = line.lstrip()
        indent = len(line) - len(stripped)
        if literal_indent is not None:
            if not stripped or indent > literal_indent:
                continue
            literal_indent = None
        if stripped.startswith(">>>"):
            doctest = True
        elif not stripped:
            doctest = False
        if doctest:
            continue
        if "|" in line:
            parts = _INLINE_LITERAL.split(line)
            lines[i] = "".join(part if part.startswith("``") else
                               re.sub(r"(?<!\\)\|", r"\\|", part) for part in parts)
        if stripped.endswith("::") and not stripped.startswith(".. "):
            literal_indent = indent


def setup(app):
    app.connect("autodoc-process-docstring", _escape_bars, priority=600)
