"""``progress=True`` shows one bar, tqdm.auto's: a notebook widget in a Jupyter kernel (where
stderr is not a TTY, so the console bar that was used before showed nothing), the console
bar on a terminal, and none in a batch job, where the progress lines go instead
(tests/test_progress.py).

The kernel is faked in a subprocess, as tqdm.auto recognises one (``ipykernel.zmqshell``
loaded, ipywidgets importable): the widgets are stubs that record what the bar sets.
"""

from __future__ import annotations

import json
import subprocess
import sys

import tqdm.auto
import tqdm.std

import fem_granular as fg

# A tiny case: 12 steps of 0.5 on a coarse disk
CASE = {
    "model": {"gamma": 1.85, "omega": 1.0, "b": 2.0, "alpha": 1.0, "eta": 2.78, "mu": 0.527},
    "container": {"shape": "disk", "radius": 5.0},
    "mesh": {"h": 1.2},
    "time": {"dt": 0.5, "t_end": 6.0},
    "output": {"save_every": 3.0},
}

FAKE_KERNEL = """
import json, sys, types

class Widget:
    made = []
    def __init__(self, **kw):
        self.layout, self.style = types.SimpleNamespace(), types.SimpleNamespace(bar_color=None)
        self.value, self.bar_style = None, ""
        self.__dict__.update(kw)
        Widget.made.append(self)

widgets = types.ModuleType("ipywidgets")
widgets.FloatProgress = type("FloatProgress", (Widget,), {})
widgets.HTML = type("HTML", (Widget,), {})
widgets.HBox = type("HBox", (Widget,), {})
sys.modules["ipywidgets"] = widgets
sys.modules["ipykernel.zmqshell"] = types.ModuleType("ipykernel.zmqshell")
import IPython  # noqa: F401  (tqdm.auto asks it for the shell)

import tqdm.notebook

import fem_granular as fg
from fem_granular import controller

with controller.progress_bar(True, total=1) as bar:
    notebook = isinstance(bar, tqdm.notebook.tqdm)
r = fg.run(json.loads(sys.argv[1]), write=False, progress=True)
bars = [w for w in Widget.made if type(w).__name__ == "FloatProgress"][1:]   # the run's
print(json.dumps({"notebook": notebook,
                  "status": r.status, "max": [b.max for b in bars],
                  "value": [b.value for b in bars], "style": [b.bar_style for b in bars]}))
"""


def test_in_a_jupyter_kernel_the_bar_is_the_notebook_widget(tmp_path):
    done = subprocess.run([sys.executable, "-c", FAKE_KERNEL, json.dumps(CASE)],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    seen = json.loads(done.stdout.strip().splitlines()[-1])
    assert seen["notebook"] and seen["status"] == "completed"
    # the run's bar went to its end, t = 6, and closed as a success
    assert seen["max"][0] == 6.0 and seen["value"][0] == 6.0
    assert seen["style"][0] == "success"
    assert "\r" not in done.stderr                      # no console bar as well


class _Seen(tqdm.std.tqdm):
    disables: list = []

    def __init__(self, *args, **kw):
        _Seen.disables.append(kw.get("disable"))
        super().__init__(*args, **{**kw, "disable": True})


def test_the_run_asks_tqdm_auto_for_its_bar(monkeypatch):
    """With progress, disable=None (tqdm decides: a TTY, a notebook); without, no
    tqdm.auto bar at all (its import alone warns in a kernel without ipywidgets)."""
    monkeypatch.setattr(tqdm.auto, "tqdm", _Seen)
    _Seen.disables.clear()
    fg.run(CASE, write=False, progress=True)
    fg.run(CASE, write=False)
    assert _Seen.disables == [None]
