r"""Additive space-time white noise in the ψ equation: the ``[noise]`` section, its
generator and its increments.

``[noise] psi = σ`` adds :math:`\sigma\xi(x, t)` to :math:`\partial_t\psi`, with
:math:`\xi = \xi_u + i\xi_v` and :math:`\xi_u, \xi_v` independent real white noises of
unit intensity, :math:`\langle\xi_u(x, t)\xi_u(x', t')\rangle = \delta(x - x')\delta(t - t')`.
In the weak form the noise tested against :math:`\phi_i` has covariance
:math:`\int\phi_i\phi_j = M_{ij}`, so the semi-discrete system is
:math:`M\,dU = (LU + F)\,dt + \sigma\,dB` with :math:`dB` of covariance :math:`M\,dt` per
component. Over a step the right-hand side gets :math:`\sigma\,\Delta B`,
:math:`\Delta B = \sqrt{\Delta t}\,S z` with :math:`S S^T = M` and :math:`z` standard
normal:

- P1, lumped mass :math:`m_i`: :math:`S = \mathrm{diag}(\sqrt{m_i})`, i.e. the nodal
  increment :math:`\sigma\sqrt{\Delta t / m_i}\, z_i` per node and component;
- orders 2-4, consistent mass :math:`M = \Phi^T W \Phi` (assembled with the quadrature of
  :math:`\Phi`, whose weights are all positive): :math:`S = \Phi^T W^{1/2}`, one normal
  number per quadrature point. :math:`S S^T = M` exactly, :math:`S` is as sparse as
  :math:`\Phi`, and no Cholesky factor is needed (scipy has no sparse one).

How each scheme takes the increment (the weights :func:`multistep_weights`) and what
order results: ``docs/noise.md``. The generator is numpy's PCG64 seeded by a
:class:`~numpy.random.SeedSequence` of ``[noise] seed`` and ``stream`` (the spawn key: run
*i* of a study has ``stream = i``, the *i*-th child of ``SeedSequence(seed).spawn``); its
state after each step travels in :attr:`fem_granular.state.State.rng`, so a checkpoint
holds it and a resumed run draws what the uninterrupted one drew.
"""

from __future__ import annotations

import dataclasses
import secrets
from dataclasses import dataclass
from functools import cache
from typing import Any

import numpy as np
import scipy.sparse as sp

from .schemes import Coefficients
from .validation import Table

__all__ = ["NoiseSpec", "OFF", "PsiNoise", "multistep_weights", "noise_table",
           "parse_noise", "seeded"]

#: The keys of ``[noise]``.
KEYS = ("psi", "seed", "stream")
#: Seeds and streams are TOML integers: 0 <= value < 2**63.
MAX_SEED = 2**63 - 1


@dataclass(frozen=True)
class NoiseSpec:
    """The validated ``[noise]`` section.

    Attributes
    ----------
    psi
        σ, the strength of the additive noise in ψ (0: off, the deterministic solver).
    seed
        The entropy of the generator's :class:`~numpy.random.SeedSequence`; ``None`` until a
        run draws a fresh one (:func:`seeded`), which its ``case.toml`` then records.
    stream
        The spawn key of the sequence: independent streams of one seed (a study's runs).
    """

    psi: float = 0.0
    seed: int | None = None
    stream: int | None = None

    @property
    def on(self) -> bool:
        """Whether any noise is added."""
        return self.psi > 0.0

    def seed_sequence(self) -> np.random.SeedSequence:
        """The generator's seed: ``SeedSequence(seed, spawn_key=(stream,))``."""
        key = () if self.stream is None else (self.stream,)
        return np.random.SeedSequence(self.seed, spawn_key=key)

    def record(self) -> dict[str, Any]:
        """σ, seed and stream, for ``provenance.json``."""
        return dataclasses.asdict(self)


#: No noise: the default, and the deterministic solver bit for bit.
OFF = NoiseSpec()


def parse_noise(data: Any, adaptive: bool, prefix: str = "") -> NoiseSpec:
    """Validate ``[noise]``; ``adaptive``: whether ``[time] tol`` is set (which noise
    cannot take)."""
    t = Table(data, "[noise]", prefix)
    t.check_keys(KEYS)
    psi = t.real("psi", 0.0, low=0)
    whole = {}
    for key in ("seed", "stream"):
        if t.get(key, None, "") is not None:
            whole[key] = t.integer(key)
            if whole[key] > MAX_SEED:
                t.fail(f"[noise] {key} must be a whole number from 0 to 2**63 - 1; given "
                       f"{whole[key]}.")
    if psi > 0 and adaptive:
        t.fail("[noise] psi > 0 cannot be taken with the adaptive step ([time] tol): a "
               "rejected step would have to be retaken with the same Brownian path "
               "refined (a Brownian bridge), which the ladder does not do. Remove [time] "
               "tol (and dt_min, dt_max) for a noisy run, or set [noise] psi = 0.")
    return NoiseSpec(psi, **whole)


def noise_table(spec: NoiseSpec) -> dict[str, dict[str, Any]]:
    """``{"noise": table}`` for the case's TOML, or nothing when it is :data:`OFF` (so
    the case files and fingerprints of runs without noise are what they were)."""
    if spec == OFF:
        return {}
    return {"noise": {k: v for k, v in dataclasses.asdict(spec).items() if v is not None}}


def seeded(spec: NoiseSpec) -> NoiseSpec:
    """``spec`` with a fresh random seed if it has noise but no seed (the run records it)."""
    if spec.on and spec.seed is None:
        return dataclasses.replace(spec, seed=secrets.randbits(63))
    return spec


@cache
def multistep_weights(co: Coefficients) -> tuple[float, ...]:
    r"""The weights :math:`\gamma_i` of the increments :math:`\Delta B_{n+1-i}` in a step of
    :math:`c_0 M y^{n+1} - \sum_j a_j M y^{n-j} = \Delta t(\dots) + \sigma\sum_i\gamma_i
    \Delta B_{n+1-i}`: :math:`\gamma_i = c_0 - \sum_{j<i} a_j`, i = 0 … levels.

    They make the scheme reproduce :math:`y = \sigma W(t)` exactly when the drift is zero
    (insert :math:`W(t_{n+1-j}) = W(t_{n+1}) - \sum_{i\le j}\Delta W_{n+1-i}`; the
    :math:`a_j` sum to :math:`c_0`), the mean-square consistency of Buckwar & Winkler for
    additive noise: SBDF1 1; SBDF2 3/2, −1/2; SBDF3 11/6, −7/6, 1/3; SBDF4 25/12, −23/12,
    13/12, −1/4.
    """
    partial = np.cumsum((0.0, *co.a[:-1]))
    return tuple(float(co.c0 - s) for s in partial)


class PsiNoise:
    r"""The increments :math:`\sigma\Delta B` of the ψ right-hand side on one mesh.

    Parameters
    ----------
    sigma
        σ > 0.
    mass
        The mass of the ψ pde (:attr:`fem_granular.pde.TsimringAranson.mass_rho`, per
        node): lumped (its :math:`m`), or consistent, with ``ops`` giving
        :math:`\Phi` and the quadrature weights.
    ops
        The operators (``Phi`` and ``w`` are read at orders 2-4).
    """

    def __init__(self, sigma: float, mass, ops) -> None:
        self.sigma = float(sigma)
        self._bits = np.random.PCG64(0)    # its state is set from the State at each draw
        self._normal = np.random.Generator(self._bits).standard_normal
        if mass.diagonal:
            self._root = np.repeat(np.sqrt(mass.m), 2)      # interleaved (u, v)
            self._S = None
            self.draws = self._root.size
        else:
            self._S = (ops.Phi.T @ sp.diags(np.sqrt(ops.w))).tocsr()   # S S^T = M
            self.draws = 2 * self._S.shape[1]

    def draw(self, rng: dict, dt: float) -> tuple[np.ndarray, dict]:
        r"""The increment :math:`\sigma\Delta B` over a step ``dt`` (2N, interleaved), and
        the generator state after it; ``rng`` is the state before (it is not changed)."""
        self._bits.state = rng
        z = self._normal(self.draws)
        scale = self.sigma * np.sqrt(dt)
        if self._S is None:
            return (scale * self._root) * z, self._bits.state
        q = self._S.shape[1]
        B = np.empty(2 * self._S.shape[0])
        # one product per component: 1.8x faster than one with a (Q, 2) block
        B[0::2], B[1::2] = self._S @ (scale * z[:q]), self._S @ (scale * z[q:])
        return B, self._bits.state

    @staticmethod
    def start(spec: NoiseSpec) -> dict:
        """The generator state at t = 0 of a run of ``spec`` (which has its seed)."""
        return np.random.PCG64(spec.seed_sequence()).state


def continuum_covariance(A: np.ndarray, q: float) -> np.ndarray:
    r"""The stationary covariance C of :math:`dx = Ax\,dt + \sqrt q\,dW` (A stable):
    :math:`AC + CA^T + qI = 0`."""
    from scipy.linalg import solve_continuous_lyapunov

    return solve_continuous_lyapunov(A, -q * np.eye(A.shape[0]))


def scheme_covariance(scheme: str, A_implicit: np.ndarray, A_explicit: np.ndarray,
                      q: float, dt: float) -> np.ndarray:
    r"""The stationary covariance of a scheme's steps on one mode.

    The linear mode :math:`dx = (A_I + A_E)x\,dt + \sqrt q\,dW` stepped as the stepper
    steps ψ (:func:`mode_map`): the discrete Lyapunov equation of its companion map. Its
    distance to :func:`continuum_covariance` is the scheme's error in the stationary
    statistics, and what a measured variance is compared with.
    """
    from scipy.linalg import solve_discrete_lyapunov

    T, G = mode_map(scheme, A_implicit, A_explicit, dt)
    d = A_implicit.shape[0]
    P = solve_discrete_lyapunov(T, (q * dt) * (G @ G.T))
    return P[:d, :d]


def mode_map(scheme: str, A_implicit: np.ndarray, A_explicit: np.ndarray,
             dt: float) -> tuple[np.ndarray, np.ndarray]:
    r"""The companion map :math:`X_{n+1} = T X_n + G\,\Delta W_{n+1}` of a scheme's fixed
    steps on the linear mode :math:`M\,dx = (A_I + A_E)x\,dt + dW` (:math:`A_I`
    implicit, :math:`A_E` explicit, the increments weighted by :func:`multistep_weights`,
    or by each stage's abscissa in a one-step scheme), as :class:`~fem_granular.stepper.
    IMEXStepper` steps each mode of ψ once its start-up is over. :math:`X_n` holds
    :math:`x^n, x^{n-1}, \dots, x^{n-k+1}` and then the increments
    :math:`\Delta W_n, \dots, \Delta W_{n-k+2}` of an SBDF\ *k*; :math:`x^n` alone for
    a one-step scheme.
    """
    from .schemes import SCHEMES

    s, d = SCHEMES[scheme], A_implicit.shape[0]
    eye = np.eye(d)
    if s.tableau is not None:
        T, G = _runge_kutta_map(s.tableau, A_implicit, A_explicit, dt)
    else:
        co, k = s.fixed, s.levels + 1
        g = multistep_weights(co)
        D = np.linalg.inv(co.c0 * eye - dt * A_implicit)
        n = d * (2 * k - 1)                  # y^n ... y^{n-k+1}, then dW_n ... dW_{n-k+2}
        T, G = np.zeros((n, n)), np.zeros((n, d))
        for j in range(k):
            T[:d, j * d:(j + 1) * d] = D @ (co.a[j] * eye + dt * co.b[j] * A_explicit)
        for i in range(1, k):
            T[:d, (k + i - 1) * d:(k + i) * d] = g[i] * D
        T[d:k * d, :(k - 1) * d] = np.eye((k - 1) * d)          # shift the levels
        if k > 1:
            G[k * d:(k + 1) * d] = eye                          # the new dW_{n+1}
            T[(k + 1) * d:, k * d:-d] = np.eye((k - 2) * d)
        G[:d] = g[0] * D
    return T, G


def _runge_kutta_map(rk, A_implicit: np.ndarray, A_explicit: np.ndarray,
                     dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``(R, G)`` of one step ``y -> R y + G dW`` of a tableau as the stepper takes it."""
    eye, scale = np.eye(A_implicit.shape[0]), 1.0 / rk.gamma
    D = np.linalg.inv(scale * eye - dt * A_implicit)
    Y = [(eye, 0.0 * eye)]                          # each stage: (d/dy, d/dW)
    for row_f, row_l in zip(rk.explicit, rk.implicit, strict=True):
        P, Q = scale * eye, scale * sum(row_f) * eye
        for j, (af, al) in enumerate(zip(row_f, row_l, strict=True)):
            M = dt * scale * (af * A_explicit + al * A_implicit)
            P, Q = P + M @ Y[j][0], Q + M @ Y[j][1]
        Y.append((D @ P, D @ Q))
    return Y[-1]
