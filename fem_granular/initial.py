r"""Initial states: nodal :math:`\psi` and :math:`\rho` from the ``[initial]`` section.

:math:`\psi` is one of

* ``flat``: :math:`\psi = 0`;
* ``noise``: independent normal :math:`u, v` at every node with standard deviation
  ``amplitude`` (a seeded generator, so a run repeats bit for bit on the same mesh);
* ``gaussians``: :math:`\psi = \sum_j A_j e^{i\phi_j} \exp(-|x - x_j|^2/w_j^2)`;
* ``eigenmode``: an exact eigenfunction of the Neumann Laplacian,
  :math:`\cos(m\pi x'/L_x)\cos(n\pi y'/L_y)` on a rectangle (:math:`x' = x + L_x/2`), or
  :math:`J_m(kr)\cos(m\theta)` on a disk of radius *R* with :math:`J_m'(kR) = 0`, or
  :math:`J_\nu(kr)\cos(\nu(\theta + \alpha/2))`, :math:`\nu = m\pi/\alpha`, on a sector of
  opening :math:`\alpha` (:mod:`fem_granular.shapes`), times ``amplitude`` :math:`e^{i\phi}`;
* ``oscillons``: :math:`\psi = \sum_j s_j e^{i\phi_j} \psi_o(|x - x_j|)`, the stationary
  axisymmetric oscillon :math:`\psi_o(r)` of the case's parameters
  (:func:`fem_granular.oscillon.solve`, far field at density :math:`\mu`) placed at
  :math:`x_j` with polarity :math:`s_j = \pm 1` and an extra phase :math:`\phi_j`. A sum
  of oscillons is a seed, not a stationary state; where the tails overlap it relaxes.
  With ``rho = "far-field"`` the profile is solved with its far field at ``rho_far``;
* ``rolls``: :math:`\psi = A e^{i\phi}\cos(k x')` and ``squares``:
  :math:`\psi = A e^{i\phi}[\cos(k x') + \cos(k y')]`, :math:`x' = x - \min x`,
  :math:`y' = y - \min y` over the nodes, *k* = ``k`` (default :math:`k_c`), plus nodal
  noise of standard deviation ``noise`` in *u* and *v* (generator ``seed``). In a rectangle
  whose sides are whole multiples of :math:`\pi/k` every term satisfies the Neumann
  condition of the walls, so the seed is a superposition of exact linear modes: one
  standing wave (rolls) or two orthogonal ones of equal amplitude (squares), the states
  :math:`(A, 0)` and :math:`(A, A)` of Eq. (A) (``docs/model.md``, section 6, with
  :math:`\sin` shifted to :math:`\cos` by the choice of origin);
* ``file``: the re_psi, im_psi (and rho) of a saved VTU frame, for example the last state
  of another run, to continue at new parameters. On the same mesh the values are copied
  exactly; on another mesh they are interpolated linearly (scipy's Delaunay-based
  ``LinearNDInterpolator``), and nodes outside the old nodes' convex hull take the nearest
  old value.

A phase ``"unstable"`` is the phase of the growing eigenvector of the flat state
(:func:`fem_granular.theory.unstable_phase`) at the mode's wavenumber, or at :math:`k_c`
for Gaussians, so that a small seed grows without first rotating.

What ``[model] mu`` means
-------------------------
The density equation conserves the mass, so the container's mean density after seeding
is fixed for the whole run. ``[model] mu`` is the density of the flat layer that the
linear theory refers to (:math:`k_c`, :math:`\gamma_c`, :math:`\varepsilon`, the phase
``"unstable"``, the oscillon's far field), and with ``uniform``, ``equilibrium`` and
``file`` it is also that conserved mean. With ``far-field`` it is not: the far field
(:math:`\psi = 0`) is held at :math:`\rho_\infty` = ``rho_far`` (default ``mu``), as in
an open layer where grains come in from outside, and the mean becomes
:math:`\mu_{eff} = \rho_\infty \langle e^{-\eta|\psi|^2}\rangle < \rho_\infty`
(lumped mean), about :math:`\rho_\infty + N m/S` for *N* oscillons of deficit *m* in an
area *S*. From then on :math:`\mu_{eff}` is conserved, and the far field moves only as
the oscillons change their deficits. :func:`density_note` says which is held; the run
writes it to ``run.log``.

:math:`\rho` is ``uniform`` (:math:`\rho = \mu`), ``file`` (the frame's :math:`\rho`,
scaled to mean :math:`\mu`), ``equilibrium``,
:math:`\rho = \rho_0 e^{-\eta|\psi|^2}` with :math:`\rho_0` set so that the discrete mean
(lumped mass) is exactly :math:`\mu`: the zero-flux state of the density equation for that
:math:`\psi`, or ``far-field``, the same zero-flux state with :math:`\rho_0 = \rho_\infty`
instead (above).

At orders 2-4 "the zero-flux state" is the discrete one: the nodal Boltzmann values
:math:`\rho_0 e^{-\eta|\psi_i|^2}` interpolated are not a steady state of the discrete
density equation (the drift of the interpolated field, at the quadrature points, does not
cancel the diffusion of the interpolated exponential), so the stepper would first relax
:math:`\rho` towards the null vector of :math:`\alpha D_q + \beta K`.
:func:`discrete_equilibrium` gives that null vector, with the mass of the nodal values;
it is a fixed point of every IMEX scheme for that :math:`\psi`. Where the mesh does not
resolve the density dip of the seed, the Galerkin null vector has negative nodal values
(advection-diffusion at element Péclet numbers about 1 and above); then the nodal
Boltzmann values are kept, positive, the build logs a warning, and the stepper's guard
may stop the run in its first steps (``docs/numerics.md``): a finer mesh, not a different
initial :math:`\rho`, is the remedy there. P1 keeps the nodal values: with lumped mass
and the nodal drift they are its own (monotone) scheme's state to second order.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp
from scipy.interpolate import LinearNDInterpolator, NearestNDInterpolator
from scipy.sparse.linalg import splu

from .errors import CaseError
from .model import ModelParams, boltzmann_density, threshold
from .operators import LagrangeOperators, Operators
from .runfolder import RunFolderError, read_frame_file
from .shapes import ContainerSpec
from .theory import unstable_phase

log = logging.getLogger("fem_granular")

if TYPE_CHECKING:  # only annotations: the physics does not import the case parser
    from .case import Case, InitialSpec


def eigenmode_wavenumber(container: ContainerSpec, mode: tuple[int, int]) -> float:
    r"""Wavenumber *k* of the exact Neumann eigenmode ``mode`` of the container.

    Rectangle: :math:`k^2 = (m\pi/L_x)^2 + (n\pi/L_y)^2`. Disk: :math:`kR` is the
    *j*-th positive zero of :math:`J_m'` (``mode = (m, j)``, *j* >= 1). Sector: the same
    with :math:`J_\nu`, :math:`\nu = m\pi/\alpha`. The shape's class knows its modes
    (:meth:`fem_granular.shapes.base.Shape.eigenmode_wavenumber`).
    """
    return container.geometry.eigenmode_wavenumber(mode)


def eigenmode_shape(container: ContainerSpec, mode: tuple[int, int], xy: np.ndarray) -> np.ndarray:
    """The real eigenfunction of ``mode`` at the points ``xy`` (N, 2), maximum 1 in modulus."""
    return container.geometry.eigenmode(mode, xy)


def _phase(phase: float | str, k: float, p: ModelParams) -> float:
    return unstable_phase(k, p) if phase == "unstable" else float(phase)


def initial_psi(spec: InitialSpec, container: ContainerSpec, p: ModelParams,
                xy: np.ndarray) -> np.ndarray:
    """Nodal complex psi of an ``[initial]`` section at the mesh nodes ``xy`` (N, 2)."""
    n = xy.shape[0]
    if spec.psi == "flat":
        return np.zeros(n, dtype=complex)
    if spec.psi == "noise":
        rng = np.random.default_rng(spec.seed)
        return spec.amplitude * (rng.standard_normal(n) + 1j * rng.standard_normal(n))
    if spec.psi == "gaussians":
        k_c = threshold(p).k_c
        psi = np.zeros(n, dtype=complex)
        for bump in spec.bumps:
            r2 = (xy[:, 0] - bump.x) ** 2 + (xy[:, 1] - bump.y) ** 2
            psi += bump.amplitude * np.exp(1j * _phase(bump.phase, k_c, p)) * np.exp(
                -r2 / bump.width**2
            )
        return psi
    if spec.psi == "eigenmode":
        k = eigenmode_wavenumber(container, spec.mode)
        shape = eigenmode_shape(container, spec.mode, xy)
        return spec.amplitude * np.exp(1j * _phase(spec.phase, k, p)) * shape
    if spec.psi == "oscillons":
        far = dataclasses.replace(p, mu=far_field_density(spec, p))
        profile = oscillon_profile(far, spec.radial_extent, spec.radial_h)
        psi = np.zeros(n, dtype=complex)
        for o in spec.oscillons:
            r = _onto_extent(np.hypot(xy[:, 0] - o.x, xy[:, 1] - o.y), spec.radial_extent)
            psi += o.polarity * np.exp(1j * o.phase) * profile(r)[0]
        return psi
    if spec.psi in ("rolls", "squares"):
        return wave_seed(spec, p, xy)
    raise CaseError(f"[initial] psi: {spec.psi!r} is not implemented")


#: A radius within this relative distance beyond the radial extent is on it (rounding).
EXTENT_ROUNDING = 1e-9


def _onto_extent(r: np.ndarray, extent: float) -> np.ndarray:
    r"""``r``, those beyond ``extent`` by rounding only set to it.

    The profile is 0 beyond its extent (the flat far field). A wall node of a disk of that
    radius lies on it only to rounding: on the R = 40 disk 5-7 % of them sit up to 7e-15
    beyond it, at every order and h. Read there, the seed had holes of one node
    (:math:`\psi = 0` among wall values of 0.58 at gamma = 1.81, where the profile has not
    decayed at r = 40); their :math:`\nabla q` grows as the dof spacing shrinks, and the
    explicit drift of the first multistep step drove :math:`\rho` from 0.30 to -0.018 at
    the wall at P3 h = 1 (``docs/numerics.md``).
    """
    return np.where(r <= extent * (1.0 + EXTENT_ROUNDING), np.minimum(r, extent), r)


def oscillon_profile(p: ModelParams, extent: float,
                     h: float) -> Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """``r -> (psi, rho)`` of the stationary oscillon at ``p``, or a CaseError if none."""
    from . import oscillon  # the radial solver is only needed for this kind of seed

    try:
        sol = oscillon.solve(p, R=extent, h=h)
    except oscillon.ConvergenceError as err:
        raise CaseError(f"[initial] psi = \"oscillons\": no stationary oscillon was found at "
                        f"gamma = {p.gamma:g}, mu = {p.mu:g}, eta = {p.eta:g} ({err}); "
                        "seed with gaussians instead, or choose parameters in the oscillon "
                        "range (fem-granular oscillon-branch)") from err
    return oscillon.profile_function(sol)


def wave_seed(spec: InitialSpec, p: ModelParams, xy: np.ndarray) -> np.ndarray:
    r"""Rolls :math:`A e^{i\phi}\cos(kx')` or squares :math:`A e^{i\phi}[\cos(kx') + \cos(ky')]`
    at the points ``xy`` (N, 2), plus the spec's noise (module docstring)."""
    k = threshold(p).k_c if spec.k is None else spec.k
    shifted = xy - xy.min(axis=0)      # the lower-left wall of a rectangle is a crest
    waves = np.cos(k * shifted[:, 0])
    if spec.psi == "squares":
        waves = waves + np.cos(k * shifted[:, 1])
    psi = spec.amplitude * np.exp(1j * _phase(spec.phase, k, p)) * waves
    if spec.noise > 0:
        rng = np.random.default_rng(spec.seed)
        psi = psi + spec.noise * (rng.standard_normal(len(xy)) + 1j * rng.standard_normal(len(xy)))
    return psi


def far_field_density(spec: InitialSpec, p: ModelParams) -> float:
    r"""The density held where :math:`\psi = 0` by ``rho = "far-field"``: ``rho_far``, or
    ``[model] mu`` when it is not given."""
    return p.mu if spec.rho_far is None else spec.rho_far


def equilibrium_rho(psi: np.ndarray, p: ModelParams, ops: Operators | LagrangeOperators,
                    rho0: float | None = None) -> np.ndarray:
    r"""The zero-flux density of ``psi``: :math:`\rho_0 e^{-\eta|\psi|^2}` at the nodes,
    :math:`\rho_0` = ``rho0`` or, by default, making the mean :math:`\mu`; at orders 2-4
    the discrete state of that mass where it is positive (module docstring)."""
    q = np.abs(psi) ** 2
    g = boltzmann_density(q, p.eta)
    rho = g * (p.mu * ops.m.sum() / (ops.m @ g) if rho0 is None else rho0)
    if isinstance(ops, LagrangeOperators) and p.alpha:
        discrete = discrete_equilibrium(q, p, ops, ops.integral(rho))
        if discrete.min() > 0.0:
            return discrete
        log.warning(
            "[initial] rho: the mesh does not resolve the seed's density dip (nodal density "
            "down to %.3g of its largest value): at [mesh] order = %d the discrete zero-flux "
            "density of this psi has negative values (min %.3g), so the positive nodal ones "
            "are kept and the density guard may stop the run in its first steps, at any "
            "[time] dt; a smaller [mesh] h is the remedy (docs/numerics.md, positivity)",
            rho.min() / rho.max(), ops.order, discrete.min())
    return rho


def discrete_equilibrium(q: np.ndarray, p: ModelParams, ops: LagrangeOperators,
                         mass: float) -> np.ndarray:
    r"""The density of zero discrete flux for the nodal :math:`q = |\psi|^2` and the mass
    ``mass``: :math:`(\alpha D_q + \beta K)\rho = 0`, :math:`m^T\rho` = ``mass``.

    :math:`D_q\rho` is the weak drift :math:`(\rho\nabla q, \nabla\phi_i)` at the
    quadrature points, as the stepper evaluates it. The rows of
    :math:`\alpha D_q + \beta K` sum to zero (the mass is conserved), so one of them is
    redundant: it is replaced by :math:`\rho_k = 1` at the node *k* of least *q*, which
    keeps the matrix as sparse as it is (a dense mass row made the LU take 12 s instead of
    3.4 s at 9.4e4 P2 dofs), and the solution is scaled to the mass. Not positive in
    general (module docstring).
    """
    w = ops.w
    drift = (ops.DxT @ sp.diags(w * (ops.Dx @ q)) + ops.DyT @ sp.diags(w * (ops.Dy @ q))) @ ops.Phi
    A = sp.csr_matrix(p.alpha * drift + p.beta * ops.K)
    k = int(np.argmin(q))
    keep = np.ones(ops.n_nodes)
    keep[k] = 0.0
    unit = sp.csr_matrix(([1.0], ([k], [k])), shape=A.shape)
    b = np.zeros(ops.n_nodes)
    b[k] = 1.0
    # the pattern is K's (symmetric): minimum degree on A^T + A fills 1.8x less than
    # SuperLU's default COLAMD at 3e4 P2 dofs; at 1e5 the build's peak fell 772 -> 652 MiB
    rho = splu(sp.csc_matrix(sp.diags(keep) @ A + unit), permc_spec="MMD_AT_PLUS_A").solve(b)
    return rho * (mass / ops.integral(rho))


def density_note(case: Case, ops: Operators, mass: float) -> str | None:
    r"""For ``rho = "far-field"``, one sentence saying which density is held and what the
    conserved mean :math:`\mu_{eff}` = ``mass`` / area came out as; ``None`` otherwise
    (then the mean is ``[model] mu``)."""
    if case.initial.rho != "far-field":
        return None
    far, area = far_field_density(case.initial, case.model), float(ops.m.sum())
    mean = mass / area
    return (f'[initial] rho = "far-field": the far field (psi = 0) was set to rho_far = '
            f"{far:.6g}; the mean density, conserved from here on, is mu_eff = {mean:.6g} "
            f"(the seed lacks {far * area - mass:.4g} of mass against rho_far x area "
            f"{area:.6g}); [model] mu = {case.model.mu:g} is the flat-layer density of the "
            "linear theory")


def frame_fields(path: str, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Complex psi and rho of a VTU frame at the points ``xy`` (N, 2) (module docstring)."""
    try:
        frame = read_frame_file(path)
    except RunFolderError as err:
        raise CaseError(f"[initial] path: {err}") from err
    data = np.column_stack([frame.fields[k] for k in ("re_psi", "im_psi", "rho")])
    old = frame.points
    if old.shape == xy.shape and np.array_equal(old, xy):
        values = data
    else:
        values = LinearNDInterpolator(old, data)(xy)
        outside = np.isnan(values[:, 0])
        values[outside] = NearestNDInterpolator(old, data)(xy[outside])
    return values[:, 0] + 1j * values[:, 1], values[:, 2]


def initial_fields(case: Case, ops: Operators) -> tuple[np.ndarray, np.ndarray]:
    """Nodal ``(psi, rho)`` of a case on the mesh of ``ops``."""
    if case.initial.psi == "file":
        psi, rho = frame_fields(case.initial.path, ops.points)
    else:
        psi = initial_psi(case.initial, case.container, case.model, ops.points)
    if case.initial.rho == "uniform":
        return psi, np.full(ops.n_nodes, case.model.mu)
    if case.initial.rho == "file":
        return psi, rho * (case.model.mu * ops.m.sum() / ops.integral(rho))
    far = far_field_density(case.initial, case.model) if case.initial.rho == "far-field" else None
    return psi, equilibrium_rho(psi, case.model, ops, far)
