"""The cost of a noisy step (``[noise] psi``) against a deterministic one.

Run from the project root::

    python benchmarks/noise.py                         # h = 2, 1, 0.5 on a 40 x 40 square
    python benchmarks/noise.py --h 0.5 --steps 200 --orders 1 2

For each mesh and element order it builds the same case with and without ``[noise] psi``
and times ``steps`` steps of the stepper (SBDF2, after its start-up and factorization),
interleaving the two kinds in ``rounds`` rounds and keeping each kind's fastest round (a
loaded machine slows some rounds; the fastest is the least disturbed). It prints the node
count, the ms per step of each and their ratio, and the CPU, load and date the figures were
taken at. The draw is ``2N`` normal numbers (P1) or two per quadrature point (orders 2-4)
and one sparse product; its own cost is timed alone too (``draw ms``, the fastest of the
rounds), which a loaded machine disturbs less than the difference of two step times.
"""

from __future__ import annotations

import argparse
import os
import time

from orders import _cpu  # benchmarks/orders.py, beside this script

from fem_granular.simulation import build

MODEL = {"gamma": 1.8, "omega": 1.0, "b": 2.0, "alpha": 1.0, "eta": 2.78, "mu": 0.527}


def case(h: float, order: int, sigma: float) -> dict:
    """A square of side 40 from a flat state below threshold, SBDF2 at dt = 0.25."""
    return {"model": MODEL, "container": {"shape": "rectangle", "lx": 40.0, "ly": 40.0},
            "mesh": {"h": h, "order": order}, "initial": {"psi": "flat"},
            "time": {"scheme": "sbdf2", "dt": 0.25, "t_end": 1000.0},
            "output": {"folder": "unused", "save_every": 1000.0},
            "noise": {"psi": sigma, "seed": 1}}


def per_draw(sim, steps: int) -> float:
    """Seconds per draw of the noisy stepper's increment (the generator state restored and
    advanced, the normal numbers, the product with the mass factor)."""
    noise, rng = sim.stepper.noise, sim.state.rng
    start = time.perf_counter()
    for _ in range(steps):
        _, rng = noise.draw(rng, sim.stepper.dt)
    return (time.perf_counter() - start) / steps


def per_step(sim, steps: int) -> float:
    """Seconds per step of the stepper over ``steps`` steps (after two warm-up steps)."""
    state = sim.state
    for _ in range(2):
        state = sim.stepper.step(state)
    start = time.perf_counter()
    for _ in range(steps):
        state = sim.stepper.step(state)
    return (time.perf_counter() - start) / steps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--h", type=float, nargs="+", default=[2.0, 1.0, 0.5])
    ap.add_argument("--orders", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()
    print(f"{_cpu()}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}, "
          f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}")
    print(f"{'order':>5} {'h':>5} {'nodes':>7} {'det ms':>8} {'noisy ms':>9} {'ratio':>6} "
          f"{'draw ms':>8}")
    for order in args.orders:
        for h in args.h:
            sims = [build(case(h, order, sigma)) for sigma in (0.0, 0.01)]
            for sim in sims:
                sim.stepper.prepare()
            best = [min(t) for t in zip(*([per_step(sim, args.steps) for sim in sims]
                                          for _ in range(args.rounds)), strict=True)]
            draw = min(per_draw(sims[1], args.steps) for _ in range(args.rounds))
            print(f"{order:>5} {h:>5g} {sims[0].ops.n_nodes:>7} {1e3 * best[0]:>8.3f} "
                  f"{1e3 * best[1]:>9.3f} {best[1] / best[0]:>6.3f} {1e3 * draw:>8.3f}")
    print(f"load {os.getloadavg()[0]:.2f} at the end")


if __name__ == "__main__":
    main()
