"""Regenerate docs/gallery.md: run every case, analyse and render it, measure the claims.

    python3 docs/make_gallery.py                 # run everything (about 45 min on 2 cores)
    python3 docs/make_gallery.py --reuse         # reuse finished run folders made by this
                                                 # script (runs/NAME/gallery_wall.json)
    python3 docs/make_gallery.py --reuse --only fig4a_pair like_pair   # rerun a few
    python3 docs/make_gallery.py --text-only     # only rewrite gallery.md

For each case ``cases/NAME.toml`` it runs, one at a time and with one thread,

    fem-granular run cases/NAME.toml --overwrite -q      (wall time recorded)
    fem-granular analyze runs/NAME
    fem-granular render runs/NAME -o docs/img/gallery/NAME.png --size 400 -q

and reads ``runs/NAME/analysis.json`` and ``analysis.csv``. The claims table needs a few
numbers that the CLI does not write per frame (the refined distance of a pair at every
frame, the far-field density); they come from ``fem_granular.analysis.analyze_frame`` on
each saved frame, with the same rules. The existence limit of the oscillon in the
far-field density comes from ``fem_granular.oscillon.solve``. Everything written into the
gallery is computed here; nothing is typed in by hand except the prose of NOTES and the
sections between ``<!-- kept by make_gallery.py: NAME -->`` and ``<!-- end kept -->``
(runs made by hand, e.g. the seeded rolls and squares), which are kept as they are.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import re
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RUNS = ROOT / "runs"
IMG = ROOT / "docs" / "img" / "gallery"
OUT = ROOT / "docs" / "gallery.md"
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
       "MKL_NUM_THREADS": "1"}

#: (case, section): the gallery's order.
CASES = [
    ("oscillon_disk", "Single oscillons (Fig. 2)"),
    ("oscillon_square", "Single oscillons (Fig. 2)"),
    ("fig4a_pair", "The paper's L = 40 states (Fig. 4a, b)"),
    ("like_pair", "The paper's L = 40 states (Fig. 4a, b)"),
    ("fig4b_triangle", "The paper's L = 40 states (Fig. 4a, b)"),
    ("four_coordinated", "The paper's L = 40 states (Fig. 4a, b)"),
    ("fig4a_pair_L160", "Bound states in large boxes"),
    ("fig4a_pair_L160_stretched", "Bound states in large boxes"),
    ("fig4a_pair_L160_h05", "Bound states in large boxes"),
    ("like_pair_L160", "Bound states in large boxes"),
    ("like_pair_L160_stretched", "Bound states in large boxes"),
    ("fig4b_triangle_L200", "Bound states in large boxes"),
    ("four_coordinated_L200", "Bound states in large boxes"),
    ("fig4c_worm", "Worm (Fig. 4c)"),
    ("fig4c_worm_long", "Worm (Fig. 4c)"),
    ("fig4d_lattice", "Lattice and spreading (Fig. 4d)"),
    ("fig4d_spread_gc2", "Lattice and spreading (Fig. 4d)"),
    ("fig4d_spread_gc2_1810", "Lattice and spreading (Fig. 4d)"),
    ("rolls", "Rolls and squares"),
    ("squares", "Rolls and squares"),
    ("noise_disk", "Rolls and squares"),
    ("rolls_L120", "Rolls and squares"),
    ("squares_L120", "Rolls and squares"),
]
#: The radial Fig. 2 oscillon (docs/oscillons.md): the first negative and positive lobes of
#: its tail projected on the unstable phase, and the tail exponent p.
LOBE_OPPOSITE, LOBE_LIKE = 12.39, 21.76
TAIL_P = complex(-0.1429102, 0.3391509)
#: |psi| below this counts as far field when the far-field density is read off a frame
#: (the tail of a Fig. 2 oscillon is this small 25 beyond its centre).
FAR_PSI = 0.005


# ----------------------------------------------------------------------------- running


def sh(*args: str) -> None:
    subprocess.run(args, check=True, env=ENV, cwd=ROOT)


def run_case(name: str, reuse: bool) -> dict:
    """Run (or reuse) a case; return its wall-time record."""
    folder = RUNS / name
    record = folder / "gallery_wall.json"
    if reuse and record.is_file() and (folder / "status.json").is_file():
        if json.loads((folder / "status.json").read_text()).get("status") == "completed":
            return {**json.loads(record.read_text()), "reused": True}
    command = f"fem-granular run cases/{name}.toml"
    t0 = time.perf_counter()
    proc = subprocess.run(["fem-granular", "run", f"cases/{name}.toml", "--overwrite", "-q"],
                          env=ENV, cwd=ROOT)
    wall = round(time.perf_counter() - t0, 1)
    rec = {"wall_s": wall, "command": command, "rc": proc.returncode}
    if folder.is_dir():
        record.write_text(json.dumps(rec) + "\n")
    return {**rec, "reused": False}


def analyze_and_render(name: str) -> None:
    sh("fem-granular", "analyze", f"runs/{name}")
    IMG.mkdir(parents=True, exist_ok=True)
    sh("fem-granular", "render", f"runs/{name}", "-o", f"docs/img/gallery/{name}.png",
       "--size", "400", "-q")


# ----------------------------------------------------------------------------- measuring


def read_rows(name: str) -> list[dict]:
    with (RUNS / name / "analysis.csv").open() as fh:
        return list(csv.DictReader(fh))


def num(v: str | float | None) -> float | None:
    return None if v in ("", None) else float(v)


def frame_series(name: str) -> list[dict]:
    """Per frame: t, the oscillons (refined positions), the far-field density.

    Cached in runs/NAME/gallery_series.json, valid while run.pvd is unchanged."""
    folder = RUNS / name
    cache = folder / "gallery_series.json"
    stamp = (folder / "run.pvd").stat().st_mtime_ns
    if cache.is_file():
        data = json.loads(cache.read_text())
        if data.get("stamp") == stamp:
            return data["series"]
    out = _frame_series(name)
    cache.write_text(json.dumps({"stamp": stamp, "series": out}))
    return out


def _frame_series(name: str) -> list[dict]:
    from fem_granular.analysis import analysed_frames

    out = []
    for t, r, psi, rho, sampler in analysed_frames(RUNS / name):
        w = sampler.mass * (np.abs(psi) < FAR_PSI)
        out.append({"t": float(t), "items": r["oscillons"]["items"],
                    "max_abs_psi": r["max_abs_psi"],
                    "far_rho": float(w @ rho / w.sum()) if w.sum() > 0 else None})
    return out


def pair_distance(items: list[dict]) -> float | None:
    if len(items) != 2:
        return None
    a, b = items
    return math.hypot(a["x_fit"] - b["x_fit"], a["y_fit"] - b["y_fit"])


def existence_limit(lo: float = 0.527, hi: float = 0.54, tol: float = 1e-4) -> tuple[float, float]:
    """Bracket of the largest far-field density at which the radial solver finds the Fig. 2
    oscillon (gamma = 1.8, eta = 2.78) from its default start (R = 60, h = 0.2)."""
    from fem_granular import oscillon as osc

    def exists(mu: float) -> bool:
        try:
            osc.solve(replace(osc.FIG2, mu=mu), R=60.0, h=0.2)
            return True
        except Exception:  # noqa: BLE001 - any failure of Newton means "not found here"
            return False

    assert exists(lo) and not exists(hi)
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if exists(mid) else (lo, mid)
    return lo, hi


def theory_numbers() -> dict:
    from fem_granular import amplitude as am
    from fem_granular import oscillon as osc
    from fem_granular.case import load_case
    from fem_granular.theory import supercriticality, threshold

    def lam_kc(p) -> float:
        t = threshold(p)
        a = 1 + p.mu + t.k_c**2
        c = p.omega - p.b * t.k_c**2
        return -a + math.sqrt(max(p.gamma**2 - c**2, 0.0))

    out = {"fig2": {"k_c": threshold(osc.FIG2).k_c, "gamma_c": threshold(osc.FIG2).gamma_c}}
    for name in ("fig4d_lattice", "fig4d_spread_gc2", "fig4d_spread_gc2_1810", "fig4c_worm",
                 "rolls", "squares", "noise_disk", "rolls_L120", "squares_L120"):
        p = load_case(ROOT / "cases" / f"{name}.toml").model
        kinds = am.stable_kinds(supercriticality(p), p.mu, p.alpha / p.beta)
        out[name] = {"gamma": p.gamma, "gamma_c": threshold(p).gamma_c, "k_c": threshold(p).k_c,
                     "epsilon": supercriticality(p), "mu_eta": p.mu * p.alpha / p.beta,
                     "lambda_kc": lam_kc(p), "eq_A": am.region(kinds)}
    return out


# ----------------------------------------------------------------------------- writing


def f(v: float | None, digits: int = 3) -> str:
    return "–" if v is None else f"{v:.{digits}g}" if abs(v) < 1e4 else f"{v:.3e}"


def case_block(name: str, wall: dict) -> str:
    s = json.loads((RUNS / name / "analysis.json").read_text())
    o = s["oscillons"]
    head = []
    for line in (ROOT / "cases" / f"{name}.toml").read_text().splitlines():
        if not line.startswith("#"):
            break
        head.append(line.lstrip("#").strip())
    first = " ".join(head)
    lines = [f"#### `{name}`", "", first, "",
             f"![{name}](img/gallery/{name}.png)", "",
             "```",
             f"fem-granular run cases/{name}.toml",
             f"fem-granular analyze runs/{name}",
             f"fem-granular render runs/{name} -o docs/img/gallery/{name}.png --size 400",
             "```", "",
             "| simulated t | wall (run) | container, nodes | class | oscillons (+/−) | max\\|ψ\\| "
             "| k*/k_c | patterned / active fraction | anisotropy (oscillons / envelope) "
             "| mass drift |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
             f"| {s['t']:g} | {wall['wall_s']:.0f} s | {s['container']}, {s['n_nodes']} "
             f"| {s['classification']} | {o['count']} ({o['n_positive']}/{o['n_negative']}) "
             f"| {s['max_abs_psi']:.4f} | {f(s['spectrum']['k_ratio'])} "
             f"| {s['patterned_fraction']:.2f} / {s['active_fraction']:.2f} "
             f"| {f(o['anisotropy'])} / {f(s['envelope_anisotropy'])} "
             f"| {f(s['max_abs_mass_drift'], 2)} |", ""]
    return "\n".join(lines)


def track_table(series: list[dict], every: int, what: str = "pair") -> str:
    rows = ["| t | oscillons | " + ("refined distance | " if what == "pair" else "")
            + "max\\|ψ\\| | far-field ρ |", "| --- | --- | " + ("--- | " if what == "pair" else "")
            + "--- | --- |"]
    for k, fr in enumerate(series):
        if k % every and k != len(series) - 1:
            continue
        d = pair_distance(fr["items"])
        rows.append(f"| {fr['t']:g} | {len(fr['items'])} | "
                    + (f"{f(d, 4)} | " if what == "pair" else "")
                    + f"{fr['max_abs_psi']:.4f} | {f(fr['far_rho'], 5)} |")
    return "\n".join(rows)


def rate(series: list[dict], t_from: float) -> float | None:
    """Mean rate of change of the pair distance over t >= t_from."""
    pts = [(fr["t"], pair_distance(fr["items"])) for fr in series if fr["t"] >= t_from]
    pts = [(t, d) for t, d in pts if d is not None]
    if len(pts) < 2:
        return None
    t, d = np.array(pts).T
    return float(np.polyfit(t, d, 1)[0])


#: A hand-written section of gallery.md (runs this script does not make): the script writes
#: an empty block of that name where it belongs, and :func:`write_out` moves the block's
#: current text into it.
KEPT = re.compile(r"<!-- kept by make_gallery\.py: (\S+) -->\n.*?<!-- end kept -->\n", re.S)


def kept(name: str) -> str:
    return f"<!-- kept by make_gallery.py: {name} -->\n<!-- end kept -->\n"


def splice(old: str, new: str) -> str:
    """``new`` with every kept block of ``old`` in its place; refuses (SystemExit) if a kept
    block of ``old`` has no place in ``new``, so that no hand-written text is lost."""
    for m in KEPT.finditer(old):
        slot = kept(m.group(1))
        if slot not in new:
            raise SystemExit(f"{OUT}: the kept block {m.group(1)!r} has no place in the new "
                             f"text; add kept({m.group(1)!r}) to compose(). Nothing written.")
        new = new.replace(slot, m.group(0))
    return new


def write_out(text: str) -> None:
    OUT.write_text(splice(OUT.read_text() if OUT.exists() else "", text))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reuse", action="store_true", help="reuse run folders made by this script")
    ap.add_argument("--only", nargs="*", help="run only these cases (others reused)")
    ap.add_argument("--text-only", action="store_true",
                    help="only recompose gallery.md from the existing analyses and images")
    args = ap.parse_args(argv)
    walls = {}
    if args.text_only:
        walls = {n: json.loads((RUNS / n / "gallery_wall.json").read_text()) for n, _ in CASES}
        write_out(write_gallery(walls))
        print(f"wrote {OUT}")
        return 0
    for name, _ in CASES:
        reuse = args.reuse or (args.only is not None and name not in args.only)
        walls[name] = run_case(name, reuse)
        print(f"{name}: {walls[name]}", flush=True)
        if walls[name].get("rc", 0) != 0:
            print(f"{name}: run failed", file=sys.stderr)
            return 1
        analyze_and_render(name)
    write_out(write_gallery(walls))
    big = [p for p in IMG.glob("*.png") if p.stat().st_size > 150_000]
    print(f"wrote {OUT}; images over 150 kB: {big or 'none'}")
    return 0


def write_gallery(walls: dict) -> str:
    """Measure everything the gallery states and compose its text."""
    series = {n: frame_series(n) for n in (
        "fig4a_pair", "like_pair", "fig4b_triangle", "four_coordinated", "fig4a_pair_L160",
        "fig4a_pair_L160_stretched", "fig4a_pair_L160_h05", "like_pair_L160",
        "like_pair_L160_stretched", "fig4b_triangle_L200", "four_coordinated_L200",
        "fig4d_spread_gc2", "fig4d_spread_gc2_1810")}
    rows = {n: read_rows(n) for n, _ in CASES}
    summary = {n: json.loads((RUNS / n / "analysis.json").read_text()) for n, _ in CASES}
    return compose(walls, series, rows, summary, existence_limit(), theory_numbers())



# ----------------------------------------------------------------------------- the text


def _d_at(series: list[dict], t: float) -> float | None:
    for fr in series:
        if abs(fr["t"] - t) < 1e-9:
            return pair_distance(fr["items"])
    return None


def _dists(items: list[dict]) -> list[float]:
    xy = np.array([[o["x_fit"], o["y_fit"]] for o in items])
    return sorted(float(np.linalg.norm(xy[i] - xy[j])) for i in range(len(xy)) for j in range(i))


def _centre_bonds(items: list[dict]) -> list[float]:
    """Distances from the strongest (central, positive) oscillon to the others."""
    c = items[0]
    return [math.hypot(o["x_fit"] - c["x_fit"], o["y_fit"] - c["y_fit"]) for o in items[1:]]


def _count_when_lost(series: list[dict], n0: int) -> float | None:
    for fr in series:
        if len(fr["items"]) < n0:
            return fr["t"]
    return None


def compose(walls: dict, series: dict, rows: dict, summary: dict, limit: tuple[float, float],
            th: dict) -> str:
    """The text of docs/gallery.md from the measurements (prose in NOTES below)."""
    lo, hi = limit
    k_c = th["fig2"]["k_c"]
    lam_c = 2 * math.pi / k_c
    tail_lambda = 2 * math.pi / TAIL_P.imag
    P = series["fig4a_pair_L160"]
    PS = series["fig4a_pair_L160_stretched"]
    PH = series["fig4a_pair_L160_h05"]
    LP = series["like_pair_L160"]
    LS = series["like_pair_L160_stretched"]
    T = series["fig4b_triangle_L200"]
    F = series["four_coordinated_L200"]
    out: list[str] = []
    w = out.append

    def dist_first_last(s: list[dict]) -> tuple[float | None, float | None, float, float]:
        return (pair_distance(s[0]["items"]), pair_distance(s[-1]["items"]), s[0]["t"],
                s[-1]["t"])

    p0, p1, _, pt = dist_first_last(P)
    ps0, ps1, _, pst = dist_first_last(PS)
    l0, l1, _, lt = dist_first_last(LP)
    ls0, ls1, _, lst = dist_first_last(LS)
    t_bonds0, t_bonds1 = _centre_bonds(T[0]["items"]), _centre_bonds(T[-1]["items"])
    f_lost = _count_when_lost(F, len(F[0]["items"]))
    worm, worm_long = summary["fig4c_worm"], summary["fig4c_worm_long"]
    wo = worm_long["oscillons"]

    def act(name: str, t: float) -> tuple[float | None, float | None]:
        for r in rows[name]:
            if abs(float(r["t"]) - t) < 1e-9:
                return num(r["active_fraction"]), num(r["patterned_fraction"])
        return None, None

    def cls(name: str) -> str:
        s = summary[name]
        c = s["directions"]["contrast"]
        return (f"`{s['classification']}` (κ1, κ2, κ3 = {f(c[0], 2)}, {f(c[1], 2)}, "
                f"{f(c[2], 2)}; peak fraction {s['peak_fraction']:.2f})")

    w("# Gallery and measured claims\n")
    w("Every image and number on this page is made by\n\n    python3 docs/make_gallery.py\n")
    w("which runs each case below one at a time with one thread (`fem-granular run`), then "
      "`fem-granular analyze` and `fem-granular render` (the commands are given with each "
      "case), and measures the claims from the saved frames with "
      "`fem_granular.analysis.analyze_frame` (refined oscillon positions, far-field density: "
      "|ψ| < 0.005, mass-weighted mean of ρ). `--reuse` keeps finished run folders that the "
      "script made; a full run takes about 45 min. Wall times are of the whole `fem-granular "
      "run` command (meshing and seeding included) on a 2-core machine shared with another "
      "job, so they are upper bounds. Rules of the analysis: [analysis.md](analysis.md); "
      "the oscillon, its tail and its branch: [oscillons.md](oscillons.md).\n")
    w(NOTES["scales"].format(k_c=k_c, lam_c=lam_c, tail=tail_lambda, lobe=LOBE_OPPOSITE,
                             lobe2=LOBE_LIKE, lo=lo, hi=hi))

    # ------------------------------------------------------------------ claims table
    w("## Measured claims\n")
    w("| claim (paper) | verdict | measured | evidence (case; command) |")
    w("| --- | --- | --- | --- |")
    r_p = rate(P, P[-1]["t"] - 200)
    w(f"| An opposite-phase pair binds at a distance d* | **confirmed** in a large box; in the "
      f"paper's L = 40 the pair stays together but decays | L = 160: d = {f(p0, 4)} at t = 0, "
      f"{f(_d_at(P, 200.0), 4)} at t = 200, {f(p1, 4)} at t = {pt:g} (drift "
      f"{f(r_p, 2)} per unit t over the last 200); seeded 2 wider it returns from "
      f"{f(ps0, 4)} to {f(ps1, 4)} by t = {pst:g}. d* ≈ {f(p1, 3)}: the tail's first "
      f"negative lobe is at {LOBE_OPPOSITE}, the tail wavelength 2π/Im p = {tail_lambda:.1f}, "
      f"2π/k_c = {lam_c:.1f} (d* ≈ 0.6 λ_c) | `fig4a_pair_L160`, "
      f"`fig4a_pair_L160_stretched`; `python3 docs/make_gallery.py` (pair table below) |")
    r_ls, r_ps = rate(LS, LS[-1]["t"] - 200), rate(PS, PS[-1]["t"] - 200)
    w(f"| A like-phase pair binds more weakly, at a larger distance | "
      f"{NOTES['like_verdict']} | L = 160: d = {f(l0, 4)} → {f(l1, 4)} "
      f"(t = {lt:g}); seeded wider, {f(ls0, 4)} → {f(ls1, 4)} by t = {lst:g}: "
      f"{f(l1, 3)} < d*_like < {f(ls1, 3)} (first positive lobe of the tail: {LOBE_LIKE}). "
      f"Return speed when seeded 2 beyond the lobe, over the last t = 200: like "
      f"{f(r_ls, 2)}, opposite {f(r_ps, 2)} per unit t | `like_pair_L160`, "
      f"`like_pair_L160_stretched`, `fig4a_pair_L160_stretched` |")
    w(f"| Bound states with coordination above three are unstable | {NOTES['coord_verdict']} "
      f"| 1 + 3 (L = 200): all 4 kept to t = {T[-1]['t']:g}, bonds "
      f"{f(min(t_bonds0), 4)}–{f(max(t_bonds0), 4)} → {f(min(t_bonds1), 4)}–"
      f"{f(max(t_bonds1), 4)}; 1 + 4 (L = 200): "
      + (f"lost an oscillon at t = {f_lost:g}, {len(F[-1]['items'])} left at "
         f"t = {F[-1]['t']:g}" if f_lost is not None else
         f"all 5 kept to t = {F[-1]['t']:g}, bonds {f(min(_centre_bonds(F[-1]['items'])), 4)}"
         f"–{f(max(_centre_bonds(F[-1]['items'])), 4)}")
      + " | `fig4b_triangle_L200`, `four_coordinated_L200` |")
    w(f"| A worm is a chain, not an isotropic cloud | {NOTES['worm_verdict']} | t = "
      f"{worm_long['t']:g}: {wo['count']} oscillons, mean coordination "
      f"{f(wo['mean_coordination'])}, max {wo['max_coordination']}; principal-axes ratio "
      f"{f(wo['anisotropy'])} (envelope {f(worm_long['envelope_anisotropy'])}); at t = "
      f"{worm['t']:g}: {worm['oscillons']['count']} oscillons, mean coordination "
      f"{f(worm['oscillons']['mean_coordination'])} | `fig4c_worm`, `fig4c_worm_long`; "
      f"`fem-granular analyze runs/fig4c_worm_long` (`mean_coordination`, `anisotropy`) |")
    sp_last = rows["fig4d_spread_gc2"][-1]
    sp2_last = rows["fig4d_spread_gc2_1810"][-1]
    lat_full = next((float(r["t"]) for r in rows["fig4d_lattice"]
                     if num(r["active_fraction"]) is not None
                     and num(r["active_fraction"]) > 0.99), None)
    w(f"| Just above γ_c2 the oscillons do not fill the container even after long times | "
      f"{NOTES['spread_verdict']} | γ = {th['fig4d_spread_gc2']['gamma']} (between γ_c2 = "
      f"1.8043 and γ_c = {th['fig4d_spread_gc2']['gamma_c']:.4f}): active fraction "
      f"{f(num(sp_last['active_fraction']), 2)} ({sp_last['n_oscillons']} oscillon) at t = "
      f"{float(sp_last['t']):g}; γ = {th['fig4d_spread_gc2_1810']['gamma']}: "
      f"{f(num(sp2_last['active_fraction']), 2)} ({sp2_last['n_oscillons']} oscillons) at "
      f"t = {float(sp2_last['t']):g} (table below). At the paper's printed Fig. 4d "
      f"values γ = 1.84 > γ_c = "
      f"{th['fig4d_lattice']['gamma_c']:.4f}: the flat state is unstable (λ(k_c) = "
      f"{th['fig4d_lattice']['lambda_kc']:.3f}) and the pattern fills the box (active "
      f"fraction 1 from t = {f(lat_full)}) | `fig4d_spread_gc2`, `fig4d_spread_gc2_1810`, "
      f"`fig4d_lattice`; "
      f"`fem-granular analyze` (`active_fraction` in analysis.csv) |")
    w(f"| Rolls for μη < 1, squares for μη > 1 (near onset) | {NOTES['rs_verdict']} | "
      f"ε = {th['rolls_L120']['epsilon']:.3f}, L = 120: μη = "
      f"{th['rolls_L120']['mu_eta']:.2f} gives {cls('rolls_L120')}; μη = "
      f"{th['squares_L120']['mu_eta']:.3f} gives {cls('squares_L120')}. At ε = "
      f"{th['squares']['epsilon']:.3f} and {th['rolls']['epsilon']:.3f} (L = 60), where "
      f"Eq. (A) predicts rolls for both μη: `squares` → {cls('squares')}, `rolls` → "
      f"{cls('rolls')} | `rolls_L120`, `squares_L120`, `rolls`, `squares` |")
    w("")
    w(NOTES["claims_after"])

    # ------------------------------------------------------------------ mass
    w("## Why the paper's L = 40 states decay\n")
    w(NOTES["mass"].format(lo=lo, hi=hi, slope=(1.8 - 1.797248651) / (lo - 0.527)))
    w("| case | area | oscillons at t = 0 | 0.527 + 24.12 n / A | far-field ρ at t = 0 → end "
      "| oscillons at the end | max\\|ψ\\| at t = 0 → end |")
    w("| --- | --- | --- | --- | --- | --- | --- |")
    for name in ("fig4a_pair", "like_pair", "fig4b_triangle", "four_coordinated",
                 "fig4a_pair_L160", "like_pair_L160", "fig4b_triangle_L200",
                 "four_coordinated_L200"):
        s = series[name]
        n0 = len(s[0]["items"])
        area = summary[name]["mass"] / 0.527   # every case here has mean density 0.527
        w(f"| `{name}` | {area:.0f} | {n0} | {0.527 + 24.12 * n0 / area:.4f} | "
          f"{f(s[0]['far_rho'], 5)} → {f(s[-1]['far_rho'], 5)} | {len(s[-1]['items'])} "
          f"(t = {s[-1]['t']:g}) | {s[0]['max_abs_psi']:.3f} → {s[-1]['max_abs_psi']:.3f} |")
    w("")

    w(kept("far-field"))

    # ------------------------------------------------------------------ pairs
    w("## Pairs: distance against time\n")
    w(NOTES["pairs"])
    for name, label in (("fig4a_pair_L160", "opposite pair, L = 160, seeded 12 apart"),
                        ("fig4a_pair_L160_stretched", "opposite pair, L = 160, seeded 14.4 apart"),
                        ("like_pair_L160", "like pair, L = 160, seeded 21.8 apart"),
                        ("like_pair_L160_stretched", "like pair, L = 160, seeded 23.8 apart"),
                        ("fig4a_pair", "opposite pair, the paper's L = 40"),
                        ("like_pair", "like pair, 60 x 40 box")):
        s = series[name]
        w(f"**{label}** (`{name}`):\n")
        w(track_table(s, max(1, (len(s) - 1) // 8)))
        w("")
    hp = [(fr["t"], pair_distance(fr["items"]), fr["max_abs_psi"]) for fr in PH]
    coarse = {fr["t"]: (pair_distance(fr["items"]), fr["max_abs_psi"]) for fr in P}
    w("**Resolution** (`fig4a_pair_L160_h05`, the same run on P1 at h = 0.5, against the "
      "shipped P3 at h = 3):\n")
    w("| t | d (P3, h = 3) | d (P1, h = 0.5) | max\\|ψ\\| (P3, h = 3) "
      "| max\\|ψ\\| (P1, h = 0.5) |")
    w("| --- | --- | --- | --- | --- |")
    for t, d, a in hp[:: max(1, (len(hp) - 1) // 5)]:
        if t in coarse:
            w(f"| {t:g} | {f(coarse[t][0], 4)} | {f(d, 4)} | {coarse[t][1]:.4f} | {a:.4f} |")
    w("")
    w(NOTES["resolution"])

    # ------------------------------------------------------------------ clusters
    w(kept("pair-law"))
    w("## Triangle and four-coordinated state in large boxes\n")
    for name in ("fig4b_triangle_L200", "four_coordinated_L200"):
        s = series[name]
        w(f"**`{name}`**: distances from the central oscillon, and the oscillon count\n")
        w("| t | oscillons | bonds to the centre | max\\|ψ\\| |")
        w("| --- | --- | --- | --- |")
        for fr in s[:: max(1, (len(s) - 1) // 8)] + ([s[-1]] if (len(s) - 1) % 8 else []):
            b = _centre_bonds(fr["items"]) if len(fr["items"]) > 1 else []
            w(f"| {fr['t']:g} | {len(fr['items'])} | "
              f"{', '.join(f'{x:.2f}' for x in sorted(b))} | {fr['max_abs_psi']:.4f} |")
        w("")
    w(NOTES["clusters"])

    # ------------------------------------------------------------------ worm
    w("## Worm: a chain\n")
    lat = summary["fig4d_lattice"]
    w("`fig4c_worm_long` (the same run as `fig4c_worm`, to t = 3000). For comparison, the "
      "cellular pattern of `fig4d_lattice` at its last frame: mean coordination "
      f"{f(lat['oscillons']['mean_coordination'])}, principal-axes ratio "
      f"{f(lat['oscillons']['anisotropy'])}, stripe coherence {f(lat['stripe_coherence'], 2)}."
      "\n")
    w("| t | oscillons | mean coordination | max coordination | principal-axes ratio | "
      "envelope ratio | stripe coherence | active fraction |")
    w("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in rows["fig4c_worm_long"][:: 10] + rows["fig4c_worm_long"][-1:]:
        w(f"| {float(r['t']):g} | {r['n_oscillons']} | {f(num(r['mean_coordination']))} | "
          f"{r['max_coordination']} | {f(num(r['anisotropy']))} | "
          f"{f(num(r['envelope_anisotropy']))} | {f(num(r['stripe_coherence']), 2)} | "
          f"{f(num(r['active_fraction']), 2)} |")
    w("")
    w(NOTES["worm"])

    # ------------------------------------------------------------------ spreading
    w("## Filling the container: area fraction against time\n")
    w("Active fraction (area where the local r.m.s. of ψ exceeds 0.1), oscillon count and "
      "far-field density; γ = 1.807 and 1.810 lie between γ_c2 = 1.8043 and γ_c = 1.8130 "
      "(μ = 0.527), γ = 1.84 is the paper's printed Fig. 4d value (μ = 0.52, γ_c = "
      f"{th['fig4d_lattice']['gamma_c']:.4f}).\n")
    w("| t | γ = 1.807: active | oscillons | far-field ρ | γ = 1.810: active | oscillons "
      "| far-field ρ | γ = 1.84: active | oscillons |")
    w("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    cols = []
    for name in ("fig4d_spread_gc2", "fig4d_spread_gc2_1810", "fig4d_lattice"):
        by_t = {float(r["t"]): r for r in rows[name]}
        far = {fr["t"]: fr["far_rho"] for fr in series.get(name, [])}
        cols.append((by_t, far))
    times = sorted(cols[1][0])
    for t in times[:: 2] + ([times[-1]] if (len(times) - 1) % 2 else []):
        cells = []
        for c, (by_t, far) in enumerate(cols):
            r = by_t.get(t)
            if r is None:
                cells += ["–", "–"] + (["–"] if c < 2 else [])
                continue
            cells += [f(num(r["active_fraction"]), 2), r["n_oscillons"]]
            if c < 2:
                cells.append(f(far.get(t), 5))
        w(f"| {t:g} | " + " | ".join(str(x) for x in cells) + " |")
    w("")
    w(NOTES["spread"])

    # ------------------------------------------------------------------ rolls / squares
    w("## Rolls and squares\n")
    w("| case | L | μη | ε | Eq. (A) predicts | measured class | k*/k_c |")
    w("| --- | --- | --- | --- | --- | --- | --- |")
    for name in ("rolls_L120", "squares_L120", "rolls", "squares", "noise_disk"):
        t_ = th[name]
        s = summary[name]
        w(f"| `{name}` | {s['container']} | {t_['mu_eta']:.3f} | {t_['epsilon']:.4f} | "
          f"{t_['eq_A']} | {cls(name)} | {f(s['spectrum']['k_ratio'])} |")
    w("")
    w(NOTES["rs"])
    w(kept("seeded"))
    w(kept("orders"))

    # ------------------------------------------------------------------ gallery
    w("## The cases\n")
    section = None
    for name, sec in CASES:
        if sec != section:
            w(f"### {sec}\n")
            section = sec
        w(case_block(name, walls[name]))
    total = sum(v["wall_s"] for v in walls.values())
    w(f"Total wall time of the runs: {total / 60:.1f} min.\n")
    w(NOTES["tests"])
    return "\n".join(out) + "\n"


NOTES = {
    "scales": (
        "Scales at the Fig. 2 parameters (γ = 1.8, μ = 0.527, b = 2, ω = α = 1, η = 2.78): "
        "k_c = {k_c:.4f}, λ_c = 2π/k_c = {lam_c:.1f}. The oscillon's tail decays as "
        "e^(Re p r) with p = −0.1429 + 0.3392i (docs/oscillons.md): decay length 7.0, tail "
        "wavelength 2π/Im p = {tail:.1f}. Its tail, projected on the unstable phase, has its "
        "first negative lobe at r = {lobe} and its first positive one at r = {lobe2}: where "
        "an opposite-phase and a like-phase partner can sit. At γ = 1.8 the radial solver "
        "finds the oscillon only while its far-field density is below ρ_lim = {lo:.5f} "
        "(none at {hi:.5f}; bisection in this script).\n"),
    "like_verdict": (
        "**confirmed** in a large box: bound, at a larger distance, and more weakly (the "
        "distance is approached from both sides, several times more slowly than the "
        "opposite pair's)"),
    "coord_verdict": (
        "**not confirmed** (to t = 1600): in a large box the 1 + 4 state keeps all five "
        "oscillons and its amplitude; it only lengthens its bonds, more slowly as it goes. In "
        "L = 40 it does come apart, but so does the 1 + 3 triangle, for the mass reason "
        "below, so L = 40 cannot tell coordination 3 from 4"),
    "worm_verdict": (
        "**confirmed by the picture, not by a single number**: it grows as three arms (a "
        "Y), each one stripe wide; so the principal-axes ratio of all the oscillons stays "
        "near 1 and would call it isotropic. The mean coordination ≈ 2 is a chain's, but a "
        "disordered lattice gives nearly as little (1.8), since each stripe holds one or "
        "two |ψ| maxima; the stripe coherence (0.8 against 0.3) separates it from the "
        "lattice but measures stripes, not chains"),
    "spread_verdict": (
        "**confirmed that it does not fill**, but not as a lattice: between γ_c2 and γ_c a "
        "seeded oscillon never splits; it widens slowly while its growing deficit lifts the "
        "far field (with fixed mass the branch has no upper fold, docs/oscillons.md §3). At "
        "the printed Fig. 4d parameters the claim cannot hold: γ > γ_c there"),
    "rs_verdict": (
        "**rolls side confirmed** (stripes, though a labyrinth, not one orientation); "
        "**squares side not confirmed**: spots, but a disordered gas of oscillons, not a "
        "square lattice"),
    "claims_after": (
        "The verdicts are read off the tables below; the prose was written for the runs of "
        "the date of the last commit of this file, and every number is recomputed by the "
        "script. \"Large box\": the paper's L = 40 cannot hold these states at all with "
        "no-flux walls and conserved mass (next section).\n"),
    "mass": (
        "The mean density μ is set by the initial state and conserved (the runs hold it to "
        "~1e-13). An oscillon lacks m = −24.12 of mass against a flat layer at its far-field "
        "density (docs/oscillons.md), so n oscillons in an area A hold the far field at about "
        "μ + 24.12 n/A. At γ = 1.8 the oscillon exists only for a far field below "
        "ρ_lim ≈ {lo:.4f}: the fold of the branch in ρ0 at fixed γ, the same fold as "
        "γ = γ_c1(ρ0), with dγ_c1/dρ0 ≈ (1.8 − 1.79725)/(ρ_lim − 0.527) ≈ {slope:.2f} (the linear "
        "threshold moves with dγ_c/dρ0 = b/√(1 + b²) = 0.894). The window is narrow: γ = 1.8 "
        "is only 0.0028 above γ_c1 = 1.79725. In the paper's L = 40 (A = 1600) one oscillon "
        "lifts the far field by 0.015, four by 0.06, so every multi-oscillon state there "
        "sits outside the window: the pair weakens without end (its max|ψ| falls by a "
        "quarter over t = 400), and the triangle and the 1 + 4 state lose their outer "
        "oscillons (the amplitudes and the far field fall together as the deficits shrink). "
        "The 160 × 160 and 200 × 200 boxes keep the far field below ρ_lim with the same "
        "mean density μ = 0.527, and there the states keep their amplitude. The paper does "
        "not say how its mean density was held; its L = 40 states are steady only if the "
        "far field stays at μ (an open layer, or a much larger container). With no-flux walls "
        "and conserved mass, as here, the paper's L = 40 states do not survive.\n"),
    "pairs": (
        "Distances between the refined positions (`x_fit`, `y_fit`, analysis.md); they "
        "start off the seeded distance because each seed's peak is pushed by the partner's "
        "tail. The opposite pair seeded at the lobe and the one seeded 2 wider both move "
        "inwards: the bond is at or below the lower of the two final distances (not "
        "bracketed from below). The like pair seeded at its lobe moves out and the one "
        "seeded 2 wider moves in: its binding distance is bracketed between their final "
        "distances, and the return is several times slower than the opposite pair's. "
        "All motions are slow (10⁻³ per unit time or less): these are weak, tail-mediated "
        "bonds, and the far-field density relaxes over the box on a diffusive time "
        "L²/β ~ 10⁴.\n"),
    "resolution": (
        "P3 at h = 3 against P1 at h = 0.5: the pair's distance agrees to about 0.01 over t = "
        "200 and the peak of |ψ| to 1e-4 (0.55069 against 0.5508 at t = 200; the table's max|ψ| "
        "is the largest dof value, which at P3 h = 3 lies 1.3e-3 below the peak), well below "
        "the effects measured here (a dof spacing of 1 against a core half-width 5.4 and λ_c = "
        "20.4); both are within 0.015 in d of P3 at h = 2 (section Element order and mesh "
        "of the cases).\n"),
    "clusters": (
        "Both clusters keep every oscillon and their amplitudes; both expand from the seeded "
        "12 (refined 12.3-12.6 at t = 0) at a decreasing rate, the 1 + 4 state to a longer "
        "bond than the 1 + 3 triangle, whose bond in turn is longer than the pair's. The "
        "diagonal distance of the 1 + 4 state (√2 times its bond) approaches the like-pair "
        "distance 22-23: the four like-phase outer oscillons push each other apart and "
        "stretch their bonds to the centre. Whether the 1 + 4 state comes apart much later "
        "we cannot say; up to t = 1600 it shows no sign of it.\n"),
    "worm": (
        "The worm grows from one oscillon: it splits along a line, then branches into three "
        "arms that lengthen at a roughly constant rate until they meet the walls (t ≈ 3000); "
        "each arm is a chain of alternating elongated oscillons (stripe segments, "
        "`stripe_coherence` 0.8). This is below threshold (γ = 2.245 < γ_c = 2.2584), so the "
        "rest of the box stays flat.\n"),
    "spread": (
        "At γ = 1.807 and 1.810 the one seeded oscillon never splits and the box stays "
        "almost flat: the oscillon's core widens into the plateau state of the upper branch "
        "(max|ψ| falls slowly) and its growing deficit lifts the far-field density, which "
        "raises γ_c2 with it, so the widening slows down (active fraction +0.003 per 1000 at "
        "the end). At the paper's printed Fig. 4d values (`fig4d_lattice`) the flat state is "
        "linearly unstable, γ = 1.84 > γ_c = 1.8067 (growth rate 0.037 at k_c): the pattern "
        "grows out from the seed and from the walls and fills the box by t ≈ 300 (active "
        "fraction 1); it ends as a cellular pattern of spots around a central target "
        "(`patterned_fraction` 0.15 there only because the central target is much stronger "
        "than the rest, analysis.md).\n"),
    "rs": (
        "Both 120 × 120 runs start from the same noise at ε = 0.019. On the μη < 1 side the "
        "state is a labyrinth of curved rolls with defects, still coarsening at t = 1500: "
        "stripes (coherence 0.57) with no single orientation: `rolls` by the stripe "
        "coherence, though the direction sectors see no orientation. On the μη > 1 side "
        "there are no squares: the pattern breaks into a disordered gas of isolated "
        "oscillons of both polarities filling the box (active fraction 0.99: `disordered`), "
        "with an amplitude 0.59 far above the weakly nonlinear one (the rolls side saturates "
        "at 0.26): the drift's destabilising term wins before squares form. At the larger ε "
        "of the 60 × 60 cases Eq. (A) predicts rolls for both μη; the μη = 1.465 runs give "
        "spots (`squares`: coherence 0.20, and the noise disk, both `disordered`), so "
        "Eq. (A) fails there too.\n"),
    "tests": (
        "## Tests\n\n"
        "`tests/test_pattern_runs.py` runs short real cases and checks them against theory "
        "(about 15 s in the default suite): noise at γ = 1.8 decays within the linear "
        "bound max_k ‖exp(J(k²)t)‖ (10 % slack); the paper's L = 40 pair keeps its distance "
        "within 1.0 (a fifth of the lobe's half-width) over t = 100; the paper's L = 40 "
        "triangle must lose oscillons by t = 400 (its far field is above ρ_lim). Slow "
        "(`-m slow`, 72 s): the L = 160 pair stays within 1.0 of the lobe and keeps its "
        "amplitude to 5 % over t = 400. `tests/test_cases.py` builds and steps every case "
        "(the large boxes at a coarser h by default, at their own h under `-m slow`).\n"),
}


if __name__ == "__main__":
    raise SystemExit(main())
