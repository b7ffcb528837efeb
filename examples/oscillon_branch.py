r"""
An oscillon and its branch
==========================

Just below the onset drive γ_c an axisymmetric localized state exists, the oscillon of the
paper's Fig. 2. :func:`fem_granular.oscillon.solve` finds it by Newton's method on the
radial problem; :func:`fem_granular.oscillon.continue_branch` follows it in γ by
pseudo-arclength continuation (the paper's Fig. 3) to the two folds that bound the range
where it exists, γ_c1 and γ_c2. On a coarse radial space (a disk of radius 50, elements of
0.2) this takes a few seconds and meets the converged folds (1.7972487 and 1.8042624, at
R = 80, h = 0.05; docs/oscillons.md) to 1e-4.
"""

# %%
# The oscillon of Fig. 2 at γ = 1.8
# ---------------------------------
import matplotlib.pyplot as plt

from fem_granular import oscillon as osc

start = osc.solve(osc.fig3_params(1.8), R=50, h=0.2)
print(f"|psi(0)| = {abs(start.psi[0]):.4f}, mass deficit m = {start.mass_deficit:.2f}")

# %%
# Its branch in γ, between the folds
# ----------------------------------
# ``max_folds=0`` stops at the first fold on either side of the start; ``eigen=False``
# skips the spectrum at each point (the stability of the branch is docs/oscillons.md).
branch = osc.continue_branch(start, ds_max=0.1, max_folds=0, eigen=False)
lower, upper = branch.bounding_folds()
print(f"{len(branch.points)} points; folds at gamma_c1 = {lower.gamma:.6f}, "
      f"gamma_c2 = {upper.gamma:.6f}")

# %%
# The profile and the branch
# --------------------------
fig, (ax, bx) = plt.subplots(1, 2, figsize=(9, 3.5))
ax.plot(start.r, start.psi.real, label="Re ψ")
ax.plot(start.r, start.psi.imag, label="Im ψ")
ax.plot(start.r, start.rho, label="ρ")
ax.set(xlabel="r", xlim=(0, 40), title="the oscillon at γ = 1.8")
ax.legend()
bx.plot([q.gamma for q in branch.points], [q.psi0 for q in branch.points], ".-", ms=3)
for fold, name in ((lower, "γ_c1"), (upper, "γ_c2")):
    bx.plot(fold.gamma, fold.psi0, "o", color="C3")
    bx.annotate(f"{name} = {fold.gamma:.5f}", (fold.gamma, fold.psi0), fontsize=8,
                textcoords="offset points", xytext=(5, -12))
bx.set(xlabel="γ", ylabel="|ψ(0)|", title="its branch (Fig. 3)")
fig.tight_layout()
