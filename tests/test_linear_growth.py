r"""Growth rates of exact Neumann eigenmodes against the dispersion relation.

A mode :math:`\phi_k` seeded at amplitude 1e-6 with the phase of the growing eigenvector
stays linear (the cubic and coupling terms are ~1e-12 of the linear ones), so its norm
grows as :math:`e^{\lambda_+(k) t}`. The P1 lumped-mass Laplacian has eigenvalue
:math:`k_h^2 = k^2 (1 + C (kh)^2)` for the interpolated mode, with :math:`|C| \approx 1/17`
measured here on unstructured meshes (1/12 on a uniform 1D grid). The tolerance is the
change of :math:`\lambda_+` under :math:`\delta(k^2) = k^2 (kh)^2/6`, about three times
that, plus 1e-4 for the time error and the non-eigenvector content of the interpolant.
"""

import numpy as np
import pytest
from conftest import make_case

from fem_granular.case import parse_case
from fem_granular.controller import Tracker, integrate
from fem_granular.initial import eigenmode_shape, eigenmode_wavenumber
from fem_granular.simulation import build
from fem_granular.theory import growth_rate, neutral_gamma, threshold

T1, T2, DT = 2.0, 22.0, 0.05


def measured_growth(container: dict, mode: tuple[int, int], h: float, gamma: float):
    """(measured rate, theory at the exact k, theory at the discrete k_h, k, model)."""
    case = parse_case(make_case(
        container, h, dt=DT, t_end=T2, gamma=gamma,
        initial={"psi": "eigenmode", "mode": list(mode), "amplitude": 1e-6, "rho": "uniform"}))
    sim = build(case)
    norms = {}

    def record(s):
        norms[s.step] = np.sqrt(sim.ops.m @ (s.u**2 + s.v**2))

    integrate(sim.stepper, sim.state, sim.n_steps, [Tracker(round(T1 / DT), record)])
    rate = np.log(norms[sim.n_steps] / norms[round(T1 / DT)]) / (T2 - T1)
    f = eigenmode_shape(case.container, mode, sim.ops.points)
    k = eigenmode_wavenumber(case.container, mode)
    k_h = np.sqrt(f @ (sim.ops.K @ f) / (sim.ops.m @ (f * f)))
    return rate, float(growth_rate(k, case.model)), float(growth_rate(k_h, case.model)), k


def space_tolerance(k: float, h: float, model_gamma: float) -> float:
    p = parse_case(make_case({"shape": "disk", "radius": 10.0}, 1.0, dt=1.0, t_end=1.0,
                             initial={"psi": "flat"}, gamma=model_gamma)).model
    dk2 = k**2 * (k * h) ** 2 / 6
    lam = [float(growth_rate(np.sqrt(k**2 + s * dk2), p)) for s in (-1, 1)]
    return max(abs(x - float(growth_rate(k, p))) for x in lam) + 1e-4


def _neutral(container, mode):
    c = parse_case(make_case(container, 1.0, dt=1.0, t_end=1.0, initial={"psi": "flat"}))
    return float(neutral_gamma(eigenmode_wavenumber(c.container, mode), c.model))


MODES = [
    ({"shape": "rectangle", "lx": 20.0, "ly": 15.0}, (3, 2)),   # cos(3 pi x/20) cos(2 pi y/15)
    ({"shape": "disk", "radius": 15.0}, (0, 2)),                 # J_0(k r), kR = 7.0156
    ({"shape": "disk", "radius": 15.0}, (2, 2)),                 # J_2(k r) cos(2 theta)
]


@pytest.mark.parametrize("container,mode", MODES, ids=["rect-cos32", "disk-J0", "disk-J2cos2"])
@pytest.mark.parametrize("dgamma", [-0.03, 0.03], ids=["decaying", "growing"])
def test_eigenmode_growth_matches_dispersion_relation(container, mode, dgamma):
    gamma = _neutral(container, mode) + dgamma
    rate, theory, theory_h, k = measured_growth(container, mode, 0.5, gamma)
    assert np.sign(rate) == np.sign(dgamma)
    assert abs(rate - theory) < space_tolerance(k, 0.5, gamma)
    # Against the discrete wavenumber only the time error and the O(h^2) non-eigenvector
    # part of the interpolant remain: measured below 7e-6 at h = 0.5.
    assert abs(rate - theory_h) < 5e-5


@pytest.mark.parametrize("dgamma", [-0.02, 0.02], ids=["below-gamma_c", "above-gamma_c"])
def test_sign_of_growth_across_gamma_c(dgamma):
    """On a disk of radius 20 the J_0 mode kR = 7.0156 sits at k = 0.351, next to
    k_c = 0.308: it decays just below gamma_c and grows just above."""
    container, mode = {"shape": "disk", "radius": 20.0}, (0, 2)
    p = parse_case(make_case(container, 1.0, dt=1.0, t_end=1.0, initial={"psi": "flat"})).model
    gamma = threshold(p).gamma_c + dgamma
    rate, theory, _, k = measured_growth(container, mode, 0.7, gamma)
    assert np.sign(rate) == np.sign(theory) == np.sign(dgamma)
    assert abs(rate - theory) < space_tolerance(k, 0.7, gamma)


def test_growth_rate_error_falls_as_h_squared():
    container, mode = MODES[0]
    gamma = _neutral(container, mode) + 0.03
    errors = [abs(np.subtract(*measured_growth(container, mode, h, gamma)[:2])) for h in (1.0, 0.5)]
    # P1 eigenvalues converge at O(h^2): the ratio is 4 in the limit, 3.84 measured.
    assert np.log2(errors[0] / errors[1]) > 1.7
