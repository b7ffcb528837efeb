r"""Noisy oscillon pairs: the time a bound pair takes to unbind, and noise-born oscillons.

A pair of :func:`fem_granular.pairs.pair_case` is released at its bound distance
(:data:`BOUND`, docs/oscillons.md §7) with ``[noise] psi = σ`` and tracked by the pair
harness's :class:`~fem_granular.pairs.SeparationTracker`; an :class:`UnbindWatch` stops
the run (StopIteration, the run's ``"stopped"`` status) at the first record where

* the distance of the fitted centres (:func:`fem_granular.pairs.fit_pair`, the law's
  d, fitted on the two cores only, so the noise elsewhere does not pull it as it pulls
  the :math:`|\psi|^4` centroids of the half planes) leaves the band
  :math:`|d - d^*| \le` ``band`` :math:`\cdot d^*` (``"distance"``);
* a core has decayed: a fitted amplitude :math:`|a_k|` (relative to the seed's
  profile) below :data:`DECAY_AMPLITUDE` (``"decayed"``);
* a third structure has grown: the smoothed :math:`|\bar\psi|` (the disc mean of
  :data:`SMOOTH_RADIUS`, :func:`disc_average`) farther than
  :data:`~fem_granular.pairs.OUTSIDE_RADIUS` from both centres above
  :data:`~fem_granular.pairs.THIRD_LEVEL` for :data:`PERSIST` (``"third"``);
* the run blew up (ρ driven below zero, the solver's guard): ``"blew-up"``, at the time
  of the last good state.

With none of these by ``t_max`` the time is censored. Why the band is ±25 %: it lies
inside the basin of the bound state for both phases (the nearest unstable rest distances
are 23.4 for the opposite pair at 12.0, 14.1 and 32.7 for the like pair at 23.4, all more
than 25 % away), and far outside the drift of the σ = 0 control (docs/noise.md). The
third-structure level is the pair harness's flag level (0.27, half an oscillon), not its
onset level (0.2), and on the smoothed field, because white noise in 2D makes the nodal
:math:`|\psi|` rough: at σ = 0.05 and h = 1 the largest nodal :math:`|\psi|` of the
flat state reaches 0.26 by t = 400 with no structure anywhere.

This is an experiment harness beside :mod:`fem_granular.pairs`, in the same layer: it
adds the noise section, the stopping rule and the censored times, and reuses the pair's
case, tracker and run.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from .analysis import lumped_mass
from .pairs import (
    COLUMNS,
    OUTSIDE_RADIUS,
    THIRD_LEVEL,
    SeparationTracker,
    pair_case,
    run_tracked,
    separation_tracker,
)
from .simulation import build

#: Bound distances (centres of the seed) of the two phases at the Fig. 2 parameters: the
#: opposite pair's measured 2D bound state (peak and centroid distance 12.0, reached from
#: d0 = 9-13) and the like pair's law rest distance 23.43 (docs/oscillons.md §7).
BOUND = {"opposite": 12.0, "like": 23.43}
#: The band: unbound when |d - d*| > BAND d* (module docstring).
BAND = 0.25
#: A decayed core: fitted amplitude below half the seed's, as the pair harness's
#: :data:`~fem_granular.pairs.DECAY_LEVEL` is half an oscillon's height.
DECAY_AMPLITUDE = 0.5
#: The cheap resolution of the ensembles (docs/noise.md: the σ = 0 control at it).
COARSE = {"h": 1.0, "dt": 0.5, "margin": 25.0}
#: An oscillon grown from the flat state: smoothed |psi| above this (the core's disc
#: mean is 0.50 over r < 3, its |psi| 0.54 at the centre).
BORN_LEVEL = 0.4
#: Radius of the disc mean that the structure tests read: the core is flat to r = 3
#: (|psi| = 0.541 - 0.009 r^2, so its mean falls only to 0.50), while white noise is
#: rough on the mesh scale and its disc mean is some 30 nodes' average.
SMOOTH_RADIUS = 3.0
#: A structure counts once its smoothed |psi| has stayed above the level this long: a
#: noise excursion of the flat state decays on the damping time of the modes near the
#: pattern wavelength (units), a grown oscillon stays.
PERSIST = 20.0


def persisting(times: Sequence[float], values: Sequence[float], level: float,
               span: float = PERSIST) -> bool:
    """Whether ``values`` (at ``times``, ascending) have been above ``level`` at every
    record of the last ``span`` and at its start."""
    t_now = times[-1]
    k = len(times) - 1
    while k >= 0 and values[k] > level:
        if t_now - times[k] >= span - 1e-9:
            return True
        k -= 1
    return False

_COL = {n: k for k, n in enumerate(COLUMNS)}


def disc_average(points: np.ndarray, mass: np.ndarray,
                 radius: float = SMOOTH_RADIUS) -> sp.csr_matrix:
    """The sparse (N, N) operator of the lumped-mass mean over the disc of ``radius``
    about each node: a row sums to one (:data:`SMOOTH_RADIUS`: why smooth)."""
    pairs = cKDTree(points).query_pairs(radius, output_type="ndarray")
    n = len(points)
    rows = np.concatenate([pairs[:, 0], pairs[:, 1], np.arange(n)])
    cols = np.concatenate([pairs[:, 1], pairs[:, 0], np.arange(n)])
    a = sp.csr_matrix((mass[cols], (rows, cols)), shape=(n, n))
    return sp.diags(1.0 / np.asarray(a.sum(axis=1)).ravel()) @ a


@dataclass
class UnbindWatch:
    """A tracker ``f(t, state)``: the pair's :class:`~fem_granular.pairs.SeparationTracker`
    and the stopping rule of the module docstring about ``d_star``; it raises
    StopIteration at the first event, after setting :attr:`event` and :attr:`t_event`.
    :attr:`outside` records the largest smoothed :math:`|\bar\\psi|` outside both cores
    at each call."""

    tracker: SeparationTracker
    d_star: float
    band: float = BAND
    event: str = ""
    t_event: float = math.nan
    outside: list[float] = field(default_factory=list)
    times: list[float] = field(default_factory=list)
    _average: sp.csr_matrix | None = None

    def __call__(self, t: float, state: Any) -> None:
        tr = self.tracker
        tr(t, state)
        if self._average is None:
            self._average = disc_average(tr.points, tr.mass)
        row = tr.rows[-1]
        d = row[_COL["xf_right"]] - row[_COL["xf_left"]]
        smooth = np.abs(self._average @ state.psi)
        far = np.ones(len(smooth), dtype=bool)
        for side in ("left", "right"):
            c = np.array([row[_COL[f"xf_{side}"]], row[_COL[f"yf_{side}"]]])
            far &= np.sum((tr.points - c)**2, axis=1) > OUTSIDE_RADIUS**2
        self.outside.append(float(smooth[far].max()) if far.any() else 0.0)
        self.times.append(t)
        tests = {"distance": abs(d - self.d_star) > self.band * self.d_star,
                 "decayed": min(row[_COL["a_left"]], row[_COL["a_right"]]) < DECAY_AMPLITUDE,
                 "third": persisting(self.times, self.outside, THIRD_LEVEL)}
        hit = [name for name, bad in tests.items() if bad]
        if hit:
            self.event, self.t_event = hit[0], t
            raise StopIteration(hit[0])


@dataclass(frozen=True)
class Unbinding:
    """One noisy pair run: ``time`` of the event, or ``t_max`` if ``censored``; ``event``
    (``""`` when censored); the last fitted distance; the largest smoothed
    :math:`|\\bar\\psi|` seen outside the cores before the event (the noise floor); the
    mesh's nodes and the wall time."""

    phase: str
    sigma: float
    seed: int
    stream: int
    time: float
    censored: bool
    event: str
    d_last: float
    outside_max: float
    n_nodes: int
    wall_time: float

    def to_json(self) -> dict[str, Any]:
        return dict(self.__dict__)


def noisy_pair_case(phase: str, sigma: float, seed: int, stream: int, *, t_max: float,
                    d0: float | None = None, **options: Any) -> dict[str, Any]:
    """The pair case of ``phase`` at its bound distance (or ``d0``) with ``[noise] psi =
    sigma``, ``seed``, ``stream``, to ``t_max``; ``options`` (h, dt, margin, gamma, ...)
    go to :func:`fem_granular.pairs.pair_case` over :data:`COARSE`."""
    case = pair_case(BOUND[phase] if d0 is None else d0, phase, t_end=t_max,
                     **{**COARSE, **options})
    case["noise"] = {"psi": sigma, "seed": seed, "stream": stream}
    return case


def unbinding_time(phase: str, sigma: float, seed: int, stream: int = 0, *,
                   t_max: float = 400.0, every: float = 5.0, band: float = BAND,
                   d0: float | None = None, **options: Any) -> Unbinding:
    """Run one noisy pair (:func:`noisy_pair_case`) until it unbinds or ``t_max``; the
    band is about ``d0`` (default the bound distance, :data:`BOUND`).

    Returns
    -------
    Unbinding
        The event time, or ``t_max`` censored.
    """
    d_star = BOUND[phase] if d0 is None else d0
    sim = build(noisy_pair_case(phase, sigma, seed, stream, t_max=t_max, d0=d_star,
                                **options))
    watch = UnbindWatch(separation_tracker(sim), d_star, band)
    result, wall = run_tracked(sim, (every, watch))
    if result.status == "blew-up":      # the noise drove rho below zero: an event too
        watch.event, watch.t_event = "blew-up", result.state.t
    elif result.status not in ("completed", "stopped"):
        raise RuntimeError(f"noisy pair run ended {result.status}: {result.message}")
    cols = watch.tracker.columns()
    d = cols["xf_right"] - cols["xf_left"]
    censored = not watch.event
    return Unbinding(phase, sigma, seed, stream, t_max if censored else watch.t_event,
                     censored, watch.event, float(d[-1]),
                     max(watch.outside[:-1], default=watch.outside[0]),
                     int(sim.ops.n_nodes), wall)


def rate(runs: Sequence[Unbinding]) -> tuple[float, float, int, float]:
    """The censored exponential MLE of the unbinding rate: events / total time at risk,
    its error rate/√events (0 events: the 1-sided 95 % bound 3/T in place of the error,
    with rate 0); returns (rate, error, events, time at risk)."""
    events = sum(not r.censored for r in runs)
    at_risk = float(sum(r.time for r in runs))
    if events == 0:
        return 0.0, 3.0 / at_risk, 0, at_risk
    k = events / at_risk
    return k, k / math.sqrt(events), events, at_risk


@dataclass
class BornWatch:
    """A tracker: stops the run (StopIteration) once the largest smoothed
    :math:`|\\bar\\psi|` (``average``, :func:`disc_average`) has stayed above ``level``
    for :data:`PERSIST` (:func:`persisting`); records that time and the values seen."""

    average: sp.csr_matrix
    level: float = BORN_LEVEL
    t_event: float = math.nan
    times: list[float] = field(default_factory=list)
    values: list[float] = field(default_factory=list)

    @property
    def peak(self) -> float:
        return max(self.values, default=0.0)

    def __call__(self, t: float, state: Any) -> None:
        self.times.append(t)
        self.values.append(float(np.abs(self.average @ state.psi).max()))
        if persisting(self.times, self.values, self.level):
            self.t_event = t
            raise StopIteration("an oscillon grew")


def nucleation_case(sigma: float, seed: int, *, gamma: float = 1.8, size: float = 60.0,
                    h: float = 1.0, dt: float = 0.5, t_max: float = 400.0) -> dict[str, Any]:
    """The flat state (ψ = 0, ρ = μ) in a ``size`` square at the pair model
    (:data:`fem_granular.pairs.PAIR_MODEL`, ``gamma`` inside the existence window) with
    ``[noise] psi = sigma``."""
    case = pair_case(size / 2, "like", gamma=gamma, h=h, dt=dt, t_end=t_max,
                     margin=size / 4)
    case["container"] = {"shape": "rectangle", "lx": size, "ly": size}
    case["initial"] = {"psi": "flat"}
    case["noise"] = {"psi": sigma, "seed": seed, "stream": 0}
    return case


def nucleation_time(sigma: float, seed: int, *, every: float = 2.0,
                    level: float = BORN_LEVEL,
                    **options: Any) -> tuple[float, float, float, str]:
    """Run :func:`nucleation_case` until an oscillon grows (:class:`BornWatch` at
    ``level``); return (time, or nan if none by t_max; the largest smoothed |psi| seen;
    wall seconds; the run's status: ``"stopped"`` for a grown oscillon, ``"completed"``
    for none, ``"blew-up"`` when the noise drove ρ below zero, time nan). With
    ``level`` = :data:`~fem_granular.pairs.THIRD_LEVEL` it says how often the noise
    alone, with no pair, would pass the pairs' third-structure test."""
    sim = build(nucleation_case(sigma, seed, **options))
    watch = BornWatch(disc_average(sim.mesh.points,
                                   lumped_mass(sim.mesh.points, sim.mesh.triangles)), level)
    result, wall = run_tracked(sim, (every, watch))
    return watch.t_event, watch.peak, wall, result.status
