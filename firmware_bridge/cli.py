"""The ``firmware-bridge`` command line (also ``python -m firmware_bridge``).

Commands (``firmware-bridge COMMAND --help`` for each):

    run        the daemon: devices -> IKF -> sinks, on real or emulated hardware
    simulate   the whole stack in lockstep on simulated time, Monte Carlo over seeds
    replay     a capture (pcapng) or sensor log (CSV) through the same codecs, drivers and filter;
               many captures (a fleet) to one Parquet table
    tune       rank filter noise settings by innovation consistency over recorded sensor streams
    emulate    serve an emulated device on TCP or a pseudo-terminal (as MobileSim does)
    capture    inspect a capture, export it as a decoded sensor CSV
    config     check a config file, print the commented example
    calibrate  calibrate a device on the robot (compass: the CMPS03's four-point procedure)
    calibrate  calibrate a device on the robot: the compass's four-point procedure
    bench      the performance figures with their baselines, measured here

Exit codes: 0 success, 1 runtime failure, 2 bad usage, bad config or bad input file.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
import threading
from typing import Any, NoReturn

from firmware_bridge import __version__
from firmware_bridge import cli_args as A
from firmware_bridge.errors import BridgeError, CaptureError, ConfigError, UsageError

log = logging.getLogger("firmware_bridge")

MODES = A.MODES
ROUTES = ("rectangle", "umbmark-cw", "umbmark-ccw", "figure-eight", "random", "idle")
#: ``simulate --floor``: the emulated world's floors (emulators.world.FLOORS; a test keeps the two equal)
FLOOR_NAMES = ("default", "slippery")


def _load_config(path: str | None) -> Any:
    from firmware_bridge.config import default_config, load_config

    return load_config(path) if path else default_config()


def build_parser() -> argparse.ArgumentParser:
    p = A.OneLineParser(prog="firmware-bridge", description=__doc__.split("\n\n")[0],
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--version", action="version", version=f"firmware-bridge {__version__}")
    p.add_argument("-v", "--verbose", action="count", default=0, help="more logging (-vv for debug)")
    p.add_argument("-q", "--quiet", action="store_true", help="warnings and errors only")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    out_file, out_or_stdout = A.output_file(), A.output_file(allow_stdout=True)

    r = sub.add_parser("run", help="run the bridge daemon (emulated hardware when no config is given)")
    r.add_argument("--config", metavar="FILE", help="TOML config file (default: the built-in example, "
                   "all devices emulated)")
    r.add_argument("--duration", type=A.number(0, open_lo=True), metavar="S",
                   help="stop after S seconds, S > 0 (default: until SIGTERM/SIGINT)")
    r.add_argument("--out", type=out_or_stdout, metavar="FILE.jsonl",
                   help="JSON-lines estimates to FILE ('-' = stdout); its folder must exist")
    r.add_argument("--capture", type=out_file, metavar="FILE.pcapng",
                   help="record all bus traffic to a pcapng file; its folder must exist")
    r.add_argument("--status-json", action="store_true", help="status lines as JSON on stderr")
    r.add_argument("--passthrough", nargs="?", const="127.0.0.1:8101", metavar="HOST:PORT",
                   help="serve P2OS to the robot's application (default 127.0.0.1:8101; loopback unless you "
                        "name another address); overrides [passthrough] listen")
    r.add_argument("--passthrough-pty", nargs="?", const="auto", type=_pty_link_or_auto, metavar="LINK",
                   help="serve it on a new pseudo-terminal instead, symlinked at LINK (without LINK: the "
                        "device path is logged); overrides [passthrough] pty")
    r.add_argument("--mcap", type=out_file, metavar="FILE.mcap", help="ROS 2 messages to an MCAP file (the ros extra)")
    r.add_argument("--foxglove", nargs="?", const="127.0.0.1:8765", type=_host_port_text, metavar="HOST:PORT",
                   help="serve the topics live over the Foxglove WebSocket protocol (default 127.0.0.1:8765; "
                        "the ros extra)")

    s = sub.add_parser("simulate", help="lockstep simulation of the whole stack, Monte Carlo over seeds")
    s.add_argument("--config", metavar="FILE",
                   help="TOML config (device and filter settings; transports are emulated)")
    s.add_argument("--route", default="rectangle", choices=ROUTES,
                   help="the route the mission drives (default: rectangle, the paper's 2.5 m x 2.0 m)")
    s.add_argument("--laps", type=A.integer(1, 10000), metavar="N",
                   help="laps of the route, >= 1 (default 1; not for random and idle)")
    s.add_argument("--runs", type=A.integer(1, 100000), default=None, metavar="N",
                   help="Monte Carlo runs, >= 1 (seeds SEED .. SEED+N-1; default 1; not with --errors table1-corners)")
    s.add_argument("--seed", type=A.integer(0), default=1, metavar="S",
                   help="seed of the first run: its systematic errors, noise (and random route)")
    s.add_argument("--modes", type=A.modes, default=list(A.SIMULATE_MODES), metavar="M,M",
                   help="comma-separated subset of " + ",".join(MODES) + " (default: all but oga, ogca; "
                        "these two enable the emulated accelerometer)")
    s.add_argument("--errors", choices=["table1", "none", "paper", "table1-corners"], default="table1",
                   help="systematic errors: drawn inside the paper's Table 1 ranges, none, the paper's robot, "
                        "or the 32 corners of Table 1's box (one run each)")
    s.add_argument("--no-compass-deviation", action="store_true",
                   help="the emulated compass without its heading-dependent deviation")
    s.add_argument("--no-slip", action="store_true", help="no wheel slip and no bumps")
    s.add_argument("--floor", choices=list(FLOOR_NAMES), default="default",
                   help="the floor's wheel slip and bumps: default (today's), slippery (slip episodes and "
                        "bumps several times larger; see the README)")
    s.add_argument("--compass-noise-deg", type=A.number(0, 180), default=1.0, metavar="D",
                   help="white noise of one compass reading, degrees >= 0 (default 1)")
    s.add_argument("--gyro-source", choices=["i2c-adc", "can-adc", "gyropac"], help="override the config's")
    s.add_argument("--gyro-noise-deg-s-rthz", type=A.number(0, 10), default=0.05, metavar="D",
                   help="white rate noise of the emulated gyro, (deg/s)/sqrt(Hz) >= 0 (default 0.05, the "
                        "ADXRS150 class figure)")
    _executor_options(s, "runs")
    s.add_argument("--summary", type=A.parquet_file, metavar="OUT.parquet",
                   help="one row per run and mode to a Parquet file (the cluster extra); its folder must exist")
    s.add_argument("--out", type=A.output_dir, metavar="DIR",
                   help="write truth and estimates of the first run and summary.json into DIR "
                        "(created; its parent must exist; files in it are overwritten)")
    s.add_argument("--plot", type=out_file, metavar="FILE.png",
                   help="trajectories, headings and calibration of the first run (needs the [plot] extra)")
    s.add_argument("--capture", type=out_file, metavar="FILE.pcapng", help="capture the bus traffic of the first run")
    s.add_argument("--mcap", type=out_file, metavar="FILE.mcap",
                   help="ROS 2 messages of the first run to an MCAP file (the ros extra)")
    s.add_argument("--json", action="store_true", help="machine-readable summary on stdout")
    s.add_argument("--no-progress", action="store_true", help="no progress bar or lines on stderr")

    rp = sub.add_parser("replay", help="replay a capture (.pcapng) or sensor log (.csv) through the filter")
    rp.add_argument("files", nargs="+", metavar="FILE",
                    help="the capture (.pcapng, rotated successors included) or sensor log (.csv); several "
                         "captures or folders of them: a fleet replay (one task per capture)")
    rp.add_argument("--config", metavar="FILE", help="TOML config (filter settings)")
    rp.add_argument("--modes", type=A.modes, metavar="M,M", help="modes to run (default: a capture's recorded modes, else the config's mode)")
    rp.add_argument("--out", metavar="FILE.jsonl | DIR",
                    help="estimates in the daemon's JSON-lines schema ('-' = stdout); its folder must exist. "
                         "Fleet replay: a folder (created; its parent must exist) for one CAPTURE.jsonl each")
    rp.add_argument("--summary", type=A.parquet_file, metavar="OUT.parquet",
                    help="fleet replay: one row per capture (and mode) to a Parquet file (the cluster extra)")
    _executor_options(rp, "captures (fleet replay)")
    rp.add_argument("--realtime", action="store_true", help="at recorded speed instead of as fast as possible")
    rp.add_argument("--rate", type=A.number(0, 100, open_lo=True), metavar="HZ",
                    help="tick rate for sensor logs without recorded ticks, 0 < HZ <= 100 (default: the log's, "
                         "else the config's); a capture has its recorded ticks")
    rp.add_argument("--json", action="store_true", help="summary on stdout as JSON")
    rp.add_argument("--mcap", type=out_file, metavar="FILE.mcap", help="ROS 2 messages to an MCAP file (the ros extra)")
    rp.add_argument("--no-progress", action="store_true", help="no progress bar or lines on stderr")

    t = sub.add_parser("tune", help="rank noise settings (estimation/noise.py) by innovation consistency over "
                                    "recorded sensor streams; prints the best as a TOML snippet")
    t.add_argument("captures", nargs="+", metavar="CAPTURE",
                   help="captures (.pcapng) or folders of them; each is decoded once and its ticks stepped "
                        "through all the settings together")
    t.add_argument("--vary", action="append", required=True, type=_vary, metavar="NAME=LO:HI[:N]",
                   help="a noise figure of estimation/noise.py and its range: N values from LO to HI, ends included "
                        "(default N 5); repeat for more figures (their grid is the product)")
    t.add_argument("--sample", type=A.integer(1, 100000), metavar="K",
                   help="K seeded random settings, each figure uniform in [LO, HI], instead of the grid")
    t.add_argument("--seed", type=A.integer(0), default=1, metavar="S", help="seed of --sample (default 1)")
    t.add_argument("--mode", choices=["og", "ogc", "ogcd"], default="ogc",
                   help="the filter mode the settings are scored in (default ogc: updates A and B); a mode "
                        "with block states (ogcd, and ogc unless [filter] unlearnt_deviation = \"dwell\") steps "
                        "one single filter per setting, slower")
    t.add_argument("--top", type=A.integer(1, 1000), default=5, metavar="K", help="settings listed (default 5)")
    t.add_argument("--config", metavar="FILE", help="TOML config (its [filter] noise is the base of the settings)")
    _executor_options(t, "captures")
    t.add_argument("--json", action="store_true", help="the ranking and the snippet as JSON on stdout")
    t.add_argument("--no-progress", action="store_true", help="no progress bar or lines on stderr")

    e = sub.add_parser("emulate", help="serve an emulated device (unmodified ARIA/p2os clients can connect)")
    e.add_argument("device", choices=["pioneer"], help="the device to serve")
    g = e.add_mutually_exclusive_group()
    g.add_argument("--tcp", type=A.host_port, metavar="HOST:PORT",
                   help="listen on TCP (default 127.0.0.1:8101, as MobileSim; port 0: any free port)")
    g.add_argument("--pty", nargs="?", const="", type=_pty_link, metavar="LINK",
                   help="serve on a pseudo-terminal; prints its /dev/pts/N path (and makes a symlink LINK to it)")
    e.add_argument("--seed", type=A.integer(0), metavar="S",
                   help="draw Table 1 systematic errors with this seed (default: ideal robot)")

    c = sub.add_parser("capture", help="inspect or export a capture")
    csub = c.add_subparsers(dest="capture_command", required=True, metavar="ACTION")
    ci = csub.add_parser("inspect", help="per-interface counts, duration, rates, decode errors")
    ci.add_argument("file", help="the capture (.pcapng, rotated successors included)")
    ci.add_argument("--json", action="store_true", help="the report as JSON on stdout")
    ce = csub.add_parser("export", help="decoded sensor log CSV (t_s,left_m,right_m,gyro_rad_s,compass_deg,"
                                        "accel_x_m_s2,accel_y_m_s2), or ROS 2 messages in MCAP")
    ce.add_argument("file", help="the capture (.pcapng)")
    ce.add_argument("--csv", type=out_file, metavar="OUT", help="the sensor log to write; its folder must exist")
    ce.add_argument("--mcap", type=out_file, metavar="OUT.mcap",
                    help="estimates (recomputed) and raw samples as ROS 2 messages (the ros extra)")
    ce.add_argument("--config", metavar="FILE", help="TOML config (robot and gyro conversion settings)")

    cf = sub.add_parser("config", help="check a config file or print the example")
    cfsub = cf.add_subparsers(dest="config_command", required=True, metavar="ACTION")
    cc = cfsub.add_parser("check", help="validate FILE, transport URLs included (exit 2 naming the key and file)")
    cc.add_argument("file", help="the TOML config file")
    cfsub.add_parser("example", help="print the commented example config")

    ca = sub.add_parser("calibrate", help="calibrate a device on the robot (the CMPS03's four-point procedure)")
    casub = ca.add_subparsers(dest="calibrate_command", required=True, metavar="DEVICE")
    cc2 = casub.add_parser("compass", help="drive the robot through the CMPS03's four-point calibration; report the "
                                           "residual deviation before and after")
    cc2.add_argument("--config", metavar="FILE",
                     help="TOML config (default: the built-in example, all devices emulated)")
    cc2.add_argument("--start-bearing-deg", type=A.number(0, 360), default=0.0, metavar="D",
                     help="the robot's magnetic bearing at the start (needle compass), 0..360; default 0: facing north")
    cc2.add_argument("--headings", type=A.integer(5, 72), default=16, metavar="N",
                     help="stops of each residual sweep over a full turn, 5..72 (default 16)")
    cc2.add_argument("--json", action="store_true", help="the report as JSON on stdout")

    b = sub.add_parser("bench", help="measure the performance figures against their baselines")
    b.add_argument("--quick", action="store_true", help="shorter runs (noisier figures)")
    b.add_argument("--json", action="store_true", help="the figures as JSON on stdout")
    return p


def _executor_options(parser: argparse.ArgumentParser, what: str) -> None:
    from firmware_bridge.cluster.executor import executor_spec

    parser.add_argument("--executor", type=executor_spec, metavar="local|dask://HOST:PORT|dask",
                        help=f"where the {what} run: local (default: this machine's process pool), "
                             "dask://HOST:PORT (a running Dask scheduler), dask (a Dask cluster started here); "
                             "dask needs the cluster extra")
    parser.add_argument("--workers", type=A.integer(1, 1024), metavar="N",
                        help="worker processes of the local pool or of --executor dask, >= 1 (default: one per core)")


def _vary(text: str) -> Any:
    from firmware_bridge.tuning.variants import vary_spec

    return vary_spec(text)


def _host_port_text(text: str) -> str:
    """``HOST:PORT`` checked as :func:`cli_args.host_port` does, kept as the text the sinks take."""
    A.host_port(text)
    return text


def _pty_link_or_auto(text: str) -> str:
    """``run --passthrough-pty [LINK]``: as ``emulate --pty LINK`` (checked before anything runs), or "auto"."""
    return text if text == "auto" else _pty_link(text)


def _pty_link(text: str) -> str:
    """``emulate --pty LINK``: a symlink to make; its folder must exist, and no other file may be there."""
    if not text:
        return text
    from firmware_bridge.runtime.outputs import output_problem

    if os.path.lexists(text) and not os.path.islink(text):
        raise argparse.ArgumentTypeError(f"{text} exists and is not a symlink; give another LINK")
    problem = output_problem(text) if not os.path.islink(text) else None
    if problem:
        raise argparse.ArgumentTypeError(problem)
    return text


def _check_combinations(args: argparse.Namespace) -> None:
    """Options that are wrong together (each alone parsed fine), or that this install cannot serve:
    one line, exit 2, before anything runs."""

    def error(message: str) -> NoReturn:
        prog = f"firmware-bridge {args.command}"
        sys.stderr.write(f"{prog}: error: {message} (see {prog} --help)\n")
        raise SystemExit(2)

    if args.command == "simulate":
        from firmware_bridge.runtime.missions import route_parameters

        if args.laps is not None and "laps" not in route_parameters(args.route):
            error(f"argument --laps: route {args.route} has no laps")
        if args.runs is not None and args.errors == "table1-corners":
            error("argument --runs: --errors table1-corners runs each of Table 1's 32 corners once; leave --runs out")
        if args.runs is None:
            args.runs = 1
        if args.no_slip and args.floor != "default":
            error(f"argument --floor: --no-slip takes slip and bumps away, --floor {args.floor} adds them")
        if args.plot:
            try:
                import matplotlib  # noqa: F401 - only to know it is there before the runs
            except ImportError:
                error("argument --plot: needs matplotlib, which is not installed: "
                      "pip install 'firmware-bridge[plot]'")
            from matplotlib.backend_bases import FigureCanvasBase

            formats = FigureCanvasBase.get_supported_filetypes()  # the file's suffix names the format
            suffix = os.path.splitext(args.plot)[1].lower().lstrip(".")
            if suffix not in formats:
                what = f"cannot write '.{suffix}' files" if suffix else "takes the format from the suffix"
                error(f"argument --plot: matplotlib {what}; end the name with one of "
                      f"{', '.join('.' + f for f in sorted(formats))}")
    executor = getattr(args, "executor", None)
    if executor is not None and executor.address and getattr(args, "workers", None):
        error(f"argument --workers: the cluster at {executor} has its own workers (--workers is for local and dask)")
    if args.command == "replay":
        _check_replay(args, error)
    if args.command == "capture" and getattr(args, "file", None) is not None:
        if args.capture_command == "export" and not args.csv and not args.mcap:
            error("give --csv OUT and/or --mcap OUT.mcap")
        if os.path.isdir(args.file):
            error(f"argument FILE: {args.file} is a folder; give one capture (.pcapng)")
        if not os.path.isfile(args.file):
            error(f"argument FILE: {args.file}: no such capture")
    outputs, inputs = _command_files(args)
    from firmware_bridge.runtime.outputs import clash_problem

    if problem := clash_problem(outputs, inputs):
        error(f"argument {problem}")
    if args.command == "tune":
        from firmware_bridge.cluster.fleet import fleet_captures
        from firmware_bridge.tuning.variants import check_varies

        try:
            args.captures = fleet_captures(args.captures, logs_allowed=False)
            check_varies(args.vary, args.sample)
        except argparse.ArgumentTypeError as exc:
            error(str(exc))


def _command_files(args: argparse.Namespace) -> tuple[list[tuple[str, str | None]], list[tuple[str, str | None]]]:
    """The files a command writes and reads, as (option, path), for the clash check (runtime/outputs.py)."""
    def opts(*names: str) -> list[tuple[str, str | None]]:
        return [(f"--{n}", getattr(args, n, None)) for n in names]

    if args.command == "run":
        return opts("out", "capture", "mcap"), []
    if args.command == "simulate":
        return opts("summary", "plot", "capture", "mcap"), []
    if args.command == "replay":
        if args.fleet:
            return opts("summary"), [("", path) for path in args.captures]
        return opts("out", "mcap"), [("", args.file)]
    if args.command == "capture" and args.capture_command == "export":
        return opts("csv", "mcap"), [("", args.file)]
    return [], []


def _check_replay(args: argparse.Namespace, error: Any) -> None:
    """One file (a capture or a sensor log) as before, or a fleet: several captures, a folder, or --summary."""
    from firmware_bridge.runtime.outputs import dir_output_problem, output_problem

    fleet = len(args.files) > 1 or os.path.isdir(args.files[0]) or bool(args.summary)
    args.fleet = fleet
    if not fleet:
        args.file = args.files[0]
        for option, value in (("--executor", args.executor), ("--workers", args.workers)):
            if value is not None:
                error(f"argument {option}: is for fleet replay (several captures, a folder, or --summary)")
        if args.out is not None and (problem := output_problem(args.out, allow_stdout=True)):
            error(f"argument --out: {problem}")
        if args.out == "-" and args.json:
            error("argument --out: '-' (stdout) and --json both write stdout; give --out a file")
        return
    from firmware_bridge.cluster.fleet import fleet_captures, jsonl_paths

    for option, value in (("--mcap", args.mcap), ("--realtime", args.realtime), ("--rate", args.rate)):
        if value:
            error(f"argument {option}: is for one capture, not a fleet replay")
    try:
        args.captures = fleet_captures(args.files)
        if args.out is not None:
            problem = "give a folder, not -" if args.out == "-" else dir_output_problem(args.out)
            if problem:
                error(f"argument --out: fleet replay writes a folder of JSON-lines files: {problem}")
            jsonl_paths(args.captures, args.out)
    except argparse.ArgumentTypeError as exc:
        error(str(exc))


def _subparser(parser: argparse.ArgumentParser, args: argparse.Namespace) -> argparse.ArgumentParser:
    """The innermost parser of the (sub)command ``args`` came from (``capture export``'s, ...)."""
    current = parser
    while True:
        actions = [a for a in current._actions if isinstance(a, argparse._SubParsersAction)]
        name = getattr(args, actions[0].dest, None) if actions else None
        if name is None or name not in actions[0].choices:
            return current
        current = actions[0].choices[name]


def _setup_logging(args: argparse.Namespace) -> None:
    level = logging.WARNING if args.quiet else logging.INFO if args.verbose < 2 else logging.DEBUG
    logging.basicConfig(level=level, stream=sys.stderr, format="%(asctime)s %(levelname)s %(name)s: %(message)s")


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra:  # said by the subcommand's parser, so that its help is the one pointed at
        sub = _subparser(parser, args)
        sub.error(f"unrecognized arguments: {' '.join(extra)}")
    _check_combinations(args)
    _setup_logging(args)
    previous = _terminate_as_interrupt()
    try:
        return _dispatch(args)
    except _Terminated:  # SIGTERM: unwound as Ctrl-C is (no temporary file, no lock file left), exit 128 + 15
        return 143
    except ConfigError as exc:
        print(f"firmware-bridge: config error: {exc}", file=sys.stderr)
        return 2
    except CaptureError as exc:
        print(f"firmware-bridge: bad input file: {exc}", file=sys.stderr)
        return 2
    except UsageError as exc:
        print(f"firmware-bridge: {exc}", file=sys.stderr)
        return 2
    except BridgeError as exc:
        print(f"firmware-bridge: {exc}", file=sys.stderr)
        return 1
    except BrokenPipeError:  # stdout's reader left (``... | head``): not an error worth a line
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # so that the interpreter's final flush does not fail again
        return 1
    except OSError as exc:  # the system refused something mid-run (disk full, a file removed): no traceback
        print(f"firmware-bridge: {exc.strerror or exc}{': ' + str(exc.filename) if exc.filename else ''}",
              file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


class _Terminated(BaseException):
    """SIGTERM in a one-shot command, raised where the main thread is (a BaseException: no ``except Exception``
    of the work takes it, every ``finally`` and discard runs)."""


def _terminate_as_interrupt() -> Any:
    """Make SIGTERM unwind the main thread (the previous handler, to restore; None off the main thread).
    ``run`` and ``emulate`` install their own (a clean stop) over it."""
    if threading.current_thread() is not threading.main_thread():
        return None

    def terminate(signum: int, frame: Any) -> None:
        raise _Terminated()

    return signal.signal(signal.SIGTERM, terminate)


def _check_ros(args: argparse.Namespace, cfg: Any) -> None:
    """Before any work: the ros extra is installed if an MCAP or Foxglove output is asked for."""
    from firmware_bridge.ros import require_extras

    mcap = getattr(args, "mcap", None)
    foxglove = getattr(args, "foxglove", None)
    require_extras(mcap=bool(cfg.sinks.mcap if mcap is None else mcap),
                   foxglove=bool(cfg.sinks.foxglove if foxglove is None else foxglove) and args.command == "run")


def _dispatch(args: argparse.Namespace) -> int:
    if args.command == "config":
        from firmware_bridge.config import example_config_text, load_config

        if args.config_command == "example":
            sys.stdout.write(example_config_text())
            return 0
        from firmware_bridge.config import check_transports
        from firmware_bridge.runtime.daemon import check_outputs, daemon_outputs

        cfg = load_config(args.file)
        check_transports(cfg)
        check_outputs(cfg, daemon_outputs(cfg, out=None, capture_path=None))  # as `run` checks them
        if cfg.calibration.file and os.path.isfile(cfg.calibration.file):
            from firmware_bridge.estimation.calibration import Calibration

            Calibration.load(cfg.calibration.file)  # read at the start of `run`: malformed is the config's fault
        print(f"{args.file}: ok")
        return 0
    if args.command == "run":
        from firmware_bridge.config import check_transports
        from firmware_bridge.runtime.daemon import run_daemon

        cfg = _load_config(args.config)
        check_transports(cfg)  # a wrong URL is the config's fault (exit 2); a missing device is found by opening
        if args.passthrough is not None or args.passthrough_pty is not None:
            from firmware_bridge.config import override_section

            pty = args.passthrough_pty
            cfg = override_section(cfg, "passthrough", {"listen": args.passthrough or "", "pty": pty or ""},
                                   "--passthrough" if pty is None else "--passthrough-pty")
        _check_ros(args, cfg)
        return run_daemon(cfg, duration_s=args.duration, out=args.out, capture_path=args.capture,
                          status_json=args.status_json, mcap=args.mcap, foxglove=args.foxglove)
    if args.command == "simulate":
        from firmware_bridge.runtime.simulate_cli import simulate_command

        cfg = _load_config(args.config)
        _check_ros(args, cfg)
        return simulate_command(args, cfg)
    if args.command == "emulate":
        return _emulate(args)
    if args.command == "capture":
        if args.capture_command == "inspect":
            from firmware_bridge.capture.inspect import format_inspection, inspect_capture

            report = inspect_capture(args.file)
            if not report["records"]:  # nothing readable: as replay and export say of it (exit 2)
                why = report["warnings"][0] if report["warnings"] else f"{args.file}: no packets in it"
                raise CaptureError(f"nothing to inspect: {why}")
            print(json.dumps(report, indent=2, default=str) if args.json else format_inspection(report))
            return 0
        from firmware_bridge.capture.export import export_csv, export_mcap
        from firmware_bridge.runtime.outputs import atomic_path

        cfg = _load_config(args.config)
        if args.mcap:
            _check_ros(args, cfg)
        if args.csv:
            with atomic_path(args.csv, "w") as tmp:  # the CSV appears only when the export succeeded
                n = export_csv(args.file, str(tmp), cfg)
            print(f"{args.csv}: {n} rows", file=sys.stderr)
        if args.mcap:
            with atomic_path(args.mcap) as tmp:  # as the CSV: no half-written MCAP after a failure
                n = export_mcap(args.file, str(tmp), cfg)
                if n == 0:
                    raise CaptureError("nothing to export: no message came out of it", path=args.file)
            print(f"{args.mcap}: {n} messages", file=sys.stderr)
        return 0
    if args.command == "replay":
        cfg = _load_config(args.config)
        if args.fleet:
            from firmware_bridge.cluster.fleet import fleet_command

            return fleet_command(args, cfg)
        from firmware_bridge.capture.replay_cli import replay_command

        _check_ros(args, cfg)
        return replay_command(args, cfg)
    if args.command == "tune":
        from firmware_bridge.tuning.tune_cli import tune_command

        return tune_command(args, _load_config(args.config))
    if args.command == "calibrate":
        from firmware_bridge.runtime.calibrate_cli import calibrate_command

        return calibrate_command(args, _load_config(args.config))
    if args.command == "bench":
        from firmware_bridge.bench import bench_command

        return bench_command(args)
    raise AssertionError(args.command)  # argparse restricts the choices


def _emulate(args: argparse.Namespace) -> int:
    import signal
    import threading

    from firmware_bridge.runtime.daemon import stop_on_signal
    from firmware_bridge.transport.registry import load_plugin

    if args.tcp is None and args.pty is None:
        args.tcp = ("127.0.0.1", 8101)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, stop_on_signal(stop))

    def ready(where: Any) -> None:
        if isinstance(where, tuple):
            text = f"tcp://{where[0]}:{where[1]}"
        elif os.path.islink(where):  # LINK -> /dev/pts/N: clients can open either
            text = f"{where} -> {os.path.realpath(where)}"
        else:
            text = str(where)
        print(text, flush=True)

    plugin = load_plugin("emu")
    plugin.emulate(args.device, tcp=args.tcp, pty=(args.pty or None) if args.tcp is None else None,
                   stop_event=stop, on_ready=ready, world_seed=args.seed)
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
