r"""Pattern analysis of a frame or a run: oscillons, structure factor, pattern class.

Everything is computed from nodal P1 fields on the solver's own mesh; the rules, thresholds
and their reasons are in ``docs/analysis.md``. In short, with :math:`k_c` the critical
wavenumber of the flat state, :math:`\lambda_c = 2\pi/k_c` (the container's largest extent
when :math:`k_c = 0`) and :math:`\phi_u` the phase of the growing linear mode at :math:`k_c`
(:func:`fem_granular.theory.unstable_phase`):

* **oscillons** are nodes *i* with :math:`|\psi_i| \ge \max(0.2, 0.5\max|\psi|)` that beat
  every node within :math:`r_s = 0.8\,\pi/k_c` (ties go to the lower node index); polarity
  :math:`\mathrm{sign}\,\mathrm{Re}(\psi_i e^{-i\phi_u})`; its position is refined to the
  vertex of a paraboloid fitted to :math:`|\psi|` (:func:`refine_peak`) and its
  nearest-neighbour distance measured between the refined positions; its neighbours are
  the others within 1.3 times the distance between the nodes;
* the **structure factor** :math:`S(k)` is the radial mean of :math:`|\hat f(\mathbf k)|^2`,
  :math:`f` being :math:`\mathrm{Re}\,\psi` sampled on a uniform grid over the bounding box
  (0 outside the container), minus its window-weighted mean, times a window that rises as
  :math:`\sin^2` over the quarter of the container's inradius next to the wall;
  :math:`k^*` is its maximum for :math:`k \ge 2\pi/L_{max}`;
* the **ring** :math:`||\mathbf k| - k^*| \le \pi/L_{min}` gives the angular spectrum; up to
  three dominant directions are taken greedily as the sectors of half-width
  :math:`\max(15^\circ, \lambda^*/L_{min})` that hold the most ring power;
* the **patterned fraction** is the area where the local mean of :math:`|\psi|^2` (a
  Gaussian of width :math:`\lambda_c/3`) exceeds half its maximum;
* the **class** is the first rule that holds of flat, uniform, localized or chain (not
  filling the container), (broad band: disordered), rolls (stripe coherence and peak
  fraction), squares, hexagons (sector contrasts), disordered (:func:`classify`).

Each measure is registered (:mod:`~fem_granular.analysis.registry`): :func:`analyze_frame`
runs them in order and returns a frozen :class:`FrameResult` (``row()``, ``columns()``,
``to_json()``), from which ``analysis.csv``, ``analysis.json``, the study's table and the
CLI's line are made; :class:`AnalysisTracker` runs them live in :func:`fem_granular.run`.
``max_abs_psi`` is the largest nodal :math:`|\psi|` at order 1 and the peak of the
finite-element field at orders 2-4 (``elements``). The package is split by concern:
``mesh`` (the grid sampler), ``elements`` (the finite-element peak), ``peaks`` (oscillons),
``spectrum`` (S(k), directions), ``envelope`` (areas, stripe coherence), ``classifier``,
``registry``, ``frame`` and ``measures`` (the built-in ones), ``run`` (run folders) and
``tracker``.

>>> from fem_granular.analysis import analyze_run, write_analysis     # doctest: +SKIP
>>> summary, rows = analyze_run("runs/oscillon_disk")                  # doctest: +SKIP
>>> summary["classification"], summary["oscillons"]["count"]           # doctest: +SKIP
>>> write_analysis("runs/oscillon_disk", summary, rows)                # doctest: +SKIP
"""

from __future__ import annotations

from typing import Any

# the built-in measures register on import, before anything analyses a frame
from . import measures as _measures  # noqa: F401
from .classifier import (
    ANGLE_TOL_DEG,
    CHAIN_MIN,
    CHAIN_SHARE,
    CLASSES,
    CLUSTER_MAX,
    FILLED,
    HEXAGON_CONTRAST,
    MIN_WAVELENGTHS,
    RING_SHARE,
    ROLL_COHERENCE,
    ROLL_PEAK,
    SQUARE_CONTRAST,
    classify,
)
from .envelope import (
    COHERENCE_WIDTH,
    ENVELOPE_WIDTH,
    FLAT_MAX,
    active_fraction,
    patterned_fraction,
    stripe_coherence,
)
from .frame import FrameData, analyze_frame
from .mesh import GRID_CELLS, TAPER, GridSampler, lumped_mass
from .peaks import (
    COORDINATION_FACTOR,
    FIT_EDGES,
    FIT_RADIUS,
    OSCILLON_FLOOR,
    OSCILLON_RELATIVE,
    SEPARATION,
    Oscillon,
    anisotropy,
    find_oscillons,
    neighbours,
    principal_axes,
    refine_peak,
)
from .registry import (
    FrameResult,
    Measure,
    analysis_columns,
    describe,
    measures,
    register,
    unregister,
)
from .run import (
    AnalysisError,
    analysed_frames,
    analysis_destinations,
    analyze_run,
    row_keys,
    write_analysis,
)
from .spectrum import (
    DOMINANT_SHARE,
    HISTOGRAM_BINS,
    PAD,
    SECTOR_DEG,
    Directions,
    Spectrum,
    dominant_directions,
    structure_factor,
)
from .tracker import AnalysisTracker

__all__ = [
    "CLASSES",
    "AnalysisError",
    "AnalysisTracker",
    "Directions",
    "FrameData",
    "FrameResult",
    "GridSampler",
    "Measure",
    "Oscillon",
    "ROW_KEYS",
    "Spectrum",
    "active_fraction",
    "analysed_frames",
    "analysis_columns",
    "analysis_destinations",
    "analyze_frame",
    "analyze_run",
    "anisotropy",
    "classify",
    "describe",
    "dominant_directions",
    "find_oscillons",
    "lumped_mass",
    "measures",
    "neighbours",
    "patterned_fraction",
    "principal_axes",
    "refine_peak",
    "register",
    "row_keys",
    "stripe_coherence",
    "structure_factor",
    "unregister",
    "write_analysis",
    # the thresholds and scales, each defined beside the measure that uses it
    "ANGLE_TOL_DEG", "CHAIN_MIN", "CHAIN_SHARE", "CLUSTER_MAX", "COHERENCE_WIDTH",
    "COORDINATION_FACTOR", "DOMINANT_SHARE", "ENVELOPE_WIDTH", "FILLED", "FIT_EDGES",
    "FIT_RADIUS", "FLAT_MAX", "GRID_CELLS", "HEXAGON_CONTRAST", "HISTOGRAM_BINS",
    "MIN_WAVELENGTHS", "OSCILLON_FLOOR", "OSCILLON_RELATIVE", "PAD", "RING_SHARE",
    "ROLL_COHERENCE", "ROLL_PEAK", "SECTOR_DEG", "SEPARATION", "SQUARE_CONTRAST", "TAPER",
]

def __getattr__(name: str) -> Any:
    # ROW_KEYS follows the registry: a measure registered later adds its columns
    if name == "ROW_KEYS":
        return row_keys()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
