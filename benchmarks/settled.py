"""The settled Fig. 2 oscillon on the disk of radius 40 against the exact finite-disk value.

The exact value (``docs/numerics.md``): the fixed-mass radial oscillon,
|psi(0)| = 0.50272677804 +- 2e-11. Here the shipped ``cases/oscillon_disk.toml`` is run at
``[mesh] order`` p = 2-4 and h from that radial state itself (interpolated at the dofs, the
density the discrete zero-flux state of the case's mass), so that only the discretisation's
own relaxation is left: its slowest mode decays at about 8e-4 per unit time (a factor 0.85
per 200), so the peak is read every ``CHUNK`` time units and extrapolated by Aitken's
delta-squared from the last three readings; a run stops when two successive extrapolations
agree to ``SETTLED`` (and after ``T_MIN``). The time error: an IMEX scheme's fixed points
are the semi-discrete steady states whatever dt is (the explicit and implicit parts
balance exactly at a steady state), so dt only changes the path, not the settled value
(``main`` runs P2 at h = 2 at dt = 2 beside dt = 4 to show it).

The peak is the maximum of the finite-element field |psi_h| (not of the nodal values,
which miss it where the mesh puts the oscillon's centre between nodes), the analysis' own
``fem_granular.analysis.elements.fe_peak`` on the run's element lattice.

    python benchmarks/settled.py [p:h:dt ...]    # default: the table of docs/numerics.md,
                                                  # about 3 minutes of CPU
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from fem_granular import oscillon
from fem_granular.analysis.elements import fe_peak as elements_fe_peak
from fem_granular.analysis.elements import lattice_elements
from fem_granular.case import load_case, with_overrides
from fem_granular.controller import integrate
from fem_granular.initial import equilibrium_rho
from fem_granular.simulation import Simulation, build
from fem_granular.state import State

CASE = Path(__file__).resolve().parents[1] / "cases" / "oscillon_disk.toml"
#: |psi(0)| of the fixed-mass radial oscillon (docs/numerics.md), +- 2e-11
EXACT = 0.50272677804
CHUNK, T_MIN, T_MAX, SETTLED = 200.0, 1000.0, 8000.0, 1e-7
RUNS = ("2:2:4", "3:2:4", "4:2:4", "2:1:4", "3:1:4", "4:1:4", "2:2:2")


def fe_peak(sim: Simulation) -> Callable[[np.ndarray], float]:
    """``psi -> max |psi_h|`` on the mesh of ``sim`` (at order 1 the nodal maximum, which
    is a linear field's peak)."""
    order = sim.ops.order
    if order == 1:
        return lambda psi: float(np.abs(psi).max())
    elements = lattice_elements(sim.mesh.triangles, order)
    return lambda psi: elements_fe_peak(psi, elements, order)


def aitken(a: float, b: float, c: float) -> float:
    """The limit of a geometric sequence through ``a, b, c`` (``c`` if it is not one)."""
    d = (c - b) - (b - a)
    return c - (c - b) ** 2 / d if d != 0.0 else c


def settle(order: int, h: float, dt: float, say=print) -> dict:
    """Run the oscillon case at ``order``, ``h``, ``dt`` from the radial state until the
    Aitken limit of its peak is settled (module docstring); the readings and the result."""
    c0 = time.process_time()
    base = load_case(CASE)
    sim = build(with_overrides(base, mesh={"h": h, "order": order},
                               time={"dt": dt, "t_end": CHUNK}, output={"save_every": CHUNK}))
    exact = oscillon.profile_function(oscillon.solve(base.model, R=40.0, h=0.05,
                                                     mode=oscillon.FIXED_MASS))
    psi = exact(np.hypot(*sim.ops.points.T))[0]
    state = State.initial(psi, equilibrium_rho(psi, sim.pde.params, sim.ops))
    peak = fe_peak(sim)
    readings, limits, t = [peak(state.psi)], [], 0.0
    while t < T_MAX and not (t >= T_MIN and len(limits) > 1
                             and abs(limits[-1] - limits[-2]) < SETTLED):
        state, _ = integrate(sim.stepper, state, round(CHUNK / dt))
        t += CHUNK
        readings.append(peak(state.psi))
        if len(readings) >= 3:
            limits.append(aitken(*readings[-3:]))
    mass = sim.ops.integral(state.rho) / (sim.pde.params.mu * sim.ops.m.sum()) - 1.0
    out = {"order": order, "h": h, "dt": dt, "dofs": sim.ops.n_nodes, "t": t,
           "peak": readings[-1], "limit": limits[-1], "error": limits[-1] - EXACT,
           "remaining": limits[-1] - readings[-1], "mass_drift": mass,
           "cpu": time.process_time() - c0}
    say(f"P{order} h = {h:g} dt = {dt:g}: {out['dofs']} dofs, t = {t:g}, peak "
        f"{out['peak']:.10f}, limit {out['limit']:.10f}, error {out['error']:+.2e} "
        f"(limit - last reading {out['remaining']:+.1e}), mass drift {mass:+.0e}, "
        f"{out['cpu']:.0f} CPU-s, load {os.getloadavg()[0]:.1f}")
    return out


def main(argv: list[str]) -> int:
    print(f"# settled oscillon, R = 40, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}"
          f", load {os.getloadavg()[0]:.1f}")
    for run in argv or RUNS:
        order, h, dt = run.split(":")
        settle(int(order), float(h), float(dt))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
