"""``prc-sitl``: the companion flown against flowsim on one host.

    prc-sitl demo [--predictor prc] [--duration 60] [--json]

``demo`` starts flowsim on loopback, flies a training flight, then the
held-out test trajectory without and with the feedforward, and prints the
comparison.
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from companion.cli import PREDICTORS as BOARD_PREDICTORS, positive_float, setup_logging
from flightcore.scenes import SCENES

PREDICTORS = BOARD_PREDICTORS + ["oracle"]


def _scene_change(text: str) -> tuple[float, str]:
    t, sep, name = text.partition(":")
    try:
        t_s = float(t)
    except ValueError:
        t_s = math.nan
    if not sep or not math.isfinite(t_s) or t_s <= 0 or name not in SCENES:
        raise argparse.ArgumentTypeError(f"expected T:SCENE with T > 0 s and SCENE one of {', '.join(SCENES)}, "
                                         f"got {text!r}")
    return t_s, name


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="prc-sitl", description="the companion flown against flowsim on one host")
    ap.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    sub = ap.add_subparsers(dest="cmd", required=True)

    d = sub.add_parser("demo", help="start flowsim, fly without then with the feedforward, print the comparison")
    d.add_argument("--scene", default="confined", choices=sorted(SCENES))
    d.add_argument("--duration", type=positive_float, default=60.0, metavar="S", help="trajectory length per flight (default 60 s)")
    d.add_argument("--trajectory", default="multisine", choices=["multisine", "random"])
    d.add_argument("--predictor", default="prc", choices=PREDICTORS,
                   help="feedforward source for the second flight (default prc; oracle = flowsim's truth, evaluation only)")
    d.add_argument("--seed", type=int, default=0,
                   help="seed of the test flights: their trajectory (the multisine's phases; 0: the paper's) "
                        "and their unsteady flow (default 0)")
    d.add_argument("--train-trajectory", default="random", choices=["multisine", "random"],
                   help="trajectory of the training flight (default random: it moves the thrust enough to "
                        "identify the motors' lag and spans the climb rates the test flies)")
    d.add_argument("--train-seed", type=int, default=None, help="seed of the training flight (default: --seed + 1)")
    d.add_argument("--no-refit", action="store_true",
                   help="keep the readout fitted on the training flight (default: refit it every 10 s in flight)")
    d.add_argument("--cold-start", action="store_true",
                   help="no training flight: the feedforward flight starts with no readout and learns it in flight "
                        "(as the daemon does without a model); the JSON gains first_accepted_refit_after_tracking_s")
    d.add_argument("--no-offset-tracker", action="store_true",
                   help="between refits, do not add the prediction's recent mean error (the offset tracker)")
    d.add_argument("--no-tracker", action="store_true",
                   help="between refits, keep the readout's weights still (no per-tick tracker)")
    d.add_argument("--scene-change", type=_scene_change, default=None, metavar="T:SCENE",
                   help="switch flowsim to SCENE at vehicle time T s (since flowsim's start) in the test flights; "
                        "the JSON gains scene_change (recovery_s, first_accepted_refit_after_change_s, ...)")
    d.add_argument("--out", type=Path, default=Path("demo-out"), help="where datasets and logs go (default ./demo-out)")
    d.add_argument("--residual", default=None, choices=["reduced", "analytic", "none"],
                   help="flowsim's residual model for both flights (default: flowsim's, the reduced LBM model)")
    d.add_argument("--reduced-model", type=Path, default=None, metavar="FILE",
                   help="reduced residual file for flowsim to fly (python -m flowsim.lbm.derive --out FILE; "
                        "default: the shipped one)")
    d.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    d.add_argument("--plot", action="store_true",
                   help="write demo.png (default: written whenever the plots extra, matplotlib, is installed)")

    return ap


def _cmd_demo(args) -> int:
    if args.plot:  # refuse now, in one line naming the extra, not after the flights
        from flightcore.extras import MissingExtraError
        from harness.plots import require_pyplot

        try:
            require_pyplot()
        except MissingExtraError as exc:
            print(f"prc-sitl demo: --plot: {exc}", file=sys.stderr)
            return 2
    from harness.demo import print_result, run_demo

    flowsim_args = []
    if args.residual is not None:
        flowsim_args += ["--residual", args.residual]
    if args.reduced_model is not None:
        if args.residual not in (None, "reduced"):
            print(f"prc-sitl demo: --reduced-model is a file for --residual reduced, not {args.residual}",
                  file=sys.stderr)
            return 2
        from flowsim.lbm.reduced import ReducedModelFileError, load_tables

        try:  # refuse now, not after flowsim has refused it under a waiting flight
            load_tables(args.reduced_model)
        except ReducedModelFileError as exc:
            print(f"prc-sitl demo: --reduced-model: {exc}", file=sys.stderr)
            return 2
        flowsim_args += ["--reduced-model", str(args.reduced_model.resolve())]
    try:
        res = run_demo(args.scene, args.duration, args.predictor, args.seed, args.out, args.trajectory,
                       quiet=args.json, refit=not args.no_refit, flowsim_args=flowsim_args,
                       train_trajectory=args.train_trajectory, train_seed=args.train_seed,
                       scene_change=args.scene_change, offset_tracker=not args.no_offset_tracker,
                       cold_start=args.cold_start, refit_kw={"track_s": 0.0} if args.no_tracker else None)
    except ValueError as exc:  # a scene change with no common band, a training flight equal to the test
        print(f"prc-sitl demo: {exc}", file=sys.stderr)
        return 2
    except RuntimeError as exc:  # a flight that did not complete, or a flowsim that would not start
        print(f"\nprc-sitl demo: {exc}", file=sys.stderr)
        return 1
    from harness.plots import have_matplotlib, plot_demo

    if args.plot or have_matplotlib():
        res["plot"] = str(plot_demo(res, args.out / "demo.png"))
    print_result(res, args.json)
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    setup_logging(args.verbose)
    if args.cmd == "demo":
        return _cmd_demo(args)
    return 2


if __name__ == "__main__":
    sys.exit(main())
