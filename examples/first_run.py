r"""
A first run: an eigenmode grows at the rate of the linear theory
================================================================

The flat layer (ψ = 0, ρ = μ) loses stability at the drive γ_c. Just above it, a Neumann
eigenmode of the container, cos(3πx/L_x) cos(2πy/L_y) on a rectangle, seeded small with
the phase of the growing eigenvector, grows as e^{λ₊(k) t}, where λ₊(k) is the growth rate
of the dispersion relation (:func:`fem_granular.theory.growth_rate`). This script runs that
case in memory with :func:`fem_granular.run`, measures the rate from the saved frames and
compares it with the theory.
"""

# %%
# The case: the Fig. 2 parameters, a 40 x 30 rectangle, a mode seeded at 1e-6
# ---------------------------------------------------------------------------
import matplotlib.pyplot as plt
import numpy as np

import fem_granular as fg
from fem_granular.examples import example_path
from fem_granular.initial import eigenmode_wavenumber
from fem_granular.theory import growth_rate, neutral_gamma

# the Fig. 2 parameters on P1 elements (the test bounds the rate by the P1 error of k^2)
base = fg.load_case(example_path("oscillon_disk_p1"))
MODE = (3, 2)
flat = fg.with_overrides(base, container={"shape": "rectangle", "lx": 40.0, "ly": 30.0},
                         initial={"psi": "eigenmode", "mode": list(MODE),
                                  "amplitude": 1e-6, "rho": "uniform"})
k = float(eigenmode_wavenumber(flat.container, MODE))
gamma = float(neutral_gamma(k, flat.model)) + 0.03   # 0.03 above the mode's own threshold
case = fg.with_overrides(flat, model={"gamma": gamma}, mesh={"h": 1.0},
                         time={"dt": 0.25, "t_end": 30.0}, output={"save_every": 1.0})
print(f"k = {k:.4f}, gamma = {gamma:.4f}")

# %%
# Run it in memory and measure the rate
# -------------------------------------
# ``write=False``: no run folder, the frames stay in memory (``r.times``, ``r.frame(k)``,
# ``r.field(name)``) and the per-frame diagnostics in ``r.diagnostics``. The L² norm of ψ
# grows exponentially; its slope in log scale after a short transient is the measured rate.
r = fg.run(case, write=False)
t, norm = np.asarray(r.times), r.diagnostics["l2_psi"]
late = t >= 5.0
measured = float(np.polyfit(t[late], np.log(norm[late]), 1)[0])
theory = float(growth_rate(k, case.model))
print(f"growth rate: measured {measured:.5f}, theory {theory:.5f}")

# %%
# The norm against the theory, and the mode at the end
# ----------------------------------------------------
fig, (ax, bx) = plt.subplots(1, 2, figsize=(9, 3.5))
ax.semilogy(t, norm, "o", ms=3, label="fem-granular")
ax.semilogy(t, norm[late][0] * np.exp(theory * (t - t[late][0])), label="e^{λ₊(k) t}")
ax.set(xlabel="t", ylabel="‖ψ‖ (L²)", title="growth of the (3, 2) mode")
ax.legend()
mesh = r.mesh                                # the nodes and triangles of the fields
tpc = bx.tripcolor(mesh.points[:, 0], mesh.points[:, 1], mesh.triangles,
                   r.field("re_psi")[-1], shading="gouraud", cmap="gray_r")
bx.set(aspect="equal", title=f"Re ψ at t = {r.times[-1]:g}")
fig.colorbar(tpc, ax=bx)
fig.tight_layout()
