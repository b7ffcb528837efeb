r"""
A container-shape study: which mode of each container grows first
=================================================================

Just above onset the flat layer is unstable only in a narrow band of wavenumbers around
k_c. A finite container offers a discrete set of them, the Neumann eigenvalues k_j² of its
Laplacian, so its shape decides which pattern grows and how fast: from small noise the
fastest of its modes takes over, slowly, since its neighbours grow nearly as fast. This
script grows the same noise in four containers of the same area and compares each run
with the linear theory on the same mesh: the noise expanded in the eigenmodes of the
mesh's Laplacian, each coefficient evolved by the 2x2 symbol exp(L(k_j) t) of
:mod:`fem_granular.theory`, predicts ‖ψ(t)‖ while the amplitude stays small.
"""

# %%
# Four containers of area 900, the same drive, the same noise
# -----------------------------------------------------------
import matplotlib.pyplot as plt
import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import eigsh

import fem_granular as fg
from fem_granular.examples import example_path
from fem_granular.model import psi_symbol
from fem_granular.theory import growth_rate, threshold

AREA = 900.0
side, radius = np.sqrt(AREA), np.sqrt(AREA / np.pi)
N_MODES = 100                                             # k^2 up to about 1.4 at this area
hexagon = np.sqrt(2 * AREA / (3 * np.sqrt(3)))            # circumradius of the hexagon
CONTAINERS = {
    "disk": {"shape": "disk", "radius": radius},
    "square": {"shape": "rectangle", "lx": side, "ly": side},
    "rectangle 2x1": {"shape": "rectangle", "lx": side * np.sqrt(2), "ly": side / np.sqrt(2)},
    "hexagon": {"shape": "polygon", "vertices": [
        [hexagon * np.cos(a), hexagon * np.sin(a)] for a in np.arange(6) * np.pi / 3]},
}
# P1: the linear theory below expands in the eigenmodes of the lumped P1 mass
base = fg.load_case(example_path("oscillon_disk_p1"))
gamma = threshold(base.model).gamma_c + 0.02
print(f"gamma = {gamma:.4f} (gamma_c + 0.02), k_c = {threshold(base.model).k_c:.4f}")


def case_in(container: dict) -> fg.Case:
    """The Fig. 2 parameters at ``gamma`` in ``container``, seeded with small noise."""
    return fg.with_overrides(
        base, model={"gamma": gamma}, container=container, mesh={"h": 1.0},
        initial={"psi": "noise", "amplitude": 1e-4, "seed": 1, "rho": "uniform"},
        time={"dt": 0.5, "t_end": 100.0}, output={"save_every": 2.0})


def linear_theory(sim: fg.Simulation, t: np.ndarray) -> tuple[float, np.ndarray]:
    """The wavenumber of the fastest-growing mode of the mesh, and ‖ψ(t)‖ of the linearised
    flat state from the seeded noise: the lowest ``N_MODES`` eigenmodes of K f = k² M f
    (lumped M; M-orthonormal), each coefficient (u_j, v_j) evolved by
    exp(L(k_j) t) = V e^(Λt) V⁻¹. The modes left out (k > 1.2) decay faster than e^(-1.6 t)
    and are gone by t = 10."""
    k2, modes = eigsh(sim.ops.K, k=N_MODES, M=sp.diags(sim.ops.m), sigma=-0.01)
    k = np.sqrt(np.clip(k2, 0.0, None))
    model = sim.case.model
    coeff = modes.T @ (sim.ops.m * sim.state.psi)
    uv = np.stack([coeff.real, coeff.imag], axis=-1)[..., None]
    lam, V = np.linalg.eig(psi_symbol(model, k, loss=model.mu))
    w = np.linalg.solve(V, uv)[..., 0]                  # (modes, 2) in the eigenbasis
    norms = np.array([np.linalg.norm(V @ (np.exp(lam * s) * w)[..., None]) for s in t])
    return float(k[np.argmax(growth_rate(k, model))]), norms


# %%
# Grow the noise and measure each container's rate
# ------------------------------------------------
# The late rate is the slope of log ‖ψ‖ over the second half of the run: still below the
# fastest mode's λ₊, which it approaches only as the neighbouring modes fall behind; the
# linear theory follows the whole curve.
results = {}
for label, container in CONTAINERS.items():
    case = case_in(container)
    r = fg.run(case, write=False)
    t, norm = np.asarray(r.times), r.diagnostics["l2_psi"]
    k, theory = linear_theory(fg.build(case), t)
    late = t >= 50.0
    rate = float(np.polyfit(t[late], np.log(norm[late]), 1)[0])
    error = float(np.max(np.abs(norm / theory - 1)[t >= 10.0]))
    results[label] = {"k": k, "rate": rate, "theory": theory, "error": error, "run": r}
    print(f"{label:14s} fastest mode k = {k:.4f} (lambda+ {float(growth_rate(k, case.model)):.5f}),"
          f" late rate {rate:.5f}, |norm/theory - 1| <= {error:.1e}")

# %%
# The norms against time, and the pattern each container chose
# ------------------------------------------------------------
fig, axes = plt.subplots(1, len(results) + 1, figsize=(14, 3.2),
                         gridspec_kw={"width_ratios": [1.6] + [1] * len(results)})
for label, res in results.items():
    run = res["run"]
    line, = axes[0].semilogy(run.times, run.diagnostics["l2_psi"], "o", ms=2, label=label)
    axes[0].semilogy(run.times, res["theory"], color=line.get_color(), lw=0.8)
axes[0].set(xlabel="t", ylabel="‖ψ‖ (L²)", title="growth from noise (lines: theory)")
axes[0].legend(fontsize=7)
for ax, (label, res) in zip(axes[1:], results.items(), strict=True):
    last = res["run"].frame(-1)
    ax.tripcolor(last.points[:, 0], last.points[:, 1], last.triangles, last.fields["re_psi"],
                 shading="gouraud", cmap="gray_r")
    ax.set(aspect="equal", title=label, xticks=[], yticks=[])
fig.tight_layout()
