"""Built-in trackers for :func:`fem_granular.run`: callables ``f(t, state)``, given as
``(every, f)``.

>>> import fem_granular as fg                                        # doctest: +SKIP
>>> r = fg.run(case, trackers=[(5.0, fg.StopWhenSteady(1e-6))])      # doctest: +SKIP
>>> r.status, r.message                                              # doctest: +SKIP
('stopped', 'stopped by a tracker at t = 85: steady: ...')

A tracker ends a run cleanly by raising ``StopIteration(why)``: the run's status is
``"stopped"``, its message says why, and the stop frame and a checkpoint are written, so
that :func:`fem_granular.resume` can continue it.
"""

from __future__ import annotations

import numpy as np

from .state import State

__all__ = ["StopWhenSteady"]


class StopWhenSteady:
    """Stop the run once its fields change by less than ``rate`` per unit of time.

    The change between two calls is the largest change of any nodal value (Re ψ, Im ψ,
    ρ) relative to the largest value, divided by the time between the calls.

    Parameters
    ----------
    rate : float
        The relative change per unit of time below which the state counts as steady.
    """

    def __init__(self, rate: float) -> None:
        if not rate > 0:
            raise ValueError(f"StopWhenSteady: rate must be positive, not {rate!r}")
        self.rate = rate
        self._last: tuple[float, np.ndarray] | None = None

    def __call__(self, t: float, state: State) -> None:
        now = np.concatenate([state.U, state.rho])
        if self._last is not None and t > self._last[0]:
            t0, before = self._last
            scale = max(float(np.max(np.abs(now))), np.finfo(float).tiny)
            change = float(np.max(np.abs(now - before))) / scale / (t - t0)
            if change < self.rate:
                raise StopIteration(f"steady: the fields change by {change:.2g} per unit "
                                    f"time, below {self.rate:g}")
        self._last = (t, now.copy())
