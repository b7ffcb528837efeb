"""``theory`` and ``phase-diagram``: the linear theory of a case
(:func:`fem_granular.theory.summary`) and Fig. 1 from Eq. (A)
(:func:`fem_granular.amplitude.phase_diagram`, with the stable oscillons of
:func:`fem_granular.oscillon.stable_points`)."""

from __future__ import annotations

import argparse

from ..errors import InputError
from .common import (
    Stages,
    case_from,
    figure_file,
    figure_output,
    print_json,
    quiet_option,
    set_option,
    table_file,
)


def _cmd_theory(args: argparse.Namespace) -> int:
    import dataclasses

    from ..theory import summary

    case = case_from(args, run_folder=True)
    if args.json:
        model = {k: v for k, v in dataclasses.asdict(case.model).items() if k != "given_eta"}
        print_json({"case": case.source, "model": model | {"eta": case.model.eta},
                    **summary(case.model)})
        return 0
    for key, value in summary(case.model).items():
        print(f"{key:>18}: {value:.6g}" if isinstance(value, float) else f"{key:>18}: {value}")
    return 0


def _cmd_phase_diagram(args: argparse.Namespace) -> int:
    from .. import amplitude, oscillon

    if not args.kappa > 0:
        raise InputError(f"--kappa {args.kappa:g}: the quintic coefficient of Eq. (A) must be "
                         f"positive: {amplitude.PRINTED:g} as printed (the paper's Fig. 1) or "
                         f"{amplitude.DENSITY:g}, the density's own (docs/model.md).")
    name = "fig1.png" if args.kappa == amplitude.PRINTED else f"fig1_kappa{args.kappa:g}.png"
    output, table = figure_file(args.output, name), table_file(args.table)
    stage = Stages(args, 2 if args.no_oscillons else 3)
    stage("the regions of Eq. (A), point by point")
    diagram = amplitude.phase_diagram(mu=args.mu, kappa=args.kappa,
                                      eps_range=(-0.05, args.eps_max))
    dots = []
    if not args.no_oscillons:
        stage("the stable oscillons for the dots (the Fig. 3 branch and its spectra)")
        dots = oscillon.stable_points()
    stage(f"drawing {output.path}")
    output.write_with(lambda p: amplitude.plot_phase_diagram(
        diagram, p, [(d["mu_eta"], d["eps"], d["label"]) for d in dots]))
    if table:
        table.write_with(lambda p: oscillon.write_csv(diagram.table(), p))
    stage.finish()
    for d in dots:
        print(f"stable oscillon ({d['label']}): gamma = {d['gamma']:.5f}, mu eta = "
              f"{d['mu_eta']:.4f}, eps = {d['eps']:.5f}, lambda = {d['lambda']:.2e}")
    print(output.path)
    return 0


def add_theory(sub: argparse._SubParsersAction) -> None:
    """``fem-granular theory``: its options."""
    t = sub.add_parser("theory", help="print the linear theory (k_c, gamma_c, epsilon) of a "
                       "case or a run")
    t.add_argument("case", help="TOML case file, or a run folder (its case.toml)")
    set_option(t)
    t.add_argument("--json", action="store_true", help="print one JSON object instead")
    t.set_defaults(func=_cmd_theory)


def add_phase_diagram(sub: argparse._SubParsersAction) -> None:
    """``fem-granular phase-diagram``: its options."""
    a = sub.add_parser("phase-diagram", help="Fig. 1: rolls and squares from Eq. (A), with "
                       "stable oscillons")
    figure_output(a, "fig1.png")
    a.add_argument("--table", help="also write the region of every grid point as CSV (in an "
                   "existing folder; an earlier table is replaced)")
    a.add_argument("--mu", type=float, default=0.527, help="fixed mu; eta varies (default 0.527)")
    a.add_argument("--no-oscillons", action="store_true", help="skip the oscillon dots")
    a.add_argument("--kappa", type=float, default=2.0, help="quintic coefficient of Eq. (A), "
                   "-d(XY + kappa Y^2): 2 as printed (default, the paper's Fig. 1; figure "
                   "fig1.png) or 0.5, the density's own (docs/model.md; fig1_kappa0.5.png)")
    a.add_argument("--eps-max", type=float, default=0.06, help="top of the epsilon axis "
                   "(default 0.06; the kappa = 0.5 bistable band lies at 0.10-0.17)")
    quiet_option(a)
    a.set_defaults(func=_cmd_phase_diagram)
