r"""An exponential integrator of fem-granular's linear part, against SBDF at matched accuracy.

Does treating the linear part exactly lift the step at matched accuracy? fem-granular's
semi-discrete system (``fem_granular.pde``) is :math:`M\dot y = L y + F(y)`, and its
linear part is diagonal in the discrete eigenbasis of the pencil :math:`(K, M)`:
:math:`K\Phi = M\Phi\,\mathrm{diag}(\kappa)`, :math:`\Phi^T M \Phi = I`. With
:math:`y = \Phi c` per field, :math:`L_\psi = M\otimes B_0 + K\otimes B_2` becomes one real
2x2 block :math:`B_0 + \kappa_i B_2` per mode on :math:`(c_u, c_v)_i` and
:math:`-\beta K` the factor :math:`-\beta\kappa_i` on :math:`c_\rho`; the explicit terms
map as :math:`\Phi^T F` (F is already multiplied by the mass). So the phi-functions of
:math:`M^{-1}L` are the spectral code's closed-form 2x2 ones per mode
(:func:`spectral.matrix_function`, exact to round-off, no cancellation), and ETD2RK and
ETDRK4 are :class:`spectral.ExponentialSteps` on these coordinates.

Why the eigenbasis and not a rational approximation or ``expm_multiply``: on the grids the
benchmark chooses (10^3-10^4 unknowns per field) a dense :func:`scipy.linalg.eigh` is
affordable, and it is exact, which separates the question asked (the time error of an
exponential step at a given dt) from an approximation error. ``expm_multiply`` scales with
:math:`\|hM^{-1}L\|`, hundreds of matrix products a step at dt = 4 here; a rational
(contour) approximation needs one factorized complex 2N shifted matrix per pole, and the
spectrum of :math:`hM^{-1}L` lies in a sector of half-angle arctan(b) = 63 degrees about
the negative axis (the dispersion :math:`b\nabla^2`), which takes about a dozen poles.
The eigenbasis transforms cost O(N^2) a stage (dense products), so the CPU measured here
is that of this prototype; the cost a scalable rational version would have is bounded
below by the measured time of one complex 2N solve times the poles and stages
(:func:`pole_solve_time`), printed beside it.

    python benchmarks/exponential.py                    # both tasks, 10-20 CPU-minutes
    python benchmarks/exponential.py --task mode --grid 2 20 --shifts 0.527

Each line: scheme, shift, dt, the error of |psi(0)| at the final time against the
benchmark's published reference (``vs_pypde.REFERENCE``), the mass drift, and CPU seconds
per unit simulated time of the steps (the eigendecomposition is printed apart, as the
analogue of SBDF's factorization, which SBDF's time includes). Then, per threshold 1e-3
and 1e-4, the largest passing dt of each exponential scheme against the best SBDF/shift
setting on the same grid (``vs_pypde.fem_best``).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np
import scipy.linalg
import scipy.sparse as sp
import spectral  # noqa: E402  (benchmarks/, beside this script)
import vs_pypde as vp  # noqa: E402  (sets the thread variables: one thread)
from scipy.sparse.linalg import splu

import fem_granular as fg

#: the grid compared per task, (order, n): 49^2 nodes, whose space error is below 1e-4
#: (P2 on 20 x 20 squares has 6.9e-4 on the mode task, measured here), so that the time
#: error decides both thresholds; P2 on 24 x 24 is the oscillon's 1e-3 and 1e-4 choice
GRIDS = {"mode": ((3, 16),), "oscillon": ((2, 24),)}
#: the steps tried, large to small (each divides the task's t_end)
DTS = {"mode": (25.0, 20.0, 10.0, 5.0, 4.0, 2.5, 2.0, 1.25, 1.0, 0.5, 0.25),
       "oscillon": (40.0, 25.0, 20.0, 10.0, 8.0, 5.0, 4.0, 2.5, 2.0, 1.0, 0.5)}
SCHEMES = ("etd2", "etdrk4")
#: the implicit shifts per task: the growth task's mu (its explicit remainder vanishes in
#: the linear regime) and 1; the oscillon's 1 and 2 (SBDF2's best, benchmarks/shifts.py)
SHIFTS = {"mode": (vp.MU, 1.0), "oscillon": (1.0, 2.0)}
THRESHOLDS = (1e-3, 1e-4)


class ModalFEM(spectral.ExponentialSteps):
    """fem-granular's semi-discrete model in the eigenbasis of its pencil (K, M).

    Parameters
    ----------
    pde
        The semi-discrete model (``fem_granular.pde.TsimringAranson``, any order).
    explicit
        The explicit terms ``(U, rho) -> (F_psi, F_rho)``, mass-multiplied (default: the
        model's). The linear self-check passes zeros.

    Attributes
    ----------
    eig_cpu
        CPU seconds of the dense eigendecomposition.
    """

    def __init__(self, pde, explicit=None) -> None:
        self.pde = pde
        self._explicit = explicit or pde.explicit
        c0 = time.process_time()
        M = pde.mass_rho.scaled(1.0).toarray()
        kappa, self.phi = scipy.linalg.eigh(pde.ops.K.toarray(), M)
        self.eig_cpu = time.process_time() - c0
        self.phi_t = np.ascontiguousarray(self.phi.T)
        self._mass = M
        B0, B2 = pde.psi_blocks()
        block = B0[:, :, None] + kappa[None, None, :] * B2[:, :, None]
        self.trace_half = 0.5 * (block[0, 0] + block[1, 1])
        self.b = block - self.trace_half * np.eye(2)[:, :, None]
        self.diffusion = -pde.params.beta * kappa
        self.kappa = kappa
        self._functions = {}
        self.evaluations = 0

    def modal(self, U: np.ndarray, rho: np.ndarray) -> np.ndarray:
        """The mode coordinates (3, N) of the nodal ``U`` (interleaved) and ``rho``."""
        fields = np.column_stack([U[0::2], U[1::2], rho])
        return (self.phi_t @ (self._mass @ fields)).T

    def nodal(self, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nodal ``U`` (interleaved) and ``rho`` of the mode coordinates ``y``."""
        f = self.phi @ y.T
        return f[:, :2].ravel(), f[:, 2].copy()

    def explicit(self, y: np.ndarray) -> np.ndarray:
        r""":math:`\Phi^T F` at ``y``."""
        self.evaluations += 1
        U, rho = self.nodal(y)
        F_psi, F_rho = self._explicit(U, rho)
        F = np.column_stack([F_psi[0::2], F_psi[1::2], F_rho])
        return (self.phi_t @ F).T


def simulation(task: str, n: int, order: int, shift: float):
    """fem-granular's model and initial state for ``task`` on the benchmark's structured
    mesh n at ``order`` (``vs_pypde.our_case``; the scheme and dt there are unused)."""
    case = vp.our_case(task, n, 1.0, vp.T_END[task], shift, None, order=order)
    return fg.build(case, mesh=vp.structured_mesh(n))


def run_etd(task: str, n: int, modal: ModalFEM, sim, scheme: str, dt: float) -> vp.Result:
    """One exponential run of ``task`` on the mesh n from the simulation's initial state
    (its error is filled in by ``vp.record``). The phi-functions are computed in the run
    (its first step), the eigendecomposition is not (``setup``). The model's guard runs
    every 10 steps and at the end, on the nodal fields."""
    t_end = vp.T_END[task]
    n_steps = round(t_end / dt)
    one = {"etd2": modal.etd2, "etdrk4": modal.etdrk4}[scheme]
    modal._functions.clear()
    centre = int(np.argmin(np.hypot(*sim.mesh.points.T)))
    w0, c0 = time.perf_counter(), time.process_time()
    y, ok, note, step = modal.modal(sim.state.U, sim.state.rho), True, "", 0
    with np.errstate(over="ignore", invalid="ignore"):     # a blow-up is caught below
        for step in range(1, n_steps + 1):
            y = one(y, dt)
            if step % 10 == 0 or step == n_steps:
                reason = sim.pde.check(*modal.nodal(y))
                if reason:
                    ok, note = False, f"stopped at step {step}: {reason}"
                    break
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    U, rho = modal.nodal(y)
    psi0 = float(np.hypot(U[2 * centre], U[2 * centre + 1])) if ok else float("nan")
    mass = abs(sim.ops.integral(rho) / (vp.MU * vp.L * vp.L) - 1.0)
    order = sim.case.mesh.order
    return vp.Result("exponential", task, n, f"P{order} {scheme.upper()} s={sim.pde.shift:g} "
                     f"dt={dt:g}", t_end, wall, cpu, psi0, mass, step, modal.eig_cpu, ok,
                     note, extra=dict(scheme=scheme, dt=dt, shift=sim.pde.shift, order=order))


def pole_solve_time(sim, z: complex = 1.0 + 1.0j, repeats: int = 5) -> float:
    r"""CPU seconds of one solve with the factorized complex 2N matrix
    :math:`z M - L_\psi` (one pole of a rational approximation at dt = 1): the least
    cost of a pole's resolvent."""
    pde = sim.pde
    A = sp.kron(pde.mass_rho.scaled(1.0), z * np.eye(2)) - pde.linear_psi()
    lu = splu(sp.csc_matrix(A, dtype=complex))
    b = np.ones(A.shape[0], dtype=complex)
    c0 = time.process_time()
    for _ in range(repeats):
        lu.solve(b)
    return (time.process_time() - c0) / repeats


def linear_check(order: int = 2, n: int = 6, scheme: str = "etd2", dt: float = 2.5,
                 t_end: float = 100.0) -> tuple[float, float]:
    r"""The self-check on the linear problem (explicit terms zero), on the mode task's
    model: relative max errors of the exponential steps to ``t_end`` (1) from an exact
    discrete Neumann eigenmode (:func:`scipy.sparse.linalg.eigsh` of (K, M) nearest
    :math:`(4\pi/L)^2`, times the growing eigenvector of its 2x2 block), against
    :math:`e^{\lambda_+ t}` times it; (2) from a random state, against
    :func:`scipy.linalg.expm` of the dense :math:`tM^{-1}L` (the ρ part too). Both are
    round-off when the transforms and the 2x2 phi-functions are right."""
    from scipy.sparse.linalg import eigsh

    sim = simulation("mode", n, order, 1.0)
    pde = sim.pde
    modal = ModalFEM(pde, explicit=lambda U, rho: (0.0 * U, 0.0 * rho))
    M = pde.mass_rho.scaled(1.0)
    kappa, vec = eigsh(pde.ops.K, k=1, M=M, sigma=vp.K_MODE**2)
    B0, B2 = pde.psi_blocks()
    lam, e = np.linalg.eig(B0 + kappa[0] * B2)
    k = int(np.argmax(lam.real))
    U0 = np.kron(vec[:, 0] / np.abs(vec[:, 0]).max(), e[:, k].real)
    rho0 = np.full(pde.n_nodes, vp.MU)
    one = {"etd2": modal.etd2, "etdrk4": modal.etdrk4}[scheme]

    def evolve(U, rho):
        y = modal.modal(U, rho)
        for _ in range(round(t_end / dt)):
            y = one(y, dt)
        return modal.nodal(y)

    U, rho = evolve(U0, rho0)
    exact = np.exp(lam[k].real * t_end) * U0
    mode_err = float(np.abs(U - exact).max() / np.abs(exact).max())
    rng = np.random.default_rng(3)
    U1, rho1 = rng.standard_normal(U0.shape), rng.standard_normal(rho0.shape)
    U, rho = evolve(U1, rho1)
    Mi = np.linalg.inv(M.toarray())
    U_ex = scipy.linalg.expm(t_end * np.kron(Mi, np.eye(2)) @ pde.linear_psi().toarray()) @ U1
    rho_ex = scipy.linalg.expm(t_end * Mi @ pde.linear_rho().toarray()) @ rho1
    expm_err = max(np.abs(U - U_ex).max() / np.abs(U_ex).max(),
                   np.abs(rho - rho_ex).max() / np.abs(rho_ex).max())
    return mode_err, float(expm_err)


def sweep(task: str, order: int, n: int, shifts: tuple[float, ...]) -> list[vp.Result]:
    """Every (scheme, shift, dt) of the exponential integrator on one grid; each shift
    needs its own blocks, the eigendecomposition is shared."""
    ref = vp.REFERENCE[task]
    results, basis = [], None
    for shift in shifts:
        sim = simulation(task, n, order, shift)
        modal = ModalFEM(sim.pde)
        if basis is None:
            basis = modal
            vp.say(f"  P{order} n={n}: {sim.ops.n_nodes} unknowns per field, eigendecomposition "
                   f"{modal.eig_cpu:.1f} CPU-s, one complex 2N pole solve "
                   f"{1e3 * pole_solve_time(sim):.2f} CPU-ms")
        for scheme in SCHEMES:
            for dt in DTS[task]:
                r = vp.record(run_etd(task, n, modal, sim, scheme, dt), ref)
                results.append(r)
                if r.ok and r.err <= 0.1 * min(THRESHOLDS):    # smaller steps: dearer
                    break
    return results


def verdict(task: str, order: int, n: int, results: list[vp.Result]) -> None:
    """Per threshold: each exponential scheme's largest passing dt (its cheapest run) and
    the best SBDF setting on the same grid (``vs_pypde.fem_best``, shifts of the task)."""
    ref = vp.REFERENCE[task]
    for thr in THRESHOLDS:
        sbdf = vp.fem_best(task, n, thr, ref, 1, order)
        for scheme in SCHEMES:
            ok = [r for r in results if r.extra["scheme"] == scheme and r.ok and r.err <= thr]
            best = min(ok, key=lambda r: r.cpu_per, default=None)
            line = (f"{best.setting}: err {best.err:.2e}, {best.cpu_per:.4g} CPU-s/t"
                    if best else "none passed")
            vp.say(f"  {task} P{order} n={n} threshold {thr:g}: {scheme} {line}")
        vp.say(f"  {task} P{order} n={n} threshold {thr:g}: SBDF best "
               + (f"{sbdf.setting}: err {sbdf.err:.2e}, {sbdf.cpu_per:.4g} CPU-s/t"
                  if sbdf else "none passed"))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--task", choices=sorted(GRIDS), nargs="+", default=sorted(GRIDS))
    ap.add_argument("--grid", type=int, nargs=2, metavar=("ORDER", "N"), default=None,
                    help="one grid (element order, squares per side) instead of GRIDS")
    ap.add_argument("--shifts", type=float, nargs="+", default=None,
                    help="the implicit shifts swept (default: SHIFTS of the task)")
    args = ap.parse_args(argv)
    vp.say(f"# exponential integrator (eigenbasis ETD2RK/ETDRK4) against SBDF; "
           f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, {vp._cpu_model()}, "
           f"load {os.getloadavg()[0]:.1f}")
    for scheme in SCHEMES:
        mode_err, expm_err = linear_check(scheme=scheme)
        vp.say(f"self-check, linear problem, {scheme} dt = 2.5 to t = 100 (P2, 6x6): eigenmode "
               f"growth {mode_err:.1e}, against expm {expm_err:.1e} (relative max)")
    for task in args.task:
        for order, n in ([tuple(args.grid)] if args.grid else GRIDS[task]):
            vp.say(f"\n## {task}, P{order} on {n}x{n} squares")
            verdict(task, order, n, sweep(task, order, n, args.shifts or SHIFTS[task]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
