"""The state of a run: everything needed to continue it, in one explicit object."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def on_grid(t: float, every: float) -> bool:
    """Whether ``t`` is a whole multiple of ``every``, up to round-off (1e-9 relative)."""
    k = t / every
    return abs(k - round(k)) <= 1e-9 * max(1.0, abs(k))


@dataclass(frozen=True)
class Level:
    """One earlier time level kept for a multistep scheme: fields, their explicit terms, the
    step ``dt`` that led from this level to the next one, and the noise increment of that
    step (``B_psi``, :class:`fem_granular.noise.PsiNoise`; ``None`` without noise)."""

    U: np.ndarray
    rho: np.ndarray
    F_psi: np.ndarray
    F_rho: np.ndarray
    dt: float
    B_psi: np.ndarray | None = None


@dataclass(frozen=True)
class StepControl:
    """The adaptive step's own state: ladder level (dt = dt0 * 2**level), steps taken at
    that level, and the accepted and rejected steps so far."""

    level: int = 0
    since_change: int = 0
    accepted: int = 0
    rejected: int = 0


@dataclass(frozen=True)
class State:
    """Fields at time ``t`` after ``step`` steps, with the history a multistep scheme needs.

    Attributes
    ----------
    t
        Simulated time.
    step
        Number of steps taken since t = 0.
    U
        Interleaved real parts of psi, ``U[0::2] = Re psi``, ``U[1::2] = Im psi`` (nodal).
    rho
        Nodal density.
    history
        The earlier time levels, newest first: ``history[0]`` is level n - 1 (with the step
        from it to this state), ``history[1]`` level n - 2, ... A scheme keeps as many as it
        declares (:attr:`fem_granular.schemes.Scheme.levels`); empty at the start.
    control
        The adaptive step controller's state (``None`` for a fixed step).
    rng
        The noise generator's state (numpy's ``PCG64.state``) after the draws that led to
        this state (``None`` without noise, :mod:`fem_granular.noise`).
    """

    t: float
    step: int
    U: np.ndarray
    rho: np.ndarray
    history: tuple[Level, ...] = ()
    control: StepControl | None = None
    rng: dict | None = None

    @property
    def u(self) -> np.ndarray:
        """Re psi at the nodes."""
        return self.U[0::2]

    @property
    def v(self) -> np.ndarray:
        """Im psi at the nodes."""
        return self.U[1::2]

    @property
    def psi(self) -> np.ndarray:
        """Complex psi at the nodes (a copy)."""
        return self.U[0::2] + 1j * self.U[1::2]

    @classmethod
    def initial(cls, psi: np.ndarray, rho: np.ndarray, t: float = 0.0) -> State:
        """A fresh state from nodal complex ``psi`` and ``rho``."""
        U = np.empty(2 * psi.size)
        U[0::2], U[1::2] = psi.real, psi.imag
        return cls(t=t, step=0, U=U, rho=np.array(rho, dtype=float))
