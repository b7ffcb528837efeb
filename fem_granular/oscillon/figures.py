r"""Figures and tables of the radial oscillon: Fig. 2 (the profile), Fig. 3 (the branch), the
azimuthal spectra along the branch, and CSV tables of branch rows.

Every figure is a :class:`matplotlib.figure.Figure` on the Agg canvas (not pyplot), so a
notebook's backend and open figures are left alone; matplotlib is imported with the first
figure, not with the solver.
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from scipy.special import kv

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from .continuation import Branch, BranchPoint
    from .interaction import InteractionLaw
    from .modes import ModeBranch
    from .radial import OscillonSolution
    from .tails import TailFit


def _figure(width: float, height: float) -> Figure:
    """A figure on the Agg canvas (not pyplot, so a notebook's backend is left alone);
    matplotlib is imported here, on the first figure, not with the solver."""
    from ..inline import InlineFigure

    return InlineFigure(figsize=(width, height))


def plot_profile(sol: OscillonSolution, path: str, tail: TailFit | None = None) -> None:
    r"""Fig. 2: :math:`\mathrm{Re}\,\psi`, :math:`\mathrm{Im}\,\psi`; :math:`|\psi|` (log,
    with the fitted tail); :math:`\rho` against *r*."""
    p, r, psi = sol.params, sol.r, sol.psi
    fig = _figure(6, 8)
    ax = fig.subplots(3, 1, sharex=True)
    ax[0].plot(r, psi.real, label=r"Re $\psi$")
    ax[0].plot(r, psi.imag, label=r"Im $\psi$")
    ax[0].axhline(0, color="0.6", lw=0.5)
    ax[0].legend()
    ax[0].set_title(rf"$\gamma$ = {p.gamma:g}, $\mu$ = {p.mu:g}, b = {p.b:g}, "
                    rf"$\omega$ = {p.omega:g}, $\alpha$ = {p.alpha:g}, $\eta$ = {p.eta:.4g}: "
                    rf"$|\psi(0)|$ = {sol.psi0:.6f}, m = {sol.mass_deficit:.4f}", fontsize=8)
    ax[1].semilogy(r, np.abs(psi), label=r"$|\psi|$")
    if tail is not None:
        env = np.abs(kv(0, -tail.p * r[1:]))
        ref = np.searchsorted(r, tail.window[0])
        ax[1].semilogy(r[1:], env * np.abs(psi[ref]) / env[ref - 1], "--",
                       label=rf"$|K_0(-pr)|$, p = {tail.p.real:.5f} + {tail.p.imag:.5f}i")
    ax[1].set_ylim(1e-8, 2)
    ax[1].legend(fontsize=8)
    ax[2].plot(r, sol.rho, color="tab:brown", label=r"$\rho = \rho_0 e^{-\eta|\psi|^2}$")
    ax[2].legend()
    ax[2].set_xlabel("r")
    ax[2].set_xlim(0, min(sol.R, 50))
    fig.tight_layout()
    fig.savefig(path, dpi=150)


def _segments(points: list[BranchPoint]) -> list[tuple[bool, list[BranchPoint]]]:
    """Consecutive runs of equal stability, each sharing its end point with the next."""
    runs: list[tuple[bool, list[BranchPoint]]] = []
    for q in points:
        if runs and runs[-1][0] == q.stable:
            runs[-1][1].append(q)
        else:
            if runs:
                runs[-1][1].append(q)
            runs.append((q.stable, [q]))
    return runs


def plot_branch(branch: Branch, path: str) -> None:
    r"""Fig. 3: largest eigenvalue, :math:`|\psi(0)|` and *m* against :math:`\gamma`; stable
    solid, unstable dashed; folds marked."""
    fig = _figure(6, 9)
    ax = fig.subplots(3, 1, sharex=True)
    for stable, run in _segments(branch.points):
        g = [q.gamma for q in run]
        style = dict(color="k", ls="-" if stable else "--", lw=1.4 if stable else 1.0)
        ax[0].plot(g, [q.lam for q in run], **style)
        ax[1].plot(g, [q.psi0 for q in run], **style)
        ax[2].plot(g, [q.mass_deficit for q in run], **style)
    ax[0].axhline(0, color="0.6", lw=0.5)
    ax[0].set_ylabel(r"largest $\mathrm{Re}\,\lambda$")
    for f in branch.folds:
        ax[1].plot(f.gamma, f.psi0, "o", color="tab:red", ms=4)
        ax[2].plot(f.gamma, f.mass_deficit, "o", color="tab:red", ms=4)
    for i, f in enumerate(f for f in branch.bounding_folds() if f is not None):
        for a in ax:
            a.axvline(f.gamma, color="tab:red", lw=0.5, ls=":")
        ax[1].annotate(rf"$\gamma_{{c{i + 1}}}$ = {f.gamma:.5f}", (f.gamma, f.psi0),
                       fontsize=8, xytext=(4, -12 if i else 6), textcoords="offset points")
    ax[1].set_ylabel(r"$|\psi(0)|$")
    ax[2].set_ylabel("m")
    ax[2].set_xlabel(r"$\gamma$  ($\mu$ = 0.527, b = 2, $\omega = \alpha$ = 1, $\eta = 5/\gamma$)")
    fig.tight_layout()
    fig.savefig(path, dpi=150)


def plot_mode_branch(mb: ModeBranch, path: str) -> None:
    r"""Largest :math:`\mathrm{Re}\,\lambda` for each *m* (symlog axis): (a) against
    :math:`\gamma` along the whole branch, the stable segment thick, the folds
    :math:`\gamma_{c1}, \gamma_{c2}` marked; (b) on the stable segment against the mass
    deficit, which spreads out the narrow range of :math:`\gamma` below :math:`\gamma_{c2}`
    where the oscillon widens."""
    fig = _figure(8.2, 7.5)
    ax, bx = fig.subplots(2, 1)
    g = np.array([q.gamma for q in mb.branch.points])
    deficit = -np.array([q.mass_deficit for q in mb.branch.points])
    seg = mb.stable_segment()
    for j, m in enumerate(mb.modes):
        line, = ax.plot(g, mb.lam[:, j], lw=0.8, alpha=0.5)
        ax.plot(g[seg], mb.lam[seg, j], lw=1.8, color=line.get_color(), label=f"m = {m}")
        bx.plot(deficit[seg], mb.lam[seg, j], lw=1.5, color=line.get_color(), label=f"m = {m}")
    for i, f in enumerate(f for f in mb.branch.bounding_folds() if f is not None):
        ax.axvline(f.gamma, color="tab:red", lw=0.6, ls=":")
        ax.annotate(rf"$\gamma_{{c{i + 1}}}$", (f.gamma, 1), xycoords=("data", "axes fraction"),
                    xytext=(2, -12), textcoords="offset points", fontsize=8)
    for a in (ax, bx):
        a.axhline(0, color="k", lw=0.5)
        a.set_yscale("symlog", linthresh=1e-4)
        a.set_ylabel(r"largest Re $\lambda$ for $\cos m\theta$")
    ax.set_xlabel(r"$\gamma$  ($\mu$ = 0.527, b = 2, $\omega = \alpha$ = 1, $\eta = 5/\gamma$)")
    ax.set_title("(a) the branch; thick: axisymmetrically stable, between the folds",
                 fontsize=9)
    # one legend for both panels, beside (a): inside it covered the curves
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    bx.set_xlabel(r"mass deficit $-m$ along the stable segment ($\gamma_{c1}$ left, "
                  r"$\gamma_{c2}$ right)")
    bx.set_title("(b) the stable segment (m = 1 without the neutral translation)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90)


def plot_interaction(law: InteractionLaw, path: str,
                     measured: Sequence[tuple[str, str, np.ndarray, np.ndarray]] = (),
                     d_range: tuple[float, float] = (8.0, 36.0)) -> None:
    r"""The pair law: :math:`\dot d` against *d* for opposite and like phase.

    Left, :math:`\dot d`; right, the reduced velocity :math:`\dot d\,\sqrt d\,
    e^{-\mathrm{Re}\,p\,d}`, in which the asymptotic law is a cosine of constant amplitude.
    Curves: the law against the centres' distance (solid), its cosine form (dotted), and the
    law against the distance of the :math:`|\psi|` maxima of the relaxed pair (dashed,
    :meth:`~.interaction.InteractionLaw.peak_distance`), which is what a peak tracker sees.
    ``measured`` holds ``(phase, label, d, ddot)`` samples, drawn as points; bound
    distances are marked on the axis.
    """
    d = np.linspace(*d_range, 400)

    def reduced(x: np.ndarray) -> np.ndarray:  # the factor that makes the law a cosine
        return np.sqrt(x) * np.exp(-law.p.real * x)

    fig = _figure(10, 7)
    ax = fig.subplots(2, 2, sharex=True)
    for row, phase in enumerate(("opposite", "like")):
        v = law.velocity(d, phase)
        # the first-order peak offset exceeds 1 (and turns back) below d = 13
        coarse = d[::8][d[::8] >= 13]
        peaks = np.array([law.peak_distance(x, phase) for x in coarse])
        for col, k in enumerate((np.ones_like, reduced)):
            a = ax[row, col]
            a.plot(d, v * k(d), "k-", lw=1.3, label="law, centre distance")
            a.plot(d, law.asymptotic(d, phase) * k(d), "k:", lw=1.0, label="cosine form")
            a.plot(peaks, law.velocity(coarse, phase) * k(peaks), "--",
                   color="tab:blue", lw=1.0, label="law, peak distance")
            labelled = set()
            for ph, label, dm, vm in measured:
                if ph == phase:
                    a.plot(dm, vm * k(dm), ".", ms=3, color="tab:orange",
                           label=None if label in labelled else label)
                    labelled.add(label)
            for b in law.bound_distances(phase, *d_range):
                a.axvline(b, color="tab:red", lw=0.6, ls=":")
            a.axhline(0, color="0.5", lw=0.5)
            a.set_xlim(*d_range)
        ax[row, 0].set_ylabel(rf"{phase}: $\dot d$")
        ax[row, 1].set_ylabel(r"$\dot d\,\sqrt{d}\,e^{-\mathrm{Re}\,p\,d}$")
        ax[row, 0].set_ylim(-1.5 * abs(v[d > 12]).max(), 1.5 * abs(v[d > 12]).max())
    ax[0, 1].legend(fontsize=7)
    for a in ax[1]:
        a.set_xlabel("d")
    p = law.p
    fig.suptitle(rf"two oscillons, $\gamma$ = {law.solution.params.gamma:g}, far field "
                 rf"$\mu$ = {law.solution.rho0:g}: $\dot d = -2\sigma\,\mathrm{{Re}}"
                 rf"[\mathcal{{K}} K_1(-pd)]$, p = {p.real:.4f} + {p.imag:.4f}i; dotted red: "
                 "bound", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def write_csv(rows: list[dict], path: str) -> None:
    """Write table rows (dicts with the same keys) as CSV."""

    with open(path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
