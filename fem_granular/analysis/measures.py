r"""The built-in measures, registered in the order of their columns in ``analysis.csv``.

Each is one :func:`~fem_granular.analysis.registry.register` call: its columns, its part of
the JSON result (``docs/analysis.md`` says what each key means) and, for some, the phrase
that ``fem-granular analyze`` prints.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from .envelope import COHERENCE_WIDTH, _active_from, _patterned_from, stripe_coherence
from .frame import FrameData
from .peaks import (
    FIT_EDGES,
    FIT_RADIUS,
    OSCILLON_FLOOR,
    OSCILLON_RELATIVE,
    SEPARATION,
    _nodes_of,
    anisotropy,
    find_oscillons,
    neighbours,
    principal_axes,
    refine_peak,
)
from .registry import Measure, register


def _amplitude(frame: FrameData, _: Mapping) -> dict:
    mass = frame.sampler.mass
    mean = (mass @ frame.psi) / mass.sum()
    return {"max_abs_psi": frame.peak,
            "psi_variation": float(np.abs(frame.psi - mean).max())}


def _oscillons(frame: FrameData, so_far: Mapping) -> dict:
    """Oscillons at the mesh's maxima, their distances between the refined (sub-node)
    positions, which a node's spacing would round; the coordination, a count at 1.3 times
    a distance with a wide gap in the lattices that matter, between the nodes."""
    s, a = frame.sampler, frame.abs_psi
    level = max(OSCILLON_FLOOR, OSCILLON_RELATIVE * so_far["max_abs_psi"])
    separation = SEPARATION * frame.wavelength / 2
    found = find_oscillons(s.points, s.edges, frame.psi, level, separation, frame.phase)
    radius = max(FIT_RADIUS * frame.wavelength, FIT_EDGES * frame.edge)
    tree = frame.tree if found else None
    fitted = [refine_peak(s.points, a, i, radius, tree=tree) for i in _nodes_of(tree, found)]
    nn, _ = neighbours(np.array(fitted))
    items = [{**o.__dict__, "x_fit": xf, "y_fit": yf, "nn_distance": d}
             for o, (xf, yf), d in zip(found, fitted, nn, strict=True)]
    known = [d for d in nn if d is not None]
    return {"oscillons": {
        "threshold": level,
        "separation": separation,
        "count": len(found),
        "n_positive": sum(o.polarity > 0 for o in found),
        "n_negative": sum(o.polarity < 0 for o in found),
        "mean_nn_distance": float(np.mean(known)) if known else None,
        "min_nn_distance": float(np.min(known)) if known else None,
        "max_coordination": max((o.coordination for o in found), default=0),
        "mean_coordination": (float(np.mean([o.coordination for o in found]))
                              if len(found) > 1 else None),
        "items": items}}


def _count(result: Mapping) -> str:
    n = result["oscillons"]["count"]
    return f"{n} oscillon" + ("" if n == 1 else "s")


def _spectrum(frame: FrameData, _: Mapping) -> dict:
    spec, k_c = frame.spectrum, frame.k_c
    return {"spectrum": {
        "k_star": spec.k_star,
        "k_ratio": spec.k_star / k_c if spec.k_star is not None and k_c > 0 else None,
        "k_resolution": spec.k_resolution,
        "k": spec.k.tolist(),
        "S": spec.S.tolist()}}


def _k_star(result: Mapping) -> str:
    k = result["spectrum"]["k_star"]
    return f"k* = {'-' if k is None else f'{k:.4g}'} (k_c = {result['k_c']:.4g})"


def _directions(frame: FrameData, _: Mapping) -> dict:
    dirs = frame.directions
    return {"directions": {
        "half_width_deg": dirs.half_width,
        "wavelengths": dirs.wavelengths,
        "ring_share": dirs.ring_share,
        "angles_deg": list(dirs.angles),
        "shares": list(dirs.shares),
        "n_dominant": dirs.n_dominant,
        "contrast": [dirs.contrast(n) for n in (1, 2, 3)],
        "histogram": list(dirs.histogram)}}


def _top_share(result: Mapping) -> float | None:
    shares = result["directions"]["shares"]
    return shares[0] if shares else None


def _shape(frame: FrameData, so_far: Mapping) -> dict:
    items = so_far["oscillons"]["items"]
    # two points always lie on a line: the ratio of axes needs three
    axes = (principal_axes(np.array([[o["x_fit"], o["y_fit"]] for o in items]))
            if len(items) >= 3 else None)
    env = principal_axes(frame.points, frame.sampler.mass * frame.abs_psi**2)
    return {"oscillons": {"axes": list(axes) if axes is not None else None,
                          "anisotropy": anisotropy(axes)},
            "envelope_axes": list(env) if env is not None else None,
            "envelope_anisotropy": anisotropy(env)}


def _envelope(frame: FrameData, so_far: Mapping) -> dict:
    s, E, top = frame.sampler, frame.envelope, so_far["max_abs_psi"]
    peak = min(1.0, float(s.mass @ (frame.abs_psi > 0.5 * top) / s.mass.sum())) if top > 0 else 0.0
    return {"patterned_fraction": _patterned_from(s, E),
            "active_fraction": _active_from(s, E),
            "peak_fraction": peak,
            "stripe_coherence": stripe_coherence(s, frame.psi.real,
                                                 COHERENCE_WIDTH * frame.wavelength)}


def _mass(frame: FrameData, _: Mapping) -> dict:
    return {"mass": float(frame.sampler.mass @ frame.rho)}


register(Measure("amplitude", {"max_abs_psi": "max_abs_psi", "psi_variation": "psi_variation"},
                 _amplitude, lambda r: f"max|psi| = {r['max_abs_psi']:.4g}"))
register(Measure("oscillons", {
    "n_oscillons": "oscillons.count", "n_positive": "oscillons.n_positive",
    "n_negative": "oscillons.n_negative", "mean_nn_distance": "oscillons.mean_nn_distance",
    "max_coordination": "oscillons.max_coordination",
    "mean_coordination": "oscillons.mean_coordination"}, _oscillons, _count))
register(Measure("spectrum", {"k_star": "spectrum.k_star", "k_ratio": "spectrum.k_ratio"},
                 _spectrum, _k_star))
register(Measure("directions", {"ring_share": "directions.ring_share",
                                "n_directions": "directions.n_dominant",
                                "top_share": _top_share}, _directions))
register(Measure("shape", {"anisotropy": "oscillons.anisotropy",
                           "envelope_anisotropy": "envelope_anisotropy"}, _shape))
register(Measure("envelope", {"patterned_fraction": "patterned_fraction",
                              "active_fraction": "active_fraction",
                              "stripe_coherence": "stripe_coherence",
                              "peak_fraction": "peak_fraction"}, _envelope))
register(Measure("mass", {"mass": "mass"}, _mass))
