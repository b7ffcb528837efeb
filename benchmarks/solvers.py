r"""Sparse direct solvers compared on the stepper's own matrices (issue 12, part 4).

Run from the project root::

    pip install -e '.[bench]'                      # pypardiso (+ mkl), cvxopt, pymetis
    python benchmarks/solvers.py                   # disks of ~1e4, 1e5, 1e6 nodes
    python benchmarks/solvers.py --sizes 1e4 1e5 --solves 20 --json solvers.json

The matrices
------------
Each size is built once, in its own subprocess, by a real :func:`fem_granular.build` of
the case of ``benchmarks/scaling.py`` (the Fig. 2 oscillon on a disk of radius 20, SBDF2,
dt = 0.5, shift 1; only the mesh size changes). The subprocess writes, exactly as
:meth:`IMEXStepper._factors` forms them,

- ``psi``: the real 2N x 2N matrix :math:`c_0\,\mathrm{diag}(m_2) - \Delta t\,L_\psi`
  (u and v interleaved node by node);
- ``rho``: the N x N symmetric positive definite :math:`c_0 M - \Delta t\,\beta K`, lumped;

and the right-hand sides of an SBDF2 step from the initial state with a constant history
(:math:`\sum_j a_j = c_0`, :math:`\sum_j b_j = 1`, so they are :math:`c_0 m y + \Delta t F`).

``psi-c`` is the exact complex N x N form of the ψ system (docs/numerics.md). The 2N matrix
is :math:`\mathrm{diag}(m) \otimes C_m + K \otimes C_k` with 2 x 2 blocks; both are read off
the built matrix (and the identity is checked to round-off). With
:math:`C_k^{-1} C_m = V \Lambda V^{-1}`, :math:`x = (I \otimes V) z` and
:math:`r = (I \otimes V^{-1} C_k^{-1}) b`, the components solve
:math:`(\lambda_j M + K) z_j = r_j`. λ is a complex-conjugate pair and x is real, so
:math:`z_2 = \bar z_1`: one complex symmetric solve with :math:`\lambda_1 M + K`, then
:math:`x_i = 2\,\mathrm{Re}(V_{:,1} z_{1,i})`. Its residual is taken on the real 2N system.

The solvers
-----------
``superlu-mmd``
    scipy's SuperLU with ``MMD_AT_PLUS_A`` (the stepper's choice on structured grids).
``superlu-nd``
    SuperLU in the nested-dissection order of ``fem_granular/ordering.py``, as
    :class:`fem_granular.stepper.PermutedLU` (``NATURAL`` on the permuted matrix, each
    node's (u, v) pair kept together). This is the stepper today, and the reference.
``superlu-metis``
    The same, in METIS's nested-dissection order (``pymetis.nested_dissection`` of the
    mesh graph).
``pardiso``
    MKL PARDISO through a thin ctypes wrapper (:class:`Pardiso`) around the ``mkl_rt``
    that ``pypardiso`` loads: real nonsymmetric (mtype 11) for ``psi``, complex symmetric
    (mtype 6, upper triangle, LDL^T) for ``psi-c``, real SPD (mtype 2, Cholesky) for
    ``rho``; METIS ordering inside (iparm 2 = 2), zero-based indices kept between calls, so
    a solve is one phase-33 call. Threads: ``MKL_NUM_THREADS`` = 1 or 2.
``pypardiso``
    ``pypardiso.PyPardisoSolver`` as shipped (``factorize``, then ``solve(A, b)``), on
    ``psi``: its ``solve`` compares A with the factorized one and re-indexes A every call.
``umfpack``
    UMFPACK through ``cvxopt.umfpack`` (real and complex), default controls (AMD/COLAMD).
``cholmod``, ``cholmod-nd``
    CHOLMOD (supernodal LL^T) through ``cvxopt.cholmod``, for ``rho``: AMD, or the
    project's nested-dissection order passed as ``p``.

What is measured
----------------
Each (system, solver, threads) runs in a fresh subprocess, one at a time:

- *factorization*: wall time of making the factor object (symbolic + numeric);
- *solve*: median wall time over ``--solves`` solves of the same right-hand side (fewer if
  they pass ``--solve-budget`` seconds; at least 3), with min..max;
- *memory*: the rise of the peak resident set of the subprocess, ``VmHWM`` of
  ``/proc/self/status``, over its resident set just before the factorization (the peak is
  reset there through ``/proc/self/clear_refs``). This sees what C libraries allocate,
  which ``tracemalloc`` does not. Where the library reports its factor size (SuperLU's
  ``nnz``: 8 or 16 bytes a value plus a 4-byte index; PARDISO's iparm 16 + 17) it is printed
  as well;
- *accuracy*: the relative residual :math:`\|Ax - b\|/\|b\|` on the real system, and the
  relative difference from the ``superlu-nd`` solution, :math:`\|x - x_{ref}\|/\|x_{ref}\|`
  (``superlu-nd`` runs first). A residual above 1e-10 is flagged ``RESIDUAL!``: with
  condition numbers of these shifted mass-plus-stiffness matrices of order
  :math:`1 + \Delta t\,\lambda_{max}/c_0 \sim 10^3 .. 10^5`, a backward-stable solve
  leaves about 1e-15 .. 1e-13, so 1e-10 only catches a broken solve;
- ``os.getloadavg()`` at the start of every subprocess: on this shared 2-core machine
  figures taken at a 1-minute load above 2 are inflated.

At the largest size (above ``--all-up-to`` nodes) only ``superlu-nd`` (the baseline) and the
two fastest solves at the size below, of each of ψ (either form) and ρ, are run. A solver
whose memory there extrapolates to more than ``--max-gib`` is skipped. The extrapolation
multiplies by 12.6 per tenfold N, the growth of SuperLU's factors from 1e5 to 1e6 nodes in
docs/performance.md (N log N predicts 12). A watchdog kills a subprocess whose resident
set passes ``--kill-gib``.
"""

from __future__ import annotations

import argparse
import ctypes
import functools
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from scaling import CASE, h_for_nodes, print_table  # noqa: E402  (the same case and meshes)

MARKER = "SOLVERS-RESULT "
#: Growth of the factor memory per tenfold N (SuperLU's LU entries, 1e5 -> 1e6 nodes).
MEMORY_GROWTH_PER_DECADE = 12.6
#: A residual above this means a broken solve (module docstring: why this size).
RESIDUAL_LIMIT = 1e-10

#: (system, solver, threads) at every size, in this order (the reference first).
TASKS = [
    ("psi", "superlu-nd", 1), ("rho", "superlu-nd", 1),
    ("psi", "superlu-mmd", 1), ("psi", "superlu-metis", 1),
    ("psi", "umfpack", 1), ("psi", "pardiso", 1), ("psi", "pardiso", 2),
    ("psi", "pypardiso", 1),
    ("psi-c", "superlu-nd", 1), ("psi-c", "superlu-mmd", 1), ("psi-c", "umfpack", 1),
    ("psi-c", "pardiso", 1), ("psi-c", "pardiso", 2),
    ("rho", "superlu-mmd", 1), ("rho", "superlu-metis", 1), ("rho", "umfpack", 1),
    ("rho", "cholmod", 1), ("rho", "cholmod-nd", 1), ("rho", "cholmod", 2),
    ("rho", "pardiso", 1), ("rho", "pardiso", 2),
]


# --------------------------------------------------------------------------------------
# Memory and load of this process
# --------------------------------------------------------------------------------------


def status_kib(key: str, pid: int | str = "self") -> int:
    """A ``kB`` field of ``/proc/<pid>/status`` (``VmRSS``, ``VmHWM``)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1])
    raise KeyError(key)


def reset_peak() -> None:
    """Reset ``VmHWM`` to the current resident set (Linux >= 4.0)."""
    Path("/proc/self/clear_refs").write_text("5")


# --------------------------------------------------------------------------------------
# Building the matrices (a subprocess per size)
# --------------------------------------------------------------------------------------


def build_matrices(target: float, folder: Path) -> dict:
    """``fem_granular.build`` the scaling case at about ``target`` nodes and write the step
    matrices, the right-hand sides, the orders and the 2 x 2 blocks to ``folder``."""
    import fem_granular
    from fem_granular.ordering import nested_dissection

    start = time.perf_counter()
    sim = fem_granular.build({**CASE, "mesh": {"h": h_for_nodes(target)}})
    built = time.perf_counter() - start
    stepper, pde, state = sim.stepper, sim.pde, sim.state
    c0, dt = stepper.scheme.fixed.c0, stepper.dt
    # the stepper's own expressions (IMEXStepper._factors); its operators are private
    A_psi = (sp.diags(c0 * pde.mass_psi.m) - dt * stepper.pde.linear_psi()).tocsr()
    A_rho = (sp.diags(c0 * pde.ops.m) - dt * stepper._L_rho).tocsr()
    F_psi, F_rho = pde.explicit(state.U, state.rho)
    b_psi = pde.mass_psi.m * (c0 * state.U) + dt * F_psi
    b_rho = pde.ops.m * (c0 * state.rho) + dt * F_rho
    K, m = sp.csr_matrix(pde.ops.K), pde.ops.m
    C_m, C_k = kron_blocks(A_psi, K, m)
    nd = nested_dissection(sim.mesh.points, K)
    sp.save_npz(folder / "A_psi.npz", A_psi, compressed=False)
    sp.save_npz(folder / "A_rho.npz", A_rho, compressed=False)
    sp.save_npz(folder / "K.npz", K, compressed=False)
    np.savez(folder / "vectors.npz", m=m, b_psi=b_psi, b_rho=b_rho, nd=nd, C_m=C_m, C_k=C_k)
    return {"nodes": len(m), "build_s": built, "nnz_psi": A_psi.nnz, "nnz_rho": A_rho.nnz,
            "stepper_order": stepper.solver["ordering"], "c0": c0, "dt": dt}


def kron_blocks(A: sp.csr_matrix, K: sp.csr_matrix, m: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
    r"""The 2 x 2 blocks of :math:`A = \mathrm{diag}(m) \otimes C_m + K \otimes C_k`, read
    off one off-diagonal and one diagonal block of ``A``; the identity is checked on the
    whole matrix to round-off (1e-13 relative to the largest entry: a few ulps of sums of
    a handful of terms)."""
    upper = sp.triu(K, k=1).tocoo()
    i, j, k_ij = upper.row[0], upper.col[0], upper.data[0]
    C_k = A[2 * i:2 * i + 2, 2 * j:2 * j + 2].toarray() / k_ij
    C_m = (A[2 * i:2 * i + 2, 2 * i:2 * i + 2].toarray() - K[i, i] * C_k) / m[i]
    gap = abs(A - sp.kron(sp.diags(m), C_m) - sp.kron(K, C_k)).max()
    if gap > 1e-13 * abs(A).max():
        raise RuntimeError(f"the psi matrix is not diag(m) x C_m + K x C_k: gap {gap:.2e}")
    return C_m, C_k


# --------------------------------------------------------------------------------------
# The complex N x N form of the psi system
# --------------------------------------------------------------------------------------


class ComplexForm:
    r"""The decoupling of the module docstring: ``matrix`` is :math:`\lambda_1 M + K`,
    :meth:`rhs` maps b to :math:`r_1`, :meth:`back` maps :math:`z_1` to the real x."""

    def __init__(self, K: sp.csr_matrix, m: np.ndarray, C_m: np.ndarray, C_k: np.ndarray
                 ) -> None:
        lam, V = np.linalg.eig(np.linalg.solve(C_k, C_m))
        if abs(lam[0].imag) < 1e-12 * abs(lam[0]):
            raise RuntimeError("the blocks have real eigenvalues: no complex pair")
        k = int(np.argmax(lam.imag))                  # fix the pair as (λ, conj λ)
        V = np.column_stack([V[:, k], V[:, k].conj()])
        self.lam, self.v = lam[k], V[:, 0]
        self.W = np.linalg.inv(V) @ np.linalg.inv(C_k)   # r = (I x W) b
        self.matrix = (sp.diags(self.lam * m) + K.astype(complex)).tocsr()

    def rhs(self, b: np.ndarray) -> np.ndarray:
        return b.reshape(-1, 2) @ self.W[0]

    def back(self, z: np.ndarray) -> np.ndarray:
        return 2.0 * np.real(np.outer(z, self.v)).ravel()


# --------------------------------------------------------------------------------------
# The factor objects: each has .solve(b) and .reported_bytes (None if not reported)
# --------------------------------------------------------------------------------------


class SuperLU:
    """scipy's SuperLU in SuperLU's ``MMD_AT_PLUS_A`` order, or ``NATURAL`` on
    ``A[perm][:, perm]`` (:class:`fem_granular.stepper.PermutedLU`)."""

    def __init__(self, A: sp.spmatrix, perm: np.ndarray | None) -> None:
        from scipy.sparse.linalg import splu

        from fem_granular.stepper import PermutedLU

        self.lu = (splu(sp.csc_matrix(A), permc_spec="MMD_AT_PLUS_A") if perm is None
                   else PermutedLU(A, perm))
        self.reported_bytes = self.lu.nnz * (A.dtype.itemsize + 4)
        self.solve = self.lu.solve


@functools.cache
def mkl_rt() -> ctypes.CDLL:
    """MKL's runtime library, found once by ``pypardiso``. Its lookup runs
    ``ctypes.util.find_library`` (ldconfig, gcc: 1.5 s here) for every ``PyPardisoSolver``
    unless ``$PYPARDISO_MKL_RT`` names the file, so that is set here for the later ones."""
    import pypardiso

    lib = pypardiso.PyPardisoSolver().libmkl
    os.environ["PYPARDISO_MKL_RT"] = lib._name
    return lib


class Pardiso:
    """MKL PARDISO through ctypes: factorize once (phases 11 + 22), solve by phase 33.

    ``mtype`` 11 (real nonsymmetric), 2 (real SPD) or 6 (complex symmetric); the
    symmetric ones take the upper triangle. iparm is set in full (iparm 1 = 1): METIS
    ordering, zero-based indices, pivot perturbation 1e-13 (nonsymmetric) / 1e-8
    (symmetric), scaling and matching for mtype 11 only, as MKL's defaults for each type.
    """

    PHASE_FACTOR, PHASE_SOLVE, PHASE_FREE = 12, 33, -1

    def __init__(self, A: sp.spmatrix, mtype: int, ordering: int = 2) -> None:
        self._call = mkl_rt().pardiso
        self._call.restype = None
        self.mtype = mtype
        A = sp.triu(A, format="csr") if mtype in (2, 6) else sp.csr_matrix(A)
        A.sort_indices()
        self.dtype = np.complex128 if mtype in (6, 13) else np.float64
        self.a = np.ascontiguousarray(A.data, dtype=self.dtype)
        self.ia = A.indptr.astype(np.int32)
        self.ja = A.indices.astype(np.int32)
        self.n = A.shape[0]
        self.pt = np.zeros(64, dtype=np.int64)
        self.iparm = np.zeros(64, dtype=np.int32)
        nonsymmetric = mtype in (11, 13)
        ip = self.iparm
        ip[0], ip[1], ip[7] = 1, ordering, 0   # own iparm; 2: METIS; default refinement
        ip[9] = 13 if nonsymmetric else 8      # pivot perturbation 10^-iparm10
        ip[10] = ip[12] = int(nonsymmetric)    # scaling and weighted matching
        ip[17] = ip[18] = -1                   # report factor nnz and Mflop
        ip[34] = 1                             # zero-based ia, ja
        self._run(self.PHASE_FACTOR, np.zeros(self.n, self.dtype))
        self.factor_nnz = int(ip[17])
        # permanent memory + factorization/solve memory, kB
        self.reported_bytes = (int(ip[15]) + int(ip[16])) * 1024

    def _run(self, phase: int, b: np.ndarray) -> np.ndarray:
        x = np.zeros_like(b)
        err = ctypes.c_int32(0)
        i32 = ctypes.POINTER(ctypes.c_int32)
        self._call(self.pt.ctypes.data_as(ctypes.POINTER(ctypes.c_int64)),
                   ctypes.byref(ctypes.c_int32(1)), ctypes.byref(ctypes.c_int32(1)),
                   ctypes.byref(ctypes.c_int32(self.mtype)), ctypes.byref(ctypes.c_int32(phase)),
                   ctypes.byref(ctypes.c_int32(self.n)), self.a.ctypes.data_as(ctypes.c_void_p),
                   self.ia.ctypes.data_as(i32), self.ja.ctypes.data_as(i32),
                   ctypes.POINTER(ctypes.c_int32)(), ctypes.byref(ctypes.c_int32(1)),
                   self.iparm.ctypes.data_as(i32), ctypes.byref(ctypes.c_int32(0)),
                   b.ctypes.data_as(ctypes.c_void_p), x.ctypes.data_as(ctypes.c_void_p),
                   ctypes.byref(err))
        if err.value != 0:
            raise RuntimeError(f"PARDISO phase {phase} failed with error {err.value}")
        return x

    def solve(self, b: np.ndarray) -> np.ndarray:
        return self._run(self.PHASE_SOLVE, np.ascontiguousarray(b, dtype=self.dtype))

    def __del__(self) -> None:
        if getattr(self, "pt", None) is not None and self.pt.any():
            self._run(self.PHASE_FREE, np.zeros(1, self.dtype))


class PyPardiso:
    """``pypardiso.PyPardisoSolver`` as shipped (real nonsymmetric, mtype 11)."""

    reported_bytes = None

    def __init__(self, A: sp.spmatrix) -> None:
        import pypardiso

        mkl_rt()                                  # sets $PYPARDISO_MKL_RT
        self.A = sp.csr_matrix(A)
        self.solver = pypardiso.PyPardisoSolver()
        self.solver.factorize(self.A)

    def solve(self, b: np.ndarray) -> np.ndarray:
        return self.solver.solve(self.A, b)


def cvxopt_sparse(A: sp.spmatrix, lower: bool = False):
    """``A`` (or its lower triangle) as a ``cvxopt.spmatrix`` ('d' or 'z')."""
    from cvxopt import matrix, spmatrix

    A = sp.tril(A, format="coo") if lower else sp.coo_matrix(A)
    return spmatrix(matrix(A.data), matrix(A.row.astype(np.int64)),
                    matrix(A.col.astype(np.int64)), A.shape)


class Umfpack:
    """UMFPACK through ``cvxopt.umfpack``, default controls."""

    reported_bytes = None

    def __init__(self, A: sp.spmatrix) -> None:
        from cvxopt import umfpack

        self.A = cvxopt_sparse(A)
        self.numeric = umfpack.numeric(self.A, umfpack.symbolic(self.A))
        self._solve = umfpack.solve

    def solve(self, b: np.ndarray) -> np.ndarray:
        from cvxopt import matrix

        B = matrix(b)
        self._solve(self.A, self.numeric, B)
        return np.array(B).ravel()


class Cholmod:
    """CHOLMOD supernodal LL^T through ``cvxopt.cholmod`` (lower triangle), in AMD's order
    or a given one."""

    reported_bytes = None

    def __init__(self, A: sp.spmatrix, perm: np.ndarray | None) -> None:
        from cvxopt import cholmod, matrix

        cholmod.options["supernodal"] = 2
        S = cvxopt_sparse(A, lower=True)
        # cvxopt refuses p=None: pass an order only when there is one
        order = {} if perm is None else {"p": matrix(perm.astype(np.int64))}
        self.F = cholmod.symbolic(S, uplo="L", **order)
        cholmod.numeric(S, self.F)
        self._solve = cholmod.solve

    def solve(self, b: np.ndarray) -> np.ndarray:
        from cvxopt import matrix

        B = matrix(b)
        self._solve(self.F, B)
        return np.array(B).ravel()


def metis_order(K: sp.csr_matrix) -> np.ndarray:
    """METIS nested dissection of the mesh graph (K without its diagonal)."""
    import pymetis

    G = sp.csr_matrix(K - sp.diags(K.diagonal()))
    G.eliminate_zeros()
    perm, _ = pymetis.nested_dissection(pymetis.CSRAdjacency(G.indptr, G.indices))
    return np.asarray(perm, dtype=np.int64)


def pairs(perm: np.ndarray) -> np.ndarray:
    """A node order as an order of the interleaved (u, v) unknowns, pairs kept together."""
    return np.column_stack([2 * perm, 2 * perm + 1]).ravel()


def make_factor(system: str, solver: str, A: sp.spmatrix, K: sp.csr_matrix, nd: np.ndarray):
    """The factor object of ``solver`` for the matrix of ``system``."""
    node_order = {"superlu-nd": lambda: nd, "superlu-metis": lambda: metis_order(K)}
    if solver in node_order:
        perm = node_order[solver]()
        return SuperLU(A, pairs(perm) if system == "psi" else perm)
    if solver == "superlu-mmd":
        return SuperLU(A, None)
    if solver == "pardiso":
        return Pardiso(A, {"psi": 11, "psi-c": 6, "rho": 2}[system])
    if solver == "pypardiso":
        return PyPardiso(A)
    if solver == "umfpack":
        return Umfpack(A)
    if solver in ("cholmod", "cholmod-nd"):
        return Cholmod(A, nd if solver == "cholmod-nd" else None)
    raise ValueError(f"unknown solver {solver!r}")


# --------------------------------------------------------------------------------------
# One measurement (a subprocess per (system, solver, threads))
# --------------------------------------------------------------------------------------


def warm_up(system: str, solver: str) -> None:
    """Import the solver's modules and load and initialise its libraries (MKL, OpenMP) on a
    tiny matrix of the same kind, so that neither is timed nor counted in the memory."""
    n = 8
    T = (sp.diags(np.full(n, 4.0)) - sp.eye(n, k=1) - sp.eye(n, k=-1)).tocsr()
    A = {"psi": sp.kron(T, np.array([[1.0, 0.2], [-0.2, 1.0]])),
         "psi-c": T * (1.0 + 0.5j), "rho": T}[system]
    make_factor(system, solver, sp.csr_matrix(A), T, np.arange(n)).solve(
        np.ones(A.shape[0], dtype=A.dtype))


def measure(folder: Path, system: str, solver: str, solves: int, budget: float) -> dict:
    """Factorize, solve, check; the record of one table row."""
    record: dict = {"load_start": os.getloadavg()[0]}
    A_real = sp.load_npz(folder / ("A_rho.npz" if system == "rho" else "A_psi.npz")).tocsr()
    K = sp.load_npz(folder / "K.npz").tocsr()
    v = np.load(folder / "vectors.npz")
    b = v["b_rho"] if system == "rho" else v["b_psi"]
    if system == "psi-c":
        form = ComplexForm(K, v["m"], v["C_m"], v["C_k"])
        A, rhs, back = form.matrix, form.rhs(b), form.back
    else:
        A, rhs, back = A_real, b, (lambda x: x)
    record["unknowns"], record["matrix_nnz"] = A.shape[0], A.nnz
    start = time.perf_counter()
    warm_up(system, solver)
    record["warm_up_s"] = time.perf_counter() - start
    reset_peak()
    base = status_kib("VmRSS")
    start, cpu = time.perf_counter(), time.process_time()
    factor = make_factor(system, solver, A, K, v["nd"])
    record["factor_s"] = time.perf_counter() - start
    record["factor_cpu_s"] = time.process_time() - cpu
    record["mem_factor_mib"] = (status_kib("VmHWM") - base) / 1024
    times, cpus = [], []
    while len(times) < max(solves, 1) and (sum(times) < budget or len(times) < 3):
        start, cpu = time.perf_counter(), time.process_time()
        x = factor.solve(rhs)
        times.append(time.perf_counter() - start)
        cpus.append(time.process_time() - cpu)
    record["solve_s"], record["solve_cpu_s"] = statistics.median(times), statistics.median(cpus)
    record["solve_min_s"], record["solve_max_s"], record["solves"] = min(times), max(times), \
        len(times)
    record["mem_mib"] = (status_kib("VmHWM") - base) / 1024
    record["reported_mib"] = (None if factor.reported_bytes is None
                              else factor.reported_bytes / 2**20)
    x = back(np.asarray(x).ravel())
    record["residual"] = float(np.linalg.norm(A_real @ x - b) / np.linalg.norm(b))
    ref = folder / f"x_{'rho' if system == 'rho' else 'psi'}.npy"
    if solver == "superlu-nd" and system != "psi-c":
        np.save(ref, x)
    if ref.exists():
        x_ref = np.load(ref)
        record["diff"] = float(np.linalg.norm(x - x_ref) / np.linalg.norm(x_ref))
    record["load_end"] = os.getloadavg()[0]
    return record


# --------------------------------------------------------------------------------------
# The driver
# --------------------------------------------------------------------------------------


def run_child(args: list[str], threads: int, kill_gib: float) -> dict:
    """Run this script with ``args`` in a subprocess with ``threads`` MKL/BLAS threads,
    killing it (by its pid) if its resident set passes ``kill_gib``; its JSON record."""
    env = {**os.environ, **{k: str(threads) for k in
                            ("MKL_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS")}}
    # stdout to a file, not a pipe: a child that prints a lot (gmsh) never blocks on it
    with tempfile.TemporaryFile("w+") as out_file:
        proc = subprocess.Popen([sys.executable, str(Path(__file__).resolve()), *args],
                                env=env, stdout=out_file, text=True)
        peak, killed = 0, False
        while proc.poll() is None:
            try:
                peak = max(peak, status_kib("VmRSS", proc.pid))
            except (OSError, KeyError):
                pass
            if peak > kill_gib * 2**20 and not killed:
                proc.kill()
                killed = True
            time.sleep(0.2)
        out_file.seek(0)
        out = out_file.read()
    lines = [ln for ln in out.splitlines() if ln.startswith(MARKER)]
    if lines:
        return json.loads(lines[-1][len(MARKER):])
    why = f"killed at {peak / 2**20:.1f} GiB RSS" if killed else f"exit {proc.returncode}"
    return {"error": f"no result ({why})"}


def fmt_s(t: float | None) -> str:
    if t is None:
        return "-"
    return f"{t * 1e3:.2f} ms" if t < 0.1 else f"{t * 1e3:.0f} ms" if t < 1 else f"{t:.2f} s"


def row_cells(nodes: int, task: tuple, r: dict) -> list[str]:
    system, solver, threads = task
    head = [f"{nodes:,}", system, solver, str(threads)]
    if "error" in r or "skipped" in r:
        return [*head, r.get("error") or r["skipped"], *["-"] * (len(HEADER) - 5)]
    flag = " RESIDUAL!" if r["residual"] > RESIDUAL_LIMIT else ""
    return [*head, f"{fmt_s(r['factor_s'])} / {fmt_s(r['factor_cpu_s'])}",
            f"{fmt_s(r['solve_s'])} ({r['solves']})", fmt_s(r["solve_cpu_s"]),
            f"{r['mem_mib']:,.0f}",
            "-" if r["reported_mib"] is None else f"{r['reported_mib']:,.0f}",
            f"{r['residual']:.1e}{flag}", "-" if "diff" not in r else f"{r['diff']:.1e}",
            f"{r['load_start']:.1f}"]


HEADER = ["nodes", "system", "solver", "thr", "factorize wall / CPU", "solve wall (n)",
          "solve CPU",
          "peak +MiB", "factor MiB", "residual", "vs SuperLU", "load"]


def best_case(r: dict) -> float:
    """A solve's time as on an idle machine: the smaller of its wall and CPU times. With one
    thread that is its CPU time, which preemption by other processes does not inflate (on
    this machine it was 1-12 % above the idle wall times of benchmarks/scaling.py); with two
    it is the wall time where the threads pay, else the CPU time of both, an upper bound."""
    return min(r["solve_s"], r["solve_cpu_s"])


def big_tasks(done: dict[tuple, dict], max_gib: float, decades: float) -> list[tuple]:
    """The baseline and the two fastest other solves of ψ (either form) and of ρ at the
    size below, whose memory extrapolates to at most ``max_gib``."""
    chosen = [("psi", "superlu-nd", 1), ("rho", "superlu-nd", 1)]
    for systems in (("psi", "psi-c"), ("rho",)):
        ranked = sorted((best_case(r), t) for t, r in done.items()
                        if t[0] in systems and "solve_s" in r and t not in chosen
                        and r["residual"] <= RESIDUAL_LIMIT
                        and r["mem_mib"] * MEMORY_GROWTH_PER_DECADE**decades <= max_gib * 1024)
        chosen += [t for _, t in ranked[:2]]
    return chosen


def per_step(nodes: int, done: dict[tuple, dict]) -> list[list[str]]:
    """ψ solve + ρ solve of the baseline and of the fastest ψ (either form) and ρ, ranked
    by :func:`best_case`, with their factorization and memory."""
    def fastest(systems: tuple[str, ...]) -> tuple | None:
        ok = [t for t, r in done.items() if t[0] in systems and "solve_s" in r
              and r["residual"] <= RESIDUAL_LIMIT]
        return min(ok, key=lambda t: best_case(done[t])) if ok else None

    baseline = (("psi", "superlu-nd", 1), ("rho", "superlu-nd", 1))
    combos = [("SuperLU + ND (today)", baseline),
              ("fastest", (fastest(("psi", "psi-c")), fastest(("rho",))))]
    rows, reference = [], None
    for label, pair in combos:
        if any(t is None or "solve_s" not in done.get(t, {}) for t in pair):
            continue
        rp, rr = done[pair[0]], done[pair[1]]
        best = best_case(rp) + best_case(rr)
        reference = reference or best
        rows.append([f"{nodes:,}", label,
                     f"{pair[0][0]} {pair[0][1]} t{pair[0][2]} + rho {pair[1][1]} t{pair[1][2]}",
                     fmt_s(rp["solve_s"] + rr["solve_s"]), fmt_s(best),
                     f"{reference / best:.2f}x", fmt_s(rp["factor_s"] + rr["factor_s"]),
                     f"{rp['mem_mib'] + rr['mem_mib']:,.0f}"])
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="SuperLU, PARDISO, UMFPACK and CHOLMOD "
                                     "on fem_granular's step matrices (module docstring).")
    parser.add_argument("--sizes", type=float, nargs="+", default=[1e4, 1e5, 1e6])
    parser.add_argument("--solves", type=int, default=20, help="solves per row (default 20)")
    parser.add_argument("--solve-budget", type=float, default=20.0, metavar="S",
                        help="stop solving after this many seconds, >= 3 solves (default 20)")
    parser.add_argument("--all-up-to", type=float, default=3e5, metavar="N",
                        help="above this many nodes run only the baseline and the two "
                        "fastest of psi and rho at the size below (default 3e5)")
    parser.add_argument("--max-gib", type=float, default=12.0,
                        help="skip a large-size solver whose memory extrapolates beyond this")
    parser.add_argument("--kill-gib", type=float, default=14.0,
                        help="kill a subprocess whose resident set passes this")
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--build", nargs=2, metavar=("N", "DIR"), help=argparse.SUPPRESS)
    parser.add_argument("--one", nargs=3, metavar=("DIR", "SYSTEM", "SOLVER"),
                        help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.build:
        print(MARKER + json.dumps(build_matrices(float(args.build[0]), Path(args.build[1]))))
        return 0
    if args.one:
        folder, system, solver = args.one
        print(MARKER + json.dumps(measure(Path(folder), system, solver, args.solves,
                                          args.solve_budget)), flush=True)
        return 0

    import scipy

    print(f"machine : {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"Python {platform.python_version()}, numpy {np.__version__}, scipy {scipy.__version__}")
    print(f"date    : {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, "
          f"load {' '.join(f'{x:.1f}' for x in os.getloadavg())}", flush=True)
    results, previous, rows, steps = [], None, [], []
    with tempfile.TemporaryDirectory(prefix="fem-granular-solvers-") as tmp:
        for target in sorted(args.sizes):
            folder = Path(tmp) / f"{target:.0e}"
            folder.mkdir()
            info = run_child(["--build", repr(target), str(folder)], 1, args.kill_gib)
            if "error" in info:
                print(f"N ~ {target:.0e}: build failed: {info['error']}")
                continue
            nodes = info["nodes"]
            print(f"\nN = {nodes:,} (build {info['build_s']:.1f} s, stepper order "
                  f"{info['stepper_order']}, psi nnz {info['nnz_psi']:,})", flush=True)
            tasks = TASKS
            if target > args.all_up_to and previous is not None:
                tasks = big_tasks(previous[1], args.max_gib,
                                  np.log10(nodes / previous[0]))
            done: dict[tuple, dict] = {}
            for task in tasks:
                system, solver, threads = task
                started = time.perf_counter()
                r = run_child(["--one", str(folder), system, solver, "--solves",
                               str(args.solves), "--solve-budget", str(args.solve_budget)],
                              threads, args.kill_gib)
                r["wall_s"] = time.perf_counter() - started
                done[task] = r
                rows.append(row_cells(nodes, task, r))
                print("  " + " | ".join(rows[-1]), flush=True)
                results.append({"nodes": nodes, "system": system, "solver": solver,
                                "threads": threads, **r})
            steps += per_step(nodes, done)
            previous = (nodes, done)
    print("\nSolvers (factorize: wall; solve: median of n; peak +MiB: VmHWM rise; load: "
          "1-min load average at the start)\n")
    print_table(HEADER, rows)
    print("\nPer step: psi solve + rho solve (the explicit terms, ~8 % of a step, are not "
          "included; best = CPU time with 1 thread, wall with 2)\n")
    print_table(["nodes", "configuration", "solvers", "solves wall", "solves best",
                 "speedup (best)", "factorize", "peak +MiB"], steps)
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
