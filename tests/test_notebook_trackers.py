"""The built-in trackers of a notebook: :class:`fem_granular.Collect` keeps what the saved
frames hold (compared with the frames read back from the run folder: exact, since a VTU
frame stores the same float64 numbers), and :class:`fem_granular.LivePlot` draws its
figure on every call, on the Agg canvas, with no display (and, in a Jupyter kernel, shows
it once and updates it in place)."""

from __future__ import annotations

import numpy as np
import pytest
from test_notebook_run import CASE  # 24 steps, 7 frames on a small disk

import fem_granular as fg


def test_collect_keeps_what_the_saved_frames_hold(tmp_path):
    fields, peak = fg.Collect(), fg.Collect(lambda s: float(np.max(np.abs(s.psi))))
    r = fg.run(dict(CASE, output=dict(CASE["output"], folder=str(tmp_path / "run"))),
               trackers=[(1.0, fields), (0.5, peak)])
    frames = fg.open_run(r.folder).frames
    assert fields.times == list(r.times) == [f.t for f in frames]
    for kept, frame in zip(fields.values, frames, strict=True):
        assert kept.keys() == frame.fields.keys()
        for name, values in kept.items():
            np.testing.assert_array_equal(values, frame.fields[name], err_msg=name)
    assert peak.times == [0.5 * k for k in range(13)]
    assert peak.array()[::2].tolist() == [float(np.max(np.abs(f.psi))) for f in frames]
    with pytest.raises(TypeError, match="callable"):
        fg.Collect("max")


def _pixels(plot: fg.LivePlot) -> np.ndarray:
    return np.asarray(plot.figure.canvas.buffer_rgba()).copy()


def test_live_plot_draws_on_every_call_without_a_display(monkeypatch):
    import IPython.display

    monkeypatch.setattr(IPython.display, "display", lambda *a, **k: pytest.fail("shown"))
    sim = fg.build(CASE)
    live = fg.LivePlot(lambda s: float(s.rho.max()), "max rho", mesh=sim.mesh)
    seen = []

    def watch(t, state):
        seen.append(_pixels(live))

    r = fg.run(CASE, write=False, trackers=[(2.0, live), (2.0, watch)])
    assert live.times == [0.0, 2.0, 4.0, 6.0]
    np.testing.assert_array_equal(live.line.get_ydata(), [f.rho.max() for f in r.frames[::2]])
    assert len(live.axes[1].collections) == 1                   # one field, redrawn
    assert live.axes[1].get_title() == "abs_psi at t = 6"
    np.testing.assert_array_equal(live.axes[1].collections[0].get_array(),
                                  r.frames[-1].fields["abs_psi"])
    for before, after in zip(seen[:-1], seen[1:], strict=True):
        assert np.mean(np.any(before != after, axis=2)) > 0.002    # each call redrew
    with pytest.raises(ValueError, match="re_psi"):
        fg.LivePlot(field="pressure")


def test_in_a_kernel_the_live_plot_is_shown_once_and_updated(monkeypatch):
    import IPython.display

    calls = []

    class Handle:
        def update(self, fig):
            calls.append(("update", fig))

    def display(fig, display_id=False):
        calls.append(("display", fig))
        return Handle()

    monkeypatch.setattr(IPython.display, "display", display)
    live = fg.LivePlot(show=True)
    fg.run(CASE, write=False, trackers=[(3.0, live)])
    assert [what for what, _ in calls] == ["display", "update", "update"]
    assert all(fig is live.figure for _, fig in calls)
    assert len(live.axes) == 1 and len(live.line.get_xdata()) == 3
