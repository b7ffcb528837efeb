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

import dataclasses
import math
import signal
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from .state import State, StepControl, on_grid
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


@dataclass
class TimeTracker:
    """Calls ``handle(state)`` when ``t`` is a multiple of ``every``, and once on the last
    state. Steps land on those times exactly (fixed dt divides ``every``; the adaptive
    ladder aligns to it), so a relative slack of 1e-9 only absorbs round-off."""

    every: float
    handle: Callable[[State], None]
    last_step: int = -1

    def __call__(self, state: State, final: bool = False) -> None:
        if state.step != self.last_step and (final or on_grid(state.t, self.every)):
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
    """Take ``n_steps`` steps of the stepper's fixed dt from ``state``.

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
    return _drive(_fixed_steps(stepper, state, n_steps, mu), state,
                  state.t + n_steps * stepper.dt, trackers, progress, catch_signals)


def _fixed_steps(stepper: IMEXStepper, state: State, n_steps: int,
                 mu: float) -> Iterator[tuple[State, str]]:
    start = time.perf_counter()
    for done in range(1, n_steps + 1):
        with np.errstate(over="ignore", invalid="ignore"):   # the guard reports it
            new = stepper.step(state)
            reason = check_step(new, mu)
        if reason is not None:
            raise BlowUp(
                f"blow-up at t = {new.t:.6g} (step {new.step}): {reason}. The last good "
                f"state, t = {state.t:.6g}, was kept. Try a smaller [time] dt "
                f"(now {stepper.dt:g}), a larger [time] shift, or a finer [mesh] h.", state)
        state = new
        yield state, f"{done / (time.perf_counter() - start):.1f} steps/s"


def _drive(steps: Iterator[tuple[State, str]], state: State, t_end: float,
           trackers: Sequence[Callable[..., None]], progress: bool,
           catch_signals: bool) -> tuple[State, str]:
    """The loop shared by both step kinds: trackers, progress bar, stops and blow-ups.

    ``steps`` yields each accepted state with a progress note, and raises BlowUp."""
    bar = tqdm(total=t_end, initial=state.t, unit="t", disable=None if progress else True,
               bar_format="{l_bar}{bar}| t={n:.4g}/{total:.4g} [{elapsed}<{remaining}{postfix}]")
    status = "completed"
    with _caught_signals(catch_signals) as flag:
        try:
            while flag.signum is None:
                previous = state
                try:
                    state, note = next(steps)
                except StopIteration:
                    break
                for tr in trackers:
                    tr(state)
                bar.update(state.t - previous.t)
                bar.set_postfix_str(note, refresh=False)
            else:
                status = STOP_STATUS[flag.signum]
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


@dataclass(frozen=True)
class Ladder:
    """The adaptive steps ``dt0 * 2**k`` for ``k_min <= k <= k_max``, on a grid of ticks
    ``dt0 * 2**k_min``: every time is a whole number of ticks, so no rounding accumulates
    and saved times are hit exactly. Powers of two scale a float exactly."""

    dt0: float
    k_min: int
    k_max: int

    def dt(self, k: int) -> float:
        return self.dt0 * 2.0**k

    def level(self, dt: float) -> int:
        """The k of a step ``dt`` on the ladder."""
        return round(math.log2(dt / self.dt0))

    def ticks(self, k: int) -> int:
        return 2 ** (k - self.k_min)

    @property
    def tick(self) -> float:
        return self.dt(self.k_min)


#: Grow the step only after this many accepted steps at the current one.
GROW_AFTER = 4


def grow_below(order: int) -> float:
    """Double the step when the error estimate is below this fraction of tol: the
    estimate scales as dt^(order+1), so a doubled step lands near half of tol (1/16 for
    SBDF2)."""
    return 2.0 ** -(order + 2)


def integrate_adaptive(
    stepper: IMEXStepper,
    state: State,
    t_end: float,
    ladder: Ladder,
    tol: float,
    trackers: Sequence[Callable[..., None]] = (),
    mu: float = 1.0,
    progress: bool = False,
    catch_signals: bool = False,
    align: float | None = None,
) -> tuple[State, str]:
    """Step from ``state`` to ``t_end`` with an adaptive dt on ``ladder``.

    A step whose error estimate (:meth:`IMEXStepper.error_estimate`) exceeds ``tol``, or
    that fails :func:`check_step`, is rejected and retried at half the step; after
    :data:`GROW_AFTER` accepted steps with an estimate below :func:`grow_below` ``* tol``
    the step doubles. Steps never cross ``t_end`` or a multiple of ``align`` (the save interval),
    and change by a factor of 2 at a time, within the zero-stability bound of
    variable-step BDF2. Accepted and rejected counts are kept in ``state.control``.
    Returns and raises as :func:`integrate`.
    """
    # a fresh run starts at the smallest step: its start-up steps have no error estimate
    state = dataclasses.replace(state, control=state.control or StepControl(level=ladder.k_min))
    return _drive(_adaptive_steps(stepper, state, t_end, ladder, tol, mu, align), state,
                  t_end, trackers, progress, catch_signals)


def _adaptive_steps(stepper: IMEXStepper, state: State, t_end: float, ladder: Ladder,
                    tol: float, mu: float, align: float | None) -> Iterator[tuple[State, str]]:
    end = round(t_end / ladder.tick)
    grid = round(align / ladder.tick) if align else end
    now, ctrl = round(state.t / ladder.tick), state.control
    grow = grow_below(stepper.scheme.order)
    while now < end:
        k = ctrl.level
        if state.history:      # at most double: BDF2 needs omega < 1 + sqrt 2
            k = min(k, ladder.level(state.history[0].dt) + 1)
        while k > ladder.k_min and (now % ladder.ticks(k) or (now // grid + 1) * grid
                                    < now + ladder.ticks(k) or now + ladder.ticks(k) > end):
            k -= 1
        dt = ladder.dt(k)
        with np.errstate(over="ignore", invalid="ignore"):
            new = stepper.step(state, dt)
            reason = check_step(new, mu)
            est = stepper.error_estimate(state, new, dt, mu) if reason is None else None
            err = 0.0 if est is None else est / tol
        if (reason is not None or err > 1) and k > ladder.k_min:
            ctrl = dataclasses.replace(ctrl, level=k - 1, since_change=0,
                                       rejected=ctrl.rejected + 1)
            state = dataclasses.replace(state, control=ctrl)
            continue
        if reason is not None:
            raise BlowUp(
                f"blow-up at t = {new.t:.6g} (step {new.step}) even at the smallest "
                f"step dt_min = {dt:g}: {reason}. The last good state, t = "
                f"{state.t:.6g}, was kept. Try a smaller [time] dt_min or tol, a "
                f"larger [time] shift, or a finer [mesh] h.", state)
        # a step shortened only to land on a save time keeps the level it aimed at
        level, since = ctrl.level, ctrl.since_change + 1
        if err < grow and since >= GROW_AFTER and level < ladder.k_max:
            level, since = level + 1, 0
        ctrl = StepControl(level, since, ctrl.accepted + 1, ctrl.rejected)
        now += ladder.ticks(k)
        state = dataclasses.replace(new, t=now * ladder.tick, control=ctrl)
        yield state, f"dt={dt:.3g}, {ctrl.rejected} rejected"
