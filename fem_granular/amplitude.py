r"""Weakly nonlinear theory of rolls and squares: the paper's Eq. (A) and its Fig. 1.

Near onset, :math:`\psi = (A \sin k_c x + B \sin k_c y)\, e^{i\phi} + \dots` with real
amplitudes obeying (Tsimring & Aranson 1997, Eq. (A); :math:`B` by :math:`A \leftrightarrow B`)

.. math::

    \dot A = A\, g(A^2, B^2), \qquad \dot B = B\, g(B^2, A^2), \qquad
    g(X, Y) = \varepsilon + a X + c Y - d\,(XY + 2Y^2),

    a = \frac{\mu\eta - 3}{4}, \qquad c = \frac{2\mu\eta - 3}{2}, \qquad
    d = \frac{\mu\eta^2}{2}.

Below, :math:`s = \mu\eta`, so :math:`d = s\eta/2`. Only :math:`s` and :math:`d` enter;
:math:`\eta` matters through :math:`d` alone, which scales every finite-:math:`\varepsilon`
boundary as :math:`1/d`. The equations keep the signs of :math:`A` and :math:`B`, and
:math:`(A, B) \to (\pm A, \pm B)`, :math:`A \leftrightarrow B` are symmetries, so it is enough
to work in :math:`A \ge B \ge 0`.

Fixed points (:math:`X = A^2`, :math:`Y = B^2`)
------------------------------------------------

* **Flat** :math:`A = B = 0`: eigenvalues :math:`\varepsilon, \varepsilon`.
* **Rolls** :math:`B = 0`, :math:`\varepsilon + aX = 0`, :math:`X_R = -\varepsilon/a`. They
  exist for :math:`\varepsilon > 0` when :math:`s < 3` (supercritical) and for
  :math:`\varepsilon < 0` when :math:`s > 3` (subcritical). There is no :math:`A^4` term in
  :math:`g(X, 0)`, hence no roll saddle-node: the subcritical branch runs off to infinite
  amplitude as :math:`\varepsilon \to 0^-`.
* **Squares** :math:`A = B`, :math:`g(X, X) = \varepsilon + \tfrac{5s - 9}{4} X - 3dX^2 = 0`:

  .. math:: X_\pm = \frac{(5s - 9)/4 \pm \sqrt{(5s - 9)^2/16 + 12 d\varepsilon}}{6d}.

  For :math:`s < 9/5` only :math:`X_+` is positive, for :math:`\varepsilon > 0`
  (supercritical). For :math:`s > 9/5` both are positive for
  :math:`\varepsilon_{sn} < \varepsilon < 0` and meet in a saddle-node at

  .. math:: \varepsilon_{sn} = -\frac{(5s - 9)^2}{192\, d}
            \quad\Longleftrightarrow\quad
            96\,\mu\varepsilon\eta^2 + (5\mu\eta - 9)^2 = 0,

  so squares bifurcate hysteretically for :math:`\mu\eta > 9/5` (the paper prints 48).
* **Rectangles** (mixed, :math:`A \ne B`, both nonzero): :math:`g(X, Y) - g(Y, X) =
  (X - Y)[(a - c) + 2d(X + Y)]`, so :math:`X + Y = S = (c - a)/(2d) = 3(s - 1)/(8d)`
  (needs :math:`s > 1`), and then :math:`X^2 - SX - Q/d = 0` with
  :math:`Q = \varepsilon + cS - 2dS^2`. They exist for :math:`-dS^2/4 < Q < 0`, and join
  squares (:math:`X = S/2`) to rolls (:math:`X = S`).

Stability (eigenvalues of the Jacobian of :math:`(A g, B g)`)
-------------------------------------------------------------

* Rolls: the Jacobian is diagonal, :math:`\lambda_1 = 2aX_R` (stable iff :math:`s < 3`, the
  supercritical branch) and :math:`\lambda_2 = g(0, X_R) = \varepsilon + cX_R - 2dX_R^2`.
  With :math:`X_R = -\varepsilon/a` and :math:`a(a - c) = 3(s - 3)(1 - s)/16`,
  :math:`\lambda_2 < 0` iff :math:`s < 1`, or :math:`1 < s < 3` and

  .. math:: \varepsilon > \varepsilon_R = \frac{3(3 - s)(s - 1)}{32\, d}
            \quad\Longleftrightarrow\quad
            16\mu\varepsilon\eta^2 > 3(4\mu\eta - \mu^2\eta^2 - 3).

* Squares: the Jacobian is :math:`\begin{pmatrix}p & q\\ q & p\end{pmatrix}`,
  :math:`p = 2aX - 2dX^2`, :math:`q = 2cX - 10dX^2`, with eigenvalues
  :math:`\lambda_{sym} = p + q = 2X(\tfrac{5s - 9}{4} - 6dX)` (negative on the upper branch
  :math:`X_+`, positive on :math:`X_-`) and
  :math:`\lambda_{anti} = p - q = 2X(\tfrac{3(1 - s)}{4} + 4dX)`, negative iff
  :math:`s > 1` and :math:`X < X^* = 3(s - 1)/(16d)`. On the upper branch :math:`X` grows
  with :math:`\varepsilon`, so squares are stable for :math:`\varepsilon` below

  .. math:: \varepsilon^* = 3dX^{*2} - \tfrac{5s - 9}{4} X^* = \frac{3(s - 1)(27 - 11s)}{256\, d}
            \quad\Longleftrightarrow\quad
            128\mu\varepsilon\eta^2 < 3(s - 1)(27 - 11s),

  and above :math:`\varepsilon_{sn}` when :math:`s > 9/5`; the window is non-empty for
  :math:`1 < s < 9` (:math:`X^* > X_{sn} = (5s - 9)/(24d)` iff :math:`s < 9`).
  :math:`\varepsilon^* < 0` for :math:`s > 27/11`: there squares are stable only
  subcritically.
* Rectangles: no closed form is needed; their stability is read from the trace and the
  determinant of the same Jacobian (:func:`jacobian`). Between squares and rolls
  (:math:`\varepsilon^* < \varepsilon < \varepsilon_R`) they are the stable state.

Limits as :math:`\varepsilon \to 0^+` (supercritical, :math:`s < 9/5`): squares stable iff
:math:`s > 1`, rolls stable iff :math:`s < 1`, as the paper states. Since
:math:`\varepsilon_R > \varepsilon^*` whenever :math:`s > 1`, rolls and squares are
**never** both stable in Eq. (A): the bistable region the paper describes at large
:math:`\varepsilon` is not in this truncation (rectangles fill the gap). Hysteresis (a
pattern stable together with the flat state, :math:`\varepsilon < 0`) needs :math:`s > 9/5`.

Everything above is Eq. (A) as printed. ``docs/model.md`` (section 6) derives its cubic
terms from the model and finds that the density's own quintic terms are
:math:`-d(XY + Y^2/2)` rather than :math:`-d(XY + 2Y^2)`; with those, the paper's printed
fold (48) and, up to :math:`\varepsilon` printed for :math:`\mu`, its stability
conditions and its bistable region follow, and the 2D runs agree (``docs/gallery.md``,
rolls against squares).

Any kappa
---------

Every function takes the quintic coefficient :math:`\kappa` of
:math:`g(X, Y) = \varepsilon + aX + cY - d(XY + \kappa Y^2)`: :data:`PRINTED`
(:math:`\kappa = 2`, the default, which draws the paper's Fig. 1) or :data:`DENSITY`
(:math:`\kappa = 1/2`). The same steps give squares on
:math:`\varepsilon + \tfrac{5s - 9}{4}X - d(1 + \kappa)X^2 = 0`, their fold
:math:`\varepsilon_{sn} = -(5s - 9)^2/(64(1 + \kappa)d)`, rectangles on
:math:`X + Y = S = (c - a)/(\kappa d)` with :math:`X^2 - SX - Q/((\kappa - 1)d) = 0`,
:math:`Q = \varepsilon + cS - \kappa dS^2` (none for :math:`\kappa = 1` but on a line),
:math:`\lambda_{anti} = 2X(\tfrac{3(1 - s)}{4} + 2\kappa dX)`, hence

.. math:: \varepsilon^* = \frac{3(s - 1)[3(1 + \kappa)(s - 1) - 2\kappa(5s - 9)]}
          {64\kappa^2 d}, \qquad
          \varepsilon_R = \frac{3(3 - s)(s - 1)}{16\kappa d},

and :math:`\varepsilon^* - \varepsilon_R = 3(s - 1)^2(1 - \kappa)\cdot 3/(64\kappa^2 d)`:
rolls and squares are bistable between :math:`\varepsilon_R` and :math:`\varepsilon^*`
exactly when :math:`\kappa < 1` (and :math:`s > 1`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "DENSITY",
    "PRINTED",
    "REGIONS",
    "FixedPoint",
    "PhaseDiagram",
    "coefficients",
    "fixed_points",
    "jacobian",
    "paper_rolls_stable",
    "paper_squares_saddle_node",
    "paper_squares_stable",
    "phase_diagram",
    "plot_phase_diagram",
    "region",
    "rhs",
    "rolls_stability_limit",
    "squares_saddle_node",
    "squares_stability_limit",
    "stable_kinds",
]

#: The quintic coefficient :math:`\kappa` of Eq. (A) as printed, and that of the density's
#: own quintic terms (docs/model.md, section 6).
PRINTED, DENSITY = 2.0, 0.5

#: Region labels of the phase diagram, in plotting order.
REGIONS = (
    "flat only",
    "rolls",
    "squares",
    "rectangles",
    "bistable",
    "hysteretic squares",
    "hysteretic rectangles",
    "no stable state",
)


def coefficients(mu: float, eta: float) -> tuple[float, float, float]:
    r"""The coefficients :math:`a, c, d` of Eq. (A) (module docstring)."""
    s = mu * eta
    return (s - 3.0) / 4.0, (2.0 * s - 3.0) / 2.0, mu * eta**2 / 2.0


def rhs(A: np.ndarray | float, B: np.ndarray | float, eps: float, mu: float, eta: float,
        kappa: float = PRINTED) -> tuple[np.ndarray, np.ndarray]:
    r"""Right-hand side :math:`(\dot A, \dot B)` of Eq. (A), quintic term
    :math:`-d(XY + \kappa Y^2)`."""
    a, c, d = coefficients(mu, eta)
    X, Y = np.square(A), np.square(B)
    return (A * (eps + a * X + c * Y - d * (X * Y + kappa * Y**2)),
            B * (eps + a * Y + c * X - d * (X * Y + kappa * X**2)))


def jacobian(A: np.ndarray | float, B: np.ndarray | float, eps: np.ndarray | float,
             mu: np.ndarray | float, eta: np.ndarray | float, kappa: float = PRINTED
             ) -> np.ndarray:
    r"""Jacobian :math:`\partial(\dot A, \dot B)/\partial(A, B)`, shape ``(2, 2) + broadcast``."""
    a, c, d = (np.asarray(x) for x in coefficients(mu, eta))
    A, B = np.asarray(A, dtype=float), np.asarray(B, dtype=float)
    X, Y = A**2, B**2
    g = eps + a * X + c * Y - d * (X * Y + kappa * Y**2)
    h = eps + a * Y + c * X - d * (X * Y + kappa * X**2)
    j11 = g + A * (2 * a * A - 2 * d * A * Y)
    j12 = A * (2 * c * B - d * (2 * X * B + 4 * kappa * B * Y))
    j21 = B * (2 * c * A - d * (2 * A * Y + 4 * kappa * A * X))
    j22 = h + B * (2 * a * B - 2 * d * X * B)
    return np.array(np.broadcast_arrays(j11, j12, j21, j22)).reshape((2, 2) + np.shape(j11))


def _stable(J: np.ndarray) -> np.ndarray:
    """Both eigenvalues of 2x2 Jacobians in negative half-plane (trace < 0 < determinant)."""
    return (J[0, 0] + J[1, 1] < 0) & (J[0, 0] * J[1, 1] - J[0, 1] * J[1, 0] > 0)


@dataclass(frozen=True)
class FixedPoint:
    """One fixed point of Eq. (A) with :math:`A \\ge B \\ge 0`.

    Attributes
    ----------
    kind
        ``"flat"``, ``"rolls"``, ``"squares"`` or ``"rectangles"``.
    A, B
        The amplitudes.
    eigenvalues
        The two eigenvalues of the Jacobian there.
    """

    kind: str
    A: float
    B: float
    eigenvalues: np.ndarray

    @property
    def stable(self) -> bool:
        """Both eigenvalues have negative real part."""
        return bool(np.all(self.eigenvalues.real < 0))


def fixed_points(eps: float, mu: float, eta: float, kappa: float = PRINTED
                 ) -> list[FixedPoint]:
    """All fixed points with :math:`A \\ge B \\ge 0`, from the closed forms of the module
    docstring (section "Any kappa"), each with its Jacobian eigenvalues."""
    if not kappa > 0:
        raise ValueError(f"kappa must be positive, not {kappa!r}")
    a, c, d = coefficients(mu, eta)
    s = mu * eta
    found = [(0.0, 0.0, "flat")]
    if a != 0 and -eps / a > 0:
        found.append((np.sqrt(-eps / a), 0.0, "rolls"))
    q = d * (1 + kappa)
    disc = (5 * s - 9) ** 2 / 16 + 4 * q * eps
    if disc >= 0:
        for sign in (1, -1):
            X = ((5 * s - 9) / 4 + sign * np.sqrt(disc)) / (2 * q)
            if X > 0 and (sign == 1 or disc > 0):
                found.append((np.sqrt(X), np.sqrt(X), "squares"))
    if s > 1 and kappa != 1:  # at kappa = 1 rectangles exist only on a line
        S = (c - a) / (kappa * d)
        u = (eps + c * S - kappa * d * S**2) / ((kappa - 1) * d)
        if -S**2 / 4 < u < 0:
            X = (S + np.sqrt(S**2 + 4 * u)) / 2
            found.append((np.sqrt(X), np.sqrt(S - X), "rectangles"))
    return [FixedPoint(kind, A, B, np.linalg.eigvals(jacobian(A, B, eps, mu, eta, kappa)))
            for A, B, kind in found]


def stable_kinds(eps: float, mu: float, eta: float, kappa: float = PRINTED) -> set[str]:
    """The kinds of the stable fixed points of Eq. (A) at one point."""
    return {fp.kind for fp in fixed_points(eps, mu, eta, kappa) if fp.stable}


def region(kinds: set[str]) -> str:
    """The :data:`REGIONS` label of a set of stable kinds."""
    patterns = kinds - {"flat"}
    if len(patterns) > 1:
        return "bistable"
    if not patterns:
        return "flat only" if kinds else "no stable state"
    (pattern,) = patterns
    return f"hysteretic {pattern}" if "flat" in kinds else pattern


def squares_saddle_node(mu: np.ndarray | float, eta: np.ndarray | float,
                        kappa: float = PRINTED) -> np.ndarray:
    r""":math:`\varepsilon_{sn} = -(5s - 9)^2/(32(1 + \kappa)\mu\eta^2)` (96 for the
    printed :math:`\kappa = 2`), the squares' saddle-node (meaningful for
    :math:`s = \mu\eta > 9/5`)."""
    return -(5 * np.multiply(mu, eta) - 9) ** 2 / (32 * (1 + kappa)
                                                    * np.multiply(mu, np.square(eta)))


def squares_stability_limit(mu: np.ndarray | float, eta: np.ndarray | float,
                            kappa: float = PRINTED) -> np.ndarray:
    r""":math:`\varepsilon^* = 3(s - 1)[3(1 + \kappa)(s - 1) - 2\kappa(5s - 9)]/
    (32\kappa^2\mu\eta^2)` (:math:`3(s - 1)(27 - 11s)/(128\mu\eta^2)` at :math:`\kappa =
    2`): squares lose stability to rectangles above it (for :math:`s > 1`)."""
    s = np.multiply(mu, eta)
    return (3 * (s - 1) * (3 * (1 + kappa) * (s - 1) - 2 * kappa * (5 * s - 9))
            / (32 * kappa**2 * np.multiply(mu, np.square(eta))))


def rolls_stability_limit(mu: np.ndarray | float, eta: np.ndarray | float,
                          kappa: float = PRINTED) -> np.ndarray:
    r""":math:`\varepsilon_R = 3(3 - s)(s - 1)/(8\kappa\mu\eta^2)`: rolls are stable above it
    (for :math:`1 < s < 3`; for :math:`s < 1` at every :math:`\varepsilon > 0`)."""
    s = np.multiply(mu, eta)
    return 3 * (3 - s) * (s - 1) / (8 * kappa * np.multiply(mu, np.square(eta)))


def paper_squares_stable(eps: np.ndarray | float, mu: float, eta: float) -> np.ndarray:
    r"""The paper's printed squares condition
    :math:`16\mu\varepsilon\eta^2 < 3(10\varepsilon\eta - \varepsilon^2\eta^2 - 9)`."""
    return 16 * mu * eps * eta**2 < 3 * (10 * eps * eta - (eps * eta) ** 2 - 9)


def paper_rolls_stable(eps: np.ndarray | float, mu: float, eta: float) -> np.ndarray:
    r"""The paper's printed rolls condition
    :math:`4\mu\varepsilon\eta^2 > 3(\varepsilon\eta - \varepsilon^2\eta^2 - 3)`."""
    return 4 * mu * eps * eta**2 > 3 * (eps * eta - (eps * eta) ** 2 - 3)


def paper_squares_saddle_node(mu: np.ndarray | float, eta: np.ndarray | float) -> np.ndarray:
    r"""The paper's printed existence line :math:`48\mu\varepsilon\eta^2 + (5\eta\mu - 9)^2 = 0`."""
    return -(5 * np.multiply(mu, eta) - 9) ** 2 / (48 * np.multiply(mu, np.square(eta)))


@dataclass
class PhaseDiagram:
    r"""Region labels of Eq. (A) on a grid of :math:`(\mu\eta, \varepsilon)` at fixed :math:`\mu`.

    Attributes
    ----------
    mu
        The fixed :math:`\mu`; :math:`\eta = s/\mu` varies along the horizontal axis.
    s, eps
        Grid axes (:math:`s = \mu\eta`).
    labels
        Index into :data:`REGIONS`, shape ``(eps.size, s.size)``.
    kappa
        The quintic coefficient (module docstring, "Any kappa").
    """

    mu: float
    s: np.ndarray
    eps: np.ndarray
    labels: np.ndarray
    kappa: float = PRINTED

    def table(self) -> list[dict[str, float | str]]:
        """One row per grid point: ``mu_eta``, ``eta``, ``eps``, ``region``."""
        return [{"mu_eta": float(s), "eta": float(s / self.mu), "eps": float(e),
                 "region": REGIONS[self.labels[i, j]]}
                for i, e in enumerate(self.eps) for j, s in enumerate(self.s)]


def phase_diagram(mu: float = 0.527, s_range: tuple[float, float] = (0.05, 4.0),
                  eps_range: tuple[float, float] = (-0.05, 0.06), n: int = 300,
                  kappa: float = PRINTED) -> PhaseDiagram:
    r"""Classify the :math:`(\mu\eta, \varepsilon)` plane by the stable states of Eq. (A).

    Every grid point goes through :func:`fixed_points` and :func:`region`, i.e. through the
    Jacobian eigenvalues, not through the closed-form boundary lines (which are drawn on top
    of the result as a check).
    """
    s = np.linspace(*s_range, n)
    eps = np.linspace(*eps_range, n)
    labels = np.array([[REGIONS.index(region(stable_kinds(e, mu, si / mu, kappa))) for si in s]
                       for e in eps])
    return PhaseDiagram(mu, s, eps, labels, kappa)


_COLOURS = {
    "flat only": "#ffffff",
    "rolls": "#9ecae1",
    "squares": "#fdae6b",
    "rectangles": "#a1d99b",
    "bistable": "#bcbddc",
    "hysteretic squares": "#e6550d",
    "hysteretic rectangles": "#31a354",
    "no stable state": "#d9d9d9",
}


def plot_phase_diagram(diagram: PhaseDiagram, path: str,
                       oscillons: list[tuple[float, float, str]] = ()) -> None:
    r"""Draw the regions, the closed-form boundaries, the paper's printed lines, and dots.

    Parameters
    ----------
    diagram
        From :func:`phase_diagram`.
    path
        Image file to write.
    oscillons
        ``(mu_eta, eps, label)`` of stable oscillons to mark.
    """
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    from .inline import InlineFigure

    mu, s, eps, kappa = diagram.mu, diagram.s, diagram.eps, diagram.kappa
    fig = InlineFigure(figsize=(10, 5.5))  # the Agg canvas, not pyplot: a notebook's backend stays
    ax = fig.subplots()
    cmap = ListedColormap([_COLOURS[r] for r in REGIONS])
    ax.pcolormesh(s, eps, diagram.labels, cmap=cmap, vmin=-0.5, vmax=len(REGIONS) - 0.5,
                  shading="nearest", rasterized=True)
    eta = s / mu
    # the denominators said (96), (48) with nothing to say what they were: the formulas
    sn = f"{32 * (1 + kappa):g}"
    lines = [
        (squares_saddle_node(mu, eta, kappa), s > 9 / 5, "-", "k",
         "squares saddle-node $\\varepsilon_{sn}$ =\n"
         rf"$-(5\mu\eta - 9)^2/({sn}\mu\eta^2)$, ${sn} = 32(1 + \kappa)$"),
        (squares_stability_limit(mu, eta, kappa), s > 1, "--", "k",
         r"squares stable below $\varepsilon^*$"),
        (rolls_stability_limit(mu, eta, kappa), (s > 1) & (s < 3), ":", "k",
         r"rolls stable above $\varepsilon_R$"),
        (paper_squares_saddle_node(mu, eta), s > 9 / 5, "-", "tab:red",
         "saddle-node as printed:\n" r"$-(5\mu\eta - 9)^2/(48\mu\eta^2)$"),
    ]
    for y, keep, style, colour, label in lines:
        ax.plot(s[keep], y[keep], style, color=colour, lw=1.2, label=label)
    ax.axhline(0, color="0.4", lw=0.6)
    for x in (1.0, 9 / 5, 3.0):
        ax.axvline(x, color="0.6", lw=0.5, ls="-.")
    present = sorted(set(np.unique(diagram.labels)))
    handles = [Patch(facecolor=_COLOURS[REGIONS[i]], edgecolor="0.5", label=REGIONS[i])
               for i in present]
    if oscillons:
        xs, ys, _ = zip(*oscillons, strict=True)
        (dots,) = ax.plot(xs, ys, "o", color="k", ms=4, label="stable oscillons")
        handles.append(dots)
        ax.annotate("stable oscillons\n(Figs. 2, 3)", (max(xs), np.mean(ys)), fontsize=8,
                    xytext=(8, -4), textcoords="offset points")
    handles += ax.get_legend_handles_labels()[0][: len(lines)]
    # beside the plot, not on it: inside it covered the curves near mu eta = 1 (kappa = 1/2)
    ax.legend(handles=handles, fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0),
              borderaxespad=0.0)
    ax.set_xlim(s[0], s[-1])
    ax.set_ylim(eps[0], eps[-1])
    ax.set_xlabel(rf"$\mu\eta$  ($\mu$ = {mu:.3g} fixed, $\eta$ varies)")
    ax.set_ylabel(r"$\varepsilon$")
    quintic = {PRINTED: " (as printed)", DENSITY: " (the density's)"}.get(kappa, "")
    ax.set_title(rf"Eq. (A): stable rolls and squares, quintic $\kappa$ = {kappa:g}{quintic}",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=150)
