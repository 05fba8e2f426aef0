"""Sphinx configuration of vibro's documentation (MyST Markdown pages, furo theme).

Build: sphinx-build -W --keep-going -b html docs docs/_build/html   (pip install -e '.[docs]')
"""
import logging
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))          # autodoc and sphinx-argparse import the sources here
sys.path.insert(0, str(Path(__file__).parent / "_ext"))

project = "vibro"
author = "the vibro developers"
copyright = "2026, the vibro developers"
try:
    from incore import __version__ as release
except Exception:                      # the build says what failed on the API pages instead
    release = "0.1"
version = release

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.mathjax",
    "sphinxarg.ext",
    "vibro_columns",
    "sphinx-mathjax-offline",          # MathJax 3 copied into the site: formulas render offline
]
source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
myst_enable_extensions = ["dollarmath", "amsmath", "deflist", "colon_fence"]
myst_heading_anchors = 3
exclude_patterns = ["_build", "Thumbs.db", ".DS_Store"]
templates_path = []

html_theme = "furo"
html_title = "vibro"
html_static_path = ["_static"]
html_css_files = ["vibro.css"]

# autodoc: the docstrings of this project are plain text (formulas in Unicode, aligned tables),
# not reStructuredText; each one is shown as it is written, in a literal block, so that no
# docstring can break the build with a markup warning.
autodoc_default_options = {"members": True, "undoc-members": False, "member-order": "bysource"}
autodoc_typehints = "none"
autodoc_mock_imports = []
nitpicky = False
# Every section's toctree ends with a glob ("*") that lists pages added later; when a section has
# none beyond those it names, that glob matching nothing is expected, not a mistake. Sphinx gives
# this warning no type, so suppress_warnings cannot name it: a filter drops it, and only it.


class _EmptyGlobIsFine(logging.Filter):
    def filter(self, record):
        return "didn't match any documents" not in str(record.msg)


def _docstring_as_written(app, what, name, obj, options, lines):
    if not lines:
        return
    text = [ln.rstrip() for ln in lines]
    while text and not text[-1]:
        text.pop()
    lines[:] = [".. code-block:: text", ""] + ["    " + ln if ln else "" for ln in text] + [""]


def setup(app):
    app.connect("autodoc-process-docstring", _docstring_as_written)
    logging.getLogger("sphinx.sphinx.directives.other").addFilter(_EmptyGlobIsFine())
