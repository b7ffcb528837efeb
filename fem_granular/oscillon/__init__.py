r"""Axisymmetric oscillons (Figs. 1-3 of the paper): radial steady states, their stability,
their branch, and their figures. One module per role:

* :mod:`~fem_granular.oscillon.radial`: the r-weighted finite-element space on
  :math:`[0, R]`, the steady residual with its exact Jacobian, Newton with pseudo-transient
  steps (:func:`solve`), the solution and its profile for seeding 2D states;
* :mod:`~fem_granular.oscillon.tails`: the predicted tail exponent and the measured one;
* :mod:`~fem_granular.oscillon.stability`: the full linearisation (density not slaved),
  its spectrum with the mass-changing zero mode removed, and the slaved spectrum;
* :mod:`~fem_granular.oscillon.continuation`: pseudo-arclength continuation in
  :math:`\gamma` (Fig. 3), folds, stability changes, Fig. 1's stable dots and the
  convergence study;
* :mod:`~fem_granular.oscillon.folds`: the folds traced over a second parameter (the
  mean density, or η), by the extended system :math:`F = 0, J\phi = 0, \ell^T\phi = 1`;
* :mod:`~fem_granular.oscillon.modes`: azimuthal modes :math:`\cos m\theta`;
* :mod:`~fem_granular.oscillon.interaction`: the interaction law of two oscillons from the
  tail and the translation mode (:func:`interaction_law`); its 2D measurement is
  :mod:`fem_granular.pairs`, outside this package (it runs the 2D simulation stack);
* :mod:`~fem_granular.oscillon.figures`: the figures (Agg canvas, no pyplot) and CSV tables.

The model's pieces (the linear blocks, the density :math:`\rho_0 e^{-\eta|\psi|^2}`, the
threshold) come from :mod:`fem_granular.model`. The names below are the public API; the
equations are in each module's docstring and in ``docs/oscillons.md``.
"""

from __future__ import annotations

from .continuation import (
    MIN_TANGENT_COSINE,
    Branch,
    BranchPoint,
    Fold,
    continue_branch,
    convergence_study,
    fig3_params,
    stable_points,
)
from .figures import plot_branch, plot_profile, write_csv
from .folds import FoldCurve, FoldPoint, fig3_mu, fixed_eta_mu, fixed_mu, fold_curve
from .interaction import InteractionLaw, interaction_law
from .radial import (
    FAR_FIELD,
    FIG2,
    FIXED_MASS,
    ConvergenceError,
    OscillonSolution,
    RadialSpace,
    initial_guess,
    profile_function,
    radial_space,
    solve,
)
from .stability import Spectrum, linearisation, slaved_stability, stability
from .tails import TailFit, predicted_tail_exponent, tail_fit

__all__ = [
    "FAR_FIELD",
    "FIG2",
    "FIXED_MASS",
    "MIN_TANGENT_COSINE",
    "Branch",
    "BranchPoint",
    "ConvergenceError",
    "Fold",
    "FoldCurve",
    "FoldPoint",
    "InteractionLaw",
    "OscillonSolution",
    "RadialSpace",
    "Spectrum",
    "TailFit",
    "continue_branch",
    "convergence_study",
    "fig3_mu",
    "fig3_params",
    "fixed_eta_mu",
    "fixed_mu",
    "fold_curve",
    "initial_guess",
    "interaction_law",
    "linearisation",
    "plot_branch",
    "plot_profile",
    "predicted_tail_exponent",
    "profile_function",
    "radial_space",
    "slaved_stability",
    "solve",
    "stability",
    "stable_points",
    "tail_fit",
    "write_csv",
]
