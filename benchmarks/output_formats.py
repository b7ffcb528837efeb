"""Bytes and write time per frame of the two output formats (``[output] format``).

Writes ``--frames`` frames of a real state (a disk meshed at ``--h``, noise on psi) through
the run folder's own writer, once as VTU + PVD and once as XDMF (mesh.h5 once, an HDF5
file of fields per frame), and prints the median write time per frame, the bytes per frame
and the bytes written once. Usage::

    python benchmarks/output_formats.py            # about 1e5 nodes (R = 60, h = 0.33)
    python benchmarks/output_formats.py --h 1.0    # a quick look
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from fem_granular.mesh_sizes import MeshOptions
from fem_granular.meshing import build_mesh
from fem_granular.runfolder import RunFolder
from fem_granular.shapes import ContainerSpec
from fem_granular.state import State


def measure(fmt: str, mesh, n_frames: int, root: Path) -> tuple[float, float, int]:
    """Median seconds per frame, bytes per frame, bytes written once (the mesh)."""
    store = RunFolder.create(root / fmt)
    folder = store.path
    rng = np.random.default_rng(1)
    n = len(mesh.points)
    store.start(fmt, mesh.points, mesh.triangles)
    once = sum(p.stat().st_size for p in folder.glob("*.h5"))
    row = dict.fromkeys(("t", "step", "mass", "mass_drift", "max_abs_psi", "min_rho",
                         "max_rho", "l2_psi", "l2_rho_dev", "dt", "rejected",
                         "wall_time"), 0.0)
    times = []
    for k in range(n_frames):
        U, rho = rng.normal(0, 0.3, 2 * n), 0.5 + rng.normal(0, 0.05, n)
        state = State.initial(U[0::2] + 1j * U[1::2], rho, t=float(k))
        start = time.perf_counter()
        store.append(state, row)
        times.append(time.perf_counter() - start)
    frames = sorted((folder / "frames").iterdir())
    store.release()
    return statistics.median(times), np.mean([f.stat().st_size for f in frames]), once


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--radius", type=float, default=60.0)
    p.add_argument("--h", type=float, default=0.33)
    p.add_argument("--frames", type=int, default=10)
    args = p.parse_args()
    mesh = build_mesh(ContainerSpec(shape="disk", radius=args.radius),
                      MeshOptions(h=args.h))
    print(f"disk R = {args.radius:g}, h = {args.h:g}: {len(mesh.points)} nodes, "
          f"{len(mesh.triangles)} triangles; {args.frames} frames; load "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    print(f"{'format':>6} {'s/frame':>9} {'MB/frame':>9} {'MB once':>8}")
    with tempfile.TemporaryDirectory() as tmp:
        for fmt in ("vtu", "xdmf"):
            sec, per, once = measure(fmt, mesh, args.frames, Path(tmp))
            print(f"{fmt:>6} {sec:9.3f} {per / 1e6:9.2f} {once / 1e6:8.2f}")


if __name__ == "__main__":
    main()
