r"""The IMEX time schemes: each one class that declares what the stepper and controller need.

For :math:`m\dot y = L y + F(y)` (:math:`L` implicit and constant, :math:`F` explicit) a
semi-implicit BDF scheme of order :math:`k` (SBDF\ *k*) is

.. math::

    (c_0 m - \Delta t L)\, y^{n+1} = m \sum_{j=0}^{k-1} a_j y^{n-j}
        + \Delta t \sum_{j=0}^{k-1} b_j F^{n-j},

BDF\ *k* for :math:`L` and the order-:math:`k` extrapolation of :math:`F` (the family of
Dedalus, Wang & Ruuth 2008). A :class:`Scheme` declares

- its history: the order, and the earlier levels it keeps (:attr:`Scheme.levels`);
- its coefficients :math:`(c_0, a, b)` for the current and earlier steps
  (:meth:`Scheme.coefficients`; a variable step only where :attr:`Scheme.variable_step`);
- its start-up (:attr:`Scheme.startup`): a one-step IMEX Runge–Kutta method
  (:class:`Tableau`) for the first :attr:`levels` steps, taken before the history is full;
- its error estimate, against the Hermite predictor of :meth:`Scheme.predictor`;
- its stability angle :attr:`Scheme.angle`, the :math:`A(\alpha)` of its BDF part,
  computed from its coefficients by the boundary locus (:func:`stability_angle`).

The stepper, the controller, the checkpoints and the case validation read only these, so
a new scheme is one class and its entry in :data:`SCHEMES`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np


@dataclass(frozen=True)
class Coefficients:
    """The weights of one step: ``c0`` of :math:`y^{n+1}`, ``a[j]`` of :math:`y^{n-j}` and
    ``b[j]`` of :math:`F^{n-j}` (``len(a) == len(b) == levels + 1``)."""

    c0: float
    a: tuple[float, ...]
    b: tuple[float, ...]


@dataclass(frozen=True)
class Tableau:
    r"""A stiffly accurate IMEX Runge–Kutta method with one implicit diagonal :math:`\gamma`.

    Stage 0 is :math:`Y_0 = y^n`; stage :math:`i = 1 \dots s` solves

    .. math:: (m - \gamma \Delta t L)\, Y_i = m y^n + \Delta t \sum_{j<i}
              \big(\hat a_{ij} F(Y_j) + a_{ij} L Y_j\big),

    and :math:`y^{n+1} = Y_s` (both tableaus are stiffly accurate). All stages share the one
    matrix :math:`\gamma^{-1} m - \Delta t L`. ``explicit[i-1]`` holds
    :math:`\hat a_{ij}` and ``implicit[i-1]`` :math:`a_{ij}` for :math:`j < i`.
    """

    name: str
    order: int
    gamma: float
    explicit: tuple[tuple[float, ...], ...]
    implicit: tuple[tuple[float, ...], ...]

    def __post_init__(self) -> None:
        # ARS form: y^n enters the implicit sums only through m y^n (no L y^n term)
        if any(row[0] for row in self.implicit):
            raise ValueError(f"{self.name}: the implicit tableau's first column must be 0")

    def amplification(self, z: np.ndarray) -> np.ndarray:
        r"""The stability function :math:`R(z)` of the implicit part (:math:`F = 0`,
        :math:`L = \lambda m`, :math:`z = \lambda\Delta t`), elementwise."""
        stages = [np.ones_like(z)]
        for row in self.implicit:
            acc = 1 + z * sum(a * Y for a, Y in zip(row[1:], stages[1:], strict=True))
            stages.append(acc / (1 - self.gamma * z))
        return stages[-1]


#: IMEX Euler (SBDF1 as a one-step method): local error O(dt^2).
IMEX_EULER = Tableau("IMEX Euler", 1, 1.0, ((1.0,),), ((0.0,),))
#: ARS(4,4,3), Ascher, Ruuth & Spiteri (1997) §2.8: order 3 (local error O(dt^4)),
#: L-stable implicit part, diagonal 1/2.
ARS443 = Tableau(
    "ARS(4,4,3)", 3, 0.5,
    explicit=((1 / 2,), (11 / 18, 1 / 18), (5 / 6, -5 / 6, 1 / 2),
              (1 / 4, 7 / 4, 3 / 4, -7 / 4)),
    implicit=((0.0,), (0.0, 1 / 6), (0.0, -1 / 2, 1 / 2), (0.0, 3 / 2, -3 / 2, 1 / 2)))


class Scheme:
    """An IMEX multistep scheme (the interface; subclasses fill in the class attributes).

    Attributes
    ----------
    name
        Its ``[time] scheme`` value.
    order
        Its order in time :math:`k`.
    levels
        Earlier time levels kept in :attr:`fem_granular.state.State.history`.
    variable_step
        Whether :meth:`coefficients` accepts unequal steps (the adaptive ``[time] tol``).
    startup
        The one-step method (:class:`Tableau`) that takes each of the first :attr:`levels`
        steps. Starting values with errors :math:`O(\\Delta t^k)` keep the global order
        :math:`k`, so its order must be at least :math:`k - 1`.
    fixed
        The coefficients at a constant step (for a one-step scheme only ``c0``, the
        weight of ``m`` in its one matrix).
    max_step_ratio
        The largest ratio :math:`\\Delta t_n/\\Delta t_{n-1}` an adaptive step may take
        (a power of two: the adaptive steps are a ladder of powers of two).
    max_implicit_growth
        The largest growth :math:`\\Delta t\\,\\lambda` per step of a mode of the
        implicit part that a step may ask for: beyond about 1 the implicit solve
        amplifies what it should damp, and from 1/2 on the scheme damps modes that should
        grow (``docs/numerics.md``).
    tableau
        ``None`` for a multistep scheme; the method of a one-step scheme.
    """

    name: str
    order: int
    levels: int
    variable_step: bool
    startup: Tableau | None
    fixed: Coefficients
    # A one-step scheme's method: every step is this tableau (``levels`` = 0).
    tableau: Tableau | None = None
    max_step_ratio: float = math.inf
    max_implicit_growth: float = 0.5

    def coefficients(self, steps: tuple[float, ...]) -> Coefficients:
        """The weights for the steps ``(dt_n, dt_{n-1}, ..., dt_{n-levels})`` (newest first:
        the step being taken, then the steps between the history levels).

        Raises
        ------
        ValueError
            Unequal steps for a scheme without :attr:`variable_step`.
        """
        if any(s != steps[0] for s in steps):
            raise ValueError(f"{self.name} has fixed-step coefficients only; steps {steps}")
        return self.fixed

    def predictor(self, steps: tuple[float, ...]) -> tuple[np.ndarray, float]:
        r"""Weights of the Hermite predictor of the error estimate.

        The polynomial :math:`p` of degree :math:`k` through :math:`y^n, \dots,
        y^{n-k+1}` with slope :math:`f^n` at :math:`t_n`, evaluated at :math:`t_{n+1}`:
        :math:`y_p = \sum_j w_j y^{n-j} + w_f \Delta t f^n`. Its error, like the local
        error of SBDF\ *k*, is :math:`O(\Delta t^{k+1})`, so :math:`|y^{n+1} - y_p|`
        measures the local error (to a constant factor; for SBDF2 at a fixed step
        :math:`\tfrac13` against :math:`\tfrac29` of :math:`\Delta t^3 y'''`).

        ``steps = (dt_n, dt_{n-1}, ..., dt_{n-k+1})``. Returns ``(w, w_f)``.
        """
        k = self.order
        # times of y^n, y^{n-1}, ... in units of dt_n, relative to t_n
        s = -np.concatenate([[0.0], np.cumsum(steps[1:k])]) / steps[0]
        powers = np.arange(k + 1)
        rows = [s_j ** powers for s_j in s] + [np.where(powers == 1, 1.0, 0.0)]
        w = np.linalg.solve(np.array(rows).T, np.ones(k + 1))   # p(1) in these data
        return w[:k], float(w[k])

    @cached_property
    def angle(self) -> float:
        """The :math:`A(\\alpha)` angle of the implicit (BDF) part, in degrees."""
        return stability_angle(self.fixed)


class SBDF1(Scheme):
    """IMEX Euler: :math:`(m - \\Delta t L) y^{n+1} = m y^n + \\Delta t F^n`."""

    name, order, levels, variable_step, startup = "sbdf1", 1, 0, True, None
    fixed = Coefficients(1.0, (1.0,), (1.0,))

    def coefficients(self, steps: tuple[float, ...]) -> Coefficients:
        return self.fixed


class SBDF2(Scheme):
    r"""Variable-step SBDF2: with :math:`\omega = \Delta t_n/\Delta t_{n-1}`,
    :math:`c_0 = \frac{1+2\omega}{1+\omega}`, :math:`a = (1+\omega, -\frac{\omega^2}{1+\omega})`,
    :math:`b = (1+\omega, -\omega)` (at :math:`\omega = 1`: 3/2; 2, −1/2; 2, −1). Zero-stable
    for :math:`\omega < 1 + \sqrt 2`; the adaptive ladder at most doubles. Started by one
    IMEX Euler step, whose local error :math:`O(\Delta t^2)` keeps the order."""

    name, order, levels, variable_step, startup = "sbdf2", 2, 1, True, IMEX_EULER
    max_step_ratio = 2.0          # the ladder's doubling, inside omega < 1 + sqrt 2

    def coefficients(self, steps: tuple[float, ...]) -> Coefficients:
        omega = steps[0] / steps[1]
        return Coefficients((1 + 2 * omega) / (1 + omega), (1 + omega, -omega**2 / (1 + omega)),
                            (1 + omega, -omega))

    @cached_property
    def fixed(self) -> Coefficients:
        return self.coefficients((1.0, 1.0))


class SBDF3(Scheme):
    """SBDF3 at a fixed step: 11/6; 3, −3/2, 1/3; 3, −3, 1. Started by two steps of
    ARS(4,4,3) (local error O(dt^4))."""

    name, order, levels, variable_step, startup = "sbdf3", 3, 2, False, ARS443
    fixed = Coefficients(11 / 6, (3.0, -3 / 2, 1 / 3), (3.0, -3.0, 1.0))


class SBDF4(Scheme):
    """SBDF4 at a fixed step: 25/12; 4, −3, 4/3, −1/4; 4, −6, 4, −1. Started by three steps
    of ARS(4,4,3) (local error O(dt^4))."""

    name, order, levels, variable_step, startup = "sbdf4", 4, 3, False, ARS443
    fixed = Coefficients(25 / 12, (4.0, -3.0, 4 / 3, -1 / 4), (4.0, -6.0, 4.0, -1.0))


class ARS443Scheme(Scheme):
    r"""ARS(4,4,3) for every step (:data:`ARS443`): order 3, one-step (no history, no
    start-up), four implicit stages that share one factorization of :math:`2m - \Delta t L`
    (``fixed.c0`` = 1/gamma), three explicit evaluations a step. Fixed step only (its
    error estimate would need an embedded pair)."""

    name, order, levels, variable_step, startup = "ars443", 3, 0, False, None
    tableau = ARS443
    fixed = Coefficients(1 / ARS443.gamma, (), ())

    @cached_property
    def angle(self) -> float:
        return runge_kutta_angle(self.tableau)


#: The schemes by their ``[time] scheme`` name.
SCHEMES: dict[str, Scheme] = {s.name: s for s in (SBDF1(), SBDF2(), SBDF3(), SBDF4(),
                                                  ARS443Scheme())}


def stability_angle(c: Coefficients, samples: int = 200_001) -> float:
    r"""The :math:`A(\alpha)` angle, in degrees, of the BDF part of the fixed-step scheme.

    The boundary of the stability region of :math:`c_0 y^{n+1} - \sum_j a_j y^{n-j} = z
    y^{n+1}` is the locus :math:`z(\theta) = c_0 - \sum_j a_j e^{-i(j+1)\theta}`, and the
    scheme is :math:`A(\alpha)`-stable for :math:`\alpha = \min_\theta |\arg(-z(\theta))|`
    (at most 90°: BDF1 and BDF2 are A-stable). The minimum is taken on ``samples`` angles
    in :math:`(0, \pi]` (the locus is symmetric), then refined on a grid 1e4 times finer
    around the best one.
    """
    def locus_angle(theta: np.ndarray) -> np.ndarray:
        z = c.c0 - sum(a * np.exp(-1j * (j + 1) * theta) for j, a in enumerate(c.a))
        return np.abs(np.angle(-z))

    theta = np.linspace(0.0, math.pi, samples)[1:]
    best = int(np.argmin(locus_angle(theta)))
    width = math.pi / samples
    fine = np.linspace(theta[best] - width, theta[best] + width, 20_001)
    return min(90.0, math.degrees(float(np.min(locus_angle(fine)))))


def runge_kutta_angle(rk: Tableau, step: float = 0.1) -> float:
    r"""The :math:`A(\alpha)` angle, in degrees, of a tableau's implicit part: the largest
    :math:`\alpha` (to ``step`` degrees) with :math:`|R(z)| \le 1` on every ray
    :math:`z = -r e^{\pm i\theta}`, :math:`\theta \le \alpha`, sampled at
    :math:`r = 10^{-3} \dots 10^{5}` (beyond that :math:`R` is at its limit
    :math:`R(\infty)`)."""
    theta = np.radians(np.arange(0.0, 90.0 + step / 2, step))
    r = np.geomspace(1e-3, 1e5, 801)
    worst = np.abs(rk.amplification(-np.outer(np.exp(1j * theta), r))).max(axis=1)
    bad = np.flatnonzero(worst > 1 + 1e-12)
    return 90.0 if not bad.size else float(np.degrees(theta[bad[0] - 1])) if bad[0] else 0.0
