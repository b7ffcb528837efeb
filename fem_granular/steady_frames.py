r"""A steady state and its leading eigenvectors written as the frames of a run folder,
which ``fem-granular render`` (and ParaView) draw like any run's.

Frame 0 (t = 0) is the steady state. Frame *j* (t = *j*, *j* = 1 … K) is the *j*-th
leading eigenvector (:func:`fem_granular.steady.eigenvalues`, largest real part first) as a
perturbation: its ψ part in ``re_psi``, ``im_psi`` (and ``abs_psi``) and its density part in
``rho``, so the fields mean ψ' and ρ', not ψ and ρ. An eigenvector is complex and fixed
only up to a complex factor: the frame is the real part of :math:`e^{-i\theta}v` with θ
the phase that makes that real part largest (for a real eigenvalue, the real eigenvector
itself), scaled to :math:`\max|\psi'| = 1` (:func:`perturbation`). For a complex pair the
other quadrature, :math:`\mathrm{Im}(e^{-i\theta}v)`, is the same mode a quarter period on
and is not written; both members of the pair give the same frame. The eigenvalues are
in ``status.json`` (``eigenvalues``, ``[re, im]`` of frame *j* at index *j* - 1).
The diagnostics rows of frames 1 … K are those of the perturbation's fields.
Method: ``docs/steady_folds.md`` section 2.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .runfolder import CASE, RunFolder, write_file, write_status
from .state import State
from .steady import SteadyState, solve, start_simulation


def perturbation(v: np.ndarray, n_nodes: int) -> tuple[np.ndarray, np.ndarray]:
    r"""The real perturbation ``(U', rho')`` of a complex eigenvector ``v`` over
    ``(U, rho)``: :math:`\mathrm{Re}(e^{-i\theta}v)` at the θ that maximises its norm,
    scaled to :math:`\max|\psi'| = 1` (or :math:`\max|\rho'| = 1` if ψ' vanishes)."""
    a, b = v.real, v.imag
    theta = 0.5 * np.arctan2(2 * (a @ b), a @ a - b @ b)
    w = a * np.cos(theta) + b * np.sin(theta)
    U, rho = w[:2 * n_nodes], w[2 * n_nodes:]
    scale = np.hypot(U[0::2], U[1::2]).max()
    scale = scale if scale > 1e-300 else np.abs(rho).max()
    return U / scale, rho / scale


def steady_run(source, folder: str | Path, frame: str | int = "last", eigs: int = 6,
               tol: float = 1e-10, **newton) -> tuple[SteadyState, Path]:
    """The steady state of :func:`fem_granular.steady.steady` and its ``eigs`` leading
    eigenvectors, written as a new run folder ``folder`` (module docstring).

    The folder is made (and an existing one holding anything refused, before the Newton
    iteration starts: nothing is ever replaced); if the work fails or is interrupted, the
    folder is removed again. ``newton``: ``max_iter``, ``tau0``, ``sigma``, ``pin``.

    Returns
    -------
    (SteadyState, Path)
        The state (with its eigenvectors) and the run folder.
    """
    out = RunFolder.create(folder)
    try:
        sim, U, rho = start_simulation(source, frame)
        s = solve(sim.pde, U, rho, eigs=eigs, tol=tol, vectors=True, **newton)
        _write(out, sim, s)
    except BaseException:
        _remove(out)
        raise
    finally:
        out.release()
    return s, out.path


def _write(out: RunFolder, sim, s: SteadyState) -> None:
    from .case import case_to_toml
    from .simulation import _row, _write_run_mesh

    write_file(out.path, CASE, case_to_toml(sim.case))
    _write_run_mesh(out.path, sim)
    out.start(sim.case.output.format, sim.mesh.points, sim.mesh.triangles)
    states = [State(0.0, 0, s.U, s.rho)]
    vectors = s.eigenvectors if s.eigenvectors is not None else np.zeros((0, 0))
    states += [State(float(j), 0, *perturbation(vectors[:, j - 1], sim.pde.n_nodes))
               for j in range(1, vectors.shape[1] + 1)]
    for state in states:
        out.append(state, _row(sim, state, 0.0))
    write_status(out.path, status="completed", t=states[-1].t, step=0,
                 message=f"steady state (frame 0, residual {s.residual:.2e}) and its "
                         f"{len(states) - 1} leading eigenvectors (frames 1..{len(states) - 1})",
                 eigenvalues=[[float(z.real), float(z.imag)] for z in s.eigenvalues])


def _remove(out: RunFolder) -> None:
    """Remove what :func:`steady_run` wrote into its new folder (a failed or interrupted
    write leaves no half-written run folder)."""
    from .runfolder import clear_run_folder

    clear_run_folder(out.path)
    out.unmake()
