"""Time schemes at matched accuracy: SBDF2, SBDF3, SBDF4 and ARS(4,4,3) on one nonlinear task.

The task: the Fig. 2 model on an L = 40 square at h = 0.5, a Gaussian bump (amplitude 1.5,
width 4) evolved to t = 5 by SBDF2 at dt = 0.25 (any accuracy: it is only the starting
state, smooth and saturated), then 5 time units more by each scheme over a dt sweep. The
error is the max-norm over psi and rho at the end against SBDF4 at dt = 1/128. Wall time
is the time loop only (factorization included: one per run); the figures printed are
each run's error, wall time and steps, then the wall time each scheme needs for the
errors 1e-5 ... 1e-8 (log-log interpolation between the two bracketing runs).

    python benchmarks/time_schemes.py          # about 2-4 minutes of CPU on one core
"""

from __future__ import annotations

import os
import time

import numpy as np

os.environ.setdefault("FEM_GRANULAR_THREADS", "1")

from fem_granular.case import parse_case  # noqa: E402
from fem_granular.controller import integrate  # noqa: E402
from fem_granular.simulation import build  # noqa: E402
from fem_granular.state import State  # noqa: E402

MODEL = {"gamma": 1.8, "omega": 1.0, "b": 2.0, "alpha": 1.0, "eta": 2.78, "mu": 0.527}
BUMP = {"psi": "gaussians", "rho": "equilibrium",
        "bumps": [{"x": 1.0, "y": -0.5, "amplitude": 1.5, "width": 4.0}]}
SWEEP = {"sbdf2": (0.25, 0.125, 0.0625, 1 / 32, 1 / 64),
         "sbdf3": (0.5, 0.25, 0.125, 0.0625, 1 / 32), "sbdf4": (0.5, 0.25, 0.125, 0.0625),
         "ars443": (0.5, 0.25, 0.125, 0.0625, 1 / 32)}
TARGETS = (1e-5, 1e-6, 1e-7, 1e-8)


def case(scheme: str, dt: float) -> dict:
    return parse_case({"model": MODEL, "container": {"shape": "rectangle", "lx": 40.0,
                                                     "ly": 40.0},
                       "mesh": {"h": 0.5}, "initial": BUMP,
                       "time": {"scheme": scheme, "dt": dt, "t_end": 5.0},
                       "output": {"folder": "unused", "save_every": 5.0}})


def timed_run(start: State, scheme: str, dt: float) -> tuple[State, float]:
    sim = build(case(scheme, dt))
    t0 = time.perf_counter()
    state = integrate(sim.stepper, start, sim.n_steps)[0]
    return state, time.perf_counter() - t0


def at_error(errors: np.ndarray, walls: np.ndarray, target: float) -> float:
    """Wall time at ``target`` error, interpolated in log-log; nan outside the sweep."""
    order = np.argsort(errors)
    e, w = np.log(errors[order]), np.log(walls[order])
    if not e[0] <= np.log(target) <= e[-1]:
        return float("nan")
    return float(np.exp(np.interp(np.log(target), e, w)))


def main() -> None:
    pre = build(case("sbdf2", 0.25))
    settled = integrate(pre.stepper, pre.state, pre.n_steps)[0]
    start = State.initial(settled.psi, settled.rho)
    ref, wall = timed_run(start, "sbdf4", 1 / 128)
    print(f"{pre.ops.n_nodes} nodes; reference SBDF4 dt = 1/128 in {wall:.1f} s; load "
          f"{os.getloadavg()[0]:.1f}")
    print(f"{'scheme':>7} {'dt':>8} {'error':>9} {'wall s':>7} {'ms/step':>8}")
    table = {}
    for scheme, dts in SWEEP.items():
        errors, walls = [], []
        for dt in dts:
            state, wall = timed_run(start, scheme, dt)
            errors.append(max(np.abs(state.U - ref.U).max(), np.abs(state.rho - ref.rho).max()))
            walls.append(wall)
            print(f"{scheme:>7} {dt:8.4g} {errors[-1]:9.2e} {wall:7.2f} "
                  f"{1e3 * wall / round(5.0 / dt):8.2f}", flush=True)
        table[scheme] = (np.array(errors), np.array(walls))
    print("\nwall time (s) at matched accuracy (nan: outside the sweep)")
    print(f"{'scheme':>7} " + " ".join(f"{t:>9.0e}" for t in TARGETS))
    for scheme, (errors, walls) in table.items():
        print(f"{scheme:>7} " + " ".join(f"{at_error(errors, walls, t):9.3f}" for t in TARGETS))


if __name__ == "__main__":
    main()
