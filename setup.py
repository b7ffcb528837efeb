"""Build hook: stamp a wheel with the git state of the clone it is built from.

Everything else about the build is in ``pyproject.toml``. A wheel installed outside the
clone has no ``.git`` beside it, so its runs' ``provenance.json`` would not know the commit:
``build_py`` writes ``fem_granular/_build.json`` (the commit, whether the tracked files
differed from it and the sha256 of that difference) into the build, read by
``fem_granular.provenance``. Built outside a clone (from an sdist), the wheel gets no stamp.
An editable install reads the clone itself and gets none either.
"""

import importlib.util
import json
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

ROOT = Path(__file__).resolve().parent


def _gitinfo():
    """fem_granular/gitinfo.py, loaded by its path (it imports nothing of the package)."""
    spec = importlib.util.spec_from_file_location("_fg_gitinfo", ROOT / "fem_granular" /
                                                  "gitinfo.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


class StampedBuild(build_py):
    """``build_py`` that also writes the clone's git state into the built package."""

    def run(self):
        super().run()
        if getattr(self, "editable_mode", False):
            return
        git = _gitinfo()
        commit = git.commit(ROOT)
        if commit is None:
            return
        dirty, diff = git.tree_state(ROOT)
        stamp = {"git_commit": commit, "git_dirty": dirty, "git_diff_sha256": diff}
        target = Path(self.build_lib) / "fem_granular" / git.BUILD_STAMP
        target.write_text(json.dumps(stamp, indent=1) + "\n")


setup(cmdclass={"build_py": StampedBuild})
