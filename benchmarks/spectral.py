r"""A cosine pseudo-spectral solver of the Tsimring-Aranson model on the square, no-flux walls.

The third tool of ``benchmarks/vs_pypde.py``: the model of ``docs/model.md`` (its real form,
section 2) on [-L/2, L/2]^2, single-threaded, numpy and :mod:`scipy.fft` only.

Space
    The unknowns are the (n+1)^2 nodes :math:`x_j = -L/2 + jL/n` of the grid fem-granular's
    structured mesh uses. ``dctn(type=1)`` in both directions maps nodal values to the
    coefficients of :math:`\cos(m\pi x'/L)\cos(l\pi y'/L)`, :math:`x' = x + L/2`, the
    Neumann eigenfunctions, so every field satisfies :math:`n\cdot\nabla = 0` at the walls.
    The state is kept as coefficients (unnormalized DCT-I, :func:`scipy.fft.dctn`);
    :math:`\nabla^2` is :math:`-k^2` on each.
Drift
    :math:`\alpha\nabla\cdot(\rho\nabla q)`, :math:`q = |\psi|^2`, by DCT-I/DST-I pairs. The
    derivative of a cosine series :math:`\sum_m c_m\cos(m\pi x'/L)` is the sine series
    :math:`-\sum_m (m\pi/L)c_m\sin(m\pi x'/L)`; on the nodes it vanishes at both walls and
    :math:`\sin(m\pi j/n)`, :math:`j, m = 1 \dots n-1`, is exactly the DST-I of the
    n - 1 interior nodes (scipy's DST-I of length N has the kernel
    :math:`\sin(\pi(j+1)(k+1)/(N+1))`, N + 1 = n), with the same normalization as DCT-I:
    with coefficients ``C`` from ``dctn(type=1)``, ``idst(-k_m C_m, type=1)`` are the nodal
    values of the derivative. The flux :math:`F = \rho\,\partial_x q` is a product on the
    interior nodes (zero at the walls, where :math:`\partial_x q = 0`); ``dst(type=1)``
    gives its sine coefficients :math:`S_m` and :math:`\partial_x F` has the cosine
    coefficients :math:`k_m S_m` for m = 1 .. n-1 and none for m = 0 or n. So the (0,0)
    coefficient of the divergence is zero by construction, and the mass, the (0,0)
    coefficient of :math:`\rho` (the trapezoidal rule on the nodes, :meth:`Spectral.mass`),
    changes only by round-off in the step's arithmetic. Products are not de-aliased.
Time
    The linear part of :math:`\psi` is one real 2x2 block per cosine mode,
    :math:`M_k = ` :func:`fem_granular.model.psi_symbol` at the loss ``shift`` (the implicit
    shift s: :math:`-s\psi` in :math:`M`, :math:`-(|\psi|^2 + \rho - s)\psi` explicit, as in
    fem-granular), and :math:`-\beta k^2` for :math:`\rho`; the drift is explicit.

    - ``sbdf1`` ... ``sbdf4``: the IMEX multistep schemes of :mod:`fem_granular.schemes`,
      with their coefficients and their start-up (IMEX Euler, ARS(4,4,3)) read from there;
      each implicit solve is a closed-form 2x2 inverse per mode.
    - ``etd2`` (Cox-Matthews ETD2RK) and ``etdrk4`` (Cox-Matthews ETDRK4): the linear part
      exactly, through :math:`\varphi_j(hM_k)`. :math:`M = -aI + B` with B traceless, so
      :math:`B^2 = d^2 I` and :math:`f(hM) = \tfrac12(f(x_+) + f(x_-))I + h f[x_+, x_-]B`,
      :math:`x_\pm = h(-a \pm d)` the eigenvalues (:func:`matrix_function`). The divided
      difference is taken directly where :math:`|hd| \ge 1/2` and by a contour integral
      around :math:`-ha` (Kassam & Trefethen 2005) where the eigenvalues are close or equal
      (a Jordan block at :math:`\gamma^2 = c^2`); the scalar :math:`\varphi_j` use a Taylor
      series for :math:`|z| < 1` (:func:`phi`). No cancellation anywhere.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import fft

from fem_granular.model import ModelParams, psi_symbol
from fem_granular.schemes import SCHEMES, Tableau

#: The schemes, cheap to dear per step.
SBDF_SCHEMES = ("sbdf1", "sbdf2", "sbdf3", "sbdf4")
ETD_SCHEMES = ("etd2", "etdrk4")
ORDER = {"sbdf1": 1, "sbdf2": 2, "sbdf3": 3, "sbdf4": 4, "etd2": 2, "etdrk4": 4}
#: |psi| beyond this anywhere is a blow-up (the model's states have |psi| < 2).
BLOW_UP = 10.0
_TAYLOR_TERMS = 24          # phi_j Taylor series on |z| < 1: remainder < 1/24! ~ 2e-24
_CONTOUR_POINTS = 64        # radius 1 about poles within 1/2: error ~ 2^-64


# ------------------------------------------------------------------- matrix functions


def phi(j: int, z: np.ndarray) -> np.ndarray:
    r""":math:`\varphi_j(z) = \sum_k z^k/(k+j)!` (:math:`\varphi_0 = e^z`,
    :math:`\varphi_{j+1} = (\varphi_j - 1/j!)/z`), elementwise for complex ``z``, without
    cancellation: the Taylor series where :math:`|z| < 1`, the recurrence elsewhere."""
    z = np.asarray(z, dtype=complex)
    out = np.empty_like(z)
    small = np.abs(z) < 1.0
    zs = z[small]
    acc = np.full_like(zs, 1.0 / math.factorial(_TAYLOR_TERMS + j))
    for k in range(_TAYLOR_TERMS - 1, -1, -1):
        acc = acc * zs + 1.0 / math.factorial(k + j)
    out[small] = acc
    zl = z[~small]
    val = np.exp(zl)
    for i in range(j):
        val = (val - 1.0 / math.factorial(i)) / zl
    out[~small] = val
    return out


@dataclass(frozen=True)
class ModeOperator:
    """A linear map that acts mode by mode: the real 2x2 block ``block`` (shape
    (2, 2, n+1, n+1)) on (u, v) and the factor ``density`` on rho."""

    block: np.ndarray
    density: np.ndarray

    def __call__(self, y: np.ndarray) -> np.ndarray:
        a = self.block
        out = np.empty_like(y)
        out[0] = a[0, 0] * y[0] + a[0, 1] * y[1]
        out[1] = a[1, 0] * y[0] + a[1, 1] * y[1]
        out[2] = self.density * y[2]
        return out


def matrix_function(j: int, h: float, trace_half: np.ndarray, b: np.ndarray,
                    diffusion: np.ndarray) -> ModeOperator:
    r""":math:`\varphi_j(hM)` per mode, :math:`M = \text{trace\_half}\,I + B`, ``b`` the
    traceless B (shape (2, 2, ...), so :math:`B^2 = d^2 I`), and
    :math:`\varphi_j(h\,\text{diffusion})` for the density (``diffusion`` =
    :math:`-\beta k^2`)."""
    d = np.sqrt((b[0, 0] ** 2 + b[0, 1] * b[1, 0]).astype(complex))
    centre = h * trace_half.astype(complex)
    xp, xm = centre + h * d, centre - h * d
    fp, fm = phi(j, xp), phi(j, xm)
    divided = np.empty_like(fp)
    far = np.abs(h * d) >= 0.5
    divided[far] = (fp[far] - fm[far]) / (2.0 * h * d[far])
    near = ~far
    if near.any():
        theta = 2.0 * np.pi * (np.arange(_CONTOUR_POINTS) + 0.5) / _CONTOUR_POINTS
        w = np.exp(1j * theta)
        z = centre[near][:, None] + w
        integrand = phi(j, z) * w / ((z - xp[near][:, None]) * (z - xm[near][:, None]))
        divided[near] = integrand.mean(axis=1)
    scale, coupling = (0.5 * (fp + fm)).real, (h * divided).real
    block = coupling * b + scale * np.eye(2).reshape(2, 2, *(1,) * scale.ndim)
    return ModeOperator(block, phi(j, h * diffusion).real)


class ExponentialSteps:
    r"""Cox-Matthews ETD2RK and ETDRK4 steps for :math:`\dot y = A y + N(y)`, A acting mode
    by mode as a real 2x2 block on (u, v) and a factor on rho. A subclass gives the
    attributes ``trace_half``, ``b`` and ``diffusion`` of :func:`matrix_function` (per
    mode), an empty dict ``_functions`` and ``explicit(y)``, N in its mode coordinates
    (this module's cosine coefficients; fem-granular's discrete eigenbasis in
    ``benchmarks/exponential.py``)."""

    trace_half: np.ndarray
    b: np.ndarray
    diffusion: np.ndarray
    _functions: dict

    def explicit(self, y: np.ndarray) -> np.ndarray:
        """N(y) in the mode coordinates (the subclass's)."""
        raise NotImplementedError

    def function(self, j: int, h: float) -> ModeOperator:
        r""":math:`\varphi_j(hA)` (cached)."""
        key = (j, h)
        if key not in self._functions:
            self._functions[key] = matrix_function(j, h, self.trace_half, self.b,
                                                   self.diffusion)
        return self._functions[key]

    def etd2(self, y: np.ndarray, h: float) -> np.ndarray:
        """One Cox-Matthews ETD2RK step."""
        e, p1, p2 = (self.function(j, h) for j in (0, 1, 2))
        n0 = self.explicit(y)
        a = e(y) + h * p1(n0)
        return a + h * p2(self.explicit(a) - n0)

    def etdrk4(self, y: np.ndarray, h: float) -> np.ndarray:
        """One Cox-Matthews ETDRK4 step, in phi form: with N at y, a, b, c,
        y' = e^{hL} y + h[phi1 N_y + phi2 (-3 N_y + 2 N_a + 2 N_b - N_c)
        + 4 phi3 (N_y - N_a - N_b + N_c)], all at hL; the stages use e^{hL/2}, phi1(hL/2)."""
        e2, q1 = self.function(0, h / 2), self.function(1, h / 2)
        e, p1, p2, p3 = (self.function(j, h) for j in range(4))
        n0 = self.explicit(y)
        ey = e2(y)
        a = ey + 0.5 * h * q1(n0)
        na = self.explicit(a)
        nb = self.explicit(ey + 0.5 * h * q1(na))
        nc = self.explicit(e2(a) + 0.5 * h * q1(2.0 * nb - n0))
        return e(y) + h * (p1(n0) + p2(2.0 * (na + nb) - 3.0 * n0 - nc)
                           + 4.0 * p3(n0 - na - nb + nc))


# ------------------------------------------------------------------------- the solver


class Spectral(ExponentialSteps):
    """The model on the (n+1)^2-node cosine grid of the square of side ``length``.

    Parameters
    ----------
    p
        Model parameters.
    n
        Intervals per side (even, so that the centre is a node).
    length
        Side L of the square [-L/2, L/2]^2.
    shift
        The implicit shift s: :math:`-s\\psi` in the linear operator,
        :math:`-(|\\psi|^2 + \\rho - s)\\psi` explicit.
    """

    def __init__(self, p: ModelParams, n: int, length: float, shift: float = 1.0):
        if n < 2 or n % 2:
            raise ValueError(f"n must be even and >= 2, got {n}")
        self.p, self.n, self.length, self.shift = p, n, length, shift
        self.x = -length / 2 + np.arange(n + 1) * (length / n)
        self.k = np.pi * np.arange(n + 1) / length
        k2 = self.k[:, None] ** 2 + self.k[None, :] ** 2
        sym = np.moveaxis(psi_symbol(p, np.sqrt(k2), loss=shift), (-2, -1), (0, 1))
        self.trace_half = 0.5 * (sym[0, 0] + sym[1, 1])       # [[g - a, -c], [c, -g - a]]
        self.b = sym - self.trace_half * np.eye(2)[:, :, None, None]    # its traceless part
        self.diffusion = -p.beta * k2
        self.linear = ModeOperator(sym, self.diffusion)
        self._solvers: dict[tuple[float, float], ModeOperator] = {}
        self._functions: dict[tuple[int, float], ModeOperator] = {}
        self.evaluations = 0

    # -- transforms and fields

    def coefficients(self, psi: np.ndarray, rho: np.ndarray) -> np.ndarray:
        """The state (u, v, rho coefficients, shape (3, n+1, n+1)) of nodal ``psi``, ``rho``."""
        return fft.dctn(np.stack([psi.real, psi.imag, rho]), type=1, axes=(1, 2))

    def fields(self, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nodal ``psi`` (complex) and ``rho`` of the state ``y``."""
        u, v, r = fft.idctn(y, type=1, axes=(1, 2))
        return u + 1j * v, r

    def mean(self, f: np.ndarray) -> float:
        """The trapezoidal mean of nodal values over the square: the (0,0) DCT-I coefficient
        over :math:`(2n)^2`."""
        w = np.full(self.n + 1, 2.0)
        w[[0, -1]] = 1.0
        return float(w @ f @ w) / (2 * self.n) ** 2

    def mass(self, y: np.ndarray) -> float:
        r""":math:`\int\rho` by the trapezoidal rule: :math:`L^2` times the (0,0) coefficient
        over :math:`(2n)^2`."""
        return float(y[2, 0, 0]) * (self.length / (2 * self.n)) ** 2

    def centre(self, y: np.ndarray) -> float:
        """|psi| at the centre node."""
        c = self.n // 2
        return float(abs(self.fields(y)[0][c, c]))

    def gradient(self, c: np.ndarray) -> np.ndarray:
        r""":math:`(\partial_x, \partial_y)` of the cosine series ``c`` (shape (n+1, n+1)),
        shape (2, n-1, n+1): ``[0]`` on the interior x nodes and all y nodes, ``[1]`` the
        same for the transposed array (interior y, all x). DST-I across, DCT-I along."""
        k = self.k[1:-1, None]
        both = np.stack([-k * c[1:-1, :], -k * c.T[1:-1, :]])
        return fft.idst(fft.idct(both, type=1, axis=2), type=1, axis=1)

    def divergence(self, flux: np.ndarray) -> np.ndarray:
        r"""The cosine coefficients of :math:`\partial_x F_x + \partial_y F_y`, the fluxes
        laid out as :meth:`gradient` returns them (each zero at its own two walls): DST-I
        across, DCT-I along, times :math:`k_m`; rows m = 0 and m = n get nothing."""
        s = self.k[1:-1, None] * fft.dst(fft.dct(flux, type=1, axis=2), type=1, axis=1)
        out = np.zeros((self.n + 1, self.n + 1))
        out[1:-1, :] = s[0]
        out[:, 1:-1] += s[1].T
        return out

    def drift(self, q_coef: np.ndarray, rho: np.ndarray) -> np.ndarray:
        r"""Cosine coefficients of :math:`\nabla\cdot(\rho\nabla q)` (without alpha), q given
        by its coefficients and rho by nodal values."""
        r = np.stack([rho[1:-1, :], rho.T[1:-1, :]])
        return self.divergence(r * self.gradient(q_coef))

    def explicit(self, y: np.ndarray) -> np.ndarray:
        r"""The explicit part: :math:`-(q + \rho - s)(u, v)` and
        :math:`\alpha\nabla\cdot(\rho\nabla q)`, as coefficients."""
        self.evaluations += 1
        u, v, r = fft.idctn(y, type=1, axes=(1, 2))
        q = u * u + v * v
        w = q + r - self.shift
        out = fft.dctn(np.stack([-w * u, -w * v, q]), type=1, axes=(1, 2))
        out[2] = self.p.alpha * self.drift(out[2], r)
        return out

    # -- the linear operator

    def solver(self, c0: float, dt: float) -> ModeOperator:
        """(c0 I - dt L)^-1, mode by mode (closed-form 2x2 inverses; cached per c0, dt)."""
        key = (c0, dt)
        if key not in self._solvers:
            a = c0 * np.eye(2)[:, :, None, None] - dt * self.linear.block
            det = a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]
            inv = np.array([[a[1, 1], -a[0, 1]], [-a[1, 0], a[0, 0]]]) / det
            self._solvers[key] = ModeOperator(inv, 1.0 / (c0 - dt * self.diffusion))
        return self._solvers[key]

    # -- time stepping

    def imex_stage_step(self, tab: Tableau, dt: float, y: np.ndarray) -> np.ndarray:
        """One step of an IMEX Runge-Kutta tableau (the ARS form of
        :mod:`fem_granular.schemes`): stage i solves
        (I/gamma - dt L) Y_i = (y + dt sum_j (ahat_ij F_j + a_ij L Y_j))/gamma."""
        stages, forces, lins = [y], [self.explicit(y)], [None]
        c0 = 1.0 / tab.gamma
        for ex, im in zip(tab.explicit, tab.implicit, strict=True):
            rhs = y.copy()
            for j, (ae, ai) in enumerate(zip(ex, im, strict=True)):
                if ae:
                    rhs += dt * ae * forces[j]
                if ai:
                    rhs += dt * ai * lins[j]
            yi = self.solver(c0, dt)(c0 * rhs)
            stages.append(yi)
            forces.append(self.explicit(yi))
            lins.append(self.linear(yi))
        return stages[-1]

    def sbdf(self, scheme: str, y: np.ndarray, dt: float, steps: int):
        """``steps`` steps of SBDF1-4 from ``y``; yields the state after each step."""
        sc = SCHEMES[scheme]
        co = sc.fixed
        hist_y, hist_f = [y], [self.explicit(y)]
        for step in range(steps):
            if step < sc.levels:
                y = self.imex_stage_step(sc.startup, dt, y)
            else:
                rhs = sum(a * yy for a, yy in zip(co.a, hist_y, strict=True))
                rhs = rhs + dt * sum(b * ff for b, ff in zip(co.b, hist_f, strict=True))
                y = self.solver(co.c0, dt)(rhs)
            yield y
            hist_y = ([y] + hist_y)[: sc.levels + 1]
            if step + 1 < steps:
                hist_f = ([self.explicit(y)] + hist_f)[: sc.levels + 1]

    def steps(self, scheme: str, y: np.ndarray, dt: float, steps: int):
        """The states after each of ``steps`` steps of ``scheme`` from ``y`` (a generator)."""
        if scheme in SBDF_SCHEMES:
            yield from self.sbdf(scheme, y, dt, steps)
            return
        one = {"etd2": self.etd2, "etdrk4": self.etdrk4}[scheme]
        for _ in range(steps):
            y = one(y, dt)
            yield y


@dataclass
class Outcome:
    """The end of a run: its state, steps taken, and whether it finished."""

    y: np.ndarray
    steps: int
    ok: bool
    note: str = ""


def integrate(solver: Spectral, y0: np.ndarray, scheme: str, dt: float, n_steps: int,
              check_every: int = 10) -> Outcome:
    """``n_steps`` steps of ``scheme``; stops with ``ok = False`` when psi stops being finite
    or exceeds :data:`BLOW_UP` (checked every ``check_every`` steps and at the end)."""
    y, done = y0, 0
    with np.errstate(over="ignore", invalid="ignore"):   # a blow-up is caught below
        for done, y in enumerate(solver.steps(scheme, y0, dt, n_steps), start=1):
            if done % check_every == 0 or done == n_steps:
                psi = solver.fields(y)[0]
                if not np.all(np.isfinite(psi)) or np.abs(psi).max() > BLOW_UP:
                    return Outcome(y, done, False, "blew up")
    return Outcome(y, done, True)
