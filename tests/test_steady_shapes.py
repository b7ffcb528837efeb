"""``steady`` and ``continue`` on every container kind: the flat state below threshold,
found by Newton from a perturbed start, and its spectrum against the dispersion relation
at the container's own discrete Neumann eigenvalues.

At ψ = 0, ρ = μ the Jacobian splits into the eigenmodes of the pencil (K, M): a mode of
:math:`K\\phi = \\kappa M\\phi` carries the 2×2 ψ block of the flat state at
:math:`k = \\sqrt\\kappa` (eigenvalues :func:`fem_granular.theory.growth_rates`) and the
density's :math:`-\\beta\\kappa`. So the leading eigenvalues that ``steady`` reports must
equal those computed from κ on the same mesh, to the eigen solvers' tolerance, on any
shape: a wrong wall, mass or stiffness on one shape shows as a mismatch there. The
container sizes and meshes are small (150–2800 nodes) to keep each case under a second.
Measured: the eigenvalues agree to 3e-15; K scaled by 1.001 moves them by 5e-6 to 3e-5.
"""

import numpy as np
import pytest
import scipy.sparse.linalg as spla

from fem_granular import steady as st
from fem_granular.branch import continue_branch
from fem_granular.simulation import build
from fem_granular.theory import growth_rates

#: Every container kind, with sizes a few wavelengths across (2π/k_c ≈ 6.6).
CONTAINERS = {
    "disk": {"shape": "disk", "radius": 9.0},
    "rectangle": {"shape": "rectangle", "lx": 16.0, "ly": 11.0},
    "ellipse": {"shape": "ellipse", "rx": 11.0, "ry": 7.0},
    "annulus": {"shape": "annulus", "r_inner": 3.0, "r_outer": 10.0},
    "stadium": {"shape": "stadium", "lx": 10.0, "radius": 6.0},
    "sector": {"shape": "sector", "radius": 12.0, "angle": 120.0},
    "polygon": {"shape": "polygon", "vertices": [[9.0, 0.0], [4.5, 7.79], [-4.5, 7.79],
                                                 [-9.0, 0.0], [-4.5, -7.79], [4.5, -7.79]]},
    "file": {"shape": "file", "path": "meshes/guitar.geo"},
}
#: Below the Fig. 4d threshold (γ_c = 1.8067): the flat state is stable and steady.
GAMMA = 1.78


def _case(container: dict, order: int = 1) -> dict:
    h = 6.0 if container["shape"] == "file" else 1.0   # the guitar is 3600 in area
    return {"model": {"gamma": GAMMA, "omega": 1.0, "b": 2.0, "alpha": 1.0, "eta": 2.72,
                      "mu": 0.52},
            "container": container, "mesh": {"h": h, "order": order},
            "initial": {"psi": "noise", "amplitude": 0.05, "seed": 1, "rho": "uniform"},
            "time": {"dt": 0.5, "t_end": 1.0},
            "output": {"folder": "unused", "save_every": 1.0}}


def _flat_spectrum(pde, k: int) -> np.ndarray:
    """The ``k`` leading eigenvalues of the flat state from the pencil (K, M) of ``pde``'s
    own mesh (the density's mass mode κ = 0 left out, as ``steady`` removes it)."""
    M, K = pde.mass_rho.scaled(1.0), pde.ops.K
    kappa = spla.eigsh(K, k=k + 4, M=M, sigma=-0.01, which="LM",
                       return_eigenvectors=False, tol=1e-12)
    kappa = np.sort(np.clip(kappa, 0.0, None))
    lp, lm = growth_rates(np.sqrt(kappa), pde.params)
    lam = np.concatenate([lp, lm, -pde.params.beta * kappa[1:]])
    return lam[np.lexsort((-lam.imag, -lam.real))][:k]


@pytest.mark.parametrize("kind,order", [(kind, 1) for kind in sorted(CONTAINERS)]
                         + [("disk", 2), ("annulus", 2), ("ellipse", 3), ("stadium", 4)])
def test_newton_finds_the_flat_state_and_its_spectrum_on_every_container(kind, order):
    """Newton from noise (|ψ| up to 0.15, ρ uniform) converges to ψ = 0, ρ = μ at the
    start's mass; its 6 leading eigenvalues equal the dispersion relation at the mesh's
    own κ to 1e-8 at orders 1–4, curved walls included (ARPACK's tolerance is 1e-12 on
    the shift-inverted problem; 1e-8 leaves room for the eigenvalues' conditioning, and
    a stiffness off by 0.1 % moves them by 5e-6 or more)."""
    sim = build(_case(CONTAINERS[kind], order))
    pde = sim.pde
    found = st.solve(pde, sim.state.U, sim.state.rho, eigs=6, pin=False)
    assert found.residual < 1e-10
    assert found.psi_abs_max < 1e-9
    assert np.ptp(found.rho) < 1e-9 * pde.params.mu
    assert found.mass == pytest.approx(float(pde.mass_rho @ np.ones(pde.n_nodes)
                                             @ sim.state.rho), rel=1e-12)
    expected = _flat_spectrum(pde, 6)
    assert np.max(np.abs(found.eigenvalues - expected)) < 1e-8
    assert found.eigenvalues[0].real < 0                   # below threshold: stable


@pytest.mark.parametrize("kind", ["annulus", "file", "sector"])
def test_continuation_follows_the_flat_state_to_threshold(kind, tmp_path):
    """``continue`` in γ from the flat state, on the kinds with holes, corners and a user
    .geo: every point is flat (|ψ| < 1e-9), and each point's leading eigenvalue is the
    dispersion relation's at that γ on the mesh's κ (to 1e-8, as above)."""
    from fem_granular.branch import at_parameter

    branch = continue_branch(_case(CONTAINERS[kind]), "model.gamma", to=GAMMA + 0.02,
                             ds=0.01, eigs=2, max_steps=4, pin=False)
    assert len(branch.points) >= 3
    for q in branch.points:
        assert np.hypot(q.U[0::2], q.U[1::2]).max() < 1e-9
        at = at_parameter(build(_case(CONTAINERS[kind])).pde, "gamma", q.parameter)
        assert abs(q.eigenvalues[0] - _flat_spectrum(at, 1)[0]) < 1e-8
