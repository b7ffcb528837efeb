"""Scaling benchmark: setup cost, cost per time step and peak memory against the node count.

Run from the project root::

    python benchmarks/scaling.py                        # disks of ~1e4, 1e5, 1e6 nodes
    python benchmarks/scaling.py --sizes 1e4 3e4 1e5 --steps 20 --json scaling.json

What is measured
----------------
The case is the Fig. 2 oscillon of ``cases/oscillon_disk.toml`` (gamma = 1.8, omega = 1,
b = 2, alpha = 1, eta = 2.78, mu = 0.527; SBDF2, dt = 0.5, shift = 1; one Gaussian seed of
amplitude 1.5 and width 4 with rho in equilibrium) on a disk of fixed radius R = 20. Only
the mesh size changes: for a target node count N the edge length is

.. math:: h = \\sqrt{2\\pi R^2 / (\\sqrt3\\, N)},

from N = (2/sqrt 3) area / h^2 for near-equilateral triangles; the table prints the measured
``N h^2 / area`` next to 2/sqrt(3) = 1.1547. Measured: 1.181, 1.163, 1.157 at 1e4, 1e5, 1e6
nodes, i.e. N = (2/sqrt 3) area / h^2 + 0.7 perimeter / h (the wall nodes), so the target
is hit to 2 % at 1e4 and 0.2 % at 1e6.

Each size runs in its own subprocess (the script calls itself with a hidden ``--one N``
option and reads one line of JSON back), so that ``ru_maxrss`` is the peak of that size
alone, and with a fresh temporary mesh cache (``FEM_GRANULAR_MESH_CACHE``) so that the
meshing is a real gmsh run. The pieces of :func:`fem_granular.simulation.build` are timed
one by one:

mesh (gmsh)
    :func:`~fem_granular.meshing.generate_mesh`; ``cache`` says whether the file was
    already there (it should read ``miss``: a hit would mean a near-zero meshing time).
load + RCM
    :func:`~fem_granular.triangulation.load_mesh`: read the ``.msh``, check it, renumber the
    nodes by reverse Cuthill-McKee.
assembly
    :func:`~fem_granular.operators.assemble` (M, K and the drift operators, scikit-fem).
linear ops
    :class:`~fem_granular.pde.TsimringAranson` and the
    :class:`~fem_granular.stepper.IMEXStepper` constructor (the Kronecker products that
    make L_psi and L_rho).
factorization
    :meth:`IMEXStepper.prepare`: SuperLU of the 2N x 2N psi matrix and the N x N rho
    matrix of SBDF2.
initial state
    :func:`~fem_granular.initial.initial_fields`.

Time stepping: ``--warmup`` steps are taken and discarded, then ``--steps`` steps are timed
one by one with :meth:`IMEXStepper.step`; the table gives the median and steps per second.
The run starts from a constant history (the previous level equal to the initial one), so
that every step is an SBDF2 step on the factors made by ``prepare``. The split of a step is
timed right after each timed step, each piece called on its own on the inputs of that step
(median over the steps): :meth:`TsimringAranson.explicit`, then the psi solve and the rho
solve with the stepper's SuperLU objects on right-hand sides built as the step builds them.
``other`` is what is left of the median step (right-hand-side vector arithmetic, the new
state); as a difference of medians it is noisy, and can even come out negative on a busy
machine.

The first step of a real run is different: SBDF2 starts with one SBDF1 step, solved by
iterative refinement on the SBDF2 factors (no second factorization; see
``fem_granular.stepper``). For N <= ``--startup-max`` that real first step is timed at the
end ("start-up step") and the peak memory after it is reported ("peak RSS, run").

Memory: ``ru_maxrss`` of the subprocess, after the measured steps ("peak RSS") and after the
start-up step. The subprocess runs under an address-space limit (``--mem-limit``, default
90 % of the memory available when it starts) so that a size that does not fit fails with a
MemoryError, reported in the table, instead of calling the kernel's OOM killer on a shared
machine. ``LU nnz`` is the number of stored entries of both SuperLU factorizations (8 bytes
of value each, plus indices).

How to read the output
----------------------
The first table has one column per size. The second fits ``t ~ N^p`` by least squares in
log-log over the sizes that completed, for the time per step, the setup and each stage,
and gives the slope between each pair of neighbouring sizes: p = 1 is linear scaling (the
best a sparse solver can do), a slope that grows with N means the asymptotic regime (for a
2D sparse LU with a good ordering, factorization ~ N^1.5 and solves ~ N log N) has not been
reached yet. Timings are wall-clock on whatever else the machine runs: check the load
averages printed in the header and per size (a 1-minute load near or above the number of
cores means the numbers are inflated), the min..max spread of the steps, and rerun if in
doubt.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import resource
import shutil
import subprocess
import sys
import tempfile
import time
import traceback
from pathlib import Path

import numpy as np

#: Disk radius (fixed); only the mesh size changes.
RADIUS = 20.0
#: Nodes per h^2 of area of a mesh of near-equilateral triangles.
NODES_PER_H2 = 2.0 / math.sqrt(3.0)
#: Where the result line of a ``--one`` subprocess starts (anything else on stdout is noise).
MARKER = "SCALING-RESULT "

CASE = {
    "model": {"gamma": 1.8, "omega": 1.0, "b": 2.0, "alpha": 1.0, "eta": 2.78, "mu": 0.527},
    "container": {"shape": "disk", "radius": RADIUS},
    "mesh": {"h": 0.5},
    "initial": {
        "psi": "gaussians",
        "bumps": [{"x": 0.0, "y": 0.0, "amplitude": 1.5, "width": 4.0}],
        "rho": "equilibrium",
    },
    "time": {"scheme": "sbdf2", "dt": 0.5, "t_end": 200.0, "shift": 1.0},
    "output": {"folder": "runs/benchmark-scaling", "save_every": 10.0},
}

#: Setup stages, in the order they run: (key, label).
STAGES = (
    ("mesh", "mesh (gmsh)"),
    ("load", "load + RCM"),
    ("assembly", "assembly"),
    ("linear", "linear ops"),
    ("factorization", "factorization"),
    ("initial", "initial state"),
)


def h_for_nodes(n: float) -> float:
    """Mesh size giving about ``n`` nodes on the disk of radius :data:`RADIUS`."""
    return math.sqrt(NODES_PER_H2 * math.pi * RADIUS**2 / n)


def log(message: str) -> None:
    """Progress line on stderr (stdout of a subprocess carries its result)."""
    print(message, file=sys.stderr, flush=True)


def peak_rss_mb() -> float:
    """Peak resident set size of this process so far, MiB (Linux reports kiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def meminfo_kb(key: str) -> int | None:
    """A field of ``/proc/meminfo`` in kiB, or None."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith(key + ":"):
                return int(line.split()[1])
    except OSError:
        pass
    return None


# --------------------------------------------------------------------------------------
# One size (runs in a subprocess)
# --------------------------------------------------------------------------------------


def limit_memory(limit_gb: float | None) -> float | None:
    """Cap the address space of this process; return the cap in GiB (None: no cap)."""
    if limit_gb is None:
        available = meminfo_kb("MemAvailable")
        if available is None:
            return None
        limit_gb = 0.9 * available / 2**20
    if limit_gb <= 0:
        return None
    cap = int(limit_gb * 2**30)
    resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
    return limit_gb


def timed(record: dict, key: str, label: str, fn, *args):
    """Call ``fn(*args)``, store its wall time and the peak RSS so far under ``key``."""
    log(f"    {label} ...")
    start = time.perf_counter()
    out = fn(*args)
    record["times"][key] = time.perf_counter() - start
    record["rss_after"][key] = peak_rss_mb()
    log(f"    {label}: {record['times'][key]:.3f} s (peak RSS {record['rss_after'][key]:.0f} MiB)")
    return out


def measure_one(target: float, steps: int, warmup: int, startup_max: float,
                record: dict) -> None:
    """Measure one size, filling ``record`` as it goes (so a failure keeps what was done)."""
    from fem_granular.case import parse_case
    from fem_granular.initial import initial_fields
    from fem_granular.meshing import default_cache_dir, generate_mesh
    from fem_granular.operators import assemble
    from fem_granular.pde import TsimringAranson
    from fem_granular.state import Level, State
    from fem_granular.stepper import IMEXStepper
    from fem_granular.triangulation import load_mesh

    h = h_for_nodes(target)
    record["h"] = h
    case = parse_case({**CASE, "mesh": {"h": h}}, name="benchmark-scaling")
    cache = default_cache_dir()
    before = set(cache.glob("*.msh")) if cache.is_dir() else set()
    record["cache_dir"] = str(cache)

    record["stage"] = "mesh"
    path = timed(record, "mesh", "mesh (gmsh)", generate_mesh, case.container, case.mesh)
    record["cache_hit"] = path in before
    record["msh_mb"] = path.stat().st_size / 2**20
    record["stage"] = "load"
    mesh = timed(record, "load", "load + RCM", load_mesh, path)
    n = mesh.points.shape[0]
    record["nodes"], record["triangles"] = n, int(mesh.triangles.shape[0])
    record["nodes_per_h2"] = n * h * h / case.container.area()
    log(f"    {n} nodes, {record['triangles']} triangles, N h^2/area = "
        f"{record['nodes_per_h2']:.4f} (2/sqrt 3 = {NODES_PER_H2:.4f})")
    record["stage"] = "assembly"
    ops = timed(record, "assembly", "assembly", assemble, mesh.points, mesh.triangles)

    def linear():
        pde = TsimringAranson(case.model, ops, shift=case.time.shift)
        return pde, IMEXStepper(pde, case.time.scheme, case.time.dt)

    record["stage"] = "linear"
    pde, stepper = timed(record, "linear", "linear ops", linear)
    record["stage"] = "factorization"
    timed(record, "factorization", "factorization (prepare)", stepper.prepare)
    co = stepper.scheme.fixed                 # SBDF2 at a fixed step: 3/2; 2, -1/2; 2, -1
    (a0, a1), (b0, b1) = co.a, co.b
    # no public accessor: after prepare() this returns the cached SBDF2 factors
    lu_psi, lu_rho = stepper._factors(co.c0, stepper.dt)
    record["lu_nnz_psi"], record["lu_nnz_rho"] = int(lu_psi.nnz), int(lu_rho.nnz)
    record["matrix_nnz_psi"] = int(stepper.pde.linear_psi().nnz)
    record["stage"] = "initial"
    psi, rho = timed(record, "initial", "initial state", initial_fields, case, ops)
    record["setup"] = sum(record["times"][k] for k, _ in STAGES)

    # A constant history: every step is SBDF2 on the prepared factors.
    state0 = State.initial(psi, rho)
    F_psi, F_rho = pde.explicit(state0.U, state0.rho)
    state = State(0.0, 0, state0.U, state0.rho,
                  (Level(state0.U, state0.rho, F_psi, F_rho, case.time.dt),))

    record["stage"] = "steps"
    log(f"    {warmup} warm-up + {steps} timed steps ...")
    for _ in range(warmup):
        state = stepper.step(state)
    dt = stepper.dt
    step_times, pieces = [], {"psi_solve": [], "rho_solve": [], "explicit": []}
    for _ in range(steps):
        start = time.perf_counter()
        new = stepper.step(state)
        step_times.append(time.perf_counter() - start)
        # The pieces of the step just taken, each called on its own right after it (so that
        # the split sees the same machine load as the step): inputs built as step() does.
        start = time.perf_counter()
        F_psi, F_rho = pde.explicit(state.U, state.rho)
        pieces["explicit"].append(time.perf_counter() - start)
        p = state.history[0]
        rhs_psi = pde.mass_psi.m * (a0 * state.U + a1 * p.U) + dt * (b0 * F_psi + b1 * p.F_psi)
        rhs_rho = ops.m * (a0 * state.rho + a1 * p.rho) + dt * (b0 * F_rho + b1 * p.F_rho)
        start = time.perf_counter()
        lu_psi.solve(rhs_psi)
        pieces["psi_solve"].append(time.perf_counter() - start)
        start = time.perf_counter()
        lu_rho.solve(rhs_rho)
        pieces["rho_solve"].append(time.perf_counter() - start)
        state = new
    if not np.all(np.isfinite(state.U)):
        raise FloatingPointError("the fields are not finite after the timed steps")
    record["step_times"] = step_times
    record["step"] = float(np.median(step_times))
    record["max_abs_psi"] = float(np.max(np.hypot(state.U[0::2], state.U[1::2])))
    log(f"    step: median {record['step'] * 1e3:.2f} ms ({1 / record['step']:.2f} steps/s)")
    record["piece_times"] = pieces
    record["pieces"] = {k: float(np.median(v)) for k, v in pieces.items()}
    record["pieces"]["other"] = record["step"] - sum(record["pieces"].values())
    log("    split: " + ", ".join(f"{k} {v * 1e3:.2f} ms" for k, v in record["pieces"].items()))
    record["peak_rss_mb"] = peak_rss_mb()

    record["stage"] = "startup"
    if n <= startup_max:
        log("    start-up step (SBDF1, refined on the SBDF2 factors) ...")
        start = time.perf_counter()
        stepper.step(state0)
        record["startup_step"] = time.perf_counter() - start
        record["peak_rss_run_mb"] = peak_rss_mb()
        log(f"    start-up step: {record['startup_step']:.3f} s "
            f"(peak RSS {record['peak_rss_run_mb']:.0f} MiB)")
    record["stage"] = "done"


def run_one(args: argparse.Namespace) -> int:
    """The ``--one N`` subprocess: measure, print one JSON line on stdout."""
    record: dict = {"target": args.one, "times": {}, "rss_after": {}, "stage": "start",
                    "loadavg_start": os.getloadavg()[0]}
    try:
        record["mem_limit_gb"] = limit_memory(args.mem_limit)
        measure_one(args.one, args.steps, args.warmup, args.startup_max, record)
    except MemoryError as exc:
        record["error"] = f"MemoryError during {record['stage']}: {exc}"
    except Exception as exc:  # report any failure in the table rather than lose the size
        traceback.print_exc(file=sys.stderr)
        record["error"] = f"{type(exc).__name__} during {record['stage']}: {exc}"
    record["peak_rss_final_mb"] = peak_rss_mb()
    record["loadavg_end"] = os.getloadavg()[0]
    print(MARKER + json.dumps(record), flush=True)
    return 0


# --------------------------------------------------------------------------------------
# The driver: machine, subprocesses, tables, fits
# --------------------------------------------------------------------------------------


def machine_info() -> dict:
    """CPU, cores, memory, load and library versions (and BLAS threads if known)."""
    import scipy

    info: dict = {"python": platform.python_version(), "platform": platform.platform(),
                  "numpy": np.__version__, "scipy": scipy.__version__}
    cpu = "?"
    physical = set()
    try:
        core = {}
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            key, value = key.strip(), value.strip()
            if key == "model name" and cpu == "?":
                cpu = value
            if key in ("physical id", "core id"):
                core[key] = value
                if len(core) == 2:
                    physical.add((core["physical id"], core["core id"]))
                    core = {}
    except OSError:
        pass
    info["cpu"] = cpu
    info["logical_cpus"] = os.cpu_count()
    info["usable_cpus"] = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
    info["physical_cores"] = len(physical) or None
    total, available = meminfo_kb("MemTotal"), meminfo_kb("MemAvailable")
    info["mem_total_gb"] = total / 2**20 if total else None
    info["mem_available_gb"] = available / 2**20 if available else None
    info["loadavg"] = list(os.getloadavg())
    for name in ("gmsh", "skfem", "meshio"):
        try:
            info[name] = __import__(name).__version__
        except Exception:  # a missing version string is no reason to stop
            info[name] = "?"
    info["thread_env"] = {k: os.environ[k] for k in
                          ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
                          if k in os.environ}
    from fem_granular.stepper import solver_threads

    info["solver_threads"] = solver_threads()
    try:
        from threadpoolctl import threadpool_info
    except ImportError:
        info["threadpools"] = None
    else:
        info["threadpools"] = [
            {k: pool.get(k) for k in ("user_api", "internal_api", "version", "num_threads",
                                      "threading_layer", "architecture")}
            for pool in threadpool_info()
        ]
    return info


def print_machine(info: dict) -> None:
    cores = (f"{info['logical_cpus']} logical CPUs ({info['usable_cpus']} usable"
             + (f", {info['physical_cores']} physical cores" if info["physical_cores"] else "")
             + ")")
    print(f"machine : {info['cpu']}, {cores}")
    print(f"memory  : {info['mem_total_gb']:.1f} GiB total, {info['mem_available_gb']:.1f} GiB "
          f"available at start; load average {' '.join(f'{x:.2f}' for x in info['loadavg'])}")
    print(f"software: Python {info['python']}, numpy {info['numpy']}, scipy {info['scipy']}, "
          f"scikit-fem {info['skfem']}, gmsh {info['gmsh']}, meshio {info['meshio']}")
    print(f"platform: {info['platform']}")
    print(f"solver  : {info['solver_threads']} thread(s) for the psi and rho solves "
          "($FEM_GRANULAR_THREADS)")
    if info["thread_env"]:
        print("threads : " + ", ".join(f"{k}={v}" for k, v in info["thread_env"].items()))
    if info["threadpools"] is None:
        print("BLAS    : threadpoolctl not installed, skipped")
    else:
        for pool in info["threadpools"]:
            print(f"BLAS    : {pool['internal_api']} {pool['version']} ({pool['user_api']}), "
                  f"{pool['num_threads']} threads"
                  + (f", {pool['threading_layer']}" if pool.get("threading_layer") else ""))


def run_size(target: float, args: argparse.Namespace) -> dict:
    """Measure one size in a subprocess with its own empty mesh cache."""
    cache = tempfile.mkdtemp(prefix="fem-granular-scaling-cache-")
    env = {**os.environ, "FEM_GRANULAR_MESH_CACHE": cache}
    cmd = [sys.executable, str(Path(__file__).resolve()), "--one", repr(target),
           "--steps", str(args.steps), "--warmup", str(args.warmup),
           "--startup-max", repr(args.startup_max)]
    if args.mem_limit is not None:
        cmd += ["--mem-limit", repr(args.mem_limit)]
    start = time.perf_counter()
    try:
        proc = subprocess.run(cmd, env=env, stdout=subprocess.PIPE, text=True, check=False)
    finally:
        shutil.rmtree(cache, ignore_errors=True)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith(MARKER)]
    if lines:
        record = json.loads(lines[-1][len(MARKER):])
    else:
        record = {"target": target, "times": {}, "rss_after": {}}
        why = (f"killed by signal {-proc.returncode}" if proc.returncode < 0
               else f"exit status {proc.returncode}")
        if proc.returncode == -9:
            why += " (probably the out-of-memory killer)"
        record["error"] = f"subprocess gave no result: {why}"
    record["wall"] = time.perf_counter() - start
    return record


def fmt_time(t: float | None) -> str:
    if t is None:
        return "-"
    if t < 0:
        return "-" + fmt_time(-t)
    if t < 1e-3:
        return f"{t * 1e6:.0f} us"
    if t < 1.0:
        return f"{t * 1e3:.1f} ms"
    return f"{t:.2f} s"


def print_table(header: list[str], rows: list[list[str]]) -> None:
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]
    line = "  ".join(h.ljust(w) if i == 0 else h.rjust(w)
                     for i, (h, w) in enumerate(zip(header, widths, strict=True)))
    print(line)
    print("-" * len(line))
    for r in rows:
        print("  ".join(c.ljust(w) if i == 0 else c.rjust(w)
                        for i, (c, w) in enumerate(zip(r, widths, strict=True))))


def results_table(results: list[dict]) -> None:
    """One row per quantity, one column per size."""
    header = ["quantity"] + [f"N~{r['target']:.0e}".replace("e+0", "e") for r in results]

    def row(label, get):
        cells = []
        for r in results:
            try:
                value = get(r)
            except (KeyError, TypeError, ZeroDivisionError):
                value = None
            cells.append("-" if value is None else value)
        return [label, *cells]

    times = lambda key: lambda r: fmt_time(r["times"][key])  # noqa: E731
    rows = [
        row("nodes N", lambda r: f"{r['nodes']:,}"),
        row("triangles", lambda r: f"{r['triangles']:,}"),
        row("h", lambda r: f"{r['h']:.4f}"),
        row("N h^2 / area (2/sqrt3=1.1547)", lambda r: f"{r['nodes_per_h2']:.4f}"),
        row("mesh cache", lambda r: "hit" if r["cache_hit"] else "miss (gmsh ran)"),
        row(".msh file", lambda r: f"{r['msh_mb']:.1f} MiB"),
    ]
    rows += [row(f"setup: {label}", times(key)) for key, label in STAGES]
    rows += [
        row("setup: total", lambda r: fmt_time(r["setup"])),
        row("time per step (median)", lambda r: fmt_time(r["step"])),
        row("steps per second", lambda r: f"{1.0 / r['step']:.2f}"),
        row("  psi solve", lambda r: fmt_time(r["pieces"]["psi_solve"])),
        row("  rho solve", lambda r: fmt_time(r["pieces"]["rho_solve"])),
        row("  explicit terms", lambda r: fmt_time(r["pieces"]["explicit"])),
        row("  other (rhs, state)", lambda r: fmt_time(r["pieces"]["other"])),
        row("step spread (min..max)",
            lambda r: f"{fmt_time(min(r['step_times']))}..{fmt_time(max(r['step_times']))}"),
        row("start-up step (SBDF1, refined)", lambda r: fmt_time(r["startup_step"])
            if "startup_step" in r else "skipped"),
        row("LU nnz psi + rho", lambda r: f"{(r['lu_nnz_psi'] + r['lu_nnz_rho']) / 1e6:.1f} M"),
        row("LU fill (psi) / matrix nnz",
            lambda r: f"{r['lu_nnz_psi'] / r['matrix_nnz_psi']:.1f}"),
        row("peak RSS (setup + steps)", lambda r: f"{r['peak_rss_mb']:,.0f} MiB"),
        row("peak RSS after factorization",
            lambda r: f"{r['rss_after']['factorization']:,.0f} MiB"),
        row("peak RSS, run (+ start-up)", lambda r: f"{r['peak_rss_run_mb']:,.0f} MiB"
            if "peak_rss_run_mb" in r else "skipped"),
        row("memory cap (RLIMIT_AS)", lambda r: f"{r['mem_limit_gb']:.1f} GiB"
            if r["mem_limit_gb"] else "none"),
        row("subprocess wall time", lambda r: fmt_time(r["wall"])),
        row("load avg (1 min) start/end",
            lambda r: f"{r['loadavg_start']:.2f}/{r['loadavg_end']:.2f}"),
    ]
    print_table(header, rows)
    for r in results:
        if "error" in r:
            print(f"N~{r['target']:.0e}: FAILED: {r['error']}")


def fit_exponent(n: np.ndarray, t: np.ndarray) -> tuple[float, list[float]]:
    """Least-squares slope of log t against log n, and the slopes between neighbours."""
    x, y = np.log(n), np.log(t)
    p = float(np.polyfit(x, y, 1)[0])
    return p, [float(s) for s in np.diff(y) / np.diff(x)]


def fits(results: list[dict]) -> list[dict]:
    """Exponents p of quantity ~ N^p over the completed sizes."""
    done = sorted((r for r in results if "step" in r and "pieces" in r), key=lambda r: r["nodes"])
    quantities = [("time per step", lambda r: r["step"]),
                  ("setup total", lambda r: r["setup"])]
    quantities += [(f"  {label}", lambda r, k=key: r["times"][k]) for key, label in STAGES]
    quantities += [
        ("  psi solve", lambda r: r["pieces"]["psi_solve"]),
        ("  rho solve", lambda r: r["pieces"]["rho_solve"]),
        ("  explicit terms", lambda r: r["pieces"]["explicit"]),
        ("LU nnz (psi + rho)", lambda r: r["lu_nnz_psi"] + r["lu_nnz_rho"]),
        ("peak RSS", lambda r: r["peak_rss_mb"]),
    ]
    out = []
    if len(done) < 2:
        return out
    n = np.array([r["nodes"] for r in done], dtype=float)
    for label, get in quantities:
        values = np.array([get(r) for r in done], dtype=float)
        if np.all(values > 0):
            p, slopes = fit_exponent(n, values)
            out.append({"quantity": label.strip(), "label": label, "p": p, "pairwise": slopes,
                        "nodes": n.tolist()})
    return out


def fits_table(rows: list[dict]) -> None:
    if not rows:
        print("(fewer than two sizes completed: no exponents)")
        return
    n = rows[0]["nodes"]
    pairs = [f"{a:.0e}->{b:.0e}".replace("e+0", "e") for a, b in zip(n, n[1:], strict=False)]
    print_table(["quantity ~ N^p", "p (lsq)", *[f"slope {s}" for s in pairs]],
                [[r["label"], f"{r['p']:.2f}", *[f"{s:.2f}" for s in r["pairwise"]]]
                 for r in rows])


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description="Setup time, time per step and peak memory of fem_granular against the "
        "node count (Fig. 2 oscillon on a disk of radius 20).")
    parser.add_argument("--sizes", type=float, nargs="+", default=[1e4, 1e5, 1e6],
                        metavar="N", help="target node counts (default: 1e4 1e5 1e6)")
    parser.add_argument("--steps", type=int, default=10,
                        help="timed steps per size, after the warm-up (default: 10)")
    parser.add_argument("--warmup", type=int, default=3,
                        help="untimed steps before them (default: 3)")
    parser.add_argument("--startup-max", type=float, default=3e5, metavar="N",
                        help="time the real SBDF1 start-up step (iterative refinement) only "
                        "up to this many nodes (default: 3e5)")
    parser.add_argument("--mem-limit", type=float, default=None, metavar="GiB",
                        help="address-space cap of each subprocess (default: 90%% of the "
                        "available memory; 0: no cap)")
    parser.add_argument("--json", type=Path, default=None, metavar="FILE",
                        help="also write machine, results and fits to this JSON file")
    parser.add_argument("--one", type=float, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.steps < 1 or args.warmup < 0:
        parser.error("--steps must be >= 1 and --warmup >= 0")
    if any(n < 100 for n in args.sizes):
        parser.error("--sizes must be node counts >= 100")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.one is not None:
        return run_one(args)
    info = machine_info()
    print_machine(info)
    print(f"case    : Fig. 2 oscillon, disk R = {RADIUS:g}, SBDF2 dt = 0.5 shift = 1, "
          f"{args.warmup} warm-up + {args.steps} timed steps per size", flush=True)
    results = []
    for i, target in enumerate(args.sizes, 1):
        log(f"[{i}/{len(args.sizes)}] N ~ {target:.3g} (h = {h_for_nodes(target):.4f}) ...")
        record = run_size(target, args)
        log(f"[{i}/{len(args.sizes)}] done in {record['wall']:.1f} s"
            + (f": FAILED: {record['error']}" if "error" in record else ""))
        results.append(record)
    print()
    results_table(results)
    print()
    fit_rows = fits(results)
    fits_table(fit_rows)
    if args.json is not None:
        args.json.write_text(json.dumps({"machine": info, "args": {
            k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()
            if k != "one"}, "results": results, "fits": fit_rows}, indent=2))
        print(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
