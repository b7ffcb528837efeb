r"""
A pair of oscillons and its interaction law
===========================================

Two oscillons a distance d apart feel each other through their oscillating tails. To first
order in the tails the pair's distance obeys ḋ = -2σ Re[𝒦 K₁(-p d)]
(:func:`fem_granular.oscillon.interaction_law`, docs/oscillons.md section 7): p is the
tail's decay exponent, 𝒦 the projection of the partner's tail on the translation mode,
σ = +1 for a like-phase and -1 for an opposite-phase pair. The law has rest distances
every π/Im p ≈ 9.3, bound for one phase where unstable for the other.

This script computes the law from the radial oscillon, then releases one pair of each
phase in a box (:func:`fem_granular.pairs.measure_pair`: a 2D run, nothing
written, the distance tracked every 5 time units) and compares the measured ḋ with the
law's.
"""

# %%
# The law, from the radial oscillon
# ---------------------------------
import matplotlib.pyplot as plt
import numpy as np

from fem_granular import oscillon as osc
from fem_granular.pairs import measure_pair

law = osc.interaction_law(osc.solve(osc.FIG2, R=40, h=0.2))
print(f"tail exponent p = {law.p:.5f}, K = {law.K:.5f}")
for phase in ("opposite", "like"):
    bound = ", ".join(f"{d:.2f}" for d in law.bound_distances(phase, d_max=45.0))
    print(f"{phase:8s} pair: bound at d = {bound}")

# %%
# Two pairs in a box, and their measured drift
# --------------------------------------------
# A like pair released at 18 (between its unstable rest distance 14.1 and the bound one
# at 23.4) moves apart; an opposite pair released at 17 (beyond its bound 14.1) moves
# together. Coarse mesh (h = 1), walls 20 from each oscillon, t = 150: a few seconds.
# ḋ is the slope of d(t) after t = 50 (the seed's relaxation).
pairs = {}
for phase, d0 in (("like", 18.0), ("opposite", 17.0)):
    track = measure_pair(d0, phase, h=1.0, margin=20.0, t_end=150.0, every=5.0)
    late = track.t >= 50.0
    ddot = float(np.polyfit(track.t[late], track.d[late], 1)[0])
    predicted = float(law.velocity(np.mean(track.d[late]), phase))
    pairs[phase] = {"track": track, "ddot": ddot, "law": predicted}
    print(f"{phase:8s} pair from d = {track.d[0]:.2f} to {track.d[-1]:.2f}: "
          f"d' = {ddot:+.2e} measured, {predicted:+.2e} by the law")

# %%
# The law's ḋ(d) and the two measured points
# ------------------------------------------
d = np.linspace(9.0, 40.0, 400)
fig, (ax, bx) = plt.subplots(1, 2, figsize=(10, 3.5))
for phase, colour in (("opposite", "C0"), ("like", "C1")):
    ax.plot(d, law.velocity(d, phase), color=colour, label=f"{phase} (law)")
    p = pairs[phase]
    ax.plot(np.mean(p["track"].d[p["track"].t >= 50.0]), p["ddot"], "o", color=colour,
            label=f"{phase} (2D run)")
    bx.plot(p["track"].t, p["track"].d, color=colour, label=phase)
ax.axhline(0.0, color="k", lw=0.5)
ax.set(xlabel="d", ylabel="dd/dt", ylim=(-0.01, 0.01), title="the interaction law")
ax.legend(fontsize=8)
bx.set(xlabel="t", ylabel="d", title="the distance in the 2D runs")
bx.legend(fontsize=8)
fig.tight_layout()
