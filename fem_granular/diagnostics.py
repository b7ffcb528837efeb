r"""Scalar diagnostics of a state, one row per saved frame.

All integrals use the lumped mass :math:`m` (the same quadrature the scheme conserves):

* ``mass`` :math:`= \sum_i m_i\rho_i`, and ``mass_drift``, its change relative to t = 0;
* ``max_abs_psi``, ``min_rho``, ``max_rho`` (nodal);
* ``l2_psi`` :math:`= (\sum_i m_i|\psi_i|^2)^{1/2}`;
* ``l2_rho_dev`` :math:`= (\sum_i m_i(\rho_i - \mu)^2)^{1/2}`.
"""

from __future__ import annotations

import numpy as np

from .operators import Operators
from .state import State

COLUMNS = ("t", "step", "mass", "mass_drift", "max_abs_psi", "min_rho", "max_rho",
           "l2_psi", "l2_rho_dev")


def diagnostics(state: State, ops: Operators, mu: float, mass0: float) -> dict[str, float]:
    """The diagnostics row of ``state`` (see the module docstring)."""
    q = state.u**2 + state.v**2
    mass = ops.integral(state.rho)
    return {
        "t": state.t,
        "step": state.step,
        "mass": mass,
        "mass_drift": (mass - mass0) / mass0 if mass0 else mass - mass0,
        "max_abs_psi": float(np.sqrt(q.max())),
        "min_rho": float(state.rho.min()),
        "max_rho": float(state.rho.max()),
        "l2_psi": float(np.sqrt(ops.m @ q)),
        "l2_rho_dev": ops.l2_norm(state.rho - mu),
    }
