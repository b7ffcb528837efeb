"""The largest stable step of IMEX SBDF1-4: analysis tables, figure, and 2D checks.

    python docs/make_stability.py            # analysis tables + docs/img/stability_dt.png
    python docs/make_stability.py --runs     # also the 2D runs that check the predictions

Analysis (:mod:`fem_granular.imex_stability`): the amplification factor of the linearised
schemes about the flat state and about the radial Fig. 2 oscillon (axisymmetric, P1 on a
radial grid of h = 1 in the disk R = 40 of ``cases/oscillon_disk_p1.toml``, far field at μ:
the state that case is seeded with, a steady state of the full dynamics), the
largest stable dt against the shift s, which term moves that limit when made implicit, and
the effect of an Eyre-type density stabiliser. Dense matrices, single-threaded: 2.7 min of
CPU. The 2D runs (``--runs``: the oscillon disk either side of each predicted SBDF1/2
limit, and the benchmark's Gaussian seed, whose first step meets the density guard) take
0.5 min more. Results are printed as Markdown tables for ``docs/numerics.md``.
"""

from __future__ import annotations

import argparse
import os
import pickle
import sys
import time
import tomllib
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")       # the machine is shared
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

import fem_granular as fg  # noqa: E402
from fem_granular import imex_stability as st  # noqa: E402
from fem_granular import oscillon as osc  # noqa: E402
from fem_granular.state import State  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
FIGURE = ROOT / "docs" / "img" / "stability_dt.png"
ORDERS = (1, 2, 3, 4)
SHIFTS = (0.0, 0.25, 0.4, 0.527, 0.75, 1.0, 1.5, 2.0, 3.0)
DT_MAX = 8.0
#: Flat-state wavenumbers: beyond k = 20 the implicit -(1 + ib)k^2 damps everything.
K_FLAT = np.linspace(0.0, 20.0, 801)
#: The term a Gauss-Seidel ordering (ψ solved first, then the drift from q^{n+1}) makes
#: implicit at no cost.
GS = "drift rho_s grad q'"


def table(title: str, rows: dict, cols: tuple, fmt=lambda x: f"{x:.2f}") -> str:
    head = f"| {title} | " + " | ".join(f"{c:g}" for c in cols) + " |"
    lines = [head, "|" + " --- |" * (len(cols) + 1)]
    for name, vals in rows.items():
        cells = [f"> {DT_MAX:g}" if np.isinf(v) else fmt(v) for v in vals]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def oscillon_terms(R: float = 40.0, h: float = 1.0) -> st.RadialTerms:
    """The radial Fig. 2 oscillon (far field at μ, P1) and its linearisation."""
    sol = osc.solve(osc.FIG2, space=osc.radial_space(R, h, order=1))
    return st.radial_terms(sol)


def oscillon_limit(t: st.RadialTerms, s: float, order: int, **kw) -> float:
    J_i, J_e = st.split(t, s, **kw)
    return st.largest_stable_dt(lambda dt: st.amplification(t.M, J_i, J_e, dt, order),
                                dt_max=DT_MAX, ratio=1.15, rtol=5e-3)


def flat_limit(s: float, order: int) -> float:
    return st.largest_stable_dt(
        lambda dt: st.flat_state_amplification(osc.FIG2, s, dt, order, K_FLAT),
        dt_max=DT_MAX, ratio=1.15, rtol=5e-3)


def analysis() -> dict:
    t0 = time.process_time()
    t = oscillon_terms()
    out = {"flat": {k: [flat_limit(s, k) for s in SHIFTS] for k in ORDERS}}
    print(f"flat state done, {time.process_time() - t0:.0f} s CPU", file=sys.stderr)
    out["oscillon"] = {k: [oscillon_limit(t, s, k) for s in SHIFTS] for k in ORDERS}
    print(f"oscillon done, {time.process_time() - t0:.0f} s CPU", file=sys.stderr)
    # which term moves the limit: made implicit one at a time
    cases = [(0.25, 2), (0.527, 3), (1.0, 3), (1.0, 4)]
    out["moved"] = {(s, k): {"none": oscillon_limit(t, s, k)}
                    | {name: oscillon_limit(t, s, k, implicit=(name,)) for name in st.TERMS}
                    for s, k in cases}
    print(f"switching done, {time.process_time() - t0:.0f} s CPU", file=sys.stderr)
    # the drift evaluated with q^{n+1} (psi is solved first): rho_s grad q' implicit
    out["gauss_seidel"] = {k: [oscillon_limit(t, s, k, implicit=(GS,)) for s in SHIFTS]
                           for k in (3, 4)}
    out["eyre"] = {(s, k, c): oscillon_limit(t, s, k, eyre=c)
                   for s, k in ((1.0, 2), (1.0, 3), (1.0, 4)) for c in (0.5, 2.0, 8.0)}
    out["coarse_check"] = {h: oscillon_limit(oscillon_terms(h=h), 0.25, 2) for h in (0.5,)}
    # amplification curves for the figure
    dts = np.geomspace(0.1, DT_MAX, 40)
    curves = {}
    for s in (0.25, 1.0):
        J_i, J_e = st.split(t, s)
        curves[s] = {k: [st.amplification(t.M, J_i, J_e, dt, k) for dt in dts] for k in ORDERS}
    out["curves"] = (dts, curves)
    print(f"analysis: {time.process_time() - t0:.0f} s CPU", file=sys.stderr)
    return out


def figure(res: dict, runs: dict | None) -> None:
    fig = Figure(figsize=(10, 4.8))
    FigureCanvasAgg(fig)
    ax1, ax2 = fig.subplots(1, 2)
    dts, curves = res["curves"]
    colors = {1: "tab:blue", 2: "tab:orange", 3: "tab:green", 4: "tab:red"}
    for s, ls in ((1.0, "-"), (0.25, "--")):
        for k in ORDERS:
            ax1.semilogx(dts, np.array(curves[s][k]) - 1, ls, color=colors[k],
                         label=f"SBDF{k}" if s == 1.0 else None)
    ax1.set_yscale("symlog", linthresh=1e-6)
    ax1.axhline(0, color="0.5", lw=0.6)
    ax1.set_xlabel(r"$\Delta t$")
    ax1.set_ylabel(r"amplification $\varrho(C) - 1$")
    ax1.set_title("radial oscillon, m = 0: s = 1 (solid), s = 0.25 (dashed)", fontsize=9)
    ax1.legend(fontsize=8)
    s = np.array(SHIFTS)
    for k in ORDERS:
        osc_dt = np.minimum(res["oscillon"][k], 1.05 * DT_MAX)
        flat_dt = np.minimum(res["flat"][k], 1.05 * DT_MAX)
        ax2.plot(s, osc_dt, "o-", color=colors[k], label=f"SBDF{k} oscillon")
        ax2.plot(s, flat_dt, ":", color=colors[k], label=f"SBDF{k} flat state")
        if k in res["gauss_seidel"]:
            ax2.plot(s, np.minimum(res["gauss_seidel"][k], 1.05 * DT_MAX), "-.", lw=1,
                     color=colors[k], label=f"SBDF{k} oscillon, drift from $q^{{n+1}}$")
    if runs:
        for (scheme, shift, dt), ok in runs["disk"].items():
            ax2.plot(shift, dt, "P" if ok else "X", ms=7, mfc="none" if ok else None,
                     color=colors[int(scheme[-1])])
    ax2.axhline(DT_MAX, color="0.6", lw=0.5)
    ax2.text(0.02, DT_MAX * 1.07, f"no limit up to {DT_MAX:g}", fontsize=7, color="0.4")
    ax2.set_xlabel("shift s")
    ax2.set_ylabel(r"largest stable $\Delta t$")
    ax2.set_ylim(0, DT_MAX * 1.2)
    ax2.set_title("lines: analysis; 2D disk runs: + stable, x unstable", fontsize=9)
    fig.legend(*ax2.get_legend_handles_labels(), fontsize=7, ncol=5, loc="lower center")
    fig.tight_layout(rect=(0, 0.12, 1, 1))
    fig.savefig(FIGURE, dpi=80)


# ----------------------------------------------------------------------------- 2D runs


def disk_case(scheme: str, shift: float, dt: float, h: float = 1.0, steps: int = 100) -> dict:
    """``cases/oscillon_disk_p1.toml`` (the radial oscillon in a disk R = 40, P1) at a coarse h."""
    case = tomllib.loads((ROOT / "cases" / "oscillon_disk_p1.toml").read_text())
    case["mesh"]["h"] = h
    case["time"].update(scheme=scheme, dt=dt, shift=shift, t_end=steps * dt)
    case["output"]["save_every"] = steps * dt
    return case


def disk_stable(scheme: str, shift: float, dt: float, steps: int = 100) -> bool:
    """Whether the step-to-step change of |ψ(0)| decays over ``steps`` steps of the 2D
    oscillon disk: its mean over the last 10 steps below that over steps 2-11 (and no
    blow-up). A linear instability grows from the seed's O(1e-3) mismatch with the 2D
    mesh; a stable run relaxes, with changes falling to O(1e-5) (measured)."""
    sim = fg.build(disk_case(scheme, shift, dt, steps=steps))
    centre = int(np.argmin((sim.ops.points ** 2).sum(axis=1)))
    state, trace = sim.state, []
    for _ in range(steps):
        state = sim.stepper.step(state)
        if sim.stepper.check(state) is not None:
            return False
        trace.append(np.hypot(*state.U[2 * centre:2 * centre + 2]))
    change = np.abs(np.diff(trace))
    return bool(change[-10:].mean() < change[1:11].mean())


def disk_trials(res: dict) -> list[tuple[str, float, float]]:
    """0.9 and 1.1 times each predicted SBDF1/2 limit (dt = 8 where none is predicted),
    where the build guard allows the step (dt (max growth - s) <= 0.5)."""
    from fem_granular.theory import max_growth_rate

    trials = []
    for k in (1, 2):
        for s, lim in zip(SHIFTS, res["oscillon"][k], strict=True):
            cap = 0.5 / max(max_growth_rate(osc.FIG2, rho0=0.0) - s, 1e-9)
            for dt in ((DT_MAX,) if np.isinf(lim) else (0.9 * lim, 1.1 * lim)):
                if dt <= cap and s in (0.25, 0.4, 0.527, 1.0, 3.0):
                    trials.append((f"sbdf{k}", s, round(dt, 3)))
    return trials


def seed_case(h: float, shift: float, dt: float, steps: int) -> dict:
    """The benchmark's Gaussian seed A = 1.5, w = 4 on the square L = 40 (ρ in equilibrium)."""
    return {"model": dict(gamma=1.8, omega=1.0, b=2.0, alpha=1.0, eta=2.78, mu=0.527),
            "container": dict(shape="rectangle", lx=40.0, ly=40.0), "mesh": dict(h=h),
            "initial": dict(psi="gaussians", rho="equilibrium",
                            bumps=[dict(x=0.0, y=0.0, amplitude=1.5, width=4.0)]),
            "time": dict(scheme="sbdf2", dt=dt, t_end=steps * dt, shift=shift),
            "output": dict(folder="runs/unused", save_every=steps * dt)}


def discrete_equilibrium(sim: fg.Simulation) -> np.ndarray:
    r"""The null vector of :math:`\beta K + \alpha D(q^0)` with mean μ, where
    :math:`D(q)\rho` = ``ops.drift(rho, q)``: the density the scheme itself keeps fixed
    at frozen :math:`q^0` (the nodal :math:`\rho_0 e^{-\eta q}` balances only to O(h²))."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    ops, p = sim.ops, sim.case.model
    U = sim.state.U
    q = U[0::2] ** 2 + U[1::2] ** 2
    w = sp.diags(ops.area) @ ops.A
    D = ops.GT @ sp.diags(ops.G @ q) @ sp.vstack([w, w])
    A = (p.beta * ops.K + p.alpha * D).tolil()
    A[0, :] = ops.m                       # replace one (dependent) row by the mass
    rhs = np.zeros(ops.n_nodes)
    rhs[0] = p.mu * ops.m.sum()
    return spla.spsolve(A.tocsc(), rhs)


def first_step_min(h: float, dt: float, eyre: float) -> float:
    r"""min ρ after the SBDF1 start step from the seed with an Eyre term *c*:
    :math:`(m + \Delta t(\beta + c)K)\rho^1 = (m + \Delta t\,cK)\rho^0
    - \Delta t\,\alpha d(\rho^0, q^0)`, i.e. :math:`\rho^1 = \rho^0 - \Delta t(m +
    \Delta t(\beta + c)K)^{-1}\varepsilon` with the discrete imbalance
    :math:`\varepsilon = \beta K\rho^0 + \alpha d(\rho^0, q^0)` of the nodal equilibrium.
    One sparse solve on the seed's mesh; the solver itself is not touched."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    sim = fg.build(seed_case(h, 1.0, 1.0, 1))
    ops, p, U, rho = sim.ops, sim.case.model, sim.state.U, sim.state.rho
    eps = p.beta * (ops.K @ rho) + p.alpha * ops.drift(rho, U[0::2] ** 2 + U[1::2] ** 2)
    A = sp.diags(ops.m) + dt * (p.beta + eyre) * ops.K
    return float((rho - dt * spla.spsolve(A.tocsc(), eps)).min())


def seed_run(h: float, shift: float, dt: float, steps: int, discrete: bool = False
             ) -> tuple[float, int | None]:
    """min ρ after the first step, and the first step the guard refuses (None: none)."""
    sim = fg.build(seed_case(h, shift, dt, steps))
    state = sim.state
    if discrete:
        state = State.initial(state.psi, discrete_equilibrium(sim))
    first_min, failed = None, None
    for i in range(steps):
        state = sim.stepper.step(state)
        first_min = float(state.rho.min()) if first_min is None else first_min
        if sim.stepper.check(state) is not None:
            failed = i + 1
            break
    return first_min, failed


def runs(res: dict) -> dict:
    t0 = time.process_time()
    out = {"disk": {trial: disk_stable(*trial) for trial in disk_trials(res)}}
    print(f"disk runs: {time.process_time() - t0:.0f} s CPU", file=sys.stderr)
    seed = {}
    for h in (0.625, 0.3125):
        for dt in (1.5, 1.6, 2.0, 4.0):
            for discrete in (False, True):
                seed[(h, dt, discrete)] = seed_run(h, 1.0, dt, int(round(50 / dt)), discrete)
    out["seed"] = seed
    out["eyre_first_step"] = {(h, dt, c): first_step_min(h, dt, c) for h in (0.625,)
                              for dt in (1.6, 2.0, 4.0) for c in (0.0, 0.5, 2.0, 8.0)}
    print(f"all runs: {time.process_time() - t0:.0f} s CPU", file=sys.stderr)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", action="store_true", help="also the 2D check runs")
    parser.add_argument("--cache", type=Path, help="keep the analysis in this pickle and "
                        "reuse it if it exists (to redo only the runs or the figure)")
    args = parser.parse_args()
    if args.cache and args.cache.exists():
        res = pickle.loads(args.cache.read_bytes())
    else:
        res = analysis()
        if args.cache:
            args.cache.write_bytes(pickle.dumps(res))
    names = {k: f"SBDF{k}" for k in ORDERS}
    print(table("flat state: s =", {names[k]: v for k, v in res["flat"].items()}, SHIFTS))
    print()
    print(table("oscillon (m = 0): s =", {names[k]: v for k, v in res["oscillon"].items()},
                SHIFTS))
    print()
    for (s, k), row in res["moved"].items():
        print(f"s = {s:g}, SBDF{k}: " + ", ".join(
            f"{name}: " + (f"> {DT_MAX:g}" if np.isinf(v) else f"{v:.2f}")
            for name, v in row.items()))
    print()
    print(table("drift from q^{n+1}: s =", {f"SBDF{k} Gauss-Seidel": v
                                             for k, v in res["gauss_seidel"].items()}, SHIFTS))
    print()
    for (s, k, c), v in res["eyre"].items():
        print(f"Eyre c = {c:g}, s = {s:g}, SBDF{k}: " + (f"> {DT_MAX:g}" if np.isinf(v)
                                                          else f"{v:.2f}"))
    print(f"radial h = 0.5 instead of 1, s = 0.25, SBDF2: {res['coarse_check'][0.5]:.2f}")
    sys.stdout.flush()
    checks = runs(res) if args.runs else None
    if checks:
        print()
        for (scheme, s, dt), ok in checks["disk"].items():
            print(f"disk h = 1, {scheme}, s = {s:g}, dt = {dt:g}: "
                  f"{'stable' if ok else 'UNSTABLE'}")
        for (h, dt, discrete), (rmin, failed) in checks["seed"].items():
            print(f"seed h = {h:g}, dt = {dt:g}, rho0 {'discrete' if discrete else 'nodal'}:"
                  f" min rho after step 1 = {rmin:.2e}, guard trips at step {failed}")
        for (h, dt, c), rmin in checks["eyre_first_step"].items():
            print(f"first step, seed h = {h:g}, dt = {dt:g}, Eyre c = {c:g}: min rho {rmin:.2e}")
    figure(res, checks)
    print(f"wrote {FIGURE.relative_to(ROOT)} ({FIGURE.stat().st_size // 1024} kB)")


if __name__ == "__main__":
    main()
