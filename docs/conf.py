"""Sphinx configuration of the fem-granular documentation site.

Build (warnings are errors, so a broken link, label or docstring fails it)::

    python -m sphinx -W --keep-going -b html docs docs/_build/html

The pages are the Markdown files of this folder (MyST); the API reference is generated
from the numpydoc docstrings by autosummary into ``api/generated/``, and the examples
gallery by sphinx-gallery, which runs every script of ``../examples`` at build time, into
``examples/`` (neither is committed). ``-D plot_gallery=0`` builds the gallery pages
without running the scripts.
"""

from __future__ import annotations

import logging
import shutil
import sys
from pathlib import Path

# the package of this checkout, also when it is not installed, and gallery_config.py
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import fem_granular  # noqa: E402

project = "fem-granular"
author = "fem-granular developers"
copyright = "fem-granular developers"
release = version = fem_granular.__version__

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
    "sphinx_gallery.gen_gallery",
]

source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
root_doc = "index"
# the figure scripts, their data and the pictures are not pages
exclude_patterns = ["_build", "make_*.py", "gallery_config.py", "data/**", "img/**",
                    "api/_templates/**", "notebooks/**"]
templates_path = ["api/_templates"]

# MyST: headings get anchors down to level 4, so [text](page.md#heading) links are checked
myst_heading_anchors = 4

# numpydoc docstrings through napoleon
napoleon_google_docstring = False
napoleon_numpy_docstring = True
napoleon_use_rtype = False

autosummary_generate = True
# a module's summary table lists what its __all__ offers, as autodoc documents
autosummary_ignore_module_all = False
# the stubs are rebuilt at every build: one left from a module no longer listed would be a
# page outside every toctree (a warning)
shutil.rmtree(Path(__file__).resolve().parent / "api" / "generated", ignore_errors=True)
autodoc_default_options = {"members": True, "show-inheritance": True}
autodoc_member_order = "bysource"
autodoc_typehints = "description"

html_theme = "furo"
html_title = f"fem-granular {release}"


# the examples gallery: every script of ../examples runs (filename_pattern), and a failing
# one fails the build; the figures are pyplot's, which sphinx-gallery scrapes
sphinx_gallery_conf = {
    "examples_dirs": "../examples",
    "gallery_dirs": "examples",
    "filename_pattern": r"\.py$",
    # a name, not the function: Sphinx caches only picklable configuration values
    "reset_argv": "gallery_config.example_argv",
    "within_subsection_order": "gallery_config.ExampleOrder",
    "download_all_examples": False,
}
# the examples run in this process, where Sphinx's logging would print the INFO lines of
# scikit-fem (one per assembly) and of the runs, which a script run on its own does not show
for name in ("skfem", "fem_granular"):
    logging.getLogger(name).setLevel(logging.WARNING)
