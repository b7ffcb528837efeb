r"""Bound states of oscillons as steady states: pairs, clusters and lattices in a box.

Helpers for Newton's method (:mod:`fem_granular.steady`) on states of several oscillons,
and for reading their spectra (``docs/steady_pairs.md``):

* :func:`crossed_rectangle`, a structured P1 mesh of a rectangle centred on the origin
  (each square cell cut into four triangles by its centre), symmetric under
  :math:`x \to -x`, :math:`y \to -y` and, for a square, the quarter turn, so that a state
  seeded with one of these symmetries keeps it through Newton to round-off and its
  eigenvectors have definite parities;
* :func:`seed`, the model and seeded state of a case's oscillons (``[initial] psi =
  "oscillons"``, the far field at ``rho_far`` or the mean at μ) on such a mesh,
  optionally run for a while first (``settle``) so that the cores relax;
* :func:`relax`, Newton's method from such a seed (pseudo-transient steps first: the
  bonds are slow modes); the mass is the seed's, so the far field of a state of n
  oscillons in an area A comes out near :math:`\rho_{far} + 24 n/A`
  (``docs/gallery.md``), and :func:`far_field` measures it; :func:`at_far_field`
  instead adjusts the mass until the far field is a given one (the open layer's
  condition, which makes a bound state independent of the box);
* :func:`spectrum`, the leading eigenvalues **with** their eigenvectors (the bordered
  shift-invert of :func:`fem_granular.steady.eigenvalues`), and :func:`overlaps`, each
  eigenvector's share along the translations :math:`\partial_x X`, :math:`\partial_y X`,
  the rotation :math:`(x\partial_y - y\partial_x)X` and the pair's bond
  :math:`\mathrm{sign}(x)\,\partial_x X` (the two oscillons moving apart), by which the
  near-null modes are recognised;
* :func:`peaks`, the sub-node |ψ| maxima near given positions (the analysis' refined
  peaks), and :func:`parity`, an eigenvector's parity under a reflection.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np
from scipy.spatial import cKDTree

from .analysis import FIT_EDGES, FIT_RADIUS, refine_peak
from .errors import InputError
from .model import threshold
from .pde import TsimringAranson
from .simulation import build
from .steady import SteadyStateError, System, _gradient, eigenvalues, newton
from .stepper import IMEXStepper
from .triangulation import Mesh2D, check_triangulation

#: Nodes with |ψ| below this are the far field (as the analysis' far-field density).
FAR_LEVEL = 0.005


def crossed_rectangle(lx: float, ly: float, cell: float) -> Mesh2D:
    r"""A rectangle :math:`[-l_x/2, l_x/2] \times [-l_y/2, l_y/2]` of square cells of side
    about ``cell`` (a whole, even number of them along each side), each cut into four
    triangles by its centre.

    The node set and the triangles are mapped onto themselves by both reflections (and by
    the quarter turn when :math:`l_x = l_y`). Node density :math:`2/\mathrm{cell}^2`
    (a gmsh mesh of size h has about :math:`1.15/h^2`), edges ``cell`` and
    :math:`\mathrm{cell}/\sqrt 2`.
    """
    if not (lx > 0 and ly > 0 and cell > 0):
        raise InputError(f"crossed_rectangle: lx = {lx!r}, ly = {ly!r}, cell = {cell!r}; all "
                         "three must be positive lengths.")
    nx, ny = (2 * max(1, round(side / (2 * cell))) for side in (lx, ly))
    return crossed_grid(np.linspace(-lx / 2, lx / 2, nx + 1), np.linspace(-ly / 2, ly / 2, ny + 1),
                        f"crossed {lx:g} x {ly:g} rectangle")


def crossed_grid(xs: np.ndarray, ys: np.ndarray, name: str) -> Mesh2D:
    """The cells of the grid lines ``xs`` x ``ys``, each cut into four triangles by its
    centre: corners first (x major), then the centres; checked as ``name``."""
    nx, ny = len(xs) - 1, len(ys) - 1
    corners = np.column_stack([g.ravel() for g in np.meshgrid(xs, ys, indexing="ij")])
    cx, cy = 0.5 * (xs[1:] + xs[:-1]), 0.5 * (ys[1:] + ys[:-1])
    centres = np.column_stack([g.ravel() for g in np.meshgrid(cx, cy, indexing="ij")])
    i, j = (g.ravel() for g in np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij"))
    a, b = i * (ny + 1) + j, (i + 1) * (ny + 1) + j          # the cell's lower corners
    c = (nx + 1) * (ny + 1) + i * ny + j                      # its centre
    triangles = np.concatenate([np.column_stack(t) for t in
                                ((a, b, c), (b, b + 1, c), (b + 1, a + 1, c), (a + 1, a, c))])
    return check_triangulation(np.vstack([corners, centres]), triangles, name)


def seed(model: dict, lx: float, ly: float, oscillons: Sequence[dict], cell: float,
         rho_far: float | str | None = None, seed_gamma: float | None = None, settle: float = 0.0
         ) -> tuple[TsimringAranson, np.ndarray, np.ndarray]:
    """The model and the seeded ``(pde, U, rho)`` of radial oscillons (each a dict
    ``x, y, polarity`` as in ``[initial] oscillons``) in the centred ``lx`` by ``ly``
    rectangle meshed by :func:`crossed_rectangle`, the density at zero flux with the far
    field ``rho_far`` (default ``model["mu"]``), or, if ``rho_far`` is ``"mean"``, with
    the mean ``model["mu"]`` (a state that fills the box has no far field).

    With ``seed_gamma`` the oscillons are those of that drive (where the model's has none,
    above the existence window), the model's drive that of ``pde``. With ``settle`` > 0
    the seed is first run for that time (SBDF2, dt = 0.5, shift 1, the pair runs' scheme;
    the symmetric mesh keeps the symmetry), so that the cores relax before Newton's
    method: a superposition of radial oscillons 12 apart is far from any steady state
    (its max|ψ| is 0.73 for the 1 + 3 state against 0.56 after t = 200).
    """
    initial = {"psi": "oscillons", "rho": "equilibrium" if rho_far == "mean" else "far-field",
               "oscillons": list(oscillons)}
    if rho_far not in (None, "mean"):
        initial["rho_far"] = rho_far
    case = {"model": {**model, "gamma": model["gamma"] if seed_gamma is None else seed_gamma},
            "container": {"shape": "rectangle", "lx": lx, "ly": ly},
            "mesh": {"h": cell}, "initial": initial,
            "time": {"scheme": "sbdf2", "dt": 0.5, "t_end": max(settle, 0.5), "shift": 1.0},
            "output": {"folder": "runs/bound_state", "save_every": max(settle, 0.5)}}
    sim = build(case, mesh=crossed_rectangle(lx, ly, cell))
    pde = sim.pde if seed_gamma is None else TsimringAranson(
        replace(sim.pde.params, gamma=model["gamma"]), sim.pde.ops, shift=sim.pde.shift)
    state = sim.state
    if settle > 0:
        stepper = IMEXStepper(pde, "sbdf2", 0.5)
        for _ in range(sim.n_steps):
            state = stepper.step(state)
    return pde, state.U, state.rho


def far_field(pde: TsimringAranson, U: np.ndarray, rho: np.ndarray) -> float:
    r"""The far-field density: the mass-weighted mean of :math:`\rho e^{\eta|\psi|^2}`
    (the zero-flux :math:`\rho_0`) over the nodes where :math:`|\psi| <` :data:`FAR_LEVEL`."""
    q = U[0::2] ** 2 + U[1::2] ** 2
    far = q < FAR_LEVEL ** 2
    if not far.any():
        raise InputError("far_field: no node has |psi| below "
                         f"{FAR_LEVEL}: the state fills the box, so it has no far field.")
    w = pde.ops.m[far]
    return float(w @ (rho[far] * np.exp(pde.params.eta * q[far])) / w.sum())


def relax(pde: TsimringAranson, U: np.ndarray, rho: np.ndarray, *, tol: float = 1e-10,
          tau0: float | None = 10.0, max_iter: int = 60
          ) -> tuple[np.ndarray, np.ndarray, float, int]:
    """The steady state near a seeded bound state, at its mass: Newton's method
    (:func:`fem_granular.steady.newton`) with pseudo-transient steps first (``tau0``) and
    the translations not pinned.

    A bound state has a slow mode in each bond (the pair law's stiffness, ~1e-3), along
    which a seed is wrong by a fraction of a unit to a few units. Damped Newton from the
    seed stalls (pinned or not: a straight step along a bond leaves the curved orbit of
    the oscillons' positions); the pseudo-transient steps follow the dynamics along it
    while τ grows (8-15 factorisations, ``docs/steady_pairs.md``). A state that is
    unstable in a bond is still found when the seed is near it (Newton's method at large τ
    does not care about the sign). Returns ``(U, rho, residual, iterations)``.
    """
    return newton(pde, U, rho, tol=tol, max_iter=max_iter, tau0=tau0, pin=False)


def at_far_field(pde: TsimringAranson, U: np.ndarray, rho: np.ndarray, target: float, *,
                 tol: float = 1e-10, far_tol: float = 1e-8, max_iter: int = 12,
                 first: float | None = None, max_change: float = 0.005
                 ) -> tuple[np.ndarray, np.ndarray, float, int]:
    r"""The steady state near ``(U, rho)`` (itself steady, at its mass) whose
    :func:`far_field` is ``target``: a secant iteration on the mass around Newton's method
    (:func:`fem_granular.steady.newton` at each trial mass, started from the nearest state
    found so far), to :math:`|\rho_{far} - \mathrm{target}| <` ``far_tol``.

    At zero flux :math:`\rho = \rho_{far}e^{-\eta|\psi|^2}`, so fixing the far field
    instead of the mass is the condition of an open layer, and a state of it changes with
    the box only through the walls' images. The first trial moves the mass by the
    fraction ``first`` of it, or by default by (target − far field) times the area, as if
    the cores did not change; no step moves it by more than the fraction ``max_change``
    (Newton's method from the previous state then converges in a few steps).

    The far field of the fixed-mass family has extrema where the fixed-far-field family
    folds (``docs/steady_pairs.md``): a target beyond such an extremum has no state on
    this family, and the iteration then fails; of the two states on either side of one,
    it finds the one the first step leads to (``first`` > 0: the more massive). Returns
    ``(U, rho, mass, factorisations)``; raises
    :class:`~fem_granular.steady.SteadyStateError` after ``max_iter`` masses.
    """
    masses, fars, steps = [float(pde.ops.m @ rho)], [far_field(pde, U, rho)], 0
    step = (target - fars[0]) * float(pde.ops.m.sum()) if first is None else first * masses[0]
    for _ in range(max_iter):
        mass = masses[-1] + float(np.clip(step, -max_change * masses[-1],
                                          max_change * masses[-1]))
        U, rho, _, its = newton(pde, U, rho, mass0=mass, tol=tol, pin=False)
        steps += its
        masses.append(mass)
        fars.append(far_field(pde, U, rho))
        if abs(fars[-1] - target) < far_tol:
            return U, rho, mass, steps
        step = (target - fars[-1]) * (masses[-1] - masses[-2]) / (fars[-1] - fars[-2])
    raise SteadyStateError(
        f"at_far_field: the far field is {fars[-1]:.8f} after {max_iter} masses, not "
        f"{target}; the target may lie beyond an extremum of the far field over the "
        "fixed-mass family (no state of this kind has it), or the start is too far.")


def generators(pde: TsimringAranson, U: np.ndarray, rho: np.ndarray,
               names: Sequence[str] = ("dx", "dy", "rotation", "bond")
               ) -> dict[str, np.ndarray]:
    r"""The fields :math:`\partial_x X`, :math:`\partial_y X`, :math:`(x\partial_y -
    y\partial_x)X` and :math:`\mathrm{sign}(x)\partial_x X` (``"dx"``, ``"dy"``,
    ``"rotation"``, ``"bond"``) of the state, unknowns ordered as ``(U, rho)``: those
    ``names``."""
    n = pde.n_nodes
    fields = (U[0::2], U[1::2], rho)
    grads = []
    for axis in (0, 1):
        T = np.empty(3 * n)
        T[0:2 * n:2], T[1:2 * n:2], T[2 * n:] = (_gradient(pde, f, axis) for f in fields)
        grads.append(T)
    x, y = pde.ops.points[:, 0], pde.ops.points[:, 1]
    xu, yu = np.concatenate([np.repeat(x, 2), x]), np.concatenate([np.repeat(y, 2), y])
    made = {"dx": grads[0], "dy": grads[1]}
    if "rotation" in names or "bond" in names:
        made |= {"rotation": xu * grads[1] - yu * grads[0], "bond": np.sign(xu) * grads[0]}
    return {name: made[name] for name in names}


def spectrum(pde: TsimringAranson, U: np.ndarray, rho: np.ndarray, k: int = 8,
             sigma: float = 0.1, extra: int = 10) -> tuple[np.ndarray, np.ndarray]:
    r"""The ``k`` leading eigenvalues (largest real part first) and their eigenvectors
    (columns, unknowns ``(U, rho)``, unit in the mass norm) of :math:`Jv = \lambda Mv`,
    mass mode removed: the shift-invert of :func:`fem_granular.steady.eigenvalues`
    about ``sigma`` on perturbations of zero mass."""
    lam, V = eigenvalues(pde, U, rho, k, sigma, extra, vectors=True)
    M = System(pde, 1.0).M
    return lam, V / np.sqrt(np.real(np.sum(V.conj() * (M @ V), axis=0)))


def overlaps(pde: TsimringAranson, U: np.ndarray, rho: np.ndarray,
             V: np.ndarray) -> dict[str, np.ndarray]:
    r"""For each eigenvector (column of ``V``, unit in the mass norm), :math:`|\langle g,
    v\rangle_M| / \|g\|_M` for each generator g of :func:`generators`: 1 for a vector
    along g, 0 for one orthogonal to it."""
    M = System(pde, 1.0).M
    out = {}
    for name, g in generators(pde, U, rho).items():
        Mg = M @ g
        out[name] = np.abs(Mg @ V) / np.sqrt(g @ Mg)
    return out


def mirror(points: np.ndarray, axis: int) -> np.ndarray:
    """The index of each node's mirror image under the reflection of coordinate ``axis``;
    :class:`InputError` if the mesh is not symmetric."""
    image = points.copy()
    image[:, axis] *= -1.0
    dist, index = cKDTree(points).query(image)
    if dist.max() > 1e-9 * np.abs(points).max():
        raise InputError(f"mirror: the mesh is not symmetric under x{axis} -> -x{axis} "
                         f"(a node's image is {dist.max():.2g} from the nearest node).")
    return index


def parity(points: np.ndarray, v: np.ndarray, axis: int, psi_sign: int = 1) -> float:
    r"""The parity :math:`\langle Sv, v\rangle / \langle v, v\rangle` of a vector ``v``
    (unknowns ``(U, rho)``) under the reflection S of coordinate ``axis``, ψ multiplied by
    ``psi_sign`` (−1 for the symmetry :math:`\psi \to -\psi` of an opposite pair): +1 even,
    −1 odd (nodal inner product)."""
    n = points.shape[0]
    im = mirror(points, axis)
    Sv = np.empty_like(v)
    Sv[0:2 * n:2], Sv[1:2 * n:2] = psi_sign * v[0:2 * n:2][im], psi_sign * v[1:2 * n:2][im]
    Sv[2 * n:] = v[2 * n:][im]
    return float(np.real(np.vdot(v, Sv)) / np.real(np.vdot(v, v)))


def peaks(pde: TsimringAranson, U: np.ndarray, near: Sequence[tuple[float, float]],
          radius: float = 5.0) -> np.ndarray:
    r"""The sub-node maxima of :math:`|\psi|` (the vertex of the analysis' paraboloid,
    :func:`fem_granular.analysis.refine_peak`, fit radius as ``analyze_frame``'s) of the
    largest node within ``radius`` of each position ``near``: (len(near), 2).

    Raises ``ValueError`` when that node is not a local maximum but the rim of the disk
    (a node within two mesh spacings outside it is larger): the peak then lies outside, and
    the rim's position would be reported as if it were one."""
    pts = pde.ops.points
    tree = cKDTree(pts)
    absu = np.hypot(U[0::2], U[1::2])
    edge = np.sqrt(2.0 * pde.ops.m.sum() / pts.shape[0])
    fit = max(FIT_RADIUS * 2 * np.pi / threshold(pde.params).k_c, FIT_EDGES * edge)
    out = []
    for xy in near:
        ball = np.asarray(tree.query_ball_point(xy, radius))
        best = int(ball[np.argmax(absu[ball])])
        wider = np.asarray(tree.query_ball_point(pts[best], 2.0 * edge))
        if absu[wider].max() > absu[best]:
            raise ValueError(
                f"no maximum of |psi| within {radius:g} of ({xy[0]:g}, {xy[1]:g}): the "
                f"largest value there is on the rim, at ({pts[best][0]:.4g}, "
                f"{pts[best][1]:.4g}), and |psi| keeps rising outside")
        out.append(refine_peak(pts, absu, best, fit, tree=tree))
    return np.asarray(out)
