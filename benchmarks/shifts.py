"""The implicit shift against the step: does a larger shift lift dt at matched accuracy?

The oscillon task of ``benchmarks/vs_pypde.py`` (Fig. 2 parameters, L = 40 square, the
Gaussian seed A = 1.5, w = 4, |psi(0)| at t = 200 against the published reference
0.544040445) on a mesh whose space error is far below the thresholds (P3 on 24 x 24
squares, 73^2 nodes: the dt -> 0 value is printed first), swept over the scheme, the
shift s and dt. The spectral code is stable and accurate at dt = 4 with s = 1.5-2 there;
this asks whether fem-granular is too. Each line: the error, CPU seconds of the whole
run (set-up excluded), and whether it finished. CPU, not wall: the machine is shared.

    python benchmarks/shifts.py            # about 3 minutes of CPU on one core
"""

from __future__ import annotations

import os
import sys
import time

os.environ.setdefault("FEM_GRANULAR_THREADS", "1")

import vs_pypde as vp  # noqa: E402  (beside this script)

ORDER, N = 3, 24
SCHEMES = ("sbdf2", "sbdf3")
SHIFTS = (1.0, 1.25, 1.5, 1.75, 2.0)
DTS = (4.0, 2.5, 2.0, 1.25, 1.0)


def main() -> int:
    vp.say(f"# shifts: oscillon task, P{ORDER} on {N}x{N} ({ORDER * N + 1}^2 nodes); "
           f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, {vp._cpu_model()}, "
           f"load {os.getloadavg()[0]:.1f}")
    ref = vp.REFERENCE["oscillon"]
    fine = vp.run_ours("oscillon", N, 0.25, scheme="sbdf4", order=ORDER)
    vp.say(f"space error (SBDF4 dt = 0.25): {fine.psi0 / ref - 1:+.2e}")
    vp.say(f"{'scheme':>6} {'s':>4} {'dt':>5} {'error':>10} {'CPU s':>7}")
    for scheme in SCHEMES:
        for shift in SHIFTS:
            for dt in DTS:
                r = vp.run_ours("oscillon", N, dt, shift=shift, scheme=scheme, order=ORDER)
                err = f"{r.psi0 / ref - 1:+10.2e}" if r.ok else f"{r.note:>10}"
                vp.say(f"{scheme:>6} {shift:4g} {dt:5g} {err} {r.cpu:7.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
