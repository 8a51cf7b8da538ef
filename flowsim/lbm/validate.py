"""``flowsim validate CASE [--json] [options]``: LBM validation cases.

Cases
-----
cavity         lid-driven cavity vs Ghia et al. 1982 (``--re 100|1000``)
poiseuille     body-force channel vs the parabolic profile
shear-wave     decay of a shear wave vs exp(-nu k^2 t)
ground-effect  hovering P600 (four BEM actuator disks + body) over a floor:
               T_IGE / T_OGE at equal rotor speed vs Cheeseman-Bennett and
               Sanchez-Cuevas; hover induced velocity vs momentum theory
ceiling        the same under a ceiling (thrust ratio vs depth below it)
duct           the same inside the round pipe of the ``duct`` scene

The flowsim CLI passes the words after ``validate`` to :func:`main`;
``python -m flowsim.lbm.validate CASE ...`` does the same. Exit status: 0 when
the case meets its target, 1 when it does not, 2 for a bad command line.
Progress goes to stderr; ``--json`` prints one JSON object on stdout.
"""
from __future__ import annotations

import argparse
import json
import math
import sys

from . import cases2d, cases3d


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if v <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {v}")
    return v


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (v > 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text}")
    return v


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="flowsim validate",
        description="Run an LBM validation case and compare it with its reference.",
    )
    sub = p.add_subparsers(dest="case", metavar="CASE", required=True)

    def common(sp: argparse.ArgumentParser) -> None:
        sp.add_argument("--json", action="store_true", help="print the result as one JSON object")
        sp.add_argument("--quiet", action="store_true", help="no progress on stderr")

    c = sub.add_parser("cavity", help="lid-driven cavity vs Ghia et al. 1982")
    c.add_argument("--re", type=_positive_float, default=100.0, help="Reynolds number (100 or 1000 have references)")
    c.add_argument("--n", type=_positive_int, default=None,
                   help="cells per side (default 129 for Re <= 100, 193 above; see flowsim.lbm.cases2d.cavity)")
    c.add_argument("--u-lid", type=_positive_float, default=0.1, help="lid speed, lattice units (default 0.1)")
    g = c.add_mutually_exclusive_group()
    g.add_argument("--steps", type=_positive_int, default=None, help="run exactly this many steps")
    g.add_argument("--tol", type=_positive_float, default=1e-5,
                   help="stop when max |du|/u_lid per lid transit falls below this (default 1e-5)")
    common(c)

    c = sub.add_parser("poiseuille", help="body-force channel vs u = G y (H-y) / (2 nu)")
    c.add_argument("--n", type=_positive_int, default=32, help="cells across the channel (default 32)")
    c.add_argument("--tau", type=_positive_float, default=0.8, help="BGK relaxation time (default 0.8)")
    c.add_argument("--steps", type=_positive_int, default=None, help="steps (default 8 viscous times)")
    common(c)

    c = sub.add_parser("shear-wave", help="shear-wave decay vs exp(-nu k^2 t)")
    c.add_argument("--n", type=_positive_int, default=64, help="box side in cells (default 64)")
    c.add_argument("--nu", type=_positive_float, default=0.02, help="lattice viscosity (default 0.02)")
    common(c)

    cases3d.add_parsers(sub, common, _positive_float, _positive_int)
    return p


def _report(res: dict, as_json: bool) -> None:
    if as_json:
        print(json.dumps(res, indent=None, sort_keys=False))
        return
    for k, v in res.items():
        if isinstance(v, float):
            v = f"{v:.6g}"
        elif isinstance(v, list):
            v = ", ".join(f"{x:.4g}" if isinstance(x, float) else str(x) for x in v)
        print(f"{k:>24}: {v}")


def main(argv: list[str] | None = None) -> int:
    p = _parser()
    try:
        args = p.parse_args(argv)
    except SystemExit as exc:  # argparse exits 2 on errors, 0 on --help
        return int(exc.code or 0)
    progress = cases2d.Progress(args.case, enabled=not args.quiet)
    try:
        if args.case == "cavity":
            n = args.n or (129 if args.re <= 100 else 193)
            res = cases2d.cavity(args.re, n, u_lid=args.u_lid, tol=args.tol, steps=args.steps,
                                 progress=progress)
            ok = res.get("passed", True)
        elif args.case == "poiseuille":
            res = cases2d.poiseuille(args.n, tau=args.tau, steps=args.steps)
            res["target"] = 0.01
            ok = res["max_rel_error"] <= res["target"]
        elif args.case == "shear-wave":
            res = cases2d.shear_wave(args.n, nu=args.nu)
            res["target"] = 0.01
            ok = res["rel_error_nu"] <= res["target"]
        else:
            res, ok = cases3d.run(args, progress)
    except (ValueError, FloatingPointError) as exc:
        print(f"flowsim validate {args.case}: {exc}", file=sys.stderr)
        return 2 if isinstance(exc, ValueError) else 1
    res["passed"] = bool(ok)
    _report(res, args.json)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
