"""Self-checks of the cosine pseudo-spectral solver of the benchmark (benchmarks/spectral.py).

The two benchmark modules are loaded by path (benchmarks/ is not a package); the thread
variables vs_pypde.py sets on import are restored afterwards, so the rest of the suite runs
as before.
"""

import importlib.util
import math
import os
import sys
from pathlib import Path
from unittest import mock

import numpy as np
import pytest
from scipy import fft

from fem_granular.model import ModelParams
from fem_granular.theory import growth_rate, unstable_phase

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


def _load(name: str):
    spec = importlib.util.spec_from_file_location(name, BENCH / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module          # vs_pypde imports spectral by name
    spec.loader.exec_module(module)
    return module


with mock.patch.dict(os.environ):
    spectral = _load("spectral")
    vs_pypde = _load("vs_pypde")

L = 40.0
FIG2 = ModelParams(gamma=1.8, omega=1.0, b=2.0, alpha=1.0, beta=1 / 2.78, mu=0.527)


def _nodes(sp):
    x, y = np.meshgrid(sp.x, sp.x, indexing="ij")
    return x + L / 2, y + L / 2                 # x', y' in [0, L]


def _oscillon_seed(sp, amplitude=1.5):
    x, y = np.meshgrid(sp.x, sp.x, indexing="ij")
    psi = amplitude * np.exp(0.3j) * np.exp(-(x**2 + y**2) / 16)
    g = np.exp(-2.78 * np.abs(psi) ** 2)
    return sp.coefficients(psi, g * (0.527 / sp.mean(g)))


# ------------------------------------------------------------------ (b) the operators


def test_dst1_is_the_derivative_of_dct1():
    """d/dx of cos(m pi x'/L) cos(l pi y'/L) on the interior x nodes, from its DCT-I
    coefficients through DST-I, is -(m pi/L) sin(m pi x'/L) cos(l pi y'/L) to round-off;
    DST-II on the same data (another kernel) is not, so the type matters."""
    sp = spectral.Spectral(FIG2, 32, L)
    xp, yp = _nodes(sp)
    for m, j in ((1, 0), (5, 3), (31, 7)):
        kx, ky = m * np.pi / L, j * np.pi / L
        f = np.cos(kx * xp) * np.cos(ky * yp)
        fx = -kx * np.sin(kx * xp) * np.cos(ky * yp)
        fy = -ky * np.cos(kx * xp) * np.sin(ky * yp)
        got = sp.gradient(fft.dctn(f, type=1))
        assert np.abs(got[0] - fx[1:-1]).max() < 1e-13 * kx
        assert np.abs(got[1] - fy.T[1:-1]).max() < 1e-13 * kx
    c = fft.dctn(np.cos(5 * np.pi * xp / L), type=1)
    wrong = fft.idst(fft.idct(-sp.k[1:-1, None] * c[1:-1], type=1, axis=1), type=2, axis=0)
    assert np.abs(wrong - (-(5 * np.pi / L) * np.sin(5 * np.pi * xp / L))[1:-1]).max() > 1e-2


def test_drift_matches_a_closed_form_case():
    """div(rho grad q) for q = A cos(3 pi x'/L) cos(2 pi y'/L) and rho = c0 + c1 cos(4 pi
    x'/L) cos(pi y'/L): rho Lap q + grad rho . grad q in closed form. All products have
    wavenumbers below the grid's (7 < 32), so the spectral result is exact to round-off:
    1e-12 relative is a few hundred ulps of the largest term."""
    sp = spectral.Spectral(FIG2, 32, L)
    xp, yp = _nodes(sp)
    A, c0, c1 = 0.7, 0.6, 0.2
    p, r, s = 3 * np.pi / L, 2 * np.pi / L, 4 * np.pi / L
    t = np.pi / L
    q = A * np.cos(p * xp) * np.cos(r * yp)
    rho = c0 + c1 * np.cos(s * xp) * np.cos(t * yp)
    rho_x, rho_y = (-c1 * s * np.sin(s * xp) * np.cos(t * yp),
                    -c1 * t * np.cos(s * xp) * np.sin(t * yp))
    q_x, q_y = -A * p * np.sin(p * xp) * np.cos(r * yp), -A * r * np.cos(p * xp) * np.sin(r * yp)
    exact = rho * (-(p**2 + r**2) * q) + rho_x * q_x + rho_y * q_y
    got = fft.idctn(sp.drift(fft.dctn(q, type=1), rho), type=1)
    assert np.abs(got - exact).max() < 1e-12 * np.abs(exact).max()


def test_matrix_functions_against_the_augmented_exponential():
    """phi_0..phi_3(hM) per mode against scipy's expm of the augmented block matrix
    (Al-Mohy & Higham), including the modes where the two eigenvalues nearly meet (the
    contour branch): to 1e-13, a few ulps of phi_0 = e^{hM} of norm up to ~1."""
    from scipy.linalg import expm

    sp = spectral.Spectral(FIG2, 16, L)        # 289 modes, 35 of them near-degenerate at h
    h = 0.5

    def per_mode(block):                        # (2, 2, n+1, n+1) -> (modes, 2, 2)
        return np.moveaxis(block, (0, 1), (-2, -1)).reshape(-1, 2, 2)

    w = np.zeros(((sp.n + 1) ** 2, 8, 8))
    w[:, :2, :2] = h * per_mode(sp.linear.block)
    for i in range(3):
        w[:, 2 * i:2 * i + 2, 2 * i + 2:2 * i + 4] = np.eye(2)
    b = sp.b
    near = (np.abs(h * np.sqrt((b[0, 0] ** 2 + b[0, 1] * b[1, 0]).astype(complex)))
            < 0.5).ravel()
    assert near.sum() > 10
    pick = near | (np.arange(near.size) % 5 == 0)          # every near mode, a fifth of the rest
    e = expm(w[pick])
    for j in range(4):
        f = sp.function(j, h)
        assert np.abs(per_mode(f.block)[pick] - e[:, :2, 2 * j:2 * j + 2]).max() < 1e-13
        assert np.allclose(f.density, spectral.phi(j, h * sp.diffusion).real)


# ------------------------------------------------------------- (a) mass, (c) growth


@pytest.mark.parametrize("scheme", spectral.SBDF_SCHEMES + spectral.ETD_SCHEMES)
def test_mass_is_conserved_to_round_off(scheme):
    """1000 steps of a strongly drifting state (|psi|^2 = 2.25 at the peak, alpha = 4: the
    density moves by tens of percent). The (0,0) coefficient of the drift is zero by
    construction, so the mass changes only by the rounding of the step's own arithmetic on
    that coefficient (a history sum and a division for SBDF, exactly nothing for ETD): at
    most a few ulps per step, so 1000 steps stay below 1e-13 even if every rounding went the
    same way (a random walk gives ~1e-14; measured here: exactly 0 for all six schemes).
    The same operator in pointwise form, rho Lap q + grad rho . grad q on the nodes, drifts
    by 5e-4 in this run (checked by hand when this test was written)."""
    p = ModelParams(gamma=1.8, omega=1.0, b=2.0, alpha=4.0, beta=4.0 / 2.78, mu=0.527)
    sp = spectral.Spectral(p, 16, L)
    y0 = _oscillon_seed(sp)
    out = spectral.integrate(sp, y0, scheme, 0.02, 1000)
    assert out.ok
    rho0, rho1 = sp.fields(y0)[1], sp.fields(out.y)[1]
    assert np.abs(rho1 - rho0).max() > 0.1 * rho0.max()          # it did drift
    assert abs(sp.mass(out.y) / sp.mass(y0) - 1.0) < 1e-13
    assert abs(sp.mass(y0) / (0.527 * L * L) - 1.0) < 1e-14      # trapezoidal mean mu


@pytest.mark.parametrize("mode", [(4, 0), (3, 2), (0, 5)])
@pytest.mark.parametrize("scheme", spectral.ETD_SCHEMES)
def test_one_cosine_mode_grows_at_lambda_plus(mode, scheme):
    """An exact Neumann mode cos(m pi x'/L) cos(l pi y'/L) at amplitude 1e-9 on its growing
    eigenvector, rho = mu and shift s = mu: the explicit part is then 1e-18 of the linear
    one, the ETD schemes take the linear part exactly, and a cosine mode has no spatial
    error, so the measured rate matches lambda_+(k) to round-off (measured <= 3e-16; 1e-10
    asserted) even at dt = 2."""
    p = ModelParams(gamma=1.863, omega=1.0, b=2.0, alpha=1.0, beta=1 / 2.78, mu=0.527)
    sp = spectral.Spectral(p, 24, L, shift=p.mu)
    xp, yp = _nodes(sp)
    k = math.hypot(mode[0] * np.pi / L, mode[1] * np.pi / L)
    psi = 1e-9 * np.exp(1j * unstable_phase(k, p)) * (np.cos(mode[0] * np.pi * xp / L)
                                                        * np.cos(mode[1] * np.pi * yp / L))
    y0 = sp.coefficients(psi, np.full_like(xp, p.mu))
    t, dt = 40.0, 2.0
    out = spectral.integrate(sp, y0, scheme, dt, round(t / dt))
    rate = math.log(out.y[0][mode] / y0[0][mode]) / t
    assert abs(rate - growth_rate(k, p)) < 1e-10
    assert abs(math.log(out.y[1][mode] / y0[1][mode]) / t - growth_rate(k, p)) < 1e-10


# ----------------------------------------------------------------------- (d) order


@pytest.fixture(scope="module")
def order_problem():
    """The oscillon seed on a 24^2 grid to t = 2, and its ETDRK4 solution at dt = 1/160
    (error ~5e-13 from ETDRK4's own dt^4 rate, below 1e-3 of every error compared)."""
    sp = spectral.Spectral(FIG2, 24, L)
    y0 = _oscillon_seed(sp)
    return sp, y0, spectral.integrate(sp, y0, "etdrk4", 2.0 / 320, 320).y


@pytest.mark.parametrize("scheme", spectral.SBDF_SCHEMES + spectral.ETD_SCHEMES)
def test_time_order(scheme, order_problem):
    """A strongly nonlinear short run (the seed's density and amplitude rearrange): the
    error at t = 2 falls as dt^order between the two finest steps, slope within 0.2. SBDF4
    needs smaller steps than the others to reach its asymptotic rate (its start-up by
    ARS(4,4,3) has local error dt^4, and its error constant is large)."""
    sp, y0, ref = order_problem
    steps = (160, 320) if scheme == "sbdf4" else (40, 80)
    err = [np.abs(spectral.integrate(sp, y0, scheme, 2.0 / k, k).y - ref).max() for k in steps]
    slope = math.log2(err[0] / err[1])
    assert abs(slope - spectral.ORDER[scheme]) < 0.2, (err, slope)


# ------------------------------------------------------------------ (e) references


@pytest.mark.parametrize(("task", "n", "dt", "shift"), [("mode", 32, 0.25, 0.527),
                                                        ("oscillon", 40, 0.25, 1.0)])
def test_converged_values_match_the_benchmark_references(task, n, dt, shift):
    """|psi(0)| at t_end of each benchmark task, ETDRK4 on a grid whose spatial error is
    below 1e-8 (on the oscillon n = 40, 48 and 64 agree to 4e-9) at a dt whose time error is
    2e-7 or less (oscillon: dt/4 moves it by 1.9e-7; mode: by 1e-9), against the published
    references of vs_pypde.py within their stated relative error REFERENCE_ERROR (1e-6).
    Measured: mode -7e-8, oscillon -4.6e-7 (converged in dt, -6.5e-7: the published
    reference is that much high; py-pde's extrapolation was 3.7e-7 high)."""
    r = vs_pypde.run_spectral(task, n, "etdrk4", dt, shift)
    assert r.ok
    ref = vs_pypde.REFERENCE[task]
    assert abs(r.psi0 / ref - 1.0) < vs_pypde.REFERENCE_ERROR
    assert r.mass_err < 1e-13
