"""The model's shared pieces (fem_granular.model) against the equations written another way."""

import numpy as np
import pytest

from fem_granular.model import ModelParams, boltzmann_density, psi_linear_blocks, psi_symbol

P = ModelParams(gamma=1.8, omega=1.0, b=2.0, alpha=1.0, beta=1 / 2.78, mu=0.527)
ODD = ModelParams(gamma=0.7, omega=-1.3, b=-0.4, alpha=2.0, beta=0.5, mu=0.1)


@pytest.mark.parametrize("p", [P, ODD], ids=["fig2", "odd"])
@pytest.mark.parametrize("loss", [0.0, 0.527, 1.0])
def test_symbol_is_the_complex_equation_on_a_fourier_mode(p, loss):
    # the linear part in complex form, gamma conj(psi) - (1 + loss - i omega) psi
    # - (1 + i b) k^2 psi, on psi e^{ikx}; the real 2x2 symbol on (Re psi, Im psi) must give
    # its real and imaginary parts. Both sides are a few products of O(1) numbers: agreement
    # to 1e-14 is rounding.
    rng = np.random.default_rng(3)
    for k in (0.0, 0.31, 1.0, 2.5):
        psi = complex(*rng.standard_normal(2))
        rhs = (p.gamma * np.conj(psi) - (1 + loss - 1j * p.omega) * psi
               - (1 + 1j * p.b) * k**2 * psi)
        L = psi_symbol(p, k, loss)
        assert np.allclose(L @ [psi.real, psi.imag], [rhs.real, rhs.imag], rtol=0, atol=1e-14)


def test_symbol_is_the_blocks_polynomial_and_broadcasts():
    B0, B2 = psi_linear_blocks(P, loss=0.25)
    k = np.array([[0.0, 0.5], [1.0, 2.0]])
    L = psi_symbol(P, k, loss=0.25)
    assert L.shape == (2, 2, 2, 2)
    for idx in np.ndindex(k.shape):
        assert np.array_equal(L[idx], B0 + k[idx] ** 2 * B2)


def test_boltzmann_density_carries_no_flux():
    # alpha rho q' + beta rho' = 0 for rho = rho0 exp(-(alpha/beta) q): checked with central
    # differences on q = A sin^2 x, whose error is h^2/6 |rho'''| <~ 1e-7 at h = 1e-3
    x = np.linspace(0.0, 3.0, 3001)
    h = x[1] - x[0]
    q = 0.8 * np.sin(x) ** 2
    rho = boltzmann_density(q, P.eta, 0.527)
    flux = P.alpha * rho * np.gradient(q, h) + P.beta * np.gradient(rho, h)
    assert np.max(np.abs(flux[1:-1])) < 1e-6
    assert boltzmann_density(0.0, P.eta) == 1.0  # the bare Boltzmann factor
