"""The controller: the time loop, its guard against blow-ups, trackers, progress and stops.

The loop knows nothing of files: what is watched or written is a tracker, any callable
``tracker(state, final=False)`` called after every step and once more with
``final=True`` on the last state (:class:`Tracker` is the every-n-steps kind). SIGINT and
SIGTERM, when caught, end the loop cleanly at the next step boundary, never in the middle
of a step or of a write. A step that the stepper's guard refuses (:meth:`Stepper.check`:
for this model, fields that are not finite, :math:`|\\psi|` beyond a bound or a negative
density, :meth:`fem_granular.pde.TsimringAranson.check`) is rejected: the loop stops at once
with :class:`BlowUp`, which carries the last good state. The loop knows neither the model
nor the scheme's arithmetic: it talks to a :class:`~fem_granular.stepper.Stepper`.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import signal
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import tqdm

from .state import State, StepControl, on_grid
from .stepper import Stepper

#: Where the loop's progress lines go: a run folder's run.log keeps them, and the command
#: line shows them on stderr where no progress bar can (output to a file, a batch job).
progress_log = logging.getLogger("fem_granular.progress")
#: A progress line at every tenth of the run's simulated time, and at least this often
#: (seconds of wall time).
PROGRESS_PARTS, PROGRESS_WALL = 10, 60.0


class BlowUp(Exception):
    """The step after ``state`` failed the guard; ``state`` is the last good state."""

    def __init__(self, message: str, state: State) -> None:
        super().__init__(message)
        self.state = state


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
    stepper: Stepper,
    state: State,
    n_steps: int,
    trackers: Sequence[Callable[..., None]] = (),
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
        When a step fails the stepper's guard; its ``state`` is the last good one.
    """
    return _drive(_fixed_steps(stepper, state, n_steps), state,
                  state.t + n_steps * stepper.dt, trackers, progress, catch_signals)


def _fixed_steps(stepper: Stepper, state: State, n_steps: int
                 ) -> Iterator[tuple[State, str]]:
    start = time.perf_counter()
    for done in range(1, n_steps + 1):
        with np.errstate(over="ignore", invalid="ignore"):   # the guard reports it
            new = stepper.step(state)
            reason = stepper.check(new)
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
    bar = progress_bar(progress, total=t_end, initial=state.t, unit="t",
                       bar_format="{l_bar}{bar}| t={n:.4g}/{total:.4g} "
                                  "[{elapsed}<{remaining}{postfix}]")
    lines = _ProgressLines(state, t_end)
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
                lines(state, note)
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


def progress_bar(show: bool, **options) -> tqdm.tqdm:
    """The progress bar of a long loop, with tqdm's ``options``: with ``show``,
    ``tqdm.auto``'s, which is a widget in a Jupyter notebook, the console bar on a
    terminal, and none where stderr is neither (a file, a batch job:
    :class:`_ProgressLines` write there); without, none.

    tqdm.auto picks its notebook class in a Jupyter kernel with ipywidgets (without them
    it warns, and falls back to the console class), and that class shows with
    ``disable=None``, where the console one asks for a TTY. It is imported only when a bar
    is asked for (in a kernel its import is that warning), and looked up on each call, so
    that a test can stand a fake class in."""
    if not show:
        return tqdm.tqdm(disable=True, **options)
    from tqdm import auto

    return auto.tqdm(disable=None, **options)


class _ProgressLines:
    """Log a line on :data:`progress_log` (INFO) at each of :data:`PROGRESS_PARTS` parts
    of the simulated span and after :data:`PROGRESS_WALL` seconds without one: simulated
    time, percentage, step, the loop's note (steps per second), wall time and time left."""

    def __init__(self, start: State, t_end: float) -> None:
        self.t0, self.t_end, self.wall0 = start.t, t_end, time.perf_counter()
        self.part = (t_end - start.t) / PROGRESS_PARTS
        self.next_t, self.next_wall = start.t + self.part, self.wall0 + PROGRESS_WALL

    def __call__(self, state: State, note: str) -> None:
        now = time.perf_counter()
        if self.part <= 0 or (state.t < self.next_t * (1 - 1e-12) and now < self.next_wall):
            return
        while self.next_t <= state.t * (1 + 1e-12):
            self.next_t += self.part
        self.next_wall = now + PROGRESS_WALL
        elapsed, done = now - self.wall0, (state.t - self.t0) / (self.t_end - self.t0)
        left = f", about {elapsed * (1 - done) / done:.0f} s left" if 0 < done < 1 else ""
        progress_log.info("t = %g of %g (%.0f %%), step %d, %s, %.0f s%s", state.t,
                          self.t_end, 100 * done, state.step, note, elapsed, left)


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


#: After a rejected step, grow again only after this many accepted steps (no
#: reject-grow-reject cycles; while nothing is rejected the step may grow at every step).
GROW_AFTER = 4


def grow_below(order: int) -> float:
    """Double the step when the error estimate is below this fraction of tol: the
    estimate scales as dt^(order+1), so a doubled step lands near half of tol (1/16 for
    SBDF2)."""
    return 2.0 ** -(order + 2)


def level_change(err: float, order: int) -> int:
    r"""The ladder levels ``j`` to move so that the estimate lands at or below half of tol.

    The local error estimate of an order-:math:`p` scheme scales as
    :math:`\Delta t^{p+1}`, so ``j`` levels change it by :math:`2^{j(p+1)}`: ``j`` is the
    largest integer with :math:`\mathrm{err}\, 2^{j(p+1)} \le \tfrac12`, i.e.
    :math:`\lfloor -\log_2(2\,\mathrm{err})/(p+1) \rfloor` (``err`` = estimate / tol). It
    is at least 1 exactly when ``err`` < :func:`grow_below`, and at most -1 when ``err``
    > 1/2; a failed step (``err`` = inf) moves one level down.
    """
    if err == 0.0:
        return 1 << 30
    if not math.isfinite(err):
        return -1
    return math.floor(-math.log2(2.0 * err) / (order + 1))


def integrate_adaptive(
    stepper: Stepper,
    state: State,
    t_end: float,
    ladder: Ladder,
    tol: float,
    trackers: Sequence[Callable[..., None]] = (),
    progress: bool = False,
    catch_signals: bool = False,
    align: float | None = None,
) -> tuple[State, str]:
    r"""Step from ``state`` to ``t_end`` with an adaptive dt on ``ladder``.

    **Start.** A fresh run (``state.control`` None) is probed (:func:`_probe`): from
    ``state`` the scheme's start-up steps and its first step with an error estimate are
    taken at the base level (``dt0``). Their estimate ``err`` (of tol) moves the start by
    :func:`level_change` levels (counted with the start-up's power of dt): down
    (repeatedly) while ``err`` > 1, up once if it is below :func:`grow_below`, each time
    restarting from ``state`` (a one-step start-up can begin at any step: no climb
    through the levels in between, one factorization per level probed). The discarded
    probe steps count as rejected.

    **Steps.** A step whose error estimate (:meth:`Stepper.error_estimate`) exceeds
    ``tol``, or that fails the stepper's guard, is rejected and retried
    :func:`level_change` levels lower (one for a failed step). An accepted step whose
    estimate is below :func:`grow_below` ``* tol`` doubles the next one, at every step
    unless a step was rejected in the last :data:`GROW_AFTER`; so a climb of ``j``
    levels takes ``j`` steps. The step ratio :math:`\omega` is at most the scheme's
    :attr:`~fem_granular.schemes.Scheme.max_step_ratio` (SBDF2: 2, inside variable-step
    BDF2's zero-stability bound :math:`\omega < 1 + \sqrt 2`; smaller ratios, after a
    rejection, are zero-stable too). A step with
    :math:`\omega \ne 1` has :math:`c_0 = (1+2\omega)/(1+\omega) \ne 3/2` and is solved
    by refinement with its level's own factors (:meth:`IMEXStepper._solvers`), so a
    level costs one factorization, which the stepper's cache keeps. Steps never
    cross ``t_end`` or a multiple of ``align`` (the save interval). Accepted and rejected
    counts are kept in ``state.control``, which is all a resume needs. Returns and raises
    as :func:`integrate`.
    """
    return _drive(_adaptive_steps(stepper, state, t_end, ladder, tol, align), state,
                  t_end, trackers, progress, catch_signals)


@dataclass(frozen=True)
class _Course:
    """What the adaptive loop holds fixed: ladder, end and save grid (in ticks), tol."""

    stepper: Stepper
    ladder: Ladder
    end: int
    grid: int
    tol: float

    def fit(self, k: int, now: int) -> int:
        """The level ``k``, lowered until the step starts on its own multiple of ticks and
        crosses neither the end nor a save time."""
        lad = self.ladder
        while k > lad.k_min and (now % lad.ticks(k) or (now // self.grid + 1) * self.grid
                                 < now + lad.ticks(k) or now + lad.ticks(k) > self.end):
            k -= 1
        return k

    def attempt(self, state: State, now: int, k: int) -> tuple[State, str | None, float | None]:
        """One step at level ``k`` from ``state`` (at tick ``now``): the new state (its
        time on the tick grid), why it fails the stepper's guard (or None), and its error
        estimate / tol (None in a start-up step or a failed one)."""
        dt = self.ladder.dt(k)
        with np.errstate(over="ignore", invalid="ignore"):
            new = self.stepper.step(state, dt)
            reason = self.stepper.check(new)
            est = (self.stepper.error_estimate(state, new, dt)
                   if reason is None else None)
        new = dataclasses.replace(new, t=(now + self.ladder.ticks(k)) * self.ladder.tick)
        return new, reason, None if est is None else est / self.tol

    def accepted(self, ctrl: StepControl, k: int, err: float | None) -> StepControl:
        """The control after an accepted step at level ``k`` with estimate ``err``: one
        level up when the estimate allows (:func:`level_change` >= 1) and no step was
        rejected in the last :data:`GROW_AFTER`. A step shortened only to fit keeps the
        level it aimed at."""
        since, level = ctrl.since_change + 1, ctrl.level     # level >= k: the aim
        if (err is not None and since >= GROW_AFTER
                and level_change(err, self.stepper.scheme.order) >= 1):
            level = max(level, k + 1)
        return StepControl(min(level, self.ladder.k_max), since, ctrl.accepted + 1,
                           ctrl.rejected)

    def blow_up(self, new: State, state: State, reason: str) -> BlowUp:
        return BlowUp(
            f"blow-up at t = {new.t:.6g} (step {new.step}) even at the smallest "
            f"step dt_min = {self.ladder.tick:g}: {reason}. The last good state, t = "
            f"{state.t:.6g}, was kept. Try a smaller [time] dt_min or tol, a "
            f"larger [time] shift, or a finer [mesh] h.", state)


def _probe(course: _Course, state: State, now: int) -> tuple[list[State], StepControl]:
    """The first level of a fresh run, and the accepted states of its probe.

    From ``state`` (history dropped: the scheme starts afresh) steps are taken at one level
    until one has an error estimate ``err``; then the probe restarts from ``state``
    :func:`level_change` levels lower while ``err`` > 1 (or the step failed), or once
    higher if ``err`` < :func:`grow_below`; otherwise its steps are kept. The levels are
    counted with the power of dt of the start-up's local error where that is lower than
    the scheme's (SBDF2's IMEX Euler start-up: dt^2, not dt^3), which that first estimate
    contains. Each returned
    state carries the control the main loop would have given it, so a resume from any of
    them continues exactly."""
    lad, scheme = course.ladder, course.stepper.scheme
    # the first estimate also sees the start-up's local error, O(dt^(q+1)) for a start-up
    # of order q (IMEX Euler: dt^2): scale the move by the smaller of the two powers
    order = min(scheme.order, scheme.startup.order) if scheme.startup else scheme.order
    start = dataclasses.replace(state, history=())
    k, lowered, raised, rejected = min(max(0, lad.k_min), lad.k_max), False, False, 0
    while True:
        taken, err, s, t, kk = [], None, start, now, k
        while err is None and t < course.end:
            kk = course.fit(k, t)
            new, reason, err = course.attempt(s, t, kk)
            if reason is not None:
                if k == lad.k_min:
                    raise course.blow_up(new, s, reason)
                err = math.inf
                break
            taken.append((new, kk, err))
            s, t = new, t + lad.ticks(kk)
        move = 0 if err is None else level_change(err, order)
        if err is not None and err > 1 and k > lad.k_min:
            move, lowered = min(move, -1), True
        elif move >= 1 and not (lowered or raised) and k < lad.k_max:
            raised = True
        else:
            break
        rejected += len(taken) + (err == math.inf)
        k = min(max(kk + move, lad.k_min), lad.k_max)     # from the level measured
    ctrl = StepControl(level=k, since_change=0 if lowered else GROW_AFTER, rejected=rejected)
    kept = []
    for new, kk, e in taken:
        ctrl = course.accepted(ctrl, kk, e)
        kept.append(dataclasses.replace(new, control=ctrl))
    return kept, ctrl


def _adaptive_steps(stepper: Stepper, state: State, t_end: float, ladder: Ladder,
                    tol: float, align: float | None) -> Iterator[tuple[State, str]]:
    end = round(t_end / ladder.tick)
    course = _Course(stepper, ladder, end, round(align / ladder.tick) if align else end, tol)
    # levels an accepted step may climb above the last one (the scheme's ratio bound)
    climb = (None if math.isinf(stepper.scheme.max_step_ratio)
             else round(math.log2(stepper.scheme.max_step_ratio)))
    now, ctrl = round(state.t / ladder.tick), state.control
    if ctrl is None:
        kept, ctrl = _probe(course, state, now)
        for state in kept:
            yield state, f"dt={ladder.dt(ctrl.level):.3g}, {ctrl.rejected} rejected (probe)"
        now = round(state.t / ladder.tick)
    while now < end:
        k = ctrl.level
        if state.history and climb is not None:
            k = min(k, ladder.level(state.history[0].dt) + climb)
        k = course.fit(k, now)
        new, reason, err = course.attempt(state, now, k)
        if (reason is not None or (err or 0.0) > 1) and k > ladder.k_min:
            move = level_change(math.inf if reason else err, stepper.scheme.order)
            ctrl = dataclasses.replace(ctrl, level=max(k + min(move, -1), ladder.k_min),
                                       since_change=0, rejected=ctrl.rejected + 1)
            state = dataclasses.replace(state, control=ctrl)
            continue
        if reason is not None:
            raise course.blow_up(new, state, reason)
        ctrl = course.accepted(ctrl, k, err)
        now += ladder.ticks(k)
        state = dataclasses.replace(new, control=ctrl)
        yield state, f"dt={ladder.dt(k):.3g}, {ctrl.rejected} rejected"
