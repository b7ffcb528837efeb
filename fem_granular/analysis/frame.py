"""One frame's analysis: its inputs and shared intermediates (:class:`FrameData`), and
:func:`analyze_frame`, which runs the registered measures on them."""

from __future__ import annotations

from functools import cached_property
from types import MappingProxyType

import numpy as np
from scipy.spatial import cKDTree

from ..model import ModelParams
from ..shapes import ContainerSpec
from ..theory import threshold, unstable_phase
from .classifier import classify
from .elements import fe_peak
from .envelope import ENVELOPE_WIDTH, _local_mean_square
from .mesh import GridSampler
from .registry import CLASS_COLUMN, FrameResult, measures, merge
from .spectrum import Directions, Spectrum, dominant_directions, structure_factor


class FrameData:
    r"""What the measures of one frame read: its fields, its mesh's sampler, the model's
    scales, and the intermediates more than one measure needs (computed once, on first use).

    Attributes
    ----------
    points, triangles
        The P1 mesh (the sampler's).
    psi, rho
        (N,) complex :math:`\psi` and the density at the nodes.
    container, params
        The container and the model parameters.
    sampler
        The mesh's :class:`~fem_granular.analysis.GridSampler`.
    """

    def __init__(self, psi: np.ndarray, rho: np.ndarray, container: ContainerSpec,
                 params: ModelParams, sampler: GridSampler) -> None:
        self.psi = np.asarray(psi, dtype=complex)
        self.rho = np.asarray(rho, dtype=float)
        self.container, self.params, self.sampler = container, params, sampler
        self.points, self.triangles = sampler.points, sampler.triangles

    @cached_property
    def k_c(self) -> float:
        """The critical wavenumber of the flat state."""
        return threshold(self.params).k_c

    @cached_property
    def phase(self) -> float:
        r""":math:`\phi_u`, the phase of the growing linear mode at :math:`k_c`."""
        return unstable_phase(self.k_c, self.params)

    @cached_property
    def wavelength(self) -> float:
        r"""The reference wavelength :math:`2\pi/k_c` (the larger extent when :math:`k_c = 0`)."""
        return 2 * np.pi / self.k_c if self.k_c > 0 else max(self.sampler.extent)

    @cached_property
    def abs_psi(self) -> np.ndarray:
        r""":math:`|\psi|` at the nodes."""
        return np.abs(self.psi)

    @cached_property
    def peak(self) -> float:
        r"""The largest :math:`|\psi_h|`: nodal at order 1 (exact there), else the maximum
        of each element's polynomial (:func:`~.elements.fe_peak`)."""
        s = self.sampler
        if s.elements is None:
            return float(self.abs_psi.max())
        return fe_peak(self.psi, s.elements, s.order)

    @cached_property
    def edge(self) -> float:
        """The median edge length of the mesh."""
        s = self.sampler
        return float(np.median(np.linalg.norm(s.points[s.edges[:, 1]] - s.points[s.edges[:, 0]],
                                              axis=1)))

    @cached_property
    def tree(self) -> cKDTree:
        """A k-d tree of the nodes."""
        return cKDTree(self.points)

    @cached_property
    def spectrum(self) -> Spectrum:
        r"""The structure factor of :math:`\mathrm{Re}\,\psi`."""
        return structure_factor(self.sampler, self.psi.real)

    @cached_property
    def directions(self) -> Directions:
        """The dominant directions of the spectrum's ring."""
        return dominant_directions(self.spectrum, self.sampler.extent)

    @cached_property
    def envelope(self) -> np.ndarray:
        r"""The local mean of :math:`|\psi|^2` at the nodes (both area fractions use it)."""
        return _local_mean_square(self.sampler, self.psi, ENVELOPE_WIDTH * self.wavelength)


def analyze_frame(points: np.ndarray, triangles: np.ndarray, psi: np.ndarray,
                  rho: np.ndarray, container: ContainerSpec, params: ModelParams, *,
                  sampler: GridSampler | None = None, order: int = 1) -> FrameResult:
    r"""Run every registered measure on one state, and classify it.

    Parameters
    ----------
    points, triangles
        The P1 mesh, (N, 2) and (E, 3), or the element lattice of an order-2-4 space.
    psi
        (N,) complex nodal :math:`\psi`.
    rho
        (N,) nodal density.
    container
        The container (named in the result).
    params
        Model parameters: :math:`k_c` sets the separation and envelope scales,
        :math:`\phi_u` the polarity.
    sampler
        The mesh's :class:`GridSampler`, to reuse over many frames (built if None).
    order
        The element order of the fields, when the sampler is built here (the sampler's
        otherwise): at 2-4 ``max_abs_psi`` is the finite-element peak.

    Returns
    -------
    FrameResult
        JSON-ready (None for undefined values); keys in ``docs/analysis.md``: the class,
        ``container``, ``n_nodes``, ``k_c``, ``unstable_phase``, then each measure's part.
    """
    s = sampler if sampler is not None else GridSampler.from_mesh(points, triangles, order)
    frame = FrameData(psi, rho, container, params, s)
    result: dict = {"container": container.describe(), "n_nodes": int(len(s.points)),
                    "k_c": frame.k_c, "unstable_phase": frame.phase}
    for m in measures():
        merge(result, m.compute(frame, MappingProxyType(result)))
    return FrameResult.of({CLASS_COLUMN: classify(result), **result})
