r"""
A steady state and its stability
================================

:func:`fem_granular.steady` finds the steady state nearest a starting state by Newton's
method on the mesh itself (the whole residual of ψ and ρ with its exact Jacobian, the mass
held), and the leading eigenvalues of its linearisation. Here it starts from the case's
own seed, the radial oscillon of Fig. 2 placed in the disk of radius 40, on a coarse P1 mesh
(h = 2). In a closed disk the oscillon's mass deficit lifts the far-field density, so the
steady state is the disk's fixed-mass oscillon, which the radial solver gives
independently (:data:`fem_granular.oscillon.FIXED_MASS`): \|ψ(0)\| agrees to O(h²), and
one of the leading eigenvalues is the radial m = 2 mode's
(:func:`fem_granular.oscillon.modes.mode_spectrum`). All have negative real parts: the
oscillon is stable.
"""

# %%
# Newton from the seed, and six eigenvalues
# -----------------------------------------
import matplotlib.pyplot as plt
import numpy as np

import fem_granular as fg
from fem_granular import oscillon as osc
from fem_granular.examples import example_path
from fem_granular.oscillon.modes import mode_spectrum

H = 2.0
# P1 (oscillon_disk_p1): its O(h^2) error is what the comparison below shows
case = fg.with_overrides(fg.load_case(example_path("oscillon_disk_p1")), mesh={"h": H})
s = fg.steady(case, eigs=6)
print(f"Newton: {s.iterations} steps, residual {s.residual:.1e}; |psi(0)| = "
      f"{s.psi_abs_center:.4f}")
print("leading eigenvalues:", np.array2string(s.eigenvalues.real, precision=6))

# %%
# Against the radial fixed-mass oscillon of the same disk
# -------------------------------------------------------
# The two leading eigenvalues, about -1e-6, are the translations (neutral but for the
# wall); the others are slow modes of the oscillon and of the disk's density, one of them
# the azimuthal m = 2 mode of the radial problem.
radial = osc.solve(osc.FIG2, R=40, h=0.2, mode=osc.FIXED_MASS)
m2 = float(mode_spectrum(radial, 2).eigenvalues[0].real)
psi0 = abs(radial.psi[0])
closest = float(s.eigenvalues.real[np.argmin(np.abs(s.eigenvalues - m2))])
print(f"radial: |psi(0)| = {psi0:.4f}, m = 2 eigenvalue {m2:.4e}; mesh: {closest:.4e}")

# %%
# The steady state and the spectrum
# ---------------------------------
pde = fg.build(case).pde
points = pde.ops.points
fig, (ax, bx) = plt.subplots(1, 2, figsize=(9, 3.8))
tpc = ax.tripcolor(points[:, 0], points[:, 1], pde.ops.triangles, s.psi.real,
                   shading="gouraud", cmap="gray_r")
ax.set(aspect="equal", title=f"steady Re ψ (h = {H:g})")
fig.colorbar(tpc, ax=ax)
bx.plot(s.eigenvalues.real, s.eigenvalues.imag, "o", label="mesh (fg.steady)")
bx.plot(m2, 0.0, "x", ms=10, color="C3", label="radial m = 2")
bx.axvline(0.0, color="k", lw=0.5)
bx.set(xlabel="Re λ", ylabel="Im λ", title="leading eigenvalues")
bx.legend(fontsize=8)
fig.tight_layout()
