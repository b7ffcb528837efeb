"""The documentation site builds with warnings as errors, and a broken link fails it.

The build is the one of ``.ci/run`` (``python -m sphinx -W --keep-going -b html docs OUT``),
on a copy of ``docs/`` and ``examples/`` in a temporary folder (sphinx-gallery writes the
gallery's pages into the source folder, and skips the scripts that it ran before). It needs
the ``docs`` extra and is skipped without it.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("sphinx")
pytest.importorskip("myst_parser")
pytest.importorskip("furo")
pytest.importorskip("sphinx_gallery")

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
#: What sphinx-gallery generates in the source folder (docs/examples/, the timings page).
GENERATED = ("_build", "examples", "sg_execution_times.rst")


def _sphinx(source: Path, out: Path, *options: str) -> subprocess.CompletedProcess:
    """``python -m sphinx -W --keep-going`` on ``source`` into ``out`` (doctrees inside)."""
    return subprocess.run(
        [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", *options,
         "-d", str(out / "doctrees"), str(source), str(out / "html")],
        capture_output=True, text=True, timeout=600)


def _copy_sources(tmp_path: Path, *ignore: str) -> Path:
    """``docs/`` and ``examples/`` copied side by side into ``tmp_path``, without what a
    build generates (and without ``ignore``); returns the copy of ``docs/``."""
    shutil.copytree(ROOT / "examples", tmp_path / "examples",
                    ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copytree(DOCS, tmp_path / "docs",
                    ignore=shutil.ignore_patterns(*GENERATED, "__pycache__", *ignore))
    return tmp_path / "docs"


def test_the_site_builds_with_warnings_as_errors(tmp_path):
    source = _copy_sources(tmp_path)
    done = _sphinx(source, tmp_path / "out", "-b", "html")
    assert done.returncode == 0, done.stderr
    html = tmp_path / "out" / "html"
    pages = {p.stem for p in DOCS.glob("*.md")}
    assert pages <= {p.stem for p in html.glob("*.html")}
    # the API reference: a page per public module, with its functions
    api = html / "api" / "generated"
    public = [("simulation", "run"), ("simulation", "build"), ("runfolder", "open_run")]
    for module, name in public:
        page = (api / f"fem_granular.{module}.html").read_text()
        assert f'id="fem_granular.{module}.{name}"' in page, (module, name)
    # the figure scripts and the data are not pages
    assert not list(html.glob("make_*.html")) and not (html / "data").exists()
    # the gallery: every example ran at the build and has a page with its figures
    for script in (ROOT / "examples").glob("*.py"):
        page = (html / "examples" / f"{script.stem}.html").read_text()
        assert f"sphx_glr_{script.stem}_001.png" in page, script.name
    assert "quickstart.ipynb" in (html / "examples" / "index.html").read_text()


def test_a_link_to_a_missing_page_or_heading_fails_the_build(tmp_path):
    # the pages only (the API reference and the examples are the slow part, and not what
    # is tested here: the gallery's pages are made without running the scripts)
    source = _copy_sources(tmp_path, "api", "make_*")
    index = source / "index.md"
    index.write_text(index.read_text().replace("\napi/index\n", "\n"))
    page = source / "shapes.md"
    page.write_text(page.read_text() + "\n[a page](no_such_page.md), "
                    "[a heading](model.md#no-such-heading), [fine](model.md#1-equations)\n")
    done = _sphinx(source, tmp_path / "out", "-b", "dummy", "-D", "plot_gallery=0")
    assert done.returncode != 0
    problems = [line for line in done.stderr.splitlines() if "WARNING" in line]
    assert len(problems) == 2, done.stderr
    assert "no_such_page.md" in problems[0] and "no-such-heading" in problems[1]
