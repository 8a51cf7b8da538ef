"""``flowsim``: a PX4 SITL on UDP, flying a P600 through confined flows.

    flowsim --scene confined                 # PX4's ports, real time
    flowsim --scene ground --speed 5         # five times real time
    flowsim --lockstep --speed 0             # deterministic, as fast as the companion
    flowsim validate cavity --re 100 --json  # LBM validation cases

MAVSDK (``udpin://0.0.0.0:14540``), MAVProxy (``--master udpin:0.0.0.0:14550``)
and QGroundControl connect unchanged.

flowsim binds loopback (127.0.0.1) unless told otherwise: ``--bind 0.0.0.0``
(with ``--host`` the companion's address) opens it to another host, and
``--signing-key`` turns MAVLink 2 signing on, as PX4 does with a key.
"""
from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
from pathlib import Path

from . import __version__
from flightcore.scenes import SCENES, get_scene


def default_log_dir() -> Path:
    base = os.environ.get("XDG_STATE_HOME") or os.path.join(os.path.expanduser("~"), ".local", "state")
    return Path(base) / "flowsim" / "logs"


def _scene_change(text: str) -> tuple[float, str]:
    try:
        t, name = text.split(":", 1)
        t_s = float(t)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected TIME:SCENE (e.g. 60:confined), got {text!r}") from None
    if name not in SCENES:
        raise argparse.ArgumentTypeError(f"unknown scene {name!r}; choose one of {', '.join(SCENES)}")
    return t_s, name


def _param(text: str) -> tuple[str, float]:
    from .autopilot.params import PARAMS

    try:
        name, value = text.split("=", 1)
        v = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE (e.g. COM_OF_LOSS_T=0.5), got {text!r}") from None
    if name not in PARAMS:
        raise argparse.ArgumentTypeError(f"unknown parameter {name!r}")
    return name, v


def _signing_key(text: str) -> bytes:
    """--signing-key: 64 hex digits, or a file holding them (or the 32 raw bytes)."""
    from .px4.link import parse_signing_key

    t = text.strip()
    if len(t) == 64 or (len(t) == 66 and t.lower().startswith("0x")):
        try:
            return parse_signing_key(t)
        except ValueError:
            pass  # perhaps a file name that long
    path = Path(text).expanduser()
    if not path.exists():
        raise argparse.ArgumentTypeError(
            "expected 64 hex digits (32 bytes) or a file holding them; no such file: " + repr(text))
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise argparse.ArgumentTypeError(f"cannot read key file {text!r}: {exc.strerror}") from None
    if len(raw) == 32:
        return raw
    try:
        return parse_signing_key(raw.decode("ascii"))
    except (UnicodeDecodeError, ValueError) as exc:
        why = exc if isinstance(exc, ValueError) else "expected 64 hex digits (32 bytes): not text"
        raise argparse.ArgumentTypeError(f"key file {text!r}: {why}") from None


def _is_loopback(host: str) -> bool:
    import ipaddress
    import socket

    try:
        return ipaddress.ip_address(socket.gethostbyname(host)).is_loopback
    except (OSError, ValueError):
        return False


def _port(text: str) -> int:
    try:
        p = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a port number: {text!r}") from None
    if not 0 <= p <= 65535:
        raise argparse.ArgumentTypeError(f"port out of range: {p}")
    return p


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="flowsim",
        description="PX4 SITL emulated over MAVLink/UDP: an Amovlab P600 in ground, ceiling and duct flows.",
        epilog="Subcommand: 'flowsim validate CASE --json' runs the LBM validation cases (see 'flowsim validate --help').",
    )
    ap.add_argument("--version", action="version", version=f"flowsim {__version__}")
    ap.add_argument("--scene", default="confined", choices=sorted(SCENES), help="scene to fly in (default: confined)")
    ap.add_argument(
        "--scene-change", type=_scene_change, action="append", default=[], metavar="TIME:SCENE",
        help="switch scene at vehicle time TIME s (repeatable), e.g. 60:confined",
    )
    ap.add_argument("--start-y", type=float, default=None, metavar="M",
                    help="take off M metres off the scene's centre line (world ENU y), e.g. beside a duct's wall "
                         "(default: the scene's start)")
    ap.add_argument("--residual", default="reduced", choices=["analytic", "reduced", "none", "lbm"],
                    help="residual-force model: reduced (derived from LBM sweeps, flowsim/lbm/data; default), "
                         "analytic (the reference curves), none (free air), lbm (live LBM, run with --lockstep)")
    ap.add_argument("--reduced-model", type=Path, default=None, metavar="FILE",
                    help="reduced residual file (.npz) that 'python -m flowsim.lbm.derive --out FILE' wrote, for "
                         "--residual reduced (default: the shipped flowsim/lbm/data/reduced-residual.npz)")
    ap.add_argument("--speed", type=float, default=1.0,
                    help="clock: multiple of real time; 0 runs as fast as possible (default 1)")
    ap.add_argument("--lockstep", action="store_true",
                    help="each control tick waits for the companion's setpoint (deterministic)")
    ap.add_argument("--lockstep-timeout", type=float, default=1.0, metavar="S",
                    help="wall seconds to wait for a setpoint before the clock runs on (default 1)")
    ap.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds of vehicle time")
    ap.add_argument("--seed", type=int, default=0, help="seed of the residual's unsteady part and sensor noise (default 0)")
    ap.add_argument("--sensor-noise", type=float, default=1.0, metavar="K", help="scale of the sensor noise (default 1; 0 = none)")
    ap.add_argument("--host", default="127.0.0.1",
                    help="address the links (and the truth channel) send to until a client answers (default 127.0.0.1)")
    ap.add_argument("--bind", default="127.0.0.1",
                    help="address the MAVLink links and the truth socket bind (default 127.0.0.1: only this host "
                         "can talk to flowsim). To fly a companion or a GCS on another host, open it up with "
                         "--bind 0.0.0.0 (or this host's address on that network) and --host THEIR_ADDRESS, "
                         "and consider --signing-key")
    ap.add_argument("--signing-key", type=_signing_key, default=None, metavar="HEX64|FILE",
                    help="MAVLink 2 signing key: 64 hex digits (32 bytes, the format of the companion's "
                         "[link] signing_key_hex) or a file holding them. Every link then signs what it sends and "
                         "refuses unsigned or badly signed frames except HEARTBEAT and RADIO_STATUS, as PX4 does "
                         "with a key provisioned (default: no signing, as PX4 SITL)")
    ap.add_argument("--allow-setup-signing", action="store_true",
                    help="accept SETUP_SIGNING from a link, as PX4 does: a key when none is set, a new key (or "
                         "all zeros: off) only signed with the current one. Off by default: on an open port "
                         "the first sender could set its own key and lock everyone else out")
    ap.add_argument("--onboard-port", type=_port, default=14540, help="remote port of the offboard/API link (PX4: 14540)")
    ap.add_argument("--onboard-local-port", type=_port, default=14580, help="local port of the offboard link (PX4: 14580)")
    ap.add_argument("--gcs-port", type=_port, default=14550, help="remote port of the GCS link (PX4: 14550)")
    ap.add_argument("--gcs-local-port", type=_port, default=18570, help="local port of the GCS link (PX4: 18570)")
    ap.add_argument("--truth-port", type=_port, default=14650,
                    help="UDP port on --host that gets the true residual (evaluation only; 0 disables; default 14650)")
    ap.add_argument("--sysid", type=int, default=1, help="MAVLink system id (PX4: instance + 1)")
    ap.add_argument("--param", type=_param, action="append", default=[], metavar="NAME=VALUE",
                    help="set a PX4 parameter at start (repeatable), e.g. COM_OBL_RC_ACT=4")
    ap.add_argument("--log-dir", type=Path, default=None, help=f"where flowsim writes its log (default {default_log_dir()})")
    ap.add_argument("--no-log", action="store_true", help="write no log")
    ap.add_argument("-v", "--verbose", action="count", default=0, help="more output (-vv for debug)")
    return ap


def _reduced_meta(model) -> dict:
    """Which reduced model a log was flown against: its file and how it was derived."""
    prov = model.provenance
    return {"reduced_model_file": str(model.path.resolve()) if model.path else None,
            "reduced_model_provenance": {k: prov.get(k) for k in ("dx_m", "run_s", "average_s", "box", "date_utc",
                                                                  "git_commit", "command")}}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "validate":
        try:
            from .lbm.validate import main as validate_main
        except ImportError as exc:
            print(f"flowsim validate: the LBM validation cases are not available ({exc})", file=sys.stderr)
            return 2
        return validate_main(argv[1:])

    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.WARNING - 10 * min(args.verbose + 1, 2),
        format="%(asctime)s %(name)s %(levelname)s: %(message)s",
    )
    log = logging.getLogger("flowsim")
    if args.speed < 0:
        print("flowsim: --speed must be >= 0", file=sys.stderr)
        return 2
    if args.lockstep_timeout <= 0:
        print("flowsim: --lockstep-timeout must be > 0", file=sys.stderr)
        return 2
    if args.reduced_model is not None and args.residual != "reduced":
        print(f"flowsim: --reduced-model is a file for --residual reduced, not --residual {args.residual}",
              file=sys.stderr)
        return 2
    if args.residual == "lbm" and not args.lockstep:
        log.warning("--residual lbm runs far slower than real time: consider --lockstep")

    from .build import BuildError, build_simulation, scene_fitted_params, scene_started_at_y
    from .px4.link import Signing, UdpLink
    from .px4.server import Px4Face
    from .runner import Clock, FlowsimLog, Runner, TruthPublisher

    scene = get_scene(args.scene)
    if args.start_y is not None:
        try:
            scene = scene_started_at_y(scene, args.start_y)
        except ValueError as exc:
            print(f"flowsim: --start-y: {exc}", file=sys.stderr)
            return 2
    if _is_loopback(args.bind) and not _is_loopback(args.host):
        print(f"flowsim: --host {args.host} is not on this host but the links bind loopback ({args.bind}); "
              "add --bind 0.0.0.0 (or this host's address) to open flowsim to it", file=sys.stderr)
        return 2
    for name, value in scene_fitted_params(scene, {n for n, _ in args.param}).items():
        log.info("%s = %g m: fitted under the %s scene's roof (set it with --param to override)",
                 name, value, scene.name)
    try:
        sim = build_simulation(scene, seed=args.seed, residual=args.residual, reduced_model=args.reduced_model,
                               sensor_noise=args.sensor_noise, params=dict(args.param), sysid=args.sysid)
    except BuildError as exc:
        print(f"flowsim: {exc}", file=sys.stderr)
        return 2
    params = sim.params
    signing = Signing(args.signing_key, allow_setup=args.allow_setup_signing)
    try:
        links = [
            UdpLink("onboard", (args.bind, args.onboard_local_port), (args.host, args.onboard_port), "onboard",
                    args.sysid, signing=signing),
            UdpLink("gcs", (args.bind, args.gcs_local_port), (args.host, args.gcs_port), "normal", args.sysid,
                    signing=signing),
        ]
    except OSError as exc:
        print(f"flowsim: cannot open the MAVLink ports on {args.bind} ({exc.strerror or exc}); is another SITL "
              "running? Pick others with --onboard-local-port / --gcs-local-port, or check --bind.", file=sys.stderr)
        return 1
    face = Px4Face(sim, links, sysid=args.sysid)
    try:
        truth = TruthPublisher(args.host, args.truth_port, args.sysid, bind=args.bind) if args.truth_port else None
    except OSError as exc:
        print(f"flowsim: cannot open the truth socket on {args.bind} ({exc.strerror or exc})", file=sys.stderr)
        return 1
    flog = None
    if not args.no_log:
        log_dir = args.log_dir or default_log_dir()
        meta = {
            "source": "flowsim",
            "scene": args.scene,
            "residual_model": args.residual,
            **(_reduced_meta(sim.residual) if args.residual == "reduced" else {}),
            "seed": args.seed,
            "mass_kg": sim.model.mass_kg,
            "control_dt_s": 0.01,
            "hover_thrust_norm": params["MPC_THR_HOVER"],
            "scene_changes": args.scene_change,
            "start_enu_m": list(scene.start_enu_m),
        }
        try:
            flog = FlowsimLog(log_dir, meta, sim.model.mass_kg, params["MPC_THR_HOVER"])
        except OSError as exc:
            print(f"flowsim: cannot write the log in {log_dir} ({exc}); use --log-dir or --no-log", file=sys.stderr)
            return 1
        log.info("log: %s", flog.path)
    runner = Runner(sim, face, Clock(args.speed, args.lockstep, args.lockstep_timeout), truth, flog, args.scene_change)

    def _stop(signum, frame):
        runner.stop()

    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    print(
        f"flowsim {__version__}: scene {args.scene}, residual {args.residual}"
        + (f" ({sim.residual.path})" if args.residual == "reduced" else "") + ", "
        f"clock {'lockstep' if args.lockstep else ''}{' ' if args.lockstep else ''}"
        f"{'max speed' if args.speed == 0 else f'{args.speed:g}x real time'}; "
        f"offboard link {args.onboard_local_port}->{args.host}:{args.onboard_port}, "
        f"GCS link {args.gcs_local_port}->{args.host}:{args.gcs_port}, bound to {args.bind}"
        + ("; MAVLink 2 signing on" if signing.active else "")
        + ("; SETUP_SIGNING accepted" if signing.allow_setup else "")
        + (f"; log {flog.path}" if flog else ""),
        file=sys.stderr,
        flush=True,
    )
    try:
        stats = runner.run(args.duration)
    except FloatingPointError as exc:
        log.error("%s", exc)
        return 1
    finally:
        runner.close()
    bad = sum(l.stats.rx_bad for l in links)
    print(
        f"flowsim: stopped at t={sim.t_s:.2f} s after {stats.ticks} ticks, real-time factor "
        f"{stats.real_time_factor:.2f}, {stats.lockstep_timeouts} lockstep timeouts, {bad} malformed datagrams dropped",
        file=sys.stderr,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
