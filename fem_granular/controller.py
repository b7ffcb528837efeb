"""The controller: the time loop, its guard against blow-ups, trackers, progress and stops.

The loop knows nothing of files: what is watched or written is a tracker, any callable
``tracker(state, final=False)`` called after every step and once more with
``final=True`` on the last state (:class:`Tracker` is the every-n-steps kind). SIGINT and
SIGTERM, when caught, end the loop cleanly at the next step boundary, never in the middle
of a step or of a write. A step whose result is not finite, whose :math:`|\\psi|` exceeds
:data:`PSI_MAX`, or whose density falls below :math:`-` :data:`RHO_NEGATIVE_TOL` (relative
to :math:`\\mu`) is rejected: the loop stops at once with :class:`BlowUp`, which carries the
last good state.
"""

from __future__ import annotations

import signal
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from .state import State
from .stepper import IMEXStepper

#: |psi| beyond this is a blow-up: saturated states have |psi|^2 of order gamma - 1.
PSI_MAX = 1e2
#: rho below -RHO_NEGATIVE_TOL * mu is a failure of the explicit drift, not round-off.
RHO_NEGATIVE_TOL = 1e-8


class BlowUp(Exception):
    """The step after ``state`` failed the guard; ``state`` is the last good state."""

    def __init__(self, message: str, state: State) -> None:
        super().__init__(message)
        self.state = state


def check_step(new: State, mu: float) -> str | None:
    """Why ``new`` is not an acceptable state, or ``None`` if it is."""
    big = float(np.max(np.abs(new.U)))
    low = float(np.min(new.rho))
    if not (np.isfinite(big) and np.isfinite(low)):
        return "the fields are no longer finite (NaN or Inf)"
    if big > PSI_MAX:
        return f"|psi| reached {big:.3g}, beyond the bound {PSI_MAX:g}"
    if low < -RHO_NEGATIVE_TOL * max(mu, 1.0):
        return f"rho fell to {low:.3g} < 0 (the explicit drift overshoots)"
    return None


@dataclass
class Tracker:
    """Calls ``handle(state)`` every ``interval`` steps, and once on the last state."""

    interval: int
    handle: Callable[[State], None]
    last_step: int = -1

    def __call__(self, state: State, final: bool = False) -> None:
        if state.step != self.last_step and (final or state.step % self.interval == 0):
            self.handle(state)
            self.last_step = state.step


class _StopFlag:
    """Signal handler that only records which signal arrived."""

    def __init__(self) -> None:
        self.signum: int | None = None

    def __call__(self, signum: int, _frame: object) -> None:
        self.signum = signum


@contextmanager
def _caught_signals(enabled: bool) -> Iterator[_StopFlag]:
    flag = _StopFlag()
    if not enabled or threading.current_thread() is not threading.main_thread():
        yield flag
        return
    old = {s: signal.signal(s, flag) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield flag
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)


STOP_STATUS = {signal.SIGINT: "interrupted", signal.SIGTERM: "terminated"}


def integrate(
    stepper: IMEXStepper,
    state: State,
    n_steps: int,
    trackers: Sequence[Callable[..., None]] = (),
    mu: float = 1.0,
    progress: bool = False,
    catch_signals: bool = False,
) -> tuple[State, str]:
    """Take ``n_steps`` steps from ``state``.

    Parameters
    ----------
    catch_signals
        Turn SIGINT and SIGTERM into a clean stop after the current step (main thread
        only). Otherwise Ctrl-C raises KeyboardInterrupt, which is still caught.

    Returns
    -------
    (state, status)
        The final state and ``"completed"``, or the last state and ``"interrupted"``
        (SIGINT, Ctrl-C) or ``"terminated"`` (SIGTERM). Trackers have seen every step and,
        with ``final=True``, the last state, also when the loop ends by a stop or a blow-up.

    Raises
    ------
    BlowUp
        When a step fails :func:`check_step`; its ``state`` is the last good one.
    """
    bar = tqdm(total=state.t + n_steps * stepper.dt, initial=state.t, unit="t",
               disable=not progress,
               bar_format="{l_bar}{bar}| t={n:.4g}/{total:.4g} [{elapsed}<{remaining}{postfix}]")
    with _caught_signals(catch_signals) as flag:
        return _loop(stepper, state, n_steps, trackers, mu, bar, flag)


def _loop(stepper: IMEXStepper, state: State, n_steps: int,
          trackers: Sequence[Callable[..., None]], mu: float, bar: tqdm,
          flag: _StopFlag) -> tuple[State, str]:
    dt, status, start, done = stepper.dt, "completed", time.perf_counter(), 0
    try:
        for _ in range(n_steps):
            if flag.signum is not None:
                status = STOP_STATUS[flag.signum]
                break
            with np.errstate(over="ignore", invalid="ignore"):   # the guard reports it
                new = stepper.step(state)
                reason = check_step(new, mu)
            if reason is not None:
                raise BlowUp(
                    f"blow-up at t = {new.t:.6g} (step {new.step}): {reason}. The last good "
                    f"state, t = {state.t:.6g}, was kept. Try a smaller [time] dt "
                    f"(now {dt:g}), a larger [time] shift, or a finer [mesh] h.",
                    state,
                )
            state, done = new, done + 1
            if state.step == 1:
                stepper.release_startup()
            for tr in trackers:
                tr(state)
            bar.update(dt)
            if done % 20 == 0:
                bar.set_postfix_str(f"{done / (time.perf_counter() - start):.1f} steps/s",
                                    refresh=False)
    except KeyboardInterrupt:
        status = "interrupted"
    except BlowUp:
        _flush(trackers, state)
        raise
    finally:
        bar.close()
    _flush(trackers, state)
    return state, status


def _flush(trackers: Sequence[Callable[..., None]], state: State) -> None:
    for tr in trackers:
        tr(state, final=True)
