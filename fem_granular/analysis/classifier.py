"""The pattern class of an analysed frame: the first rule of :func:`classify` that holds."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from .envelope import FLAT_MAX
from .spectrum import _angle_between

#: A state fills the container when its active or patterned fraction reaches this: filled
#: boxes measure 0.99-1.00 (active), oscillons on flat at most 0.78 (a pair in the paper's
#: 40 x 40 square; the 1 + 4 state 0.63 on a 60 x 60 one; docs/analysis.md).
FILLED = 0.9
#: In a container under MIN_WAVELENGTHS across, up to this many oscillons are a cluster
#: (the paper's largest bound state, 1 + 4), even when their tails fill it; a filled
#: pattern there has about 2 (L / lambda_c)^2, 8 in L = 40, 15-17 measured in the 2 x 1
#: rectangle and the stadium of the shape study.
CLUSTER_MAX = 5
#: A chain: at least this many oscillons, and at least CHAIN_SHARE of them with exactly two
#: neighbours ((n - 2)/n for a chain of n; 0 for the 1 + 3 and 1 + 4 stars).
CHAIN_MIN = 5
CHAIN_SHARE = 0.5
#: Rolls: stripe coherence and peak fraction at least these (stripes 0.45-0.57 and
#: 0.44-0.65 in the runs; spots at most 0.32 and 0.25, Gaussian random fields 0.21 peak).
ROLL_COHERENCE = 0.4
ROLL_PEAK = 0.3
#: Squares, hexagons: the contrast of their 2, 3 sectors at least these (ideal patterns with
#: noise 0.95-0.99; random superpositions of 30 directions at most 0.62 and 0.76).
SQUARE_CONTRAST = 0.8
HEXAGON_CONTRAST = 0.85
#: Cellular classes need this many wavelengths 2 pi / k* across the container.
MIN_WAVELENGTHS = 2.0
#: A cellular class needs this share of all spectral power in the ring (narrow band):
#: windowed cosines give 0.68-0.79 on a 60 x 60 square, nodal white noise 0.005.
RING_SHARE = 0.25
#: Allowed error, degrees, on the 90 (squares) and 60 (hexagons) degree angles.
ANGLE_TOL_DEG = 15.0

#: The values of ``classification`` (:func:`classify`).
CLASSES = ("flat", "uniform", "localized", "chain", "rolls", "squares", "hexagons",
           "disordered")


def classify(frame: Mapping) -> str:
    r"""The pattern class of an :func:`analyze_frame` result: the first rule that holds.

    Only the measures in ``frame`` are used (its ``classification`` is ignored), so a
    written ``analysis.json`` can be classified again. With :math:`A` the active fraction,
    :math:`P` the patterned fraction, :math:`w` the wavelengths :math:`k^* L_{min}/2\pi`
    across the container, :math:`C` the stripe coherence, :math:`p` the peak fraction and
    :math:`\kappa_n` the sector contrasts (thresholds and their reasons in
    ``docs/analysis.md``):

    1. ``flat``: :math:`\max|\psi| < 0.1` (:data:`FLAT_MAX`).
    2. ``uniform``: :math:`\max_i|\psi_i - \langle\psi\rangle| < 0.1`, a homogeneous
       oscillation (the :math:`k_c = 0` branch).
    3. ``chain`` or ``localized`` (oscillons on flat) when the state does not fill the
       container, :math:`\max(A, P) < 0.9` (:data:`FILLED`), or when it is 1 to 5
       oscillons (:data:`CLUSTER_MAX`) in a container too small for a cellular pattern,
       :math:`w < 2`, whose tails fill it; ``chain`` when at least 5 oscillons
       (:data:`CHAIN_MIN`) and at least half of them (:data:`CHAIN_SHARE`) have exactly
       two neighbours.
    4. ``disordered`` when the spectrum cannot show a cellular pattern: the ring holds less
       than 25 % of all spectral power (broad band) or :math:`w < 2`
       (:data:`MIN_WAVELENGTHS`).
    5. ``rolls``: :math:`C \ge 0.4` and :math:`p \ge 0.3` (:data:`ROLL_COHERENCE`,
       :data:`ROLL_PEAK`): stripes, straight or curved (a labyrinth), whatever their
       orientations.
    6. ``squares``: two dominant directions at :math:`90 \pm 15` degrees and
       :math:`\kappa_2 \ge 0.8` (:data:`SQUARE_CONTRAST`).
    7. ``hexagons``: three dominant directions, each pair at :math:`60 \pm 15` degrees, and
       :math:`\kappa_3 \ge 0.85` (:data:`HEXAGON_CONTRAST`).
    8. ``disordered``: a cellular pattern that fills the container with none of these
       orders.

    Parameters
    ----------
    frame
        The dict of :func:`analyze_frame` (or a written ``analysis.json``).

    Returns
    -------
    str
        One of :data:`CLASSES`.
    """
    if frame["max_abs_psi"] < FLAT_MAX:
        return "flat"
    if frame["psi_variation"] < FLAT_MAX:
        return "uniform"
    osc, dirs = frame["oscillons"], frame["directions"]
    small = dirs["wavelengths"] < MIN_WAVELENGTHS
    if (max(frame["active_fraction"], frame["patterned_fraction"]) < FILLED
            or (small and 0 < osc["count"] <= CLUSTER_MAX)):
        return "chain" if _is_chain(osc["items"]) else "localized"
    if dirs["ring_share"] < RING_SHARE or small:
        return "disordered"
    if frame["stripe_coherence"] >= ROLL_COHERENCE and frame["peak_fraction"] >= ROLL_PEAK:
        return "rolls"
    a, n_dominant = dirs["angles_deg"], dirs["n_dominant"]
    kappa = [c or 0.0 for c in dirs["contrast"]]
    if (n_dominant >= 2 and kappa[1] >= SQUARE_CONTRAST
            and _angle_between(a[0], a[1]) >= 90.0 - ANGLE_TOL_DEG):
        return "squares"
    if n_dominant == 3 and kappa[2] >= HEXAGON_CONTRAST and all(
            abs(_angle_between(a[i], a[j]) - 60.0) <= ANGLE_TOL_DEG
            for i, j in ((0, 1), (0, 2), (1, 2))):
        return "hexagons"
    return "disordered"


def _is_chain(items: Sequence[Mapping]) -> bool:
    """At least CHAIN_MIN oscillons, CHAIN_SHARE of them with exactly two neighbours."""
    return (len(items) >= CHAIN_MIN
            and sum(o["coordination"] == 2 for o in items) >= CHAIN_SHARE * len(items))
