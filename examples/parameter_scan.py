r"""
A parameter scan, a live plot and a picture
===========================================

A notebook-style session with fem-granular: a scan over the drive in a loop, a live plot
drawn by a tracker as the run goes, and a rendered picture. Each ``# %%`` block is a
notebook cell.

Run it as a script (``python examples/parameter_scan.py --out figures``) or cell by cell in
Jupyter or VS Code. ``--quick`` uses a small disk and short runs (the documentation and the
test suite run that mode); the full mode scans the Fig. 2 oscillon on its disk of radius
40 across gamma_c.
"""

# %%
# Set-up: the Fig. 2 case, shortened or not
# -----------------------------------------
import argparse
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

import fem_granular as fg
from fem_granular.examples import example_path
from fem_granular.theory import threshold

args = argparse.ArgumentParser(description="a scan over gamma, a live plot, a picture")
args.add_argument("--quick", action="store_true", help="a small disk and short runs")
args.add_argument("--out", default="figures", help="folder for the pictures")
args = args.parse_args()
out = Path(args.out)
out.mkdir(parents=True, exist_ok=True)

# a Gaussian seed at the centre rather than the radial oscillon, which exists only in its
# own gamma range: below gamma_c the seed decays or settles, above it the pattern spreads
case = fg.with_overrides(fg.load_case(example_path("oscillon_disk")), initial={
    "psi": "gaussians", "bumps": [{"x": 0.0, "y": 0.0, "amplitude": 0.6, "width": 4.0}],
    "rho": "equilibrium"})
if args.quick:
    case = fg.with_overrides(case, container={"shape": "disk", "radius": 15.0},
                             time={"t_end": 20.0}, output={"save_every": 1.0})
gamma_c = threshold(case.model).gamma_c
print(f"gamma_c = {gamma_c:.4f}")

# %%
# The scan: one run per gamma, in memory, nothing written
# -------------------------------------------------------
gammas = np.round(gamma_c + np.array([-0.03, -0.01, 0.01]), 4)
runs = {}
for gamma in gammas:
    r = fg.run(fg.with_overrides(case, model={"gamma": float(gamma)}), write=False)
    runs[gamma] = r
    print(f"gamma = {gamma}: max|psi| = {r.diagnostics['max_abs_psi'][-1]:.4f} "
          f"at t = {r.state.t:g}, mass drift {r.diagnostics['mass_drift'][-1]:.1e}")

fig, ax = plt.subplots(figsize=(5, 3.5))
for gamma, r in runs.items():
    ax.plot(r.times, r.diagnostics["max_abs_psi"], label=f"gamma = {gamma}")
ax.set(xlabel="t", ylabel="max |psi|", title="the oscillon across gamma_c")
ax.legend()
fig.savefig(out / "scan.png", dpi=100)

# %%
# A live plot: a tracker redraws the profile through the centre as the run goes
# -----------------------------------------------------------------------------
# One curve every 5 time units (41 of them in the full mode), coloured by time on a colour
# bar rather than named in a legend.
live, lax = plt.subplots(figsize=(5.5, 3.5))
lax.set(xlabel="x", ylabel="Re psi on y = 0", title="live: the oscillon's profile")
times = plt.Normalize(0.0, case.time.t_end)
live.colorbar(plt.cm.ScalarMappable(times, "viridis"), ax=lax, label="t")
sim = fg.build(case)
row = np.flatnonzero(np.abs(sim.mesh.points[:, 1]) < 0.6)
row = row[np.argsort(sim.mesh.points[row, 0])]


def draw(t: float, state) -> None:
    """Called every 5 time units: add the current profile (in a notebook, also show it)."""
    lax.plot(sim.mesh.points[row, 0], state.u[row], lw=1, color=plt.cm.viridis(times(t)))
    live.canvas.draw()


fg.run(case, write=False, keep_frames=False, trackers=[(5.0, draw)])
live.savefig(out / "live.png", dpi=100)

# %%
# A picture of the last state of the run closest to gamma_c, straight from memory
# -------------------------------------------------------------------------------
# ``render_frame`` needs the ``render`` extra (pyvista); without it, the scan and the live
# plot above are all there is.
last = runs[gammas[1]]
try:
    from fem_granular.render import render_frame

    pic = render_frame(last, "re_psi", frame=-1, out=out / "picture.png", size=400)
except ImportError as missing:
    print(f"no picture: {missing}")
else:
    shown, pax = plt.subplots(figsize=(4, 4))
    pax.imshow(plt.imread(pic.path))
    pax.set_axis_off()
    print(f"wrote {out / 'scan.png'}, {out / 'live.png'} and {pic.path}")
