"""Bound states of oscillons as steady states (fem_granular.bound_states): the symmetric
mesh, a small pair solved by Newton's method with its symmetry kept, the eigenvectors and
the recognition of the near-null modes; slow: the verdicts of docs/steady_pairs.md."""

import numpy as np
import pytest

from fem_granular import bound_states as bs
from fem_granular import steady as st
from fem_granular.errors import InputError
from fem_granular.jacobian import jacobian

FIG2 = {"gamma": 1.8, "omega": 1.0, "b": 2.0, "alpha": 1.0, "eta": 2.78, "mu": 0.527}


def _pair(d: float, sign: int, margin: float, cell: float):
    return bs.seed(FIG2, d + 2 * margin, 2 * margin,
                   [{"x": -d / 2, "y": 0.0, "polarity": 1},
                    {"x": d / 2, "y": 0.0, "polarity": sign}], cell)


@pytest.fixture(scope="module")
def small_pair():
    """An opposite pair 12 apart, walls 14 away, cell 2 (a coarse mesh: the verdicts are
    the slow tests' business), solved."""
    pde, U0, rho0 = _pair(12.0, -1, 14.0, 2.0)
    U, rho, res, its = bs.relax(pde, U0, rho0)
    return pde, U0, rho0, U, rho, res, its


def test_crossed_rectangle_is_symmetric():
    mesh = bs.crossed_rectangle(10.0, 6.0, 1.0)
    assert mesh.points.shape[0] == 11 * 7 + 10 * 6          # corners and cell centres
    assert np.allclose(mesh.points.min(axis=0), (-5, -3)) and np.allclose(
        mesh.points.max(axis=0), (5, 3))
    for axis in (0, 1):     # a permutation of the nodes
        assert sorted(bs.mirror(mesh.points, axis)) == list(range(mesh.points.shape[0]))
    square = bs.crossed_rectangle(8.0, 8.0, 1.0).points
    turned = square[:, ::-1] * (1, -1)
    assert np.max(np.min(np.linalg.norm(turned[:, None] - square[None], axis=2), axis=1)) < 1e-12


def test_crossed_rectangle_refuses_bad_sizes_and_mirror_an_asymmetric_mesh():
    with pytest.raises(InputError, match="positive lengths"):
        bs.crossed_rectangle(10.0, -1.0, 1.0)
    pts = np.array([[0.0, 0.0], [1.0, 0.0], [0.3, 1.0]])
    with pytest.raises(InputError, match="not symmetric"):
        bs.mirror(pts, 0)


def test_small_pair_converges_and_keeps_its_symmetry(small_pair):
    pde, U0, rho0, U, rho, res, its = small_pair
    assert res < 1e-10 and its <= 20
    pts, n = pde.ops.points, pde.n_nodes
    # psi(-x, y) = -psi(x, y), psi(x, -y) = psi(x, y): kept to round-off, not to the mesh
    for axis, sign in ((0, -1), (1, 1)):
        im = bs.mirror(pts, axis)
        assert np.max(np.abs(sign * U0[0::2][im] - U0[0::2])) < 1e-12      # the seed has it
        assert np.max(np.abs(sign * U[0::2][im] - U[0::2])) < 1e-10
        assert np.max(np.abs(sign * U[1::2][im] - U[1::2])) < 1e-10
        assert np.max(np.abs(rho[im] - rho)) < 1e-10
    assert pde.ops.m @ rho == pytest.approx(pde.ops.m @ rho0, rel=1e-12)   # the seed's mass
    pk = bs.peaks(pde, U, [(-6.0, 0.0), (6.0, 0.0)])
    assert np.allclose(pk[:, 1], 0.0, atol=1e-8) and pk[0, 0] == pytest.approx(-pk[1, 0])
    assert 0.5 < bs.far_field(pde, U, rho) < 0.56
    assert n == bs.crossed_rectangle(40.0, 28.0, 2.0).points.shape[0]


def test_peaks_refuses_a_disk_that_holds_no_maximum(small_pair):
    """Between the opposite pair |psi| vanishes (psi(-x) = -psi(x)) and rises towards both
    oscillons: a disk of radius 2 at the midpoint has its largest value on its rim, which
    ``peaks`` returned as a peak before; the disks at the oscillons still give theirs."""
    pde, _, _, U, _, _, _ = small_pair
    with pytest.raises(ValueError, match="on the rim"):
        bs.peaks(pde, U, [(0.0, 0.0)], radius=2.0)
    assert bs.peaks(pde, U, [(6.0, 0.0)]).shape == (1, 2)


def test_eigenvectors_solve_the_pencil_and_the_translations_are_recognised(small_pair):
    pde, _, _, U, rho, _, _ = small_pair
    lam, V = bs.spectrum(pde, U, rho, 6)
    assert np.allclose(lam, st.eigenvalues(pde, U, rho, 6), rtol=0, atol=1e-9)
    M, J = st.System(pde, 1.0).M, jacobian(pde, U, rho)
    for j in range(V.shape[1]):
        v = V[:, j]
        assert np.real(np.vdot(v, M @ v)) == pytest.approx(1.0)
        # the residual of J v = lam M v, restricted to zero mass (the mass mode removed)
        assert np.linalg.norm(J @ v - lam[j] * (M @ v)) < 1e-6 * np.linalg.norm(J @ v)
    ov = bs.overlaps(pde, U, rho, V)
    pts = pde.ops.points
    parity = np.array([[bs.parity(pts, V[:, j], 0, -1), bs.parity(pts, V[:, j], 1)]
                       for j in range(V.shape[1])])
    assert np.allclose(np.abs(parity), 1.0, atol=1e-8)      # the mesh is symmetric
    # the y translation: odd in y, even under the pair's x symmetry, along dy
    ty = int(np.argmax(ov["dy"]))
    assert ov["dy"][ty] > 0.9 and np.allclose(parity[ty], (1, -1))
    assert abs(lam[ty]) < 1e-3


def test_generators_and_overlaps_of_a_known_field(small_pair):
    pde, U, rho = small_pair[:3]
    g = bs.generators(pde, U, rho)
    M = st.System(pde, 1.0).M
    v = g["dx"] / np.sqrt(g["dx"] @ M @ g["dx"])
    ov = bs.overlaps(pde, U, rho, v[:, None])
    assert ov["dx"][0] == pytest.approx(1.0)
    assert ov["dy"][0] < 1e-12      # odd in y against even: orthogonal on the symmetric mesh
    assert set(bs.generators(pde, U, rho, ("dx",))) == {"dx"}


def _verdict(pde, U, rho, k: int = 8):
    """The leading eigenvalues, the indices of the three near-null modes (translations and
    rotation, recognised by overlap) and the largest of the others."""
    lam, V = bs.spectrum(pde, U, rho, k)
    ov = bs.overlaps(pde, U, rho, V)
    null = [int(np.argmax(ov[g])) for g in ("dx", "dy", "rotation")]
    assert min(ov[g][j] for g, j in zip(("dx", "dy", "rotation"), null, strict=True)) > 0.95
    rest = np.delete(lam.real, null)
    return lam, V, ov, null, rest.max()


@pytest.mark.slow
def test_opposite_pair_is_a_stable_steady_state():
    """docs/steady_pairs.md section 2 (cell 1, walls 20 away): d = 11.764 between the |psi|
    maxima, far field 0.52899; the near-null modes are the walls' (|lambda| < 1e-4), every
    other leading eigenvalue is below -1e-4."""
    pde, U0, rho0 = _pair(12.0, -1, 20.0, 1.0)
    U, rho, res, _ = bs.relax(pde, U0, rho0)
    assert res < 1e-10
    pk = bs.peaks(pde, U, [(-6.0, 0.0), (6.0, 0.0)])
    assert pk[1, 0] - pk[0, 0] == pytest.approx(11.764, abs=0.01)
    assert bs.far_field(pde, U, rho) == pytest.approx(0.52899, abs=2e-5)
    lam, _, _, null, largest = _verdict(pde, U, rho)
    assert np.all(np.abs(lam[null]) < 1e-4) and largest < -1e-4


@pytest.mark.slow
@pytest.mark.parametrize("seed,sign,d,d_tol,bond_lam,rel", [
    (32.7, -1, 32.09, 0.02, -1.36e-4, 0.4),
    (42.0, 1, 41.0, 0.05, -7.7e-5, 0.1)], ids=["opposite_next_lobe", "like_fourth_rest"])
def test_far_pair_is_stable_with_the_laws_bond_stiffness(seed, sign, d, d_tol, bond_lam, rel):
    """Sections 2 and 3, the pairs far apart. Opposite, seeded at 32.72: the steady pair is
    32.09 apart (maxima) and its bond mode (overlap 0.985) has lambda = -1.87e-4, the law's
    d(ddot)/dd = -1.36e-4 within 40 %. Like, seeded at 42.0 (the law's fourth rest
    distance): a steady like pair about 41.0 apart, stable, with its bond mode (overlap
    0.996) at -7.7e-5 (10 %)."""
    pde, U0, rho0 = _pair(seed, sign, 20.0, 1.0)
    U, rho, res, _ = bs.relax(pde, U0, rho0)
    pk = bs.peaks(pde, U, [(-seed / 2, 0.0), (seed / 2, 0.0)])
    assert res < 1e-10 and pk[1, 0] - pk[0, 0] == pytest.approx(d, abs=d_tol)
    lam, _, ov, _, largest = _verdict(pde, U, rho)
    bond = int(np.argmax(ov["bond"]))
    assert ov["bond"][bond] > 0.95 and largest < 0
    assert lam[bond].real == pytest.approx(bond_lam, rel=rel)


@pytest.mark.slow
def test_like_seed_relaxes_to_a_stable_chain():
    """Section 3: from a like pair 23.4 apart, Newton's method (pseudo-transient start,
    tau0 = 1e4) ends on a + - + chain: a third oscillon at the midpoint, as high as the
    outer two, and stable."""
    pde, U0, rho0 = _pair(23.4, 1, 20.0, 1.0)
    U, rho, res, _ = bs.relax(pde, U0, rho0, tau0=1e4)   # at tau0 = 10: 60 steps, 0.029
    psi, pts = U[0::2] + 1j * U[1::2], pde.ops.points
    mid = int(np.argmin(np.sum(pts ** 2, axis=1)))
    outer = int(np.argmin(np.sum((pts - bs.peaks(pde, U, [(11.7, 0.0)])[0]) ** 2, axis=1)))
    assert res < 1e-10 and abs(psi[mid]) > 0.5 and np.hypot(U0[0::2], U0[1::2])[mid] < 0.2
    assert (psi[mid] * psi[outer].conjugate()).real < 0      # opposite phase
    _, _, _, _, largest = _verdict(pde, U, rho)
    assert largest < -1e-4


def test_settling_the_seed_keeps_its_symmetry_and_mass(small_pair):
    pde, U0, rho0 = small_pair[:3]
    _, U, rho = bs.seed(FIG2, 40.0, 28.0, [{"x": -6.0, "y": 0.0, "polarity": 1},
                                           {"x": 6.0, "y": 0.0, "polarity": -1}], 2.0,
                        settle=2.0)
    assert np.max(np.abs(U - U0)) > 1e-3            # it moved (4 steps of SBDF2)
    im = bs.mirror(pde.ops.points, 0)
    assert np.max(np.abs(-U[0::2][im] - U[0::2])) < 1e-10
    assert pde.ops.m @ rho == pytest.approx(pde.ops.m @ rho0, rel=1e-10)


def test_at_far_field_reaches_the_target_and_refuses_one_with_no_state(small_pair):
    """The secant on the mass puts the far field on the target (to its far_tol, 1e-8) with
    the residual at Newton's tol, the symmetry kept; a far field 0.003 below the pair's
    (below the family's minimum, docs/steady_pairs.md) has no pair, and is refused."""
    pde, _, _, U, rho, _, _ = small_pair
    far, mass = bs.far_field(pde, U, rho), pde.ops.m @ rho
    U1, rho1, mass1, steps = bs.at_far_field(pde, U, rho, far + 5e-4)
    assert abs(bs.far_field(pde, U1, rho1) - (far + 5e-4)) < 1e-8
    assert pde.ops.m @ rho1 == pytest.approx(mass1, rel=1e-12) and mass1 > mass * 1.001
    X = np.concatenate([U1, rho1, [0.0]])
    assert st.System(pde, mass1).norm(st.System(pde, mass1).residual(X)) < 1e-10
    im = bs.mirror(pde.ops.points, 0)
    assert np.max(np.abs(-U1[0::2][im] - U1[0::2])) < 1e-10
    with pytest.raises(st.SteadyStateError):
        bs.at_far_field(pde, U, rho, far - 3e-3)


def _cluster(n_outer: int, bond: float = 12.0, margin: float = 20.0):
    """One positive oscillon at the centre and ``n_outer`` negative ones ``bond`` from it
    (the seeds of cases/fig4b_triangle.toml and cases/four_coordinated.toml)."""
    angles = np.pi / 2 + 2 * np.pi / n_outer * np.arange(n_outer)
    return [(0.0, 0.0, 1)] + [(bond * np.cos(a), bond * np.sin(a), -1) for a in angles]


def _settled_cluster(n_outer: int, tau0: float | None = 1e4):
    osc = _cluster(n_outer)
    side = 2 * (12.0 + 20.0)
    pde, U0, rho0 = bs.seed(FIG2, side, side, [{"x": x, "y": y, "polarity": p}
                                               for x, y, p in osc], 1.0, settle=200.0)
    U, rho, res, _ = bs.relax(pde, U0, rho0, tau0=tau0)
    assert res < 1e-10
    pk = bs.peaks(pde, U, [(x, y) for x, y, _ in osc])
    return pde, U, rho, np.linalg.norm(pk[1:] - pk[0], axis=1)


@pytest.mark.slow
def test_triangle_is_a_steady_state_with_an_unstable_interstitial_doublet():
    """Section 4: the 1 + 3 state, settled for t = 200 and solved, has bonds 13.49 and
    13.52 (twice) and two eigenvalues +9.3e-4 and +9.2e-4 whose eigenvectors are not
    translations or rotations (overlaps < 0.5)."""
    pde, U, rho, bonds = _settled_cluster(3)
    assert np.allclose(np.sort(bonds), (13.49, 13.52, 13.52), atol=0.02)
    lam, V = bs.spectrum(pde, U, rho, 8)
    ov = bs.overlaps(pde, U, rho, V)
    assert np.all(lam[:2].real > 5e-4) and lam[2].real < 1e-4
    assert max(ov[g][j] for g in ("dx", "dy", "rotation") for j in (0, 1)) < 0.5


@pytest.mark.slow
def test_fig4d_lattice_is_an_unstable_steady_state():
    """Section 5: the 5 x 5 checkerboard of spacing 12 at the Fig. 4d values, walls through
    the outer row, mean density 0.52: a steady state, every spot 0.4825, its 8 leading
    eigenvalues positive, the largest 2.30e-3."""
    model = {"gamma": 1.84, "omega": 1.0, "b": 2.0, "alpha": 1.0, "eta": 2.72, "mu": 0.52}
    c = (np.arange(5) - 2) * 12.0
    osc = [{"x": x, "y": y, "polarity": (-1) ** (i + j)}
           for i, x in enumerate(c) for j, y in enumerate(c)]
    pde, U0, rho0 = bs.seed(model, 48.0, 48.0, osc, 1.0, rho_far="mean", seed_gamma=1.8,
                            settle=100.0)
    assert pde.params.gamma == 1.84 and pde.ops.m @ rho0 == pytest.approx(0.52 * 48 ** 2)
    U, rho, res, _ = bs.relax(pde, U0, rho0, tau0=1e4)
    assert res < 1e-10
    absu = np.hypot(U[0::2], U[1::2])
    spots = [int(np.argmin(np.sum((pde.ops.points - (o["x"], o["y"])) ** 2, axis=1)))
             for o in osc]
    assert np.allclose(absu[spots], 0.4825, atol=5e-4)
    lam = st.eigenvalues(pde, U, rho, 8)
    assert np.all(lam.real > 1e-3) and lam[0].real == pytest.approx(2.30e-3, rel=0.05)


@pytest.mark.slow
def test_four_coordinated_state_is_a_steady_state_with_four_unstable_modes():
    """Section 4: from the 1 + 4 state settled for t = 200, damped Newton finds the 1 + 4
    state (bonds 13.096, the square's symmetry), with four positive eigenvalues (the
    largest 2.95e-3) that are not translations or rotations."""
    pde, U, rho, bonds = _settled_cluster(4, tau0=None)
    assert np.allclose(bonds, 13.096, atol=0.01)
    lam, V = bs.spectrum(pde, U, rho, 8)
    ov = bs.overlaps(pde, U, rho, V)
    assert np.all(lam[:4].real > 1e-3) and np.all(lam[4:].real < 1e-4)
    assert lam[0].real == pytest.approx(2.95e-3, rel=0.05)
    assert max(ov[g][j] for g in ("dx", "dy", "rotation") for j in range(4)) < 0.5


@pytest.mark.slow
def test_four_coordinated_state_relaxes_to_a_stable_target():
    """Section 4: from the 1 + 4 state settled for t = 200, Newton's method (tau0 = 1e4)
    ends on a target: the centre (|psi| 0.593) inside a ring of radius about 12 whose |psi|
    differs by 1 % between the axis and the diagonal; stable past the translations."""
    pde, U, rho, _ = _settled_cluster(4)
    absu, pts = np.hypot(U[0::2], U[1::2]), pde.ops.points

    def at(x, y):
        return absu[int(np.argmin(np.sum((pts - (x, y)) ** 2, axis=1)))]

    assert at(0, 0) == pytest.approx(0.593, abs=2e-3)
    assert at(8.5, 8.5) == pytest.approx(at(12, 0), rel=0.02) and at(12, 0) > 0.45
    lam = st.eigenvalues(pde, U, rho, 8)
    assert np.all(np.abs(lam[:2]) < 1e-5) and np.all(lam[2:].real < -5e-4)


@pytest.mark.slow
def test_opposite_pair_at_a_fixed_far_field_does_not_depend_on_the_box():
    """Section 2.1 (cell 1): with the far field held at 0.530 (upper branch), walls 20 and
    30 away give d = 11.917 and 11.928 (at the seeds' masses 11.764 and 11.698), and the
    pair is stable apart from the three near-null modes. Tolerances: 0.005 on the first
    (the iteration's end), 0.02 between the two (the measured 0.011)."""
    found = []
    for margin in (20.0, 30.0):
        pde, U0, rho0 = _pair(12.0, -1, margin, 1.0)
        U, rho, _, _ = bs.relax(pde, U0, rho0)
        U, rho, _, _ = bs.at_far_field(pde, U, rho, 0.530, first=0.005)
        assert bs.far_field(pde, U, rho) == pytest.approx(0.530, abs=1e-8)
        pk = bs.peaks(pde, U, [(-6.0, 0.0), (6.0, 0.0)])
        found.append(pk[1, 0] - pk[0, 0])
    assert found[0] == pytest.approx(11.917, abs=0.005)
    assert found[1] == pytest.approx(found[0], abs=0.02)
    lam, _, _, null, largest = _verdict(pde, U, rho)
    assert np.all(np.abs(lam[null]) < 1e-4) and largest < -5e-4


@pytest.mark.slow
def test_no_opposite_pair_has_the_far_field_mu():
    """Section 2.1 (52 x 40, cell 1): the far field of the fixed-mass family has a minimum
    near 0.52899, above mu = 0.527 (a fold of the pair at fixed far field); a far field of
    0.5285 is refused."""
    pde, U0, rho0 = _pair(12.0, -1, 20.0, 1.0)
    U, rho, _, _ = bs.relax(pde, U0, rho0)
    mass, fars = pde.ops.m @ rho, []
    for s in (0.99, 0.9985, 1.008):
        Us, rhos, _, _ = st.newton(pde, U, rho, mass0=mass * s, pin=False)
        fars.append(bs.far_field(pde, Us, rhos))
    assert fars[1] < min(fars[0], fars[2]) and fars[1] == pytest.approx(0.52899, abs=2e-5)
    with pytest.raises(st.SteadyStateError):
        bs.at_far_field(pde, U, rho, 0.5285)


@pytest.mark.slow
def test_like_seed_at_the_laws_unstable_distance_ends_on_two_wall_bound_pairs():
    """Section 3: from a like pair 32.72 apart (walls 20 away) the oscillons run apart to
    x = +-25.25 and an opposite-phase half oscillon grows on each wall, 11.1 from them;
    nothing between them; stable up to the walls' modes (|lambda| < 1e-4)."""
    pde, U0, rho0 = _pair(32.72, 1, 20.0, 1.0)
    U, rho, res, _ = bs.relax(pde, U0, rho0)
    pts, psi = pde.ops.points, U[0::2] + 1j * U[1::2]
    on_axis = np.abs(pts[:, 1]) < 1e-9
    inner = on_axis & (np.abs(pts[:, 0]) < 30)
    top = pts[inner][np.argmax(np.abs(psi[inner]))]
    wall = int(np.argmax(np.where(on_axis, pts[:, 0], -np.inf)))
    assert res < 1e-10 and abs(abs(top[0]) - 25.25) < 0.6
    assert abs(psi[wall]) > 0.45 and (psi[wall] * np.conj(psi[inner][np.argmax(
        np.abs(psi[inner]))])).real < 0
    assert np.abs(psi[np.abs(pts[:, 0]) < 15]).max() < 0.08
    lam = bs.spectrum(pde, U, rho, 6)[0].real
    assert lam[0] < 1e-4 and lam[2] < 0
