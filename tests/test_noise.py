"""Additive noise in ψ (``[noise]``): the increments, how each scheme takes them, their
statistics against the Ornstein-Uhlenbeck theory, reproducibility, and bad input.

The statistical checks use the linear regime below threshold (γ = 0.8 < γ_c, σ small,
α = 0 so that ρ = μ exactly): there the spatial mean (ū, v̄) and the projection on a
discrete Neumann eigenmode are exact Ornstein-Uhlenbeck processes of the scheme, whose
stationary covariance :func:`fem_granular.noise.scheme_covariance` computes, and which tends
to the continuum one, :math:`AC + CA^T + qI = 0`, as dt -> 0.
"""

import dataclasses
import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg as la
import scipy.sparse as sp
from conftest import press_ctrl_c_at

import fem_granular as fg
from fem_granular.case import case_to_toml, load_case, parse_case
from fem_granular.checkpoint import CheckpointError, list_checkpoints, read_checkpoint
from fem_granular.errors import CaseError
from fem_granular.model import psi_linear_blocks
from fem_granular.noise import (
    OFF,
    continuum_covariance,
    mode_map,
    multistep_weights,
    scheme_covariance,
)
from fem_granular.runfolder import RunFolderError, read_provenance
from fem_granular.schemes import SCHEMES
from fem_granular.simulation import build

FG = Path(sys.executable).with_name("fem-granular")
SHIFT = 1.0


def ou_case(h: float, dt: float, steps: int, scheme: str = "sbdf2", order: int = 1,
            sigma: float = 1e-3, seed: int = 7) -> dict:
    """Below threshold on a 12 x 10 rectangle, from the flat state, ρ = μ held (α = 0)."""
    return {"model": {"gamma": 0.8, "omega": 1.0, "b": 2.0, "alpha": 0.0, "beta": 1.0,
                      "mu": 0.527},
            "container": {"shape": "rectangle", "lx": 12.0, "ly": 10.0},
            "mesh": {"h": h, "order": order}, "initial": {"psi": "flat", "rho": "uniform"},
            "time": {"scheme": scheme, "dt": dt, "t_end": dt * steps, "shift": SHIFT},
            "output": {"folder": "unused", "save_every": dt * steps},
            "noise": {"psi": sigma, "seed": seed}}


def mass_matrix(sim) -> sp.spmatrix:
    """The mass the stepper uses: lumped at P1, consistent at orders 2-4."""
    mass = sim.pde.mass_rho
    return sp.diags(mass.m) if mass.diagonal else mass.M


def modes(sim) -> tuple[np.ndarray, np.ndarray, float, float]:
    """The uniform mode (ū = 1ᵀMu/|Ω|) and the lowest nonzero discrete Neumann eigenmode φ
    (Kφ = λMφ, φᵀMφ = 1): the weights (2 x N) that project a field on them, those that
    project a right-hand side (1/|Ω| and φ: the increment of their equations), λ and |Ω|."""
    M = mass_matrix(sim)
    lam, vec = la.eigh(sim.ops.K.toarray(), M.toarray())
    area = float(M.sum())
    rhs = np.vstack([np.full(M.shape[0], 1 / area), vec[:, 1]])
    return np.vstack([M @ rhs[0], M @ rhs[1]]), rhs, float(lam[1]), area


def blocks(sim, lam: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A_implicit, A_explicit, A) of a mode of eigenvalue ``lam`` of the case's ψ equation."""
    p = sim.case.model
    B0, B2 = psi_linear_blocks(p, loss=SHIFT)
    A = psi_linear_blocks(p, loss=p.mu)[0] + lam * B2
    return B0 + lam * B2, -(p.mu - SHIFT) * np.eye(2), A


def project(w: np.ndarray, U: np.ndarray) -> np.ndarray:
    """(u, v) of the mode of weights ``w`` (one row) in the interleaved U."""
    return np.array([w @ U[0::2], w @ U[1::2]])


# ------------------------------------------------------------------ the increments


@pytest.mark.parametrize("scheme", ["sbdf1", "sbdf2", "sbdf3", "sbdf4"])
def test_multistep_weights_step_brownian_motion_exactly(scheme):
    """With no drift, c0 y^{n+1} - Σ a_j y^{n-j} = Σ γ_i ΔW_{n+1-i} holds for y = W."""
    co = SCHEMES[scheme].fixed
    W = np.cumsum(np.random.default_rng(1).standard_normal(10))
    k = len(co.a)
    lhs = co.c0 * W[k] - sum(a * W[k - 1 - j] for j, a in enumerate(co.a))
    dW = np.diff(W)
    rhs = sum(g * dW[k - 1 - i] for i, g in enumerate(multistep_weights(co)))
    assert lhs == pytest.approx(rhs, abs=1e-12)


@pytest.mark.parametrize("order", [2, 3])
def test_the_consistent_factor_has_the_mass_matrix_as_covariance(order):
    """S Sᵀ = M exactly (S = Φᵀ W^½, one normal number per quadrature point)."""
    sim = build(ou_case(4.0, 0.1, 1, order=order))
    S = sim.stepper.noise._S
    assert abs(S @ S.T - sim.ops.M).max() < 1e-14 * abs(sim.ops.M).max()


def test_lumped_increments_are_sigma_sqrt_dt_over_m_per_node():
    sim = build(ou_case(4.0, 0.1, 1, sigma=0.3))
    B, _ = sim.stepper.noise.draw(sim.state.rng, 0.1)
    z = np.random.Generator(np.random.PCG64(sim.case.noise.seed_sequence())).standard_normal(
        B.size)
    np.testing.assert_allclose(B / np.repeat(sim.ops.m, 2),
                               0.3 * np.sqrt(0.1 / np.repeat(sim.ops.m, 2)) * z, rtol=1e-14)


# ------------------------------------------------------------------ the schemes on a mode


@pytest.mark.parametrize("scheme,order", [("sbdf1", 1), ("sbdf2", 1), ("sbdf3", 1),
                                          ("sbdf4", 1), ("ars443", 1), ("sbdf2", 2),
                                          ("sbdf4", 3)])
def test_the_stepper_steps_each_mode_by_the_mode_map(scheme, order):
    """On the uniform mode and an eigenmode, the real stepper's steps are the 2x2 companion
    map of :func:`mode_map` driven by the stepper's own increments, so the covariance of
    that map is the stepper's. To 1e-8 of the mode's size: at σ = 1e-5 the cubic term,
    which the map leaves out, is |ψ|² ~ 1e-9 of the linear ones."""
    sim = build(ou_case(4.0, 0.1, 60, scheme, order, sigma=1e-5))
    w, w_rhs, lam, _ = modes(sim)
    state, states = sim.state, []
    for _ in range(60):
        state = sim.stepper.step(state)
        states.append(state)
    levels = SCHEMES[scheme].levels
    for row, row_rhs, mode_lam in zip(w, w_rhs, (0.0, lam), strict=True):
        A_I, A_E, _ = blocks(sim, mode_lam)
        T, G = mode_map(scheme, A_I, A_E, 0.1)
        first = states[max(levels - 1, 0)]
        hist = first.history
        X = np.concatenate([project(row, first.U), *(project(row, lv.U) for lv in hist),
                            *(project(row_rhs, lv.B_psi) for lv in hist)])
        ys, xs = [], []
        for old, new in zip(states[max(levels - 1, 0):-1], states[max(levels, 1):],
                            strict=True):
            B, _ = sim.stepper.noise.draw(old.rng, 0.1)      # what the step drew
            X = T @ X + G @ project(row_rhs, B)
            ys.append(project(row, new.U))
            xs.append(X[:2])
        assert np.abs(np.array(xs) - ys).max() < 1e-8 * np.abs(ys).max()


@pytest.mark.parametrize("scheme,order", [("sbdf1", 1), ("sbdf2", 2), ("sbdf3", 2),
                                          ("sbdf4", 2), ("ars443", 2)])
def test_the_schemes_stationary_covariance_converges_to_the_continuum(scheme, order):
    """|P(dt) - C| falls as dt^order (SBDF1: weak order 1; the others 2, measured slopes
    within 0.3 of it from dt = 0.1 to 0.0125)."""
    sim = build(ou_case(4.0, 0.1, 1))
    A_I, A_E, A = blocks(sim, 0.0)
    C = continuum_covariance(A, 1.0)
    err = [np.abs(scheme_covariance(scheme, A_I, A_E, 1.0, dt) - C).max()
           for dt in (0.05, 0.025, 0.0125)]
    slopes = np.log2(np.array(err[:-1]) / np.array(err[1:]))
    assert np.all(np.abs(slopes - order) < 0.3), slopes


# ------------------------------------------------------------------ the statistics


def sampling_check(h: float, dt: float, steps: int, order: int = 1, power: float = 0.06,
                   scheme: str = "sbdf2") -> list[str]:
    """Run ``steps`` steps and compare tr of the measured covariance of the uniform mode
    and of the eigenmode with the scheme's (P) and the continuum's (C).

    The sampling error: for a Gaussian stationary sequence,
    Var(tr Ĉ) = (2/n) Σ_k tr(R_k R_kᵀ) with R_k the lag-k covariance of the scheme's map
    (R_k = (T^k P)₀₀, summed to |k| where it is 1e-12 of R₀); the tolerance is 4 of these
    standard errors (a false alarm with probability 6e-5), and the run is long enough
    that this error is at most ``power`` of tr C (so that the check can fail).
    """
    sigma = 1e-3
    sim = build(ou_case(h, dt, steps, scheme, order, sigma=sigma))
    w, _, lam, area = modes(sim)
    burn = round(10.0 / dt)
    Y, state = np.empty((steps, 4)), sim.state
    for i in range(steps):
        state = sim.stepper.step(state)
        Y[i] = *project(w[0], state.U), *project(w[1], state.U)
    Y = Y[burn:]
    report = []
    for cols, mode_lam, q in ((slice(0, 2), 0.0, sigma**2 / area),
                              (slice(2, 4), lam, sigma**2)):
        A_I, A_E, A = blocks(sim, mode_lam)
        T, G = mode_map(scheme, A_I, A_E, dt)
        P_full = la.solve_discrete_lyapunov(T, (q * dt) * (G @ G.T))
        P, C = P_full[:2, :2], continuum_covariance(A, q)
        var, Tk, k = np.trace(P @ P), P_full, 0
        while True:
            k += 1
            Tk = T @ Tk
            R = Tk[:2, :2]
            var += 2 * np.trace(R @ R.T)
            if np.abs(R).max() < 1e-12 * np.abs(P).max():
                break
        se = np.sqrt(2 * var / len(Y))
        measured = np.trace(Y[:, cols].T @ Y[:, cols]) / len(Y)
        assert se < power * np.trace(C), (se, np.trace(C))
        assert abs(measured - np.trace(P)) < 4 * se, (measured, np.trace(P), se)
        report.append(f"{measured / np.trace(C):.3f}")
    return report


@pytest.mark.parametrize("h,dt,steps", [(4.0, 0.1, 5000), (2.5, 0.2, 2600)])
def test_mode_variances_match_the_ornstein_uhlenbeck_covariance(h, dt, steps):
    """Two meshes and two dt (T = 500 after a burn-in of 10): the variance of (ū, v̄) is
    σ²/|Ω| times the 2x2 theory on either mesh (the mesh does not enter), and that of the
    (1, 0) eigenmode σ² times its own; each within 4 sampling errors (about 4 % of the
    variance each, so 16 %) of the scheme's covariance, itself within 2.5 % of C."""
    sampling_check(h, dt, steps)


@pytest.mark.slow
@pytest.mark.parametrize("h,dt,order,scheme", [
    (4.0, 0.1, 1, "sbdf2"), (2.0, 0.1, 1, "sbdf2"), (4.0, 0.05, 1, "sbdf2"),
    (2.0, 0.05, 1, "sbdf2"), (4.0, 0.1, 2, "sbdf2"), (4.0, 0.1, 1, "sbdf1"),
    (4.0, 0.1, 1, "sbdf4"), (4.0, 0.1, 1, "ars443")])
def test_mode_variances_to_one_percent(h, dt, order, scheme):
    """T = 10000: a sampling error of about 1 % of the variance (4 of them: 4.5 %)."""
    sampling_check(h, dt, round(10010 / dt), order, power=0.012, scheme=scheme)


# ------------------------------------------------------------------ σ = 0 is today's code

#: The schemes and orders checked. sha256 digests pinned to the code before ``[noise]``
#: existed were asserted here too; five of the six were re-recorded when the ψ mass, the
#: matrix-free L_psi and the ordering moved results at round-off, so they had come to
#: check only what the code printed last, and they were dropped. What is checked is what
#: the noise must guarantee: σ = 0 runs the same arithmetic as a case without ``[noise]``.
SCHEMES_ORDERS = (("ars443", 1), ("sbdf1", 1), ("sbdf2", 1), ("sbdf2", 3), ("sbdf3", 1),
                  ("sbdf4", 2))


def plain_case(scheme: str, order: int) -> dict:
    return {"model": {"gamma": 1.8, "omega": 1.0, "b": 2.0, "alpha": 1.0, "eta": 2.78,
                      "mu": 0.527},
            "container": {"shape": "rectangle", "lx": 12.0, "ly": 10.0},
            "mesh": {"h": 2.0, "order": order},
            "initial": {"psi": "noise", "amplitude": 0.1, "seed": 3, "rho": "uniform"},
            "time": {"scheme": scheme, "dt": 0.25, "t_end": 2.0},
            "output": {"folder": "unused", "save_every": 1.0}}


def frames_digest(run) -> str:
    h = hashlib.sha256()
    for f in run.frames:
        h.update(np.ascontiguousarray(f.fields["re_psi"]).tobytes())
        h.update(np.ascontiguousarray(f.fields["rho"]).tobytes())
    return h.hexdigest()[:32]


@pytest.mark.parametrize("scheme,order", SCHEMES_ORDERS)
def test_zero_noise_is_bit_identical_to_the_code_without_noise(scheme, order):
    plain = fg.run(plain_case(scheme, order), write=False)
    zero = fg.run({**plain_case(scheme, order), "noise": {"psi": 0.0}}, write=False)
    seeded = fg.run({**plain_case(scheme, order), "noise": {"psi": 0.0, "seed": 5}},
                    write=False)
    assert frames_digest(plain) == frames_digest(zero) == frames_digest(seeded)
    assert plain.case.noise == zero.case.noise == OFF


def test_a_case_without_noise_writes_no_noise_section():
    """So case.toml and the case fingerprint of a run without noise are what they were
    (and resume accepts run folders written before [noise] existed)."""
    case = parse_case({**plain_case("sbdf2", 1), "noise": {"psi": 0.0}})
    assert "[noise]" not in case_to_toml(case)
    noisy = parse_case({**plain_case("sbdf2", 1), "noise": {"psi": 0.5, "seed": 3,
                                                            "stream": 2}})
    assert "[noise]\npsi = 0.5\nseed = 3\nstream = 2\n" in case_to_toml(noisy)


# ------------------------------------------------------------------ reproducibility

NOISY = {"model": {"gamma": 1.85, "omega": 1.0, "b": 2.0, "alpha": 1.0, "eta": 2.78,
                   "mu": 0.527},
         "container": {"shape": "disk", "radius": 6.0}, "mesh": {"h": 1.0},
         "initial": {"psi": "flat"},
         "time": {"scheme": "sbdf3", "dt": 0.25, "t_end": 10.0},
         "output": {"folder": "unused", "save_every": 2.5},
         "noise": {"psi": 0.05, "seed": 11}}


def test_same_seed_same_run_other_stream_or_seed_other_run():
    a, b = fg.run(NOISY, write=False), fg.run(NOISY, write=False)
    np.testing.assert_array_equal(a.state.U, b.state.U)
    for other in ({"psi": 0.05, "seed": 11, "stream": 0}, {"psi": 0.05, "seed": 12}):
        c = fg.run({**NOISY, "noise": other}, write=False)
        assert np.abs(c.state.U - a.state.U).max() > 1e-3


@pytest.mark.parametrize("scheme", ["sbdf3", "ars443"])
def test_a_resumed_noisy_run_is_bit_identical_to_an_uninterrupted_one(tmp_path, monkeypatch,
                                                                     scheme):
    """The checkpoint holds the generator's state and the history's increments."""
    case = {**NOISY, "time": {**NOISY["time"], "scheme": scheme},
            "output": {**NOISY["output"], "folder": str(tmp_path / "run")}}
    press_ctrl_c_at(monkeypatch, 5.0)
    with pytest.raises(KeyboardInterrupt):
        fg.run(case)
    monkeypatch.undo()
    state, _ = read_checkpoint(list_checkpoints(tmp_path / "run")[-1])
    assert state.t == 5.0 and state.rng is not None
    assert all(level.B_psi is not None for level in state.history)
    resumed = fg.resume(tmp_path / "run")
    reference = fg.run(case, write=False)
    assert resumed.status == "completed"
    np.testing.assert_array_equal(resumed.state.U, reference.state.U)
    np.testing.assert_array_equal(resumed.state.rho, reference.state.rho)


def test_a_fresh_seed_is_drawn_and_recorded(tmp_path):
    """No seed: one is drawn, and case.toml and provenance.json record it, so the run can
    be repeated."""
    case = {**NOISY, "time": {**NOISY["time"], "t_end": 1.0},
            "output": {"folder": str(tmp_path / "run"), "save_every": 1.0},
            "noise": {"psi": 0.05}}
    r = fg.run(case)
    seed = load_case(tmp_path / "run" / "case.toml").noise.seed
    assert isinstance(seed, int) and seed == r.case.noise.seed
    assert read_provenance(tmp_path / "run")[0]["noise"] == {"psi": 0.05, "seed": seed,
                                                              "stream": None}
    again = fg.run({**case, "noise": {"psi": 0.05, "seed": seed}}, write=False)
    np.testing.assert_array_equal(again.state.U, r.state.U)


def rewrite_checkpoint(path: Path, change) -> None:
    """Rewrite a checkpoint with ``change(arrays)`` applied and a matching checksum (what
    a deliberate edit would do: the checksum only guards against damage)."""
    from fem_granular.checkpoint import digest
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files if k != "checksum"}
    change(arrays)
    arrays["checksum"] = np.array(digest(arrays))
    np.savez(path, **arrays)


def noisy_run(tmp_path: Path, scheme: str = "sbdf3") -> Path:
    case = {**NOISY, "time": {**NOISY["time"], "scheme": scheme, "t_end": 1.0},
            "output": {"folder": str(tmp_path / "run"), "save_every": 0.5}}
    fg.run(case)
    return list_checkpoints(tmp_path / "run")[-1]


@pytest.mark.parametrize("text", [
    json.dumps({"bit_generator": "MT19937", "state": {"key": [0], "pos": 0}}),
    "[" * 100_000 + "]" * 100_000,                          # deep nesting: RecursionError
    json.dumps({"bit_generator": "PCG64", "state": {"state": 10**60, "inc": 1},
                "has_uint32": 0, "uinteger": 0}),
    "not json"])
def test_a_checkpoint_with_a_damaged_generator_state_is_refused(tmp_path, text):
    path = noisy_run(tmp_path)

    def damage(arrays):
        arrays["rng"] = np.array(text)

    rewrite_checkpoint(path, damage)
    with pytest.raises(CheckpointError, match="'rng' is not a PCG64 generator state"):
        read_checkpoint(path)


def test_a_noisy_checkpoint_without_its_generator_state_is_refused(tmp_path):
    """With history levels (SBDF3) the file itself is inconsistent; without (ARS(4,4,3))
    it is not this run's: a noisy case cannot go on without the generator."""
    path = noisy_run(tmp_path)
    rewrite_checkpoint(path, lambda arrays: arrays.pop("rng"))
    with pytest.raises(CheckpointError, match="must be there together"):
        read_checkpoint(path)
    path = noisy_run(tmp_path / "b", "ars443")
    rewrite_checkpoint(path, lambda arrays: arrays.pop("rng"))
    for older in list_checkpoints(tmp_path / "b" / "run")[:-1]:
        older.unlink()
    with pytest.raises(RunFolderError, match="no noise generator state"):
        fg.resume(tmp_path / "b" / "run")


CONTAINERS = [
    {"shape": "disk", "radius": 6.0}, {"shape": "rectangle", "lx": 12.0, "ly": 8.0},
    {"shape": "ellipse", "rx": 7.0, "ry": 4.0},
    {"shape": "annulus", "r_inner": 2.0, "r_outer": 6.0},
    {"shape": "stadium", "lx": 6.0, "radius": 3.0},
    {"shape": "sector", "radius": 7.0, "angle": 120.0},
    {"shape": "polygon", "vertices": [[0.0, 0.0], [10.0, 0.0], [4.0, 8.0]]}]


@pytest.mark.parametrize("container", CONTAINERS, ids=lambda c: c["shape"])
def test_noise_on_every_container_keeps_the_mass_and_moves_psi(container):
    """A few noisy SBDF2 steps from the flat state: ψ is no longer zero, and the total
    mass is what it was (the noise is in ψ only)."""
    case = {**NOISY, "container": container, "mesh": {"h": 1.5},
            "time": {"scheme": "sbdf2", "dt": 0.25, "t_end": 1.0},
            "output": {"folder": "unused", "save_every": 0.5}}
    r = fg.run(case, write=False)
    assert r.status == "completed" and np.abs(r.psi).max() > 1e-3
    assert abs(r.diagnostics["mass_drift"][-1]) < 1e-12


# ------------------------------------------------------------------ bad input

BAD = [("psi = -0.1", "[noise] psi"), ('psi = 0.1\nseed = 1.5', "[noise] seed"),
       ('psi = 0.1\nseed = "abc"', "[noise] seed"), ("psi = 0.1\nseed = true", "[noise] seed"),
       ("psi = 0.1\nseed = -3", "[noise] seed"), ("psi = 0.1\nstream = 0.5", "[noise] stream"),
       ("psi = 0.1\nsigma = 2", "[noise]"), ('psi = "big"', "[noise] psi")]


def noise_case_file(tmp_path: Path, noise: str, time: dict | None = None) -> Path:
    """A valid case file (a disk, writing into ``tmp_path/run``) with ``[noise]`` given as
    TOML text, and ``time`` merged into its ``[time]``."""
    case = {**NOISY, "time": {**NOISY["time"], "scheme": "sbdf2", **(time or {})},
            "output": {"folder": str(tmp_path / "run"), "save_every": 2.5}, "noise": {}}
    path = tmp_path / "case.toml"
    path.write_text(case_to_toml(parse_case(case)) + f"\n[noise]\n{noise}\n")
    return path


@pytest.mark.parametrize("noise,field", BAD)
def test_bad_noise_is_one_message_naming_the_field(tmp_path, noise, field):
    with pytest.raises(CaseError, match=r"\[noise\]") as err:
        load_case(noise_case_file(tmp_path, noise))
    assert field in str(err.value) and "\n" not in str(err.value)


def fg_cli(*args, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([str(FG), *map(str, args)], cwd=cwd, capture_output=True, text=True,
                          timeout=120, env=os.environ.copy())


@pytest.mark.parametrize("noise,time,field", [
    ("psi = -0.1", None, "[noise] psi"),
    ("psi = 0.1\nseed = 1.5", None, "[noise] seed"),
    ("psi = 0.1\nseed = 1", {"tol": 1e-3}, "[time] tol")])
def test_the_cli_refuses_bad_noise_with_exit_2_and_writes_nothing(tmp_path, noise, time,
                                                                  field):
    p = fg_cli("run", noise_case_file(tmp_path, noise, time), cwd=tmp_path)
    assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
    err = p.stderr.strip()
    assert err.startswith("fem-granular: error:") and "\n" not in err and field in err
    assert not (tmp_path / "run").exists()


def test_noise_with_the_adaptive_step_is_refused_and_says_why():
    case = {**NOISY, "time": {**NOISY["time"], "scheme": "sbdf2", "tol": 1e-3}}
    with pytest.raises(CaseError, match="Brownian bridge"):
        parse_case(case)
    assert parse_case({**case, "noise": {"psi": 0.0}}).noise == OFF


def test_the_case_dataclass_round_trips_with_noise():
    case = parse_case(NOISY)
    import tomllib
    assert parse_case(tomllib.loads(case_to_toml(case)), name=case.name) == case
    assert dataclasses.replace(case, noise=OFF) != case
