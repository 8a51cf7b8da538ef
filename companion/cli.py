"""``companion``: the deep-PRC feedforward companion for PX4.

    companion run --connect udpin:127.0.0.1:14540 --predictor none --scene-band 0.3:2.2
    companion daemon --config /etc/prc-companion/companion.toml
    companion retrain LOG... --out MODEL.npz [--json]
    companion identify-lag LOG... [--json]
"""
from __future__ import annotations

import argparse
import logging
import signal
import sys
from pathlib import Path

from flightcore.scenes import SCENES

from . import __version__
from .config import SCHEMA
from .predictors import MODEL_FILE_PREDICTORS, PREDICTOR_NAMES

#: the ``--predictor`` choices: every predictor the companion flies (harness.cli adds "oracle")
PREDICTORS = list(PREDICTOR_NAMES)


def _band(text: str) -> tuple[float, float]:
    try:
        lo, hi = (float(x) for x in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected ZMIN:ZMAX in metres, e.g. 0.3:2.2, got {text!r}") from None
    if not 0 <= lo < hi:
        raise argparse.ArgumentTypeError("need 0 <= ZMIN < ZMAX")
    return lo, hi


def positive_float(text: str) -> float:
    v = float(text)
    if not v > 0:
        raise argparse.ArgumentTypeError("must be > 0")
    return v


def build_parser() -> argparse.ArgumentParser:
    # the defaults of the flags that are also configuration keys: the schema's (written once)
    endpoint, baud = SCHEMA["link"]["endpoint"].default, SCHEMA["link"]["baud"].default
    traj, mass_kg = SCHEMA["trajectory"]["name"], SCHEMA["vehicle"]["mass_kg"].default
    period_s = SCHEMA["refit"]["period_s"].default
    ap = argparse.ArgumentParser(prog="companion", description=__doc__.splitlines()[0])
    ap.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    ap.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = ap.add_subparsers(dest="cmd", required=True)

    r = sub.add_parser("run", help="fly a trajectory against whatever PX4 answers on --connect, until stopped, then land")
    r.add_argument("--connect", default=endpoint,
                   help=f"pymavlink endpoint (default {endpoint}, loopback only; "
                        "udpin:0.0.0.0:14540 when the autopilot is on another host)")
    r.add_argument("--baud", type=int, default=baud, help=f"serial baud rate (default {baud})")
    r.add_argument("--trajectory", default=traj.default, choices=list(traj.choices))
    r.add_argument("--amplitudes", default="auto", choices=["auto", "high", "ground"])
    r.add_argument("--scene-band", type=_band, default=None, metavar="ZMIN:ZMAX",
                   help="altitude band above home for the trajectory (default: the --scene's band, above home)")
    r.add_argument("--scene", default="confined", choices=sorted(SCENES), help="scene whose band to use (default confined)")
    r.add_argument("--duration", type=positive_float, default=None, metavar="S", help="trajectory length (default: until stopped)")
    r.add_argument("--predictor", default="none", choices=PREDICTORS)
    r.add_argument("--model", default=None,
                   help="fitted model file (.npz) for the predictor; without one prc starts unfitted and learns in flight")
    r.add_argument("--no-refit", action="store_true",
                   help=f"keep the model's readout as it is (default for prc: refit it every {period_s:g} s of flight)")
    r.add_argument("--no-feedforward", action="store_true", help="predict and log, but send no feedforward")
    r.add_argument("--wait-for-pilot", action="store_true",
                   help="never arm or switch modes: hold the vehicle until the pilot arms and selects OFFBOARD")
    r.add_argument("--dataset", type=Path, default=None, help="where to record the flight (CSV)")
    r.add_argument("--mass", type=positive_float, default=mass_kg,
                   help=f"vehicle mass in kg (default {mass_kg:g}, the Amovlab P600)")
    r.add_argument("--seed", type=int, default=0)
    rt = sub.add_parser("retrain", add_help=False,
                        help="fit a readout from recorded logs (own CSV, MAVLink .tlog, PX4 .ulg, ArduPilot .bin/.log), "
                             "airborne part only, with --report per log; see 'companion retrain --help'")
    rt.add_argument("args", nargs=argparse.REMAINDER)
    il = sub.add_parser("identify-lag", add_help=False,
                        help="the motors' time constant ([vehicle] motor_tau_s) from recorded logs, as retrain "
                             "reads them; see 'companion identify-lag --help'")
    il.add_argument("args", nargs=argparse.REMAINDER)

    dm = sub.add_parser("daemon", help="run as a service: configured from TOML, sd_notify, watchdog, logs")
    dm.add_argument("--config", default=None,
                    help="base config file (default /etc/prc-companion/companion.toml or $PRC_COMPANION_CONFIG); "
                         "drop-ins from <file>.d/*.toml")
    dm.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="override one key (repeatable), e.g. --set link.endpoint=udpin:0.0.0.0:14540")
    dm.add_argument("--check", action="store_true", help="load and validate the configuration, print it, exit")
    return ap


def _cmd_daemon(args) -> int:
    import json

    from .config import ConfigError, load_config, parse_override

    try:
        overrides = dict(parse_override(s) for s in args.set)
        cfg = load_config(args.config, overrides)
    except ConfigError as exc:
        print(f"companion: {exc}", file=sys.stderr)
        return 2
    if args.check:
        print(json.dumps(cfg.to_dict(), indent=2, default=str))
        return 0
    from .daemon import run_daemon

    return run_daemon(cfg)


def _cmd_run(args) -> int:
    from .flight import Flight, FlightConfig, Phase
    from .link import VehicleLink
    from .predictors import make_predictor
    from .trajectory import UNTIL_STOPPED_S, band_above_home, make_trajectory

    from .config import check_endpoint

    bad = check_endpoint(args.connect)
    if bad:
        print(f"companion run: --connect {args.connect!r}: {bad}", file=sys.stderr)
        return 2
    if args.model is not None and args.predictor == "none":
        print(f"companion run: --model is a fitted model for --predictor {' or '.join(MODEL_FILE_PREDICTORS)}, "
              f"not {args.predictor}", file=sys.stderr)
        return 2
    try:
        pred = make_predictor(args.predictor, args.model, mass_kg=args.mass)
    except (OSError, ValueError) as exc:  # modelcheck.ModelError: "cannot load model FILE: why"
        print(f"companion: {exc}", file=sys.stderr)
        return 2
    lo, hi = args.scene_band or band_above_home(args.scene)
    duration_s = args.duration or UNTIL_STOPPED_S
    traj = make_trajectory(args.trajectory, lo, hi, duration_s, seed=args.seed, amplitudes=args.amplitudes)
    try:
        link = VehicleLink(args.connect, baud=args.baud)
    except ConnectionError as exc:
        print(f"companion: {exc}", file=sys.stderr)
        return 1
    from reservoir.predictor import OnlineLearner

    refit = None
    if not args.no_refit and isinstance(pred, OnlineLearner):
        # learns in flight: from a model file, or from nothing (a cold start)
        from .predictors import cold_start_scaling
        from .refit import RefitManager, max_abs_target_N

        cold_start_scaling(pred, args.mass, (lo, hi))
        refit = RefitManager(pred, max_abs_target_N=max_abs_target_N(args.mass))
    # keep_rows off: a run flies until stopped (24 h by default); its rows go to --dataset
    flight = Flight(link, traj, pred, FlightConfig(mass_kg=args.mass, feedforward=not args.no_feedforward,
                                                   auto_arm=not args.wait_for_pilot, keep_rows=False),
                    dataset_path=args.dataset, refit=refit)
    signal.signal(signal.SIGINT, lambda *a: flight.stop())
    signal.signal(signal.SIGTERM, lambda *a: flight.stop())
    try:
        res = flight.run()
    except TimeoutError as exc:
        print(f"companion: {exc}", file=sys.stderr)
        return 1
    finally:
        link.close()
    print(f"companion: {res.phase.value}{': ' + res.reason if res.reason else ''}; {res.ticks} ticks", file=sys.stderr)
    return 0 if res.phase is Phase.DONE else 1


def setup_logging(verbose: int) -> None:
    """Warnings by default; ``-v`` info, ``-vv`` debug; one line per record."""
    logging.basicConfig(level=logging.WARNING - 10 * min(verbose, 2),
                        format="%(asctime)s %(name)s %(levelname)s: %(message)s")


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    # 'companion [-v] retrain ...': the retrain tool parses its own arguments
    first = next((i for i, a in enumerate(argv) if not a.startswith("-")), None)
    if first is not None and argv[first] == "retrain":
        from .retrain import main as retrain_main

        setup_logging(argv[:first].count("-v"))
        return retrain_main(argv[first + 1:])
    if first is not None and argv[first] == "identify-lag":
        from .identify_cli import main as identify_main

        setup_logging(argv[:first].count("-v"))
        return identify_main(argv[first + 1:])
    args = build_parser().parse_args(argv)
    setup_logging(args.verbose)
    if args.cmd == "run":
        return _cmd_run(args)
    if args.cmd == "daemon":
        return _cmd_daemon(args)

    return 2


if __name__ == "__main__":
    sys.exit(main())
