r"""The measured interaction of two oscillons: d(t) of a pair in 2D, and its velocity.

Two radial oscillons (:func:`~fem_granular.oscillon.radial.solve`, Fig. 2 parameters) are
seeded at :math:`(\mp d_0/2, 0)`, polarities :math:`(+1, +1)` ("like") or :math:`(+1, -1)`
("opposite"), in a rectangle whose walls are at least ``margin`` from each oscillon, with
the far field held at :math:`\mu` when seeded (``[initial] rho = "far-field"``, an open
layer). The run is tracked without writing anything (:func:`fem_granular.simulation.run`
with ``write=False`` and a tracker), and the separation velocity :math:`\dot d` is fitted
locally against :math:`d`: the measured side of the interaction law of issue 15 (the
predicted side is :mod:`fem_granular.oscillon.interaction`).

This is an experiment harness over the 2D solver, not part of the radial oscillon: it
runs simulations, so it loads the simulation stack (meshing, the case parser), and it
sits beside :mod:`fem_granular.study` at the top of the package, above
:mod:`fem_granular.simulation` and :mod:`fem_granular.oscillon`, which it imports.

The separation
--------------
Three estimators of the two centres are recorded (:class:`SeparationTracker`):

* the **centroids** (:attr:`PairTrack.d`, the default): of :math:`|\psi|^4` in each
  half plane :math:`H_\mp = \{x \lessgtr 0\}`, with the lumped mass :math:`m_i` as
  weights (:func:`half_plane_centroids`). The fourth power makes the core dominate
  (:math:`|\psi|^4` falls from 0.086 at the centre to :math:`2\times10^{-5}` at the first
  tail lobe, r = 12). A smooth function of the nodal values: its scatter about a local
  quadratic in t is :math:`10^{-4}`;
* the **peaks** (:attr:`PairTrack.d_peak`): the vertex of a paraboloid fitted to
  :math:`|\psi|` around the nodal maximum of each half plane
  (:func:`fem_granular.analysis.refine_peak` with the radius of
  :func:`~fem_granular.analysis.analyze_frame`, so the same as the analysis' ``x_fit``
  to round-off). Sub-mesh, but it jumps by up to :math:`3\times10^{-3}` when the nodal
  maximum moves to another node;
* the **fit** (:attr:`PairTrack.d_fit`, :func:`fit_pair`): the centres
  :math:`c_1, c_2` of the superposition :math:`a_1\phi(|x - c_1|) + a_2\phi(|x - c_2|)`
  of the radial profile that fits :math:`\psi` best on the two cores: the collective
  coordinates of the weak-interaction ansatz, exact at t = 0 (the seed). As the cores
  deform beyond the ansatz (the residual, recorded, grows to 0.1-0.2 over t = 2000) the
  fitted centres drift with the deformation, and the fit's node set jumps (scatter
  :math:`10^{-3}`).

All three resolve motions far below the mesh size (a node maximum jumps by a mesh size).
They differ by a function of d: the core of the oscillon is flat (:math:`|\psi| \approx
0.541 - 0.009 r^2`), so the partner's tail, of gradient :math:`g` at the core, moves the
maximum (and the :math:`|\psi|^4` centroid) of the sum by about :math:`g/0.018`: for the
exact superposition (the seed) the centroid distance is :math:`d + b(d)` with
:math:`b` = +2.6, +1.9, +0.5, -0.5 at d = 9, 10, 12, 14 (opposite phase), so that a
velocity measured by it is :math:`(1 + b'(d))\,\dot d`, and :math:`|b'|` reaches 0.8.
The centre distance that an interaction law predicts has to be mapped to the estimator's
before the two are compared (``InteractionLaw.peak_distance`` does it for the peaks).
Each estimator also fails its own way: the centroids count whatever grows in their half
plane (the in-phase tail lobe between a like pair, before it becomes a third oscillon,
pulls them inwards), the fit's centres slide as the cores deform beyond the profile
(opposite pairs, residual 0.12-0.18 by t = 2000), and the peaks jump between nodes.

The box
-------
A no-flux wall acts on :math:`\psi` as a mirror: an oscillon a distance :math:`\ell` from
a wall feels its image at :math:`2\ell`. With every wall at least ``margin`` = 30 from
both oscillons the images are at least 60 away, where the tail
:math:`|\psi| \sim e^{\mathrm{Re}\,p\, r}/\sqrt r`, :math:`\mathrm{Re}\,p = -0.143`, has
fallen to :math:`e^{-8.6}/\sqrt{60} = 2.4\times10^{-5}` of its amplitude: against the
partner at :math:`d = 12` (:math:`e^{-1.7}/\sqrt{12} = 0.052`) that is :math:`5\times
10^{-4}` of the force, at :math:`d = 29` (:math:`e^{-4.1}/\sqrt{29} = 2.9\times10^{-3}`)
about 1 %.
"""

from __future__ import annotations

import json
import os
import platform
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from .analysis import FIT_EDGES, FIT_RADIUS, lumped_mass, refine_peak
from .destination import Destination, destination
from .errors import InputError
from .initial import far_field_density, oscillon_profile
from .model import threshold
from .oscillon.interaction import PHASES, phase_sign
from .oscillon.radial import RadialProfile
from .provenance import utc_now
from .safe_read import read_regular_text
from .simulation import Run, RunBlewUp, Simulation, build, run
from .state import State

#: Fig. 2/4 parameters of the paper (gamma is a parameter of :func:`pair_case`).
PAIR_MODEL = {"omega": 1.0, "b": 2.0, "alpha": 1.0, "eta": 2.78, "mu": 0.527}

#: Nodes farther than this from both centroids are "outside" the pair: the core of the
#: radial oscillon has fallen to :math:`|\psi| = 0.012` at r = 9 (its first node), and its
#: tail lobes stay below 0.064 beyond.
OUTSIDE_RADIUS = 9.0

#: Flags, each with its test. An oscillon is 0.54 high; half of that is no tail lobe
#: (< 0.064), so |psi| above it outside both cores is a third oscillon growing, and a
#: max|psi| below it a decaying pair. Two cores closer than 6 (their half-widths are
#: about 5) are one merged structure. The pair is seeded on y = 0 and, by symmetry,
#: should stay there: a centroid 1 off the axis means a broken symmetry.
THIRD_LEVEL = 0.27
DECAY_LEVEL = 0.27
MERGE_DISTANCE = 6.0
OFF_AXIS = 1.0
#: Where a third oscillon starts: |psi| outside both cores above 0.2. Two tail lobes in
#: phase make 0.13 (a like pair at 21, t = 0), and the flanks of deformed cores reach
#: 0.18 at r = 9 (the largest in any opposite run to t = 2000); a structure beyond both
#: is growing. :func:`velocity` uses a track only up to then (:func:`clean_until`).
ONSET_LEVEL = 0.2


def pair_case(d0: float, phase: str, *, gamma: float = 1.8, h: float = 0.7,
              margin: float = 30.0, t_end: float = 1500.0, dt: float = 0.5,
              shift: float = 1.0, scheme: str = "sbdf2") -> dict[str, Any]:
    r"""The case of an oscillon pair released at distance ``d0``.

    Oscillons at :math:`(-d_0/2, 0)` (polarity +1) and :math:`(d_0/2, 0)` (+1 for
    ``"like"``, -1 for ``"opposite"``), the Fig. 2/4 model (:data:`PAIR_MODEL`) at
    ``gamma``, the far field held at :math:`\mu` when seeded (``rho = "far-field"``), in
    the rectangle :math:`L_x = d_0 + 2\,\mathrm{margin}`, :math:`L_y = 2\,\mathrm{margin}`
    centred on the origin, so that every wall is at least ``margin`` from each oscillon
    (module docstring: the wall images then act with :math:`\lesssim 1\%` of the
    partner's force). SBDF2 with ``dt`` and ``shift`` 1, the settings of the shipped pair
    cases (``cases/fig4a_pair_farfield.toml``).

    Returns
    -------
    dict
        A case dictionary (``fem_granular.run`` validates it); named
        ``pair_<phase>_<d0>``.

    Raises
    ------
    InputError
        A phase other than ``"like"`` or ``"opposite"``, or a non-positive ``d0`` or
        ``margin``.
    """
    if phase not in PHASES:
        raise InputError(f"pair_case: phase = {phase!r} is not a pair phase; the allowed "
                         f"values are {', '.join(map(repr, PHASES))} (polarities +1/+1 and "
                         "+1/-1).")
    for name, value in (("d0", d0), ("margin", margin)):
        if not value > 0:
            raise InputError(f"pair_case: {name} = {value!r}; it must be a positive length.")
    name = f"pair_{phase}_{d0:g}"
    return {
        "model": {"gamma": gamma, **PAIR_MODEL},
        "container": {"shape": "rectangle", "lx": d0 + 2 * margin, "ly": 2 * margin},
        "mesh": {"h": h},
        "initial": {"psi": "oscillons", "rho": "far-field", "oscillons": [
            {"x": -d0 / 2, "y": 0.0, "polarity": 1},
            {"x": d0 / 2, "y": 0.0, "polarity": phase_sign(phase)}]},
        "time": {"scheme": scheme, "dt": dt, "t_end": t_end, "shift": shift},
        "output": {"folder": f"runs/{name}", "save_every": t_end},
    }


def half_plane_centroids(x: np.ndarray, y: np.ndarray, mass: np.ndarray,
                         abs2: np.ndarray) -> tuple[float, float, float, float]:
    r"""The :math:`|\psi|^4` centroids of the half planes :math:`x < 0` and :math:`x > 0`.

    :math:`\bar x_\pm = \sum_{H_\pm} w_i x_i / \sum_{H_\pm} w_i` with
    :math:`w_i = m_i |\psi_i|^4` (module docstring); a node with :math:`|x_i| \le 10^{-9}
    \max|x|` counts half to each side.

    Parameters
    ----------
    x, y
        (N,) node coordinates.
    mass
        (N,) lumped mass.
    abs2
        (N,) :math:`|\psi|^2` at the nodes.

    Returns
    -------
    (x_left, y_left, x_right, y_right)
    """
    w = mass * abs2 * abs2
    on_axis = np.abs(x) <= 1e-9 * np.abs(x).max()
    out = []
    for side in (x < 0, x > 0):
        ws = w * (side + 0.5 * on_axis)
        total = ws.sum()
        out += [float(ws @ x / total), float(ws @ y / total)]
    return out[0], out[1], out[2], out[3]


@dataclass(frozen=True)
class PairFit:
    """The result of :func:`fit_pair`: ``centres`` (2, 2), complex ``amplitudes`` (2,),
    the relative weighted residual, and the Gauss-Newton iterations used."""

    centres: np.ndarray
    amplitudes: np.ndarray
    residual: float
    iterations: int


def fit_pair(points: np.ndarray, mass: np.ndarray, psi: np.ndarray, profile: RadialProfile,
             centres: np.ndarray, *, radius: float = OUTSIDE_RADIUS, tol: float = 1e-9,
             max_iter: int = 20) -> PairFit:
    r"""Centres of the superposition of two radial oscillons that fits :math:`\psi` best.

    Minimises, over the centres :math:`c_1, c_2` and complex amplitudes :math:`a_1, a_2`,

    .. math:: \sum_{i \in D} m_i \,\bigl|\psi_i - a_1\phi(|x_i - c_1|)
              - a_2\phi(|x_i - c_2|)\bigr|^2,

    :math:`D` the nodes within ``radius`` of either starting centre, by Gauss-Newton on
    all eight real unknowns (:math:`\partial_c \phi(|x - c|) = -\phi'(r)(x - c)/r`). This
    is the weak-interaction ansatz :math:`\psi \approx \sum_k a_k \phi(|x - c_k|)`
    whose centres the interaction law moves; the peak of :math:`|\psi|` is not such a
    centre: the core is flat (:math:`|\psi| \approx 0.541 - 0.009 r^2`), so a partner's
    tail gradient :math:`g` shifts the peak by :math:`g/0.018`, up to 0.5 per oscillon at
    the distances measured here (``docs/data/oscillon_pairs.json``). For the exact
    superposition the fit returns the centres to round-off, on any mesh.

    Parameters
    ----------
    points
        (N, 2) node coordinates.
    mass
        (N,) lumped mass, the quadrature weights.
    psi
        (N,) complex nodal :math:`\psi`.
    profile
        :math:`\phi` and :math:`\phi'`.
    centres
        (2, 2) starting centres (the previous fit, or the half-plane centroids).
    radius
        Radius of the fit discs: 9 reaches to the first zero of the tail (r = 9.1), so the
        cores are fitted and the tails, where the pair's field is not the superposition,
        are not.
    tol
        Stop when the centres move by less than this.

    Returns
    -------
    PairFit
    """
    c = np.array(centres, dtype=float).reshape(2, 2)
    dist = np.hypot(points[:, None, 0] - c[:, 0], points[:, None, 1] - c[:, 1])
    near = (dist <= radius).any(axis=1)
    xy, w, target = points[near], np.sqrt(mass[near]), psi[near]
    a = np.zeros(2, dtype=complex)
    for it in range(1, max_iter + 1):
        cols, grads = [], []
        for k in range(2):
            dx, dy = xy[:, 0] - c[k, 0], xy[:, 1] - c[k, 1]
            r = np.hypot(dx, dy)
            phi, dphi = profile(r)
            g = -dphi / np.maximum(r, 1e-12)
            cols.append(phi)
            grads += [g * dx, g * dy]
        B = np.column_stack(cols)
        if it == 1:     # the amplitudes for the starting centres, by linear least squares
            a = np.linalg.lstsq(B * w[:, None], target * w, rcond=None)[0]
        res = target - B @ a
        J = np.column_stack([B, 1j * B] + [a[k // 2] * grads[k] for k in range(4)])
        Jw = J * w[:, None]
        M = np.vstack([Jw.real, Jw.imag])
        step = np.linalg.lstsq(M, np.concatenate([(res * w).real, (res * w).imag]),
                               rcond=None)[0]
        a = a + step[:2] + 1j * step[2:4]
        c = c + step[4:].reshape(2, 2)
        if np.abs(step[4:]).max() < tol:
            break
    model = np.column_stack([profile(np.hypot(xy[:, 0] - c[k, 0], xy[:, 1] - c[k, 1]))[0]
                             for k in range(2)]) @ a
    residual = float(np.linalg.norm(w * (target - model)) / np.linalg.norm(w * target))
    return PairFit(c, a, residual, it)


#: The columns a :class:`SeparationTracker` records, in order: the fit's centres
#: (``xf``, ``yf``), amplitudes and residual, the centroids' x, the peaks' x, and the rest.
COLUMNS = ("t", "xf_left", "yf_left", "xf_right", "yf_right", "a_left", "a_right", "residual",
           "x_left", "x_right", "xp_left", "xp_right", "psi_max", "psi_outside", "rho_far")

#: The far field: where :math:`|\psi|` < 0.005 (the analysis' far-field density, docs).
FAR_FIELD_LEVEL = 0.005


@dataclass
class SeparationTracker:
    r"""A tracker ``f(t, state)`` for :func:`fem_granular.simulation.run`: the pair's
    centres three ways (module docstring), and what shows a pair going wrong.

    Each call records (:data:`COLUMNS`): the centres and :math:`|a_k|` of
    :func:`fit_pair` (started from the previous fit) and its residual; the half-plane
    centroids' x (:func:`half_plane_centroids`); the refined peaks' x
    (:func:`fem_granular.analysis.refine_peak` at the nodal maximum of each half plane,
    with the fit radius of :func:`~fem_granular.analysis.analyze_frame`);
    :math:`\max|\psi|`; the largest :math:`|\psi|` farther than
    :data:`OUTSIDE_RADIUS` from both centres (a third oscillon shows there); and the
    far-field density, the lumped mean of :math:`\rho` where :math:`|\psi|` <
    :data:`FAR_FIELD_LEVEL` (the oscillon's amplitude and its tail depend on it: at
    :math:`\gamma` = 1.8 it exists only below 0.531).

    The state carries no mesh, so the tracker holds the node coordinates and the lumped
    mass of the mesh the run uses (:func:`measure_pair` takes them from
    :func:`fem_granular.simulation.build` and checks that the run had the same nodes).
    """

    points: np.ndarray
    mass: np.ndarray
    profile: RadialProfile
    peak_radius: float
    rows: list[tuple[float, ...]] = field(default_factory=list)
    _tree: cKDTree | None = None

    def __call__(self, t: float, state: State) -> None:
        abs2 = state.u**2 + state.v**2
        x, y = self.points[:, 0], self.points[:, 1]
        xl, yl, xr, yr = half_plane_centroids(x, y, self.mass, abs2)
        start = (np.array(self.rows[-1][1:5]) if self.rows else
                 np.array([xl, yl, xr, yr]))
        fit = fit_pair(self.points, self.mass, state.psi, self.profile, start)
        (fl, gl), (fr, gr) = fit.centres
        a = np.sqrt(abs2)
        self._tree = self._tree if self._tree is not None else cKDTree(self.points)
        peaks = []
        for side in (x < 0, x > 0):
            node = np.flatnonzero(side)[np.argmax(a[side])]
            peaks.append(refine_peak(self.points, a, int(node), self.peak_radius,
                                     tree=self._tree)[0])
        far = ((x - fl)**2 + (y - gl)**2 > OUTSIDE_RADIUS**2) & (
            (x - fr)**2 + (y - gr)**2 > OUTSIDE_RADIUS**2)
        outside = float(a[far].max()) if far.any() else 0.0
        flat = self.mass * (a < FAR_FIELD_LEVEL)
        rho_far = float(flat @ state.rho / flat.sum()) if flat.any() else float("nan")
        self.rows.append((t, fl, gl, fr, gr, *np.abs(fit.amplitudes), fit.residual, xl, xr,
                          *peaks, float(a.max()), outside, rho_far))

    def columns(self) -> dict[str, np.ndarray]:
        """The records as arrays, by :data:`COLUMNS`."""
        table = np.array(self.rows, dtype=float).reshape(-1, len(COLUMNS))
        return {n: table[:, k] for k, n in enumerate(COLUMNS)}


@dataclass
class PairTrack:
    r"""d(t) of one pair run, with the run's settings and what went wrong, if anything.

    Attributes
    ----------
    d0, phase
        Seeded distance and phase.
    params
        The case settings: gamma, h, dt, t_end, margin, lx, ly, n_nodes, every.
    series
        The tracker's records by :data:`COLUMNS`.
    flags
        Empty for a clean pair; else any of ``"merged"``, ``"decayed"``,
        ``"third-oscillon"``, ``"off-axis"``, or the status of a run that did not
        complete (:func:`flags_of`).
    wall_time
        Seconds of the run.
    """

    d0: float
    phase: str
    params: dict[str, float]
    series: dict[str, np.ndarray]
    flags: list[str] = field(default_factory=list)
    wall_time: float = 0.0

    @property
    def t(self) -> np.ndarray:
        return self.series["t"]

    @property
    def d(self) -> np.ndarray:
        """Distance of the half-plane :math:`|\\psi|^4` centroids, the smooth estimator."""
        return self.series["x_right"] - self.series["x_left"]

    @property
    def d_fit(self) -> np.ndarray:
        """Distance of the fitted superposition centres (:func:`fit_pair`)."""
        return self.series["xf_right"] - self.series["xf_left"]

    @property
    def d_peak(self) -> np.ndarray:
        """Distance of the refined peaks of :math:`|\\psi|` (analysis' ``x_fit``)."""
        return self.series["xp_right"] - self.series["xp_left"]

    @property
    def y_left(self) -> np.ndarray:
        """The fitted left centre's y (the pair is seeded on y = 0)."""
        return self.series["yf_left"]

    @property
    def y_right(self) -> np.ndarray:
        """The fitted right centre's y."""
        return self.series["yf_right"]

    @property
    def psi_max(self) -> np.ndarray:
        return self.series["psi_max"]

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dict (arrays as lists)."""
        return {"d0": self.d0, "phase": self.phase, "params": self.params,
                "flags": self.flags, "wall_time": self.wall_time,
                "series": {n: v.tolist() for n, v in self.series.items()}}

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> PairTrack:
        """The inverse of :meth:`to_json`."""
        series = {n: np.asarray(data["series"][n], dtype=float) for n in COLUMNS}
        return cls(data["d0"], data["phase"], data["params"], series,
                   list(data["flags"]), data["wall_time"])


#: The seed's transient. The superposed cores lose amplitude fast (max|psi| 0.604 -> 0.577
#: by t = 10 and 0.557 by t = 100 for the opposite pair at 12), then slowly; in every
#: opposite run from 9 to 15 the rate |d max|psi|/dt| is below 1e-4 from t = 45-90 on and
#: below 3e-5 (a change of 3e-3 over one window) from t = 105-215 on. Skipping 200 leaves
#: the slow evolution only.
SKIP = 200.0
#: Fit window of :func:`velocity`: long enough to average the 1e-4-per-unit-time drift
#: over many steps, short against the time on which the velocity changes (hundreds).
WINDOW = 100.0


def flags_of(track: PairTrack, skip: float) -> list[str]:
    """What makes a track unfit for the interaction law (after ``skip``, the seed's
    transient): the tests of :data:`MERGE_DISTANCE`, :data:`DECAY_LEVEL`,
    :data:`THIRD_LEVEL` and :data:`OFF_AXIS`."""
    late = track.t >= skip
    if not late.any():  # a run shorter than the transient: nothing to judge it by
        late = np.ones_like(track.t, dtype=bool)
    s = track.series
    tests = {
        "merged": track.d[late].min() < MERGE_DISTANCE,
        "decayed": track.psi_max[late].min() < DECAY_LEVEL,
        "third-oscillon": s["psi_outside"][late].max() > THIRD_LEVEL,
        "off-axis": max(np.abs(track.y_left).max(), np.abs(track.y_right).max()) > OFF_AXIS,
    }
    return [name for name, bad in tests.items() if bad]


def clean_until(track: PairTrack, skip: float = SKIP) -> float:
    """The time up to which ``track`` is a clean pair: its first record with a third
    structure starting (|psi| outside both cores above :data:`ONSET_LEVEL`), off the axis,
    or, after ``skip``, merged or decayed (the tests of :func:`flags_of`); its last time
    if none."""
    s, t = track.series, track.t
    late = t >= skip
    bad = ((s["psi_outside"] > ONSET_LEVEL)
           | (np.maximum(np.abs(track.y_left), np.abs(track.y_right)) > OFF_AXIS)
           | (late & (track.d < MERGE_DISTANCE)) | (late & (track.psi_max < DECAY_LEVEL)))
    return float(t[np.argmax(bad)]) if bad.any() else float(t[-1])


def separation_tracker(sim: Simulation) -> SeparationTracker:
    """A :class:`SeparationTracker` on the mesh of ``sim`` (a built pair case), with the
    seed's own profile (:func:`fem_granular.initial.oscillon_profile` at the far field)
    and the analysis' peak radius."""
    c = sim.case
    far = replace(c.model, mu=far_field_density(c.initial, c.model))
    extent = c.initial.radial_extent
    profile = RadialProfile.of(oscillon_profile(far, extent, c.initial.radial_h), extent)
    edges = sim.mesh.points[sim.mesh.triangles[:, [0, 1]]]
    edge = float(np.median(np.linalg.norm(edges[:, 1] - edges[:, 0], axis=1)))
    peak_radius = max(FIT_RADIUS * 2 * np.pi / threshold(c.model).k_c, FIT_EDGES * edge)
    return SeparationTracker(sim.mesh.points,
                             lumped_mass(sim.mesh.points, sim.mesh.triangles), profile,
                             peak_radius)


def run_tracked(sim: Simulation, *trackers: tuple[float, Any]) -> tuple[Run, float]:
    """Run the case of ``sim`` without writing, with ``trackers`` (``(every, f)``), and
    check that the run had the nodes of ``sim`` (which the trackers hold); return the run
    and its wall time in seconds. A run that blows up is returned too (status
    ``"blew-up"``, its last good state), for the caller to flag."""
    start = time.perf_counter()
    try:
        result = run(sim.case, write=False, keep_frames=False, trackers=list(trackers))
    except RunBlewUp as err:
        result = err.run
    wall = time.perf_counter() - start
    if not np.array_equal(result.mesh.points, sim.mesh.points):
        raise RuntimeError("the run meshed the case differently from build(); the tracker's "
                           "nodes are not the run's")
    return result, wall


def measure_pair(d0: float, phase: str, *, every: float = 5.0, skip: float = SKIP,
                 **case_options: Any) -> PairTrack:
    r"""Run one pair (:func:`pair_case` with ``case_options``) and track it every ``every``.

    Nothing is written. The mesh the tracker uses comes from
    :func:`fem_granular.simulation.build` of the same case; the run meshes it again (from
    the mesh cache) and the nodes are checked to be the same. The profile of the fit is
    the seed's own (:func:`fem_granular.initial.oscillon_profile` at the far field).
    Each record costs about as much as two or three steps at h = 0.7 (the fit), hence
    ``every`` = 5 (10 steps of dt = 0.5; a window of :data:`WINDOW` holds 21 records).

    Returns
    -------
    PairTrack
        With its flags (:func:`flags_of` after ``skip``).
    """
    sim = build(pair_case(d0, phase, **case_options))
    c = sim.case
    tracker = separation_tracker(sim)
    result, wall = run_tracked(sim, (every, tracker))
    params = {"gamma": c.model.gamma, "h": c.mesh.h, "dt": c.time.dt, "t_end": c.time.t_end,
              "margin": case_options.get("margin", 30.0), "lx": c.container.lx,
              "ly": c.container.ly, "n_nodes": int(sim.ops.n_nodes), "every": every}
    track = PairTrack(d0, phase, params, tracker.columns(), wall_time=wall)
    track.flags = flags_of(track, skip) + ([result.status]
                                           if result.status != "completed" else [])
    return track


def velocity(track: PairTrack, *, skip: float = SKIP, window: float = WINDOW,
             spacing: float | None = None,
             which: str = "centroid") -> tuple[np.ndarray, np.ndarray]:
    r"""Samples :math:`(d, \dot d)` from local least-squares lines through d(t).

    On each window :math:`[t_c - W/2, t_c + W/2]`, :math:`t_c` from ``skip`` + W/2 to the
    end in steps of ``spacing`` (default W/2), the line :math:`d \approx d_c + \dot d\,
    (t - t_c)` is fitted; :math:`(d_c, \dot d)` is a sample. On a symmetric window the
    fitted slope is :math:`d'(t_c) + d'''(t_c) W^2/40 + O(W^4)` (the even terms drop
    out), so for a d(t) that changes on a time :math:`\tau` the relative error is
    :math:`W^2/(40\tau^2)`: 0.3 % for W = 100, :math:`\tau` = 300. Only windows that
    end by :func:`clean_until` count: a flagged track gives the samples of its clean
    part.

    Parameters
    ----------
    which
        ``"centroid"`` (:attr:`PairTrack.d`, the default), ``"fit"``
        (:attr:`PairTrack.d_fit`) or ``"peak"`` (:attr:`PairTrack.d_peak`).

    Returns
    -------
    (d, ddot)
        Arrays of the samples.
    """
    d = {"centroid": track.d, "fit": track.d_fit, "peak": track.d_peak}[which]
    spacing = window / 2 if spacing is None else spacing
    t = track.t
    centres = np.arange(skip + window / 2, clean_until(track, skip) - window / 2 + 1e-9,
                        spacing)
    dc, slope = [], []
    for tc in centres:
        sel = np.abs(t - tc) <= window / 2 + 1e-9
        s, c = np.polyfit(t[sel] - tc, d[sel], 1)
        dc.append(c)
        slope.append(s)
    return np.array(dc), np.array(slope)


def measure_pairs(d0s: Sequence[float], phase: str, *, log: Path | None = None,
                  **kw: Any) -> list[PairTrack]:
    """:func:`measure_pair` for each distance in turn; with ``log``, one line per run."""
    tracks = []
    for d0 in d0s:
        tracks.append(track := measure_pair(d0, phase, **kw))
        if log is not None:
            with open(log, "a") as fh:
                fh.write(f"{utc_now()} {phase} d0={d0:g}: d {track.d[0]:.4f} -> "
                         f"{track.d[-1]:.4f}, max|psi| {track.psi_max[-1]:.4f}, flags "
                         f"{track.flags}, {track.wall_time:.1f} s, load "
                         f"{os.getloadavg()[0]:.2f}\n")
    return tracks


#: The largest pair data file read: a file of write_pairs is thinned to about 100 kB a
#: track, so 64 MB holds hundreds of tracks.
PAIRS_LIMIT = 64 << 20
#: The estimators of d that :func:`velocity` takes.
ESTIMATORS = ("centroid", "fit", "peak")


def write_pairs(path: str | Path | Destination, tracks: Sequence[PairTrack], *,
                skip: float = SKIP, window: float = WINDOW, thin: float = 20.0,
                **extra: Any) -> Path:
    """Write tracks, their :func:`velocity` samples, the machine and ``extra`` (load, wall
    time, notes) to a JSON file (atomically); return its path.

    ``path`` is replaced if it exists; a :class:`~fem_granular.destination.Destination`
    checked before the runs (the CLI's ``--write``, which must stay new) is written as it
    says.

    The velocity samples of every estimator (:data:`ESTIMATORS`) come from the full
    track; the series are stored only at multiples of ``thin`` in t and rounded to
    :math:`10^{-7}` (below the estimators' resolution, :math:`10^{-5}`), and the file is
    compact JSON, to keep it small.
    """
    dest = (path if isinstance(path, Destination)
            else destination("pair data file", path, replace=True))
    items = []
    for tr in tracks:
        vel = {}
        for which in ESTIMATORS:
            d, ddot = velocity(tr, skip=skip, window=window, which=which)
            vel[which] = {"d": d.tolist(), "ddot": ddot.tolist()}
        keep = np.isclose(np.round(tr.t / thin) * thin, tr.t, atol=1e-9)
        thinned = PairTrack(tr.d0, tr.phase, tr.params,
                            {n: np.round(v[keep], 7) for n, v in tr.series.items()},
                            tr.flags, tr.wall_time)
        items.append({**thinned.to_json(), "clean_until": clean_until(tr, skip),
                      "velocity": vel})
    data = {"written": utc_now(), "skip": skip, "window": window, "thin": thin,
            "machine": {"host": platform.node(), "cpus": os.cpu_count(),
                        "processor": platform.processor() or platform.machine(),
                        "python": platform.python_version()},
            **extra, "tracks": items}
    return dest.write(json.dumps(data, separators=(",", ":")) + "\n")


def read_pairs(path: str | Path) -> tuple[dict[str, Any], list[PairTrack]]:
    """The data of :func:`write_pairs`: the header (everything but the tracks) and the
    tracks.

    Raises
    ------
    InputError
        A missing file, or one that is not such JSON.
    """
    try:
        data = json.loads(read_regular_text(path, "pair data file", PAIRS_LIMIT, follow=True))
        tracks = [PairTrack.from_json(item) for item in data.pop("tracks")]
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise InputError(f"{path}: not a pair-measurement file written by write_pairs "
                         f"({err}); write it with fem_granular.pairs.write_pairs."
                         ) from err
    return data, tracks
