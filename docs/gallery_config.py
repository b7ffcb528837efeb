"""The callables of the examples gallery (``sphinx_gallery_conf`` in ``conf.py``), in a
module of their own so that the configuration names them: Sphinx caches only picklable
configuration values, and a function defined in ``conf.py`` is not one."""

from __future__ import annotations

from pathlib import Path

#: The gallery's order: from a first run to the steady state (any other script comes last,
#: by name).
ORDER = ("first_run.py", "parameter_scan.py", "container_shapes.py", "oscillon_branch.py",
         "oscillon_pair.py", "steady_state.py")


def example_argv(gallery_conf: dict, script_vars: dict) -> list[str]:
    """``parameter_scan.py`` runs in its quick mode with its pictures in the generated
    gallery folder; the other examples take no arguments."""
    if Path(script_vars["src_file"]).name != "parameter_scan.py":
        return []
    return ["--quick", "--out", str(Path(gallery_conf["src_dir"]) / "examples" / "pictures")]


class ExampleOrder:
    """Sort key of the scripts within the gallery: :data:`ORDER`, then by name."""

    def __init__(self, src_dir: str) -> None:
        self.src_dir = src_dir

    def __call__(self, filename: str) -> tuple[int, str]:
        return (ORDER.index(filename) if filename in ORDER else len(ORDER), filename)

    def __repr__(self) -> str:
        return f"<{type(self).__name__}>"
