"""fem-granular against py-pde and a cosine pseudo-spectral code on the same model and square.

Run from the project root (py-pde and numba: ``pip install -e '.[bench]'``)::

    python benchmarks/vs_pypde.py --quick          # ~10-15 minutes: threshold 1e-3 only
    python benchmarks/vs_pypde.py                  # full: 1e-3, 1e-4, 1e-5; a few hours
    python benchmarks/vs_pypde.py --json out.json  # also write every measured run
    python benchmarks/vs_pypde.py --matched-only --thresholds 1e-4 --orders 2 3 4
                                                   # one threshold of the full run's matched
                                                   # view, no fixed-unknowns view

Two views
---------
Matched accuracy (what a user cares about)
    For each task and threshold (1e-3; the full run also 1e-4 and 1e-5, where reachable)
    each tool at its cheapest passing resolution and setting: fem-granular over the
    structured mesh n (``GRIDS``: P1 on n = 64-512; orders 2-4 on n = 8-96, 14 and 20
    among them, whose (p n + 1)^2 nodes the tables print), the element order
    (``OUR_ORDERS``, 1-4; an order the installed package rejects is skipped), the scheme
    and dt; py-pde over its
    grid, solver and tolerance or dt; the spectral code over its grid n, scheme, dt (up to
    4) and shift (0.5 to 2, and mu). Grids are searched coarse to fine, and on each grid
    the settings cheap to dear, the first passing one kept, as below; the cheapest
    passing cost so far (over the grids, and over the orders: P2-P4 first, P1 last) is a
    bound: a failing setting that already costs more ends its ladder. Grids that cannot
    pass are skipped without a search: P1 grids whose spatial error (h^2 from the
    reference runs) misses 0.9 of the threshold, P2-P4 grids whose accurate probe (SBDF4,
    dt = 0.25) does, py-pde grids where the least error of a coarser grid scaled by h^2
    misses the threshold, spectral grids whose probe (ETDRK4, dt = 0.25, shift mu)
    misses 0.9 of it. The grid search ends at the first fem-granular grid whose lower
    bound (its unknowns at half the least cost per unknown and step measured, at the
    largest dt) reaches the bound, and for py-pde and the spectral code at the first grid
    dearer than it (or passing nothing below it). The spectral code's converged value
    (``SPECTRAL_CONVERGED``) is printed against the references. Each threshold ends with
    exactly the lines ``ratio py-pde / fem-granular: CPU Nx`` and ``ratio spectral /
    fem-granular: CPU Nx`` (CPU seconds per unit simulated time; the tables give wall
    time too), with the date and load.
Fixed unknowns (the earlier view, kept)
    fem-granular and py-pde at 129^2 (threshold 1e-3) and, in the full run, 513^2 (1e-4)
    unknowns per field, below. A setting searched in both views is run once.

What is compared
----------------
The Tsimring-Aranson model (``docs/model.md``) on the square [-20, 20]^2 (L = 40)
with no-flux walls, Fig. 2 parameters (omega = 1, b = 2, alpha = 1, eta = 2.78, mu = 0.527),
by three tools, one after the other in this process, all single-threaded:

fem-granular
    P1 triangles with lumped mass, IMEX SBDF2 (``fem_granular.build`` + the controller's
    ``integrate`` / ``integrate_adaptive``). The mesh is STRUCTURED: (n+1)^2 nodes on a
    uniform grid of spacing h = L/n, every square cut along alternating diagonals (so the
    mesh has the square's mirror symmetries). n is even, so the centre is a node.
py-pde
    A cell-centred finite-volume discretisation on ``CartesianGrid`` with m x m cells,
    m = n + 1 (odd, so the centre is a cell centre): the SAME number of unknowns per field
    as the P1 mesh. ``TsimringAransonFV`` is a custom ``PDEBase`` whose right-hand side
    is one numba kernel (``make_evolution_rate``, compiled by py-pde's numba backend):
    the 5-point Laplacian with zero-derivative ghost cells (exactly py-pde's
    ``laplace`` with ``bc={"derivative": 0}``; checked against it at start-up), and the
    drift alpha div(rho grad|psi|^2) in conservative flux form: face fluxes
    rho_f (q_R - q_L)/h with rho_f the mean of the two cells and zero flux through the
    walls, so the total mass h^2 sum(rho) is conserved to round-off.
spectral
    ``benchmarks/spectral.py``: the (n+1)^2 nodes of the same uniform grid, a DCT-I
    (Neumann cosine) basis, the drift by DCT-I/DST-I pairs (mass conserved to round-off),
    IMEX SBDF1-4 with fem-granular's coefficients and shift, or ETD2RK/ETDRK4 with the exact
    2x2 exponential per mode; numpy and ``scipy.fft``. Its time includes the phi-functions
    and inverses, not the grid set-up. Its converged value is printed against the references.

Tasks
-----
``mode``
    Growth of the exact Neumann cosine mode cos(4 pi x'/L) (k = 0.314, near k_c = 0.3076),
    amplitude 1e-3 with the phase of the growing eigenvector, rho = mu uniform, at
    gamma = gamma_c + 0.05, to t = 100.
``oscillon``
    The Fig. 2 oscillon (gamma = 1.8): psi = 1.5 exp(-r^2/16) with the growing phase at
    k_c, rho = rho0 exp(-eta |psi|^2) with discrete mean mu, to t = 200.

Accuracy is the relative error of |psi| at the centre at the final time, against ONE common
reference per task (below), and the relative drift of the total mass (all three tools
conserve it to round-off; it is printed, not searched). Fixed-unknowns thresholds: 1e-3 at
129^2 and 1e-4 at 513^2 (a few times the spatial error each grid can reach). For each tool
and resolution the cheapest setting whose error is at or below the threshold is searched
(cheap to dear, stopping at the first that passes); the reported cost is CPU and wall
seconds per unit of simulated time, the median of ``--reps`` repetitions (one at 513^2).

Settings searched (each grid; fixed-unknowns view at 129^2 and 513^2)
    fem-granular: SBDF2, SBDF3 and SBDF4 (``OUR_SCHEMES``), shift 1 (and 1.5, 2 on the
    oscillon, ``OUR_SHIFTS``), fixed dt
    (``OUR_DTS``: searched per scheme, the cheapest passing scheme is kept), and at 129^2
    the adaptive SBDF2 ladder (``[time] tol``); a supplementary SBDF2 row with shift = mu
    for ``mode``.
    py-pde: ``EulerSolver(adaptive=True, tolerance=...)`` (what ``solver="explicit"``
    gives by default: two half Euler steps per step, first order; ``EULER_TOLS``), and
    ``RungeKuttaSolver(adaptive=False)`` at dt = f * dt_max (classical RK4 at a fixed
    fraction f of its linear stability limit, computed from the discrete spectrum).
    Screened over t in [0, 10] only (full mode): adaptive Runge-Kutta-Fehlberg and
    ``ScipySolver(method="BDF", jac_sparsity=...)`` (implicit, sparse finite-difference
    Jacobian). In the matched-accuracy view (and the quick fixed view) py-pde's settings are
    one list per grid, adaptive Euler (the cheaper per unit time: it runs at its stability
    limit at every tolerance) before RK4; its grids stop at 257^2, as a full-length run on
    513^2 does not fit. py-pde's numba compilation is excluded: the stepper is built (compiled)
    once, run on a short warm-up interval, and then timed from t = 0 on a fresh state; the
    compile time is printed separately. fem-granular's time includes its factorizations;
    mesh and assembly are printed separately as setup.
    spectral: every scheme of ``spectral.ORDER`` with ``SPECTRAL_DTS`` and
    ``SPECTRAL_SHIFTS``, ordered by explicit evaluations per unit time.

Reference
    The same in both views: fem-granular on the structured meshes n = 256 and 512 (n = 128
    and 256 with ``--quick``) at dt = 0.5 (oscillon) / 0.25 (mode), Richardson-extrapolated
    in h (P1 is second order), plus a time correction measured on the n = 128 mesh (Richardson in dt
    from dt/2 and dt/4). For ``mode`` the reference runs use shift = mu, whose time error
    is ~8x smaller than that of shift 1 on this task. The full mode checks the reference
    against py-pde's own extrapolation from 129^2 and 257^2 (RK4: negligible time error).
    ``REFERENCE`` holds the published values of the full run, with their stated error.

513^2
    A full-length py-pde run does not fit (about 10 CPU-s per unit time), and neither does
    fem-granular's ``mode`` run at the dt it needs. Those are timed on t = 0..``T_SHORT``
    and extrapolated per unit time (fem-granular: its two start-up steps with the
    factorizations counted once, the mean later step for all the others), and their error
    at the final time is ESTIMATED (printed with "est."): spatial error from the finer
    runs scaled as h^2, time error of the same setting on the 129^2 grid (fem-granular's
    does not depend on h, checked at 257^2; RK4's is negligible; adaptive Euler's scaled
    by its mean step). fem-granular's ``oscillon`` runs at 513^2 are full length and
    measured (a dt is tried when its estimated error is within 1.5x the threshold).
"""

from __future__ import annotations

import os

# all tools single-threaded: fem-granular's second solver thread off too
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS",
             "FEM_GRANULAR_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402
from dataclasses import asdict, dataclass, field  # noqa: E402

import numpy as np  # noqa: E402
import spectral  # noqa: E402  (benchmarks/spectral.py, beside this script)

import fem_granular as fg  # noqa: E402
from fem_granular.case import ModelParams  # noqa: E402
from fem_granular.controller import BlowUp, integrate, integrate_adaptive  # noqa: E402
from fem_granular.theory import threshold, unstable_phase  # noqa: E402
from fem_granular.triangulation import Mesh2D, check_triangulation  # noqa: E402

L = 40.0
MU = 0.527
ETA = 2.78
FIG2 = dict(gamma=1.8, omega=1.0, b=2.0, alpha=1.0, eta=ETA, mu=MU)
MODE = (4, 0)
MODE_AMPLITUDE = 1e-3
T_SHORT = 2.0           # the interval timed at 513^2 when a full run does not fit
T_SCREEN = 10.0         # the interval of the screening runs
N1, N2, N3 = 128, 256, 512   # mesh intervals per side: 129^2, 257^2, 513^2 unknowns/field
THR_LO, THR_HI = 1e-3, 1e-4  # thresholds at N1 and at N3
#: fem-granular's schemes searched at fixed dt (schemes.SCHEMES; SBDF2 first)
OUR_SCHEMES = ("sbdf2", "sbdf3", "sbdf4")
#: fem-granular's fixed steps, cheap to dear (each divides t_end). The oscillon's list
#: starts above 1.6: that limit was the density guard on a Gaussian seed's first step at a
#: coarser h, and SBDF2 at s = 1 is linearly stable about the oscillon beyond dt = 8
#: (docs/numerics.md, "The largest stable step, analysed"), so accuracy decides here.
OUR_DTS = {"mode": [0.25, 0.2, 0.125, 0.1, 0.08, 0.0625, 0.05, 0.04, 0.03125, 0.025, 0.02],
           "oscillon": [4.0, 2.5, 2.0, 1.6, 1.25, 1.0, 0.8, 0.625, 0.5, 0.4, 0.25]}
#: SBDF3/SBDF4: their time error is O(dt^3)/O(dt^4), so larger steps are tried first on the
#: accuracy-bound mode task; their stable step on the oscillon is about 1.3 (numerics.md)
HIGH_ORDER_DTS = {"mode": [2.0, 1.25, 1.0, 0.5, 0.4, 0.25, 0.2, 0.125, 0.1, 0.0625],
                  "oscillon": [1.25, 1.0, 0.8, 0.625, 0.5, 0.4, 0.25]}


#: fem-granular's implicit shifts searched per task in the matched-accuracy view: on the
#: oscillon s = 2 ran at dt = 4 at half the cost of s = 1 for 1e-3, s = 1.5 at dt = 2.5 at
#: 2.1x less for 1e-4 (benchmarks/shifts.py, docs/numerics.md)
OUR_SHIFTS = {"mode": (1.0,), "oscillon": (1.0, 1.5, 2.0)}
#: fem-granular's element orders ([mesh] order) searched in the matched-accuracy view; an
#: order the installed package rejects is skipped (supported_orders)
OUR_ORDERS = (1, 2, 3, 4)
#: the matched-accuracy view: thresholds, and the grids (intervals per side n: (n+1)^2
#: nodes; py-pde (n+1)^2 cells) searched per tool, coarse to fine
THRESHOLDS = {"quick": (1e-3,), "full": (1e-3, 1e-4, 1e-5)}
GRIDS = {"quick": {"fem-granular": (64, 96, 128, 192), "py-pde": (64, 96, 128),
                   "spectral": (16, 24, 32, 48, 64),
                   "fem-granular P2-P4": (8, 12, 14, 16, 20, 24, 32)},
         "full": {"fem-granular": (64, 96, 128, 192, 256, 384, 512),
                  "py-pde": (64, 96, 128, 192, 256), "spectral": (16, 24, 32, 48, 64, 96, 128),
                  "fem-granular P2-P4": (8, 12, 14, 16, 20, 24, 32, 48, 64, 96)}}
#: the spectral code's steps (each divides both t_end) and shifts, and its explicit
#: evaluations per step (the cost order of the search)
SPECTRAL_DTS = (4.0, 2.5, 2.0, 1.25, 1.0, 0.8, 0.625, 0.5, 0.4, 0.25, 0.2, 0.125, 0.1, 0.0625)
SPECTRAL_SHIFTS = (0.5, MU, 1.0, 1.5, 2.0)
#: the spectral converged value printed per task, ETDRK4 at (n, dt, shift): n = 40, 48 and
#: 64 agree to 4e-9 on the oscillon, and dt/2 moves it by 5e-10 (mode) and 1.5e-8 (oscillon)
SPECTRAL_CONVERGED = {"mode": (48, 0.125, MU), "oscillon": (48, 0.125, 1.0)}
SPECTRAL_STAGES = {"sbdf1": 1, "sbdf2": 1, "sbdf3": 1, "sbdf4": 1, "etd2": 2, "etdrk4": 4}
TOOL_NAMES = {"ours": "fem-granular", "pypde": "py-pde", "spectral": "spectral"}


def our_dts(task: str, scheme: str) -> list[float]:
    """The fixed steps searched for ``scheme`` on ``task``, cheap to dear."""
    return OUR_DTS[task] if scheme == "sbdf2" else HIGH_ORDER_DTS[task]
#: py-pde adaptive Euler tolerances, loose to tight. Looser ones than listed run at the
#: stability limit at the same cost (the quick run shows tol 1e-3..1e-5 alike for mode).
EULER_TOLS = {"quick": {"mode": [1e-5, 1e-7, 1e-8], "oscillon": [1e-3, 1e-4]},
              "full": {"mode": [1e-7, 1e-8, 3e-9, 1e-9], "oscillon": [1e-3, 1e-4, 1e-5]}}


def params(task: str) -> ModelParams:
    p = ModelParams(gamma=FIG2["gamma"], omega=FIG2["omega"], b=FIG2["b"],
                    alpha=FIG2["alpha"], beta=FIG2["alpha"] / ETA, mu=MU)
    if task == "mode":
        p = ModelParams(gamma=threshold(p).gamma_c + 0.05, omega=p.omega, b=p.b,
                        alpha=p.alpha, beta=p.beta, mu=MU)
    return p


T_END = {"mode": 100.0, "oscillon": 200.0}
K_MODE = math.hypot(MODE[0] * math.pi / L, MODE[1] * math.pi / L)
#: The published references (docs/performance.md, full run of 2026-12-18): |psi(0)| at
#: t_end. Their stated relative error, REFERENCE_ERROR: the space and time corrections in
#: them were added as independent, which was checked there to 1e-7..2e-6, and the quick
#: reference (from 129^2 and 257^2) differs from the full one by 9e-7; 1e-6 covers both.
REFERENCE = {"mode": 0.202028990, "oscillon": 0.544040445}
REFERENCE_ERROR = 1e-6
#: the space corrections in them (absolute; Richardson from n = 256 and 512): what the
#: matched-accuracy view's P1 skip scales, with ``--published-reference``
REFERENCE_SPACE = {"mode": -5.07e-6, "oscillon": -2.945e-5}


# ------------------------------------------------------------------------------ results


@dataclass
class Result:
    tool: str
    task: str
    n: int                  # fem-granular: mesh intervals per side; py-pde: cells - 1
    setting: str
    t_sim: float            # simulated interval that was timed
    wall: float
    cpu: float
    psi0: float = float("nan")
    mass_err: float = float("nan")
    steps: int = 0
    setup: float = 0.0      # mesh + assembly (ours) / numba compilation (py-pde), excluded
    ok: bool = True
    note: str = ""
    reps: int = 1
    err: float = float("nan")
    estimated: bool = False
    extra: dict = field(default_factory=dict)

    @property
    def wall_per(self) -> float:
        return self.wall / self.t_sim

    @property
    def cpu_per(self) -> float:
        return self.cpu / self.t_sim


LOG: list[Result] = []


def say(*args) -> None:
    print(*args, flush=True)


def record(r: Result, ref: float | None = None) -> Result:
    if ref is not None and r.ok and not r.estimated:
        r.err = abs(r.psi0 - ref) / ref
    LOG.append(r)
    err = f"{r.err:.2e}{' est.' if r.estimated else ''}" if math.isfinite(r.err) else "-"
    say(f"    {r.tool:12s} {r.task:8s} n={r.n:<4d} {r.setting:34s} t={r.t_sim:<6g} "
        f"cpu/t={r.cpu_per:.4g} wall/t={r.wall_per:.4g} steps={r.steps} "
        f"|psi0|={r.psi0:.8f} err={err} mass={r.mass_err:.1e} {r.note}")
    return r


# ------------------------------------------------------------------------ fem-granular


_MESHES: dict[int, Mesh2D] = {}


def structured_mesh(n: int) -> Mesh2D:
    """(n+1)^2 nodes on [-L/2, L/2]^2, squares cut along alternating diagonals."""
    if n not in _MESHES:
        x = np.linspace(-L / 2, L / 2, n + 1)
        X, Y = np.meshgrid(x, x, indexing="ij")
        pts = np.column_stack([X.ravel(), Y.ravel()])
        idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
        a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
        even = (np.add.outer(np.arange(n), np.arange(n)) % 2 == 0)[..., None]
        t1 = np.where(even, np.stack([a, b, c], -1), np.stack([a, b, d], -1))
        t2 = np.where(even, np.stack([a, c, d], -1), np.stack([b, c, d], -1))
        tri = np.concatenate([t1.reshape(-1, 3), t2.reshape(-1, 3)])
        _MESHES[n] = check_triangulation(pts, tri, f"structured {n}x{n}")
    return _MESHES[n]


def our_case(task: str, n: int, dt: float, t_end: float, shift: float,
             tol: float | None, scheme: str = "sbdf2", order: int = 1) -> dict:
    p = params(task)
    model = dict(FIG2, gamma=p.gamma)
    if task == "mode":
        initial = dict(psi="eigenmode", mode=list(MODE), amplitude=MODE_AMPLITUDE,
                       rho="uniform")
    else:
        initial = dict(psi="gaussians", rho="equilibrium",
                       bumps=[dict(x=0.0, y=0.0, amplitude=1.5, width=4.0)])
    t = dict(scheme=scheme, dt=dt, t_end=t_end, shift=shift)
    if tol is not None:
        t["tol"] = tol
    mesh = dict(h=L / n) if order == 1 else dict(h=L / n, order=order)
    return {"model": model, "container": dict(shape="rectangle", lx=L, ly=L),
            "mesh": mesh, "initial": initial, "time": t,
            "output": dict(folder="runs/vs_pypde_unused", save_every=t_end)}


def run_ours(task: str, n: int, dt: float, *, shift: float = 1.0, tol: float | None = None,
             t_end: float | None = None, t_timed: float | None = None,
             scheme: str = "sbdf2", order: int = 1) -> Result:
    """One fem-granular run; with ``t_timed`` only that interval is stepped and the cost of
    the full run is extrapolated: the start-up steps and the first step of the scheme itself
    (``levels + 1`` steps, with every factorization) once, plus the mean time of the later
    steps for all the others."""
    t_end = T_END[task] if t_end is None else t_end
    setting = (f"P{order} " if order != 1 else "") + f"{scheme.upper()} s={shift:g} " + (
        f"tol={tol:g}" if tol else f"dt={dt:g}")
    w0 = time.perf_counter()
    mesh = structured_mesh(n)
    sim = fg.build(our_case(task, n, dt, t_end, shift, tol, scheme, order), mesh=mesh)
    setup = time.perf_counter() - w0
    centre = int(np.argmin(np.hypot(*sim.mesh.points.T)))
    ok, note = True, ""
    if t_timed is not None:
        start = sim.stepper.scheme.levels + 1
        n_timed = max(round(t_timed / dt), start + 2)
        w0, c0 = time.perf_counter(), time.process_time()
        state, _ = integrate(sim.stepper, sim.state, start)
        w1, c1 = time.perf_counter(), time.process_time()
        state, _ = integrate(sim.stepper, state, n_timed - start)
        w2, c2 = time.perf_counter(), time.process_time()
        per_w, per_c = (w2 - w1) / (n_timed - start), (c2 - c1) / (n_timed - start)
        wall = (w1 - w0) + per_w * (sim.n_steps - start)
        cpu = (c1 - c0) + per_c * (sim.n_steps - start)
        note = (f"stepped t = 0..{t_timed:g}, cost extrapolated to t = {t_end:g}: start-up "
                f"({start} steps, with the factorizations) {c1 - c0:.1f} CPU-s, "
                f"{per_c * 1e3:.0f} CPU-ms/step")
        return Result("fem-granular", task, n, setting, t_end, wall, cpu, float("nan"),
                      abs(sim.ops.integral(state.rho) / (MU * L * L) - 1.0), sim.n_steps,
                      setup, True, note, extra=dict(shift=shift, dt=dt, tol=tol,
                                                    timed=t_timed, scheme=scheme, order=order))
    w0, c0 = time.perf_counter(), time.process_time()
    try:
        if tol is None:
            state, status = integrate(sim.stepper, sim.state, sim.n_steps)
        else:
            state, status = integrate_adaptive(sim.stepper, sim.state, t_end, sim.ladder, tol)
        ok = status == "completed"
    except BlowUp as err:
        state, ok, note = err.state, False, "blew up"
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    steps = state.step if tol is None else state.control.accepted + state.control.rejected
    if tol is not None:
        note += f"{state.control.rejected} rejected, {sim.stepper.factorizations} LU"
    return Result("fem-granular", task, n, setting, t_end, wall, cpu,
                  float(abs(state.psi[centre])) if ok else float("nan"),
                  abs(sim.ops.integral(state.rho) / (MU * L * L) - 1.0), steps, setup, ok,
                  note, extra=dict(shift=shift, dt=dt, tol=tol, scheme=scheme, order=order))


# ------------------------------------------------------------------------------ py-pde


def _import_pde():
    import pde  # noqa: F401  (py-pde, optional: pip install -e '.[bench]')

    # make_evolution_rate(state, backend) is the numba hook from py-pde 0.59 on (it replaced
    # _make_pde_rhs_numba); an older py-pde would silently run the slow numpy path instead
    version = tuple(int(x) for x in pde.__version__.split(".")[:2] if x.isdigit())
    if version < (0, 59):
        sys.exit(f"benchmarks/vs_pypde.py needs py-pde >= 0.59 (found {pde.__version__})")
    pde.config["backend.numba.multithreading"] = "never"
    return pde


#: the jitted right-hand sides by (parameters, h): py-pde passes a jitted function through
#: unchanged, so each solver built for the same task and grid reuses it
_COMPILED_RHS: dict[tuple, object] = {}


def make_fv_pde(pde):
    """The py-pde model class (defined here so that importing this file needs no py-pde)."""

    class TsimringAransonFV(pde.PDEBase):
        """Tsimring-Aranson on a Cartesian grid: (u, v, rho) as a FieldCollection.

        Laplacians with zero-derivative ghost cells; the drift as a divergence of face
        fluxes rho_f (q_R - q_L)/h, rho_f the two-cell mean, zero through the walls.
        """

        explicit_time_dependence = False

        def __init__(self, p: ModelParams, h: float):
            super().__init__()
            self.p, self.h = p, float(h)

        def evolution_rate(self, state, t=0):
            """numpy version with py-pde's own operators (used to check the kernel)."""
            p, bc = self.p, {"derivative": 0}
            u, v, rho = state
            lu, lv, lr = u.laplace(bc).data, v.laplace(bc).data, rho.laplace(bc).data
            q = u.data**2 + v.data**2
            r = rho.data
            fx = 0.5 * (r[1:, :] + r[:-1, :]) * (q[1:, :] - q[:-1, :])
            fy = 0.5 * (r[:, 1:] + r[:, :-1]) * (q[:, 1:] - q[:, :-1])
            div = np.zeros_like(r)
            div[:-1, :] += fx
            div[1:, :] -= fx
            div[:, :-1] += fy
            div[:, 1:] -= fy
            s = q + r
            out = state.copy()
            out[0].data = ((p.gamma - 1) * u.data - p.omega * v.data + lu - p.b * lv
                           - s * u.data)
            out[1].data = (p.omega * u.data - (p.gamma + 1) * v.data + p.b * lu + lv
                           - s * v.data)
            out[2].data = p.alpha * div / self.h**2 + p.beta * lr
            return out

        def make_evolution_rate(self, state, backend):
            if getattr(backend, "implementation", "") != "numba":
                raise NotImplementedError
            p = self.p
            g, om, b, al, be = p.gamma, p.omega, p.b, p.alpha, p.beta
            key = (g, om, b, al, be, self.h)
            if key in _COMPILED_RHS:       # one compilation per task and grid, not per solver
                return _COMPILED_RHS[key]
            ih2 = 1.0 / self.h**2

            def rhs(y, t=0.0):
                u, v, r = y[0], y[1], y[2]
                n0, n1 = u.shape
                out = np.empty_like(y)
                q = u * u + v * v
                for i in range(n0):
                    im = i - 1 if i > 0 else 0
                    ip = i + 1 if i < n0 - 1 else n0 - 1
                    for j in range(n1):
                        jm = j - 1 if j > 0 else 0
                        jp = j + 1 if j < n1 - 1 else n1 - 1
                        uc, vc, rc, qc = u[i, j], v[i, j], r[i, j], q[i, j]
                        lu = (u[ip, j] + u[im, j] + u[i, jp] + u[i, jm] - 4.0 * uc) * ih2
                        lv = (v[ip, j] + v[im, j] + v[i, jp] + v[i, jm] - 4.0 * vc) * ih2
                        lr = (r[ip, j] + r[im, j] + r[i, jp] + r[i, jm] - 4.0 * rc) * ih2
                        # face fluxes; at a wall the mirrored neighbour makes them zero
                        div = ((rc + r[ip, j]) * (q[ip, j] - qc)
                               - (rc + r[im, j]) * (qc - q[im, j])
                               + (rc + r[i, jp]) * (q[i, jp] - qc)
                               - (rc + r[i, jm]) * (qc - q[i, jm])) * (0.5 * ih2)
                        s = qc + rc
                        out[0, i, j] = (g - 1.0) * uc - om * vc + lu - b * lv - s * uc
                        out[1, i, j] = om * uc - (g + 1.0) * vc + b * lu + lv - s * vc
                        out[2, i, j] = al * div + be * lr
                return out

            _COMPILED_RHS[key] = backend.compile_function(rhs)
            return _COMPILED_RHS[key]

    return TsimringAransonFV


def seed(task: str, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The task's initial psi at the points (x, y), and its density up to the factor that
    makes each tool's discrete mean mu (``mode``: uniform; ``oscillon``: exp(-eta|psi|^2))."""
    p = params(task)
    if task == "mode":
        shape = (np.cos(MODE[0] * math.pi * (x / L + 0.5))
                 * np.cos(MODE[1] * math.pi * (y / L + 0.5)))
        return MODE_AMPLITUDE * np.exp(1j * unstable_phase(K_MODE, p)) * shape, np.ones_like(x)
    psi = 1.5 * np.exp(1j * unstable_phase(threshold(p).k_c, p)) * np.exp(-(x**2 + y**2) / 16)
    return psi, np.exp(-ETA * np.abs(psi) ** 2)


def pypde_state(pde, task: str, m: int):
    grid = pde.CartesianGrid([[-L / 2, L / 2], [-L / 2, L / 2]], [m, m], periodic=False)
    psi, g = seed(task, grid.cell_coords[..., 0], grid.cell_coords[..., 1])
    rho = g * (MU / g.mean())
    fields = [pde.ScalarField(grid, psi.real, label="u"), pde.ScalarField(grid, psi.imag,
              label="v"), pde.ScalarField(grid, rho, label="rho")]
    return pde.FieldCollection(fields), grid


def stability_limit(kind: str, p: ModelParams, h: float) -> float:
    """Largest dt at which every decaying linear mode of the grid stays bounded."""
    kappa = np.linspace(0.0, 8.0 / h**2, 4001)       # discrete -Laplacian eigenvalues
    a, c = 1.0 + MU + kappa, p.omega - p.b * kappa
    root = np.sqrt((p.gamma**2 - c**2).astype(complex))
    lam = np.concatenate([-a + root, -a - root, -p.beta * kappa + 0j])
    lam = lam[lam.real < 0]
    if kind == "rk4":
        def amp(z):
            return np.abs(1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24)
    else:
        def amp(z):
            return np.abs(1 + z)
    scan = np.linspace(0.0, 40.0 * h**2, 4001)[1:]
    bad = next((i for i, dt in enumerate(scan) if amp(dt * lam).max() > 1 + 1e-12), None)
    if bad is None:
        return float(scan[-1])
    lo, hi = (scan[bad - 1] if bad else 0.0), scan[bad]
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if amp(mid * lam).max() <= 1 + 1e-12 else (lo, mid)
    return float(lo)


class PypdeRunner:
    """One compiled py-pde stepper (solver kind + parameter) on one grid and task."""

    def __init__(self, pde, task: str, n: int, kind: str, param: float, t_end: float):
        self.pde, self.task, self.n, self.kind, self.param = pde, task, n, kind, param
        from pde.solvers import EulerSolver, RungeKuttaSolver, ScipySolver

        m = n + 1
        self.state0, grid = pypde_state(pde, task, m)
        self.h = L / m
        self.eq = make_fv_pde(pde)(params(task), self.h)
        self.dt0 = 1e-3
        if kind == "euler-adaptive":
            self.solver = EulerSolver(self.eq, adaptive=True, tolerance=param,
                                      backend="numba")
            self.setting = f"explicit euler adaptive tol={param:g}"
        elif kind == "rk-adaptive":
            self.solver = RungeKuttaSolver(self.eq, adaptive=True, tolerance=param,
                                           backend="numba")
            self.setting = f"explicit rk45 adaptive tol={param:g}"
        elif kind == "rk-fixed":
            dt_max = stability_limit("rk4", params(task), self.h)
            steps = math.ceil(t_end / (param * dt_max))
            self.dt0 = t_end / steps
            self.solver = RungeKuttaSolver(self.eq, adaptive=False, backend="numba")
            self.setting = f"explicit rk4 dt={self.dt0:.4g} ({param:g} dt_max)"
        elif kind == "scipy-bdf":
            import scipy.sparse as sp

            one = sp.identity(m, format="csr")
            tri = sp.diags_array([1.0, 1.0, 1.0], offsets=[-1, 0, 1], shape=(m, m))
            five = (sp.kron(tri, one) + sp.kron(one, tri)) != 0
            pattern = sp.kron(np.ones((3, 3)), five).tocsc()
            self.solver = ScipySolver(self.eq, backend="numba", method="BDF",
                                      jac_sparsity=pattern, rtol=param, atol=param)
            self.setting = f"scipy BDF rtol=atol={param:g}"
            self.dt0 = None
        else:
            raise ValueError(kind)
        w0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            self.stepper = self.solver.make_stepper(self.state0, dt=self.dt0)
            warm = self.state0.copy()
            t_warm = 0.05 if kind != "rk-fixed" else 2 * self.dt0
            self.stepper(warm, 0.0, t_warm)      # warm-up: any remaining compilation
        self.compile = time.perf_counter() - w0

    def run(self, t_end: float) -> Result:
        s = self.state0.copy()
        if self.dt0 is not None:
            self.solver.info["dt"] = self.dt0
        self.solver.info["steps"] = 0
        w0, c0 = time.perf_counter(), time.process_time()
        ok, note = True, ""
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                self.stepper(s, 0.0, t_end)
        except Exception as err:          # noqa: BLE001 (py-pde raises RuntimeError & co.)
            ok, note = False, f"failed: {type(err).__name__}: {str(err)[:60]}"
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        d = s.data
        if ok and not np.all(np.isfinite(d)):
            ok, note = False, "not finite (unstable)"
        c = (self.n + 1) // 2
        psi0 = float(math.hypot(d[0, c, c], d[1, c, c])) if ok else float("nan")
        if ok and psi0 > 10:
            ok, note, psi0 = False, "diverged", float("nan")
        mass = float(d[2].sum() * self.h**2) if ok else float("nan")
        steps = int(self.solver.info.get("steps", 0))
        extra = {"kind": self.kind, "param": self.param}
        if steps and self.kind != "scipy-bdf":
            extra["mean_dt"] = t_end / steps
            note = note or f"mean dt {t_end / steps:.3g}"
        if self.kind == "scipy-bdf":
            note = note or f"{steps} rhs evaluations"
        return Result("py-pde", self.task, self.n, self.setting, t_end, wall, cpu, psi0,
                      abs(mass / (MU * L * L) - 1.0), steps, self.compile, ok,
                      note + f" (compile {self.compile:.0f} s)", extra=extra)


def check_kernel(pde) -> float:
    """Largest difference between the numba kernel and py-pde's own operators (numpy)."""
    state, _ = pypde_state(pde, "oscillon", 65)
    state[0].data += 0.1 * np.random.default_rng(1).standard_normal(state[0].data.shape)
    eq = make_fv_pde(pde)(params("oscillon"), L / 65)
    ref = eq.evolution_rate(state).data
    rhs = eq.make_pde_rhs(state, backend="numba")
    got = rhs(state.data.copy(), 0.0)
    return float(np.max(np.abs(got - ref)) / np.max(np.abs(ref)))


# ---------------------------------------------------------------------------- spectral


def spectral_state(task: str, n: int, shift: float):
    """The cosine pseudo-spectral solver on the (n+1)^2 nodes and the task's initial state
    (the density scaled to trapezoidal mean mu)."""
    sp = spectral.Spectral(params(task), n, L, shift)
    x, y = np.meshgrid(sp.x, sp.x, indexing="ij")
    psi, g = seed(task, x, y)
    return sp, sp.coefficients(psi, g * (MU / sp.mean(g)))


def run_spectral(task: str, n: int, scheme: str, dt: float, shift: float,
                 t_end: float | None = None) -> Result:
    """One spectral run; the time includes the phi-functions and 2x2 inverses (computed on
    the first step), not the grid and symbol set-up."""
    t_end = T_END[task] if t_end is None else t_end
    w0 = time.perf_counter()
    sp, y0 = spectral_state(task, n, shift)
    setup = time.perf_counter() - w0
    w0, c0 = time.perf_counter(), time.process_time()
    out = spectral.integrate(sp, y0, scheme, dt, round(t_end / dt))
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    note = (out.note + "; " if out.note else "") + f"{sp.evaluations} evaluations"
    return Result("spectral", task, n, f"{scheme.upper()} s={shift:g} dt={dt:g}", t_end, wall,
                  cpu, sp.centre(out.y) if out.ok else float("nan"),
                  abs(sp.mass(out.y) / (MU * L * L) - 1.0), out.steps, setup, out.ok, note,
                  extra=dict(scheme=scheme, dt=dt, shift=shift))


# ------------------------------------------------------------------------------ driver


def median_of(results: list[Result]) -> Result:
    best = sorted(results, key=lambda r: r.cpu)[len(results) // 2]
    best.wall = statistics.median(r.wall for r in results)
    best.cpu = statistics.median(r.cpu for r in results)
    best.reps = len(results)
    return best


@dataclass
class Candidate:
    """One setting of one tool: ``make()`` runs it once and returns ``(rerun, result)``;
    ``key`` names it, so that a setting searched twice (the fixed-unknowns view and the
    matched-accuracy view share their 129^2 runs) is run once."""

    key: tuple
    make: object


#: every candidate run so far: key -> [first result, median of the repetitions or None]
_TRIED: dict[tuple, list] = {}


def first_run(cand: Candidate, ref: float):
    """``(rerun, result, best)`` of a candidate: run and recorded now, or from an earlier
    search (``rerun`` None, ``best`` its median if it passed there)."""
    if cand.key in _TRIED:
        r, best = _TRIED[cand.key]
        return None, r, best
    rerun, r = cand.make()
    record(r, ref)
    _TRIED[cand.key] = [r, None]
    return rerun, r, None


def search(candidates, ref: float, thr: float, reps: int, label: str,
           limit: float = math.inf) -> Result | None:
    """Try candidates cheap to dear; the first within ``thr``, repeated (median of
    ``reps``). A candidate already run is not run again. A failing candidate that already
    cost ``limit`` CPU-s per unit time or more ends the search: the later ones are dearer
    (the cheapest passing setting found elsewhere, cf. :func:`over_grids`)."""
    for cand in candidates:
        rerun, r, best = first_run(cand, ref)
        if not (r.ok and r.err <= thr) and r.ok and r.cpu_per >= limit:
            say(f"  -> {label}: stopped at {r.setting}, dearer ({r.cpu_per:.4g}) than the "
                f"best so far ({limit:.4g})")
            return None
        if r.ok and r.err <= thr:
            if best is None:
                if rerun is None and reps > 1:
                    rerun = cand.make()[0]
                more = [record(rerun(), ref) for _ in range(reps - 1)]
                best = median_of([r] + more)
                best.err = r.err
                _TRIED[cand.key][1] = best
            say(f"  -> {label}: {best.setting}, err {best.err:.2e}, cpu/t {best.cpu_per:.4g}, "
                f"wall/t {best.wall_per:.4g} (median of {best.reps})")
            return best
    say(f"  -> {label}: no candidate reached {thr:g}")
    return None


def ours_candidate(task, n, dt, **kw) -> Candidate:
    def make():
        r = run_ours(task, n, dt, **kw)
        return (lambda: run_ours(task, n, dt, **kw)), r
    setting = dict(shift=1.0, tol=None, scheme="sbdf2", order=1) | kw
    return Candidate(("fem-granular", task, n, dt, tuple(sorted(setting.items()))), make)


def pypde_candidate(pde, task, n, kind, param, t_end=None) -> Candidate:
    t_end = T_END[task] if t_end is None else t_end

    def make():
        runner = PypdeRunner(pde, task, n, kind, param, t_end)
        return (lambda: runner.run(t_end)), runner.run(t_end)
    return Candidate(("py-pde", task, n, kind, param, t_end), make)


def spectral_candidate(task, n, scheme, dt, shift) -> Candidate:
    def make():
        return (lambda: run_spectral(task, n, scheme, dt, shift),
                run_spectral(task, n, scheme, dt, shift))
    return Candidate(("spectral", task, n, scheme, dt, shift), make)


def reference(task: str, coarse: int, fine: int) -> dict:
    """Richardson in h of fem-granular at a small dt, plus a time correction at n = 128."""
    shift, dt = (MU, 0.25) if task == "mode" else (1.0, 0.5)
    say(f"  reference for {task}: n = {coarse}, {fine} at dt = {dt:g}, shift = {shift:g}; "
        f"time correction at n = 128 from dt/2, dt/4")
    runs = {n: record(run_ours(task, n, dt, shift=shift)) for n in sorted({N1, coarse, fine})}
    half = record(run_ours(task, N1, dt / 2, shift=shift))
    quarter = record(run_ours(task, N1, dt / 4, shift=shift))
    f0 = quarter.psi0 + (quarter.psi0 - half.psi0) / 3.0
    c_time = f0 - runs[N1].psi0
    r2 = (fine / coarse) ** 2
    c_space = (runs[fine].psi0 - runs[coarse].psi0) / (r2 - 1.0)
    value = runs[fine].psi0 + c_space + c_time
    info = dict(task=task, value=value, shift=shift, dt=dt, coarse=coarse, fine=fine,
                psi={n: r.psi0 for n, r in runs.items()}, c_space=c_space, c_time=c_time,
                time_series_128={dt: runs[N1].psi0, dt / 2: half.psi0, dt / 4: quarter.psi0},
                time_extrap_128=f0)
    say(f"  reference |psi0|({task}) = {value:.9f}  (space correction {c_space:+.2e}, "
        f"time correction {c_time:+.2e})")
    return info


def published_reference(task: str) -> dict:
    """The published reference of ``task`` as :func:`reference` gives it, for the
    matched-accuracy view (value, and the space correction at n = 512 that the P1 skip
    scales)."""
    say(f"  reference for {task}: the published value {REFERENCE[task]:.9f} (not computed)")
    return dict(task=task, value=REFERENCE[task], c_space=REFERENCE_SPACE[task], fine=N3)


def time_error_128(task: str, dt: float, shift: float, f0_128: float,
                   scheme: str = "sbdf2") -> float:
    """fem-granular's time error at (scheme, dt, shift) on the n = 128 mesh (run if not in
    the log; ``nan`` if that run blew up)."""
    r = next((x for x in LOG if x.tool == "fem-granular" and x.task == task and x.n == N1
              and x.extra.get("dt") == dt and x.extra.get("shift") == shift
              and x.extra.get("scheme") == scheme and x.extra.get("tol") is None
              and x.t_sim == T_END[task]), None)
    if r is None:
        r = record(run_ours(task, N1, dt, shift=shift, scheme=scheme))
    return r.psi0 - f0_128 if r.ok else float("nan")


# -------------------------------------------------------------------- matched accuracy


def cheapest(results) -> Result | None:
    """The result of least CPU per unit time among those that are not None."""
    return min((r for r in results if r is not None), key=lambda r: r.cpu_per, default=None)


def supported_orders(orders: tuple[int, ...] = OUR_ORDERS) -> tuple[int, ...]:
    """The element ``orders`` the installed fem-granular accepts (``[mesh] order``; 1 needs
    no key). A rejected order is said and skipped."""
    from fem_granular.case import parse_case
    from fem_granular.errors import CaseError

    ok = []
    for order in orders:
        try:
            if order != 1:
                parse_case(our_case("mode", N1, 1.0, 1.0, 1.0, None, order=order))
            ok.append(order)
        except CaseError as err:
            say(f"  fem-granular order {order} skipped: the installed package rejects it ({err})")
    return tuple(ok)


def fem_best(task: str, n: int, thr: float, ref: float, reps: int, order: int = 1,
             limit: float = math.inf):
    """fem-granular's cheapest passing (scheme, shift, dt) on the structured mesh n: each
    scheme of :data:`OUR_SCHEMES` at each shift of :data:`OUR_SHIFTS` searched over its
    steps, cheap to dear, each ladder stopped once a failing step costs more than the
    cheapest passing setting so far (this grid's, or ``limit``)."""
    label = f"fem-granular {'' if order == 1 else f'P{order} '}n={n}"
    best = None
    for sc in OUR_SCHEMES:
        for s in OUR_SHIFTS[task]:
            bound = min(limit, best.cpu_per if best else math.inf)
            r = search([ours_candidate(task, n, dt, scheme=sc, order=order, shift=s)
                        for dt in our_dts(task, sc)], ref, thr, reps, f"{label} {sc} s={s:g}",
                       bound)
            best = cheapest([best, r])
    return best


#: fem-granular's probe of a grid's spatial error (SBDF4 at dt = 0.25, s = 1: time error
#: ~5e-7 on the mode task, 2e-7 on the oscillon, numerics.md); a grid whose probe misses
#: 0.9 of the threshold is not searched
FEM_PROBE = dict(scheme="sbdf4", dt=0.25)


#: a safe lower bound for a step's cost, as a fraction of the least cost per unknown per
#: step that any fem-granular run of the task has had so far (SBDF2 against SBDF4, whose
#: steps combine four history levels; start-up and factorizations amortized)
STEP_COST_FACTOR = 0.5


def fem_probe(task: str, n: int, order: int, ref: float) -> Result:
    """The grid's probe run (:data:`FEM_PROBE`; run once, then from the cache)."""
    return first_run(ours_candidate(task, n, FEM_PROBE["dt"], scheme=FEM_PROBE["scheme"],
                                    order=order), ref)[1]


def fem_probe_skip(task: str, n: int, order: int, thr: float, ref: float) -> str | None:
    """Why the grid (n, order) cannot pass ``thr`` (its accurate probe misses 0.9 thr), or
    None. A probe that did not finish (the density guard on a coarse high-order mesh)
    says nothing about the space error, and the grid is searched."""
    probe = fem_probe(task, n, order, ref)
    if probe.ok and probe.err > 0.9 * thr:
        return f"probe (SBDF4 dt = 0.25) error {probe.err:.2e}"
    return None


def fem_floor(task: str, n: int, order: int) -> float:
    """A lower bound on the CPU-s per unit time of the grid (n, order): its (order n + 1)^2
    unknowns at :data:`STEP_COST_FACTOR` of the least cost per unknown per step measured
    so far on the task, at the largest dt searched (0 before any run)."""
    per = [r.cpu / (r.steps * (r.n * (r.extra.get("order") or 1) + 1) ** 2) for r in LOG
           if r.tool == "fem-granular" and r.task == task and r.ok and r.steps
           and not r.extra.get("timed")]
    largest = max(max(our_dts(task, sc)) for sc in OUR_SCHEMES)
    return STEP_COST_FACTOR * min(per, default=0.0) * (order * n + 1) ** 2 / largest


def pypde_searches(pde, task: str, n: int, thr: float, ref: float, reps: int, mode: str):
    """py-pde's adaptive Euler (tolerances loose to tight) and fixed RK4 (fractions of its
    stability limit) on (n+1)^2 cells, searched apart: the first passing setting of each,
    or None (the full fixed-unknowns view needs both)."""
    eul = search(_euler_candidates(pde, task, n, mode), ref, thr, reps,
                 f"py-pde {n + 1}^2 euler adaptive")
    rk = search(_rk4_candidates(pde, task, n, mode), ref, thr, reps, f"py-pde {n + 1}^2 rk4 fixed")
    return eul, rk


def pypde_best(pde, task: str, n: int, thr: float, ref: float, reps: int, mode: str,
               limit: float = math.inf):
    """py-pde's first passing setting on (n+1)^2 cells, cheap to dear: adaptive Euler, which
    runs at its stability limit at every tolerance (2 evaluations a step), loose to tight,
    then RK4 (4 a step, at a limit 1.4x larger) at 0.98, 0.9, 0.75 of its limit."""
    return search(_euler_candidates(pde, task, n, mode) + _rk4_candidates(pde, task, n, mode),
                  ref, thr, reps, f"py-pde {n + 1}^2", limit)


def pypde_skip(task: str, n: int, thr: float) -> str | None:
    """Why py-pde's (n+1)^2 grid cannot pass ``thr``, or None: its spatial error, estimated
    from a coarser grid of this task scaled by h^2 (second order), misses the threshold.
    The coarser grid's error is that of its RK4 runs (their time error is negligible),
    or without one the least error of any run there (which a cancellation of space and
    time errors can make too small: the adaptive Euler tol 1e-9 run on 65^2 has 1.1e-5 on
    the mode task, RK4 there 4.4e-4)."""
    runs = [r for r in LOG if r.tool == "py-pde" and r.task == task and r.n < n and r.ok
            and not r.estimated and r.t_sim == T_END[task]]
    rk4 = [r for r in runs if r.extra.get("kind") == "rk-fixed"]
    coarser = [(r.err, r.n) for r in (rk4 or runs)]
    if not coarser:
        return None
    err, m = min(coarser)
    est = err * ((m + 1) / (n + 1)) ** 2
    if est > thr:
        return f"py-pde spatial error about {est:.1e} ({err:.1e} on {m + 1}^2, scaled by h^2)"
    return None


def _euler_candidates(pde, task: str, n: int, mode: str) -> list[Candidate]:
    return [pypde_candidate(pde, task, n, "euler-adaptive", t) for t in EULER_TOLS[mode][task]]


def _rk4_candidates(pde, task: str, n: int, mode: str) -> list[Candidate]:
    return [pypde_candidate(pde, task, n, "rk-fixed", f)
            for f in ((0.98,) if mode == "quick" else (0.98, 0.9, 0.75))]


def spectral_settings() -> list[tuple[str, float, float]]:
    """(scheme, dt, shift) cheap to dear: by explicit evaluations per unit time
    (:data:`SPECTRAL_STAGES` / dt), the higher order first among equals."""
    return [(sc, dt, sh) for _, _, sc, dt, sh in sorted(
        (SPECTRAL_STAGES[sc] / dt, -spectral.ORDER[sc], sc, dt, sh)
        for sc in SPECTRAL_STAGES for dt in SPECTRAL_DTS for sh in SPECTRAL_SHIFTS)]


def spectral_best(task: str, n: int, thr: float, ref: float, reps: int,
                  limit: float = math.inf) -> Result | None:
    """The spectral code's cheapest passing (scheme, dt, shift) on the (n+1)^2 grid."""
    return search([spectral_candidate(task, n, *c) for c in spectral_settings()], ref, thr,
                  reps, f"spectral n={n}", limit)


def spectral_skip(task: str, n: int, thr: float, ref: float) -> str | None:
    """Why the spectral (n+1)^2 grid cannot pass ``thr``, or None: its probe (ETDRK4 at
    dt = 0.25, shift mu: time error ~1e-8) misses 0.9 thr."""
    probe = first_run(spectral_candidate(task, n, "etdrk4", 0.25, MU), ref)[1]
    return None if probe.err <= 0.9 * thr else f"spectral probe error {probe.err:.2e}"


def over_grids(grids, best_at, skip=lambda n: None, limit: float = math.inf,
               floor=None, why: list | None = None) -> Result | None:
    """The cheapest of ``best_at(n, bound)`` over the grids, coarse to fine, ``bound`` the
    cheapest passing cost so far (``limit``, or found here), which ends a grid's searches.
    ``skip(n)`` returns a reason to skip a grid without searching it (its spatial error
    cannot pass). With ``floor(n)``, a lower bound on the grid's cost, the first grid whose
    floor reaches the bound ends the search; without it, the first grid that is dearer
    than the bound (or passes nothing below it) does: finer grids cost more per step.
    The reasons of the skips and the stop are appended to ``why``."""
    best, why = None, [] if why is None else why
    for n in grids:
        bound = min(limit, best.cpu_per if best else math.inf)
        if floor is not None and floor(n) >= bound:
            why.append(f"grid n={n} and finer not searched: at least {floor(n):.4g} CPU-s "
                       f"per unit time, the best so far {bound:.4g}")
            say(f"  {why[-1]}")
            break
        reason = skip(n)
        if reason:
            why.append(f"grid n={n} skipped: {reason}")
            say(f"  {why[-1]}")
            continue
        r = best_at(n, bound)
        if floor is None and math.isfinite(bound) and (r is None or r.cpu_per >= bound):
            break
        best = cheapest([best, r])
    return best


def matched_row(pde, task: str, ref: dict, thr: float, mode: str, reps: int,
                orders: tuple[int, ...]) -> dict:
    """Each tool at its cheapest passing resolution and setting for ``thr``. fem-granular
    grids whose P1 spatial error, scaled as h^2 from the reference runs, misses 0.9 thr
    are skipped."""
    value = ref["value"]
    err_fine = abs(ref["c_space"]) / value               # P1's spatial error at ref["fine"]
    say(f"\n  ### matched accuracy: {task}, threshold {thr:g} "
        f"({time.strftime('%Y-%m-%d %H:%M:%S UTC', time.gmtime())}, "
        f"load {os.getloadavg()[0]:.2f})")

    def fem_skip(n: int, order: int) -> str | None:
        est = err_fine * (ref["fine"] / n) ** 2
        if order == 1 and est > 0.9 * thr:
            return f"P1 spatial error about {est:.1e} (h^2 from the reference runs)"
        return None

    ours, why = None, {"ours": [], "pypde": [], "spectral": []}
    # P1 last (the dearest at every threshold so far); each order's grids bounded by the
    # cheapest earlier order, and by a lower bound on each grid's cost
    for o in sorted(orders, key=lambda o: o == 1):        # as given, P1 last
        ours = cheapest([ours, over_grids(
            GRIDS[mode]["fem-granular" if o == 1 else "fem-granular P2-P4"],
            lambda n, lim, o=o: fem_best(task, n, thr, value, reps, o, lim),
            lambda n, o=o: fem_skip(n, o) or (o > 1 and fem_probe_skip(task, n, o, thr, value)),
            ours.cpu_per if ours else math.inf, lambda n, o=o: fem_floor(task, n, o),
            why["ours"])])
    theirs = over_grids(GRIDS[mode]["py-pde"],
                        lambda n, lim: pypde_best(pde, task, n, thr, value, reps, mode, lim),
                        lambda n: pypde_skip(task, n, thr), why=why["pypde"])
    spec = over_grids(GRIDS[mode]["spectral"],
                      lambda n, lim: spectral_best(task, n, thr, value, reps, lim),
                      lambda n: spectral_skip(task, n, thr, value), why=why["spectral"])
    row = dict(task=task, threshold=thr, ours=_d(task, ours), pypde=_d(task, theirs),
               spectral=_d(task, spec), load=os.getloadavg(),
               why={tool: (w[-1] if w else "no setting passed on any grid searched")
                    for tool, w in why.items()})
    _print_matched([row])
    return row


def matched_accuracy(pde, task: str, ref: dict, mode: str, reps: int,
                     thresholds: tuple[float, ...],
                     orders: tuple[int, ...] = OUR_ORDERS) -> list[dict]:
    """The matched-accuracy view of ``task`` for each of ``thresholds`` (on the grids of
    ``mode``, fem-granular at the element ``orders``), and the spectral code's converged
    value against the references."""
    orders = supported_orders(orders)
    rows = [matched_row(pde, task, ref, thr, mode, reps, orders) for thr in thresholds]
    n, dt, shift = SPECTRAL_CONVERGED[task]
    conv = record(run_spectral(task, n, "etdrk4", dt, shift), ref["value"])
    say(f"  spectral converged value (n = {n}, ETDRK4 dt = {dt:g}, shift {shift:g}): "
        f"|psi0| = {conv.psi0:.9f}; relative difference to this run's reference "
        f"{conv.psi0 / ref['value'] - 1:+.1e}, to the published one "
        f"{conv.psi0 / REFERENCE[task] - 1:+.1e}")
    return rows


def _print_matched(rows: list[dict]) -> None:
    """The matched-accuracy tables and their two ratio lines."""
    for row in rows:
        say(f"\n### matched accuracy: {row['task']}, threshold {row['threshold']:g} (each tool "
            f"at its cheapest passing grid; load {row['load'][0]:.2f})")
        say("| tool | grid | setting | err |psi(0)| | mass drift | CPU s/t | wall s/t | runs |")
        say("|" + "---|" * 8)
        for tool in ("ours", "pypde", "spectral"):
            r, name = row[tool], TOOL_NAMES[tool]
            if r is None:
                say(f"| {name} | - | none passed ({row['why'][tool]}) | | | | | |")
                continue
            say(f"| {name} | {r.get('side', r['n']) + 1}^2 | {r['setting']} | {r['err']:.2e} "
                f"| {r['mass']:.1e} | {r['cpu_per']:.4g} | {r['wall_per']:.4g} | {r['reps']} |")
        o = row["ours"]
        for tool in ("pypde", "spectral"):
            t = row[tool]
            none = "ours" if not o else tool
            ratio = (f"{t['cpu_per'] / o['cpu_per']:.2f}x" if o and t else
                     f"n/a ({TOOL_NAMES[none]} reached no setting: {row['why'][none]})")
            say(f"ratio {TOOL_NAMES[tool]} / fem-granular: CPU {ratio}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="129^2 only, one repetition")
    ap.add_argument("--reps", type=int, default=None, help="repetitions at 129^2 (3; quick 1)")
    ap.add_argument("--tasks", nargs="+", default=["mode", "oscillon"],
                    choices=["mode", "oscillon"])
    ap.add_argument("--thresholds", type=float, nargs="+", default=None, metavar="T",
                    help="the matched-accuracy view's thresholds (default: 1e-3 with --quick, "
                    "else 1e-3 1e-4 1e-5); the grids, tolerances and reference follow --quick")
    ap.add_argument("--orders", type=int, nargs="+", default=list(OUR_ORDERS),
                    help="fem-granular's element orders searched in the matched-accuracy view "
                    "(default: 1 2 3 4)")
    ap.add_argument("--published-reference", action="store_true",
                    help="use the published references (REFERENCE) instead of computing them "
                    "(about 100 CPU-s a task); the matched-accuracy view only")
    ap.add_argument("--matched-only", action="store_true",
                    help="skip the fixed-unknowns view (129^2, and 513^2 in the full run)")
    ap.add_argument("--json", help="write every run and the summary to this file (after each "
                    "task, so that an interrupted run keeps the tasks it finished)")
    args = ap.parse_args(argv)
    if args.published_reference and not args.matched_only:
        ap.error("--published-reference needs --matched-only (the fixed-unknowns view uses "
                 "the reference runs themselves)")
    args.orders = tuple(args.orders)
    reps = args.reps or (1 if args.quick else 3)
    mode = "quick" if args.quick else "full"
    thresholds = tuple(args.thresholds or THRESHOLDS[mode])
    pde = _import_pde()
    import numba
    import scipy
    import skfem

    t_start = time.perf_counter()
    say(f"# fem-granular vs py-pde vs spectral ({'quick' if args.quick else 'full'} mode)")
    say(f"date {time.strftime('%Y-%m-%d %H:%M:%S UTC', time.gmtime())}; machine: "
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"{_cpu_model()}; load average at start {os.getloadavg()}")
    say(f"python {platform.python_version()}, numpy {np.__version__}, scipy {scipy.__version__}"
        f", scikit-fem {skfem.__version__}, py-pde {pde.__version__}, numba {numba.__version__}"
        "; single-threaded (OMP/BLAS/numba threads = 1, py-pde multithreading 'never', "
        f"FEM_GRANULAR_THREADS = {os.environ['FEM_GRANULAR_THREADS']})")
    say(f"kernel check: numba rhs vs py-pde operators (numpy), relative max difference "
        f"{check_kernel(pde):.1e}")
    say(f"matched-accuracy thresholds {', '.join(f'{t:g}' for t in thresholds)} on the {mode} "
        f"grids, fem-granular orders {' '.join(map(str, args.orders))}; fixed-unknowns view "
        f"{'skipped' if args.matched_only else 'included'}")
    summary, matched = [], []
    for task in args.tasks:
        p = params(task)
        say(f"\n## task {task}: gamma = {p.gamma:.6g}, t = 0..{T_END[task]:g}")
        ref = (published_reference(task) if args.published_reference else
               reference(task, *((N1, N2) if args.quick else (N2, N3))))
        if not args.matched_only:
            _fixed_view(pde, task, ref, mode, reps, summary)
        matched.extend(matched_accuracy(pde, task, ref, mode, reps, thresholds, args.orders))
        if args.json:
            _write_json(args.json, summary, matched)
    say(f"\nload average at end {os.getloadavg()}; total wall "
        f"{(time.perf_counter() - t_start) / 60:.1f} min")
    if summary:
        _print_summary(summary)
    _print_matched(matched)
    return 0


def _write_json(path: str, summary: list[dict], matched: list[dict]) -> None:
    """Every run so far, the fixed-unknowns summary and the matched-accuracy rows."""
    with open(path, "w") as fh:
        json.dump({"runs": [asdict(r) for r in LOG], "summary": summary, "matched": matched},
                  fh, indent=1, default=str)


def _fixed_view(pde, task: str, ref: dict, mode: str, reps: int, summary: list[dict]) -> None:
    """The fixed-unknowns view of ``task``: 129^2 at 1e-3, and in the full run 513^2."""
    quick = mode == "quick"
    # ---- 129^2
    n, thr = N1, THR_LO
    say(f"  n = {n} (129^2 unknowns per field), threshold {thr:g}")
    ours = fem_best(task, n, thr, ref["value"], reps)
    extra_rows = []
    if not quick:
        tols = [1e-3] if task == "oscillon" else [1e-7]
        ad = search([ours_candidate(task, n, 0.5, tol=t) for t in tols], ref["value"],
                    thr, 1, "fem-granular adaptive")
        if ad is not None and ours is not None and ad.cpu_per < ours.cpu_per:
            ours = ad
        if task == "mode":
            row = search([ours_candidate(task, n, dt, shift=MU) for dt in
                          (0.5, 0.25, 0.2, 0.125)], ref["value"], thr, reps,
                         "fem-granular shift=mu (supplementary)")
            extra_rows.append(row)
    if quick:
        eul = rk = None
        theirs = pypde_best(pde, task, n, thr, ref["value"], reps, mode)
    else:
        eul, rk = pypde_searches(pde, task, n, thr, ref["value"], reps, mode)
        theirs = cheapest([eul, rk])
    if not quick and task == "oscillon":
        say("  screening (t = 0..10, not searched):")
        for kind, par in (("rk-adaptive", 1e-4), ("scipy-bdf", 1e-4)):
            record(pypde_candidate(pde, task, n, kind, par, T_SCREEN).make()[1])
    summary.append(_row(task, n, thr, ours, theirs, extra_rows))
    if not quick:
        _fixed_fine(pde, task, ref, ours, eul, rk, summary)


def _fixed_fine(pde, task: str, ref: dict, ours: Result | None, eul: Result | None,
                rk: Result | None, summary: list[dict]) -> None:
    """The full mode's fixed-unknowns view beyond 129^2: py-pde's cross-check of the
    reference at 257^2 and the searches at 513^2."""
    f0 = ref["time_extrap_128"]
    # ---- 257^2: py-pde RK4 for the cross-check and the spatial error at 513^2
    say("  n = 256: py-pde RK4 (cross-check of the reference; spatial error scaling)")
    pp = {N1: rk if rk is not None else _rk4_run(pde, task, N1, ref["value"]),
          N2: _rk4_run(pde, task, N2, ref["value"])}
    r2 = ((N2 + 1) / (N1 + 1)) ** 2
    pp_extrap = pp[N2].psi0 + (pp[N2].psi0 - pp[N1].psi0) / (r2 - 1.0)
    ref["pypde_129"], ref["pypde_257"], ref["pypde_extrap"] = (pp[N1].psi0, pp[N2].psi0,
                                                                pp_extrap)
    say(f"  cross-check: py-pde extrapolated |psi0| = {pp_extrap:.9f}, reference "
        f"{ref['value']:.9f}: relative difference {abs(pp_extrap / ref['value'] - 1):.1e}")
    # fem-granular's time error does not depend on h: check at 257^2 with one setting
    if ours is not None and ours.extra.get("tol") is None:
        dt, sc = ours.extra["dt"], ours.extra["scheme"]
        chk = record(run_ours(task, N2, dt, scheme=sc), ref["value"])
        pred = ref["psi"][N2] + ref["c_time"] + time_error_128(task, dt, 1.0, f0, sc)
        say(f"  additivity check at n = 256, dt = {dt:g}: measured {chk.psi0:.9f}, "
            f"predicted {pred:.9f} (difference {abs(chk.psi0 / pred - 1):.1e} relative)")
    # ---- 513^2
    n, thr = N3, THR_HI
    say(f"  n = {n} (513^2 unknowns per field), threshold {thr:g}")
    space_512 = ref["psi"][N3] + ref["c_time"] - ref["value"]     # = -c_space
    ours512 = min((x for x in (_ours_512(task, thr, ref, f0, space_512, scheme=sc)
                               for sc in OUR_SCHEMES) if x is not None),
                  key=lambda x: x.cpu_per, default=None)
    extra512 = []
    if task == "mode":
        extra512.append(_ours_512(task, thr, ref, f0, space_512, shift=MU))
    theirs512 = _pypde_512(pde, task, thr, ref, pp, eul)
    summary.append(_row(task, n, thr, ours512, theirs512, extra512))


def _rk4_run(pde, task: str, n: int, ref: float) -> Result:
    """py-pde RK4 at 0.9 of its stability limit, or 0.75 if that was not stable."""
    for frac in (0.9, 0.75):
        r = record(pypde_candidate(pde, task, n, "rk-fixed", frac).make()[1], ref)
        if r.ok:
            break
    return r


def _ours_512(task, thr, ref, f0, space_512, shift=1.0, scheme="sbdf2") -> Result | None:
    """The cheapest dt of ``scheme`` at 513^2. The error is estimated first (513^2 spatial
    error plus the time error of the same scheme and dt on the 129^2 mesh); oscillon: the
    first dt whose estimate is within 1.5x the threshold is run full length and measured
    (smaller dt if it fails); mode: the first dt whose estimate passes is timed on
    t = 0..T_SHORT. A dt that blew up at 129^2 has a nan estimate and is skipped."""
    label = f"fem-granular {scheme}" + ("" if shift == 1.0 else " shift=mu")
    dts = our_dts(task, scheme) if shift == 1.0 else (0.5, 0.25, 0.2, 0.125, 0.1)
    for dt in dts:
        est = abs(space_512 + time_error_128(task, dt, shift, f0, scheme)) / ref["value"]
        say(f"    {label} dt={dt:g}: estimated error at 513^2 {est:.2e}")
        if task == "oscillon" and est <= 1.5 * thr:
            r = record(run_ours(task, N3, dt, shift=shift, scheme=scheme), ref["value"])
            if r.ok and r.err <= thr:
                say(f"  -> {label} 513^2: {r.setting}, measured err {r.err:.2e}")
                return r
        elif task == "mode" and est <= thr:
            r = run_ours(task, N3, dt, shift=shift, t_timed=T_SHORT, scheme=scheme)
            r.err, r.estimated = est, True
            say(f"  -> {label} 513^2: {r.setting}, estimated err {r.err:.2e}")
            return record(r)
    return None


def _pypde_512(pde, task, thr, ref, pp, eul) -> Result | None:
    """py-pde at 513^2: short-interval timings, errors estimated from 129^2 and 257^2."""
    space_257 = pp[N2].psi0 - ref["value"]
    space_513 = space_257 * ((N2 + 1) / (N3 + 1)) ** 2
    cands = []
    rk = PypdeRunner(pde, task, N3, "rk-fixed", 0.9, T_END[task])
    r = rk.run(T_SHORT)
    r.err, r.estimated = abs(space_513) / ref["value"], True
    r.note += f" timed on t = 0..{T_SHORT:g}, error = spatial (257^2 scaled by h^2)"
    cands.append(record(r))
    if eul is not None:
        tol = eul.extra["param"]
        run = PypdeRunner(pde, task, N3, "euler-adaptive", tol, T_END[task]).run(T_SHORT)
        base = next(x for x in LOG if x.tool == "py-pde" and x.task == task and x.n == N1
                    and x.extra.get("kind") == "rk-fixed")
        t_err_129 = eul.psi0 - base.psi0
        scale = run.extra["mean_dt"] / eul.extra["mean_dt"]
        run.err = abs(space_513 + t_err_129 * scale) / ref["value"]
        run.estimated = True
        run.note += (f" timed on t = 0..{T_SHORT:g}; error = spatial + 129^2 time error "
                     f"x {scale:.3f} (mean-dt ratio)")
        cands.append(record(run))
    ok = [c for c in cands if c.ok and c.err <= thr]
    return min(ok, key=lambda c: c.cpu_per) if ok else None


def _d(task: str, r: Result | None) -> dict | None:
    """A result as a summary row."""
    if r is None:
        return None
    # the nodes per side: (p n + 1) for a mesh of n x n squares of elements of order p
    side = r.n * (r.extra.get("order") or 1)
    return dict(setting=r.setting, n=r.n, side=side, err=r.err, estimated=r.estimated,
                mass=r.mass_err, cpu_per=r.cpu_per, wall_per=r.wall_per, reps=r.reps, t_sim=r.t_sim,
                steps=r.steps, setup=r.setup, timed=r.extra.get("timed") or (
                    r.t_sim if r.t_sim < T_END[task] else None))


def _row(task, n, thr, ours, theirs, extra) -> dict:
    return dict(task=task, n=n, threshold=thr, ours=_d(task, ours), pypde=_d(task, theirs),
                extra=[_d(task, x) for x in extra if x is not None])


def _print_summary(summary: list[dict]) -> None:
    say("\n## Summary, fixed unknowns: cheapest setting at or below the threshold, per unit "
        "simulated time")
    head = ("| task | grid | tool | setting | err |psi(0)| | mass drift | CPU s/t | wall s/t "
            "| runs |")
    for row in summary:
        say(f"\n### {row['task']}, {row['n'] + 1}^2 unknowns per field, threshold "
            f"{row['threshold']:g}")
        say(head)
        say("|" + "---|" * 9)
        for tool, r in (("fem-granular", row["ours"]), ("py-pde", row["pypde"])) + tuple(
                ("fem-granular (s=mu)", x) for x in row["extra"]):
            if r is None:
                say(f"| {row['task']} | {row['n'] + 1}^2 | {tool} | none passed | | | | | |")
                continue
            est = " (est.)" if r["estimated"] else ""
            timed = f", timed t=0..{r['timed']:g}" if r["timed"] else ""
            say(f"| {row['task']} | {row['n'] + 1}^2 | {tool} | {r['setting']} | "
                f"{r['err']:.2e}{est} | {r['mass']:.1e} | {r['cpu_per']:.4g} | "
                f"{r['wall_per']:.4g} | {r['reps']}{timed} |")
        if row["ours"] and row["pypde"]:
            o, t = row["ours"], row["pypde"]
            say(f"\nfixed unknowns, py-pde over fem-granular: CPU "
                f"{t['cpu_per'] / o['cpu_per']:.2f}x, wall {t['wall_per'] / o['wall_per']:.2f}x")


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown CPU"


if __name__ == "__main__":
    sys.exit(main())
