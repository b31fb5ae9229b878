"""The ``rig`` command: parse arguments, load the configuration, call ``rig.commands``."""

from __future__ import annotations

import argparse
import importlib
import math
import os
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rig.config import ConfigError, cannot_read, check_speeds, is_loopback, load_config, os_reason


# what rig export writes (replay.export.FORMATS, kept here so that parsing imports nothing)
EXPORT_FORMATS = ("npz", "csv")


class UsageError(ValueError):
    """A bad command-line value; reported as one line, exit code 2."""


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``rig`` command; returns the exit code."""
    args = _parser().parse_args(argv)
    with warnings.catch_warnings():
        warnings.showwarning = _warning_line
        return _main(args)


def _warning_line(message, category, filename, lineno, file=None, line=None) -> None:
    """A Python warning as one line for the user: what it says, not where in our code."""
    print(f"rig: warning: {' '.join(str(message).split())}", file=sys.stderr)


def _main(args: argparse.Namespace) -> int:
    try:
        config = args.config if args.config is not None else args.top_config
        _readable(config, "--config")
        cfg = load_config(config, [*args.top_set, *args.set])
        _exposure(cfg, [*args.top_set, *args.set])
        return int(args.handler(cfg, args))
    except (ConfigError, UsageError) as e:  # before ValueError: both are ValueErrors
        return _error(str(e))
    except ValueError as e:
        if str(e).startswith("input:"):
            return _error(str(e)[len("input:"):].strip())
        bus = sys.modules.get("rig.bus")            # imported only by the nodes that use zenoh
        if bus is not None and isinstance(e, bus.BusError):
            return _error(str(e))
        return _internal(e)
    except BrokenPipeError:
        # the reader went away (`rig diagnose F | head`): stop quietly, as a command killed
        # by SIGPIPE does; stdout points at /dev/null so the interpreter's flush says nothing
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except OSError as e:
        where = f"'{e.filename}': " if e.filename else ""
        print(f"rig: error: {where}{os_reason(e)}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("rig: interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # noqa: BLE001 - one line for users, the traceback on request
        return _internal(e)


def _parser() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--config", metavar="FILE", default=None,
                        help="TOML file merged onto the default rig (the paper's)")
    common.add_argument("--set", metavar="KEY=VALUE", action="append", default=[],
                        help="override one config key, e.g. bearing3.clearance=1e-4 (repeatable)")
    parser = argparse.ArgumentParser(prog="rig", description="Virtual rotor–stator test rig.")
    parser.add_argument("--config", dest="top_config", metavar="FILE", default=None,
                        help=argparse.SUPPRESS)
    parser.add_argument("--set", dest="top_set", metavar="KEY=VALUE", action="append",
                        default=[], help=argparse.SUPPRESS)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("modal", parents=[common],
                       help="Campbell diagram, critical speeds, stator local mode")
    p.add_argument("--json", metavar="OUT", default=None, help="write the results as JSON")
    p.add_argument("--plot", metavar="PNG", default=None, help="save the Campbell diagram")
    p.set_defaults(handler=_modal)

    p = sub.add_parser("simulate", parents=[common],
                       help="offline run, as fast as possible")
    speed = p.add_mutually_exclusive_group()
    speed.add_argument("--rpm", type=float, metavar="R", help="constant speed (rpm)")
    speed.add_argument("--ramp", metavar="A:B", help="linear speed ramp from A to B rpm")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="seconds")
    p.add_argument("--scenario", metavar="FILE", default=None,
                   help="scenario TOML (profile, faults, noise, seed); --rpm/--ramp/--duration override its profile")
    p.add_argument("--fs", type=float, default=None, metavar="HZ",
                   help="sample rate in Hz (default: from the config)")
    p.add_argument("--out", required=True, metavar="FILE", help="FILE.npz or FILE.mcap")
    p.set_defaults(handler=_simulate)

    zenoh_help = "zenoh JSON5 config (router, several hosts, TLS); default: peer on tcp/127.0.0.1:7447"
    listen_help = ("listen on bus.endpoint, or fail (exit 2) when its port is taken, instead of joining "
                   "whoever holds it (= --set bus.listen=true)")
    p = sub.add_parser("run", parents=[common], help="the live rig, paced to the wall clock, on zenoh")
    speed = p.add_mutually_exclusive_group()
    speed.add_argument("--rpm", type=float, metavar="R", help="constant speed (rpm) instead of the ramp")
    speed.add_argument("--ramp", metavar="A:B", help="one linear ramp from A to B rpm instead of the default")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop after S simulated seconds (default: the whole profile; needed with --rpm/--ramp)")
    p.add_argument("--speed-factor", type=float, default=1.0, metavar="X",
                   help="simulated seconds per wall-clock second (default 1.0)")
    p.add_argument("--record", metavar="FILE.mcap", default=None, help="also record to this MCAP file")
    p.add_argument("--view", action="store_true", help="also start `rig view` (native where a display exists, else web)")
    p.add_argument("--zenoh-config", metavar="FILE", default=None, help=zenoh_help)
    p.add_argument("--listen", action="store_true", help=listen_help)
    p.add_argument("--realtime", action="store_true",
                   help="pace and publish under SCHED_RR (Linux; CAP_SYS_NICE or ulimit -r >= 10), "
                        "so blocks leave on time with every core busy (= --set run.realtime=true)")
    p.add_argument("--scenario", metavar="FILE", default=None,
                   help="scenario TOML (profile, faults, noise, seed); --rpm/--ramp/--duration override its profile")
    p.set_defaults(handler=_run)

    p = sub.add_parser("record", parents=[common], help="recorder node: zenoh → MCAP")
    p.add_argument("--out", required=True, metavar="FILE.mcap", help="output file")
    p.add_argument("--keys", default="rig/**", metavar="EXPR", help="key expression to record (default rig/**)")
    p.add_argument("--split-mb", type=float, default=None, metavar="MB", help="start a new file after MB megabytes")
    p.add_argument("--split-s", type=float, default=None, metavar="S", help="start a new file after S seconds")
    p.add_argument("--snapshot-before", type=float, default=None, metavar="N",
                   help="keep N s in memory; a trigger writes them and --snapshot-after to FILE_snapshot_NNN.mcap")
    p.add_argument("--snapshot-after", type=float, default=None, metavar="M",
                   help="seconds after a trigger that go into its snapshot")
    p.add_argument("--snapshot-only", action="store_true", help="write the snapshots only, no continuous file")
    p.add_argument("--zenoh-config", metavar="FILE", default=None, help=zenoh_help)
    p.add_argument("--listen", action="store_true", help=listen_help)
    p.set_defaults(handler=_record)

    p = sub.add_parser("diagnose", parents=[common],
                       help="1X, f_M and f_M ± k·f_r per window from a recording")
    p.add_argument("file", metavar="FILE", nargs="?", default=None,
                   help="recording: .mcap, .npz or .csv (layouts in docs/design.md)")
    p.add_argument("--live", action="store_true",
                   help="subscribe to the rig on zenoh and publish reports on rig/<id>/diag/<channel>")
    p.add_argument("--hop", type=float, default=0.5, metavar="S", help="with --live: a report every S s (default 0.5)")
    p.add_argument("--nice", type=int, default=MONITOR_NICE, metavar="N",
                   help=f"with --live: lower this monitor's CPU priority by N (0–19, default {MONITOR_NICE}) "
                        "so that the rig keeps its pace on a busy machine")
    p.add_argument("--zenoh-config", metavar="FILE", default=None, help=zenoh_help)
    p.add_argument("--listen", action="store_true", help=listen_help)
    p.add_argument("--json", metavar="OUT", default=None, help="write the results as JSON")
    p.add_argument("--window", type=float, default=1.0, metavar="S", help="window length (s)")
    p.add_argument("--channels", metavar="A,B", action="append", default=None,
                   help="channels to analyse, comma-separated (default: all)")
    p.add_argument("--plots", metavar="DIR", default=None,
                   help="directory for the PNGs (default: next to --json)")
    p.add_argument("--band", metavar="LO:HI", default=None, help="f_M search band in Hz")
    p.add_argument("--locked-orders", metavar="O,...", default=None,
                   help="speed-locked orders besides n·f_r, or 'none' (default: the rig's CRB roller pass)")
    p.add_argument("--pfa", type=float, default=None, metavar="P",
                   help="false-alarm probability of a line per window (default 1e-3)")
    p.add_argument("--f-m", type=float, default=None, metavar="HZ",
                   help="f_M to decide at, e.g. the stator mode of rig modal (default: the stator line "
                        "the run shows; at constant speed none can be confirmed)")
    p.set_defaults(handler=_diagnose)

    p = sub.add_parser("replay", parents=[common], help="a log back on zenoh: same keys, bytes and timing")
    p.add_argument("files", nargs="+", metavar="FILE.mcap", help="a log, or the files of a split recording")
    pace = p.add_mutually_exclusive_group()
    pace.add_argument("--rate", type=float, default=1.0, metavar="X", help="log seconds per wall second, 0.1..100 (default 1)")
    pace.add_argument("--max", action="store_true", help="as fast as the consumers take (back-pressure, nothing dropped)")
    p.add_argument("--start", type=float, default=0.0, metavar="S", help="begin S seconds into the log")
    p.add_argument("--end", type=float, default=None, metavar="S", help="stop S seconds into the log")
    p.add_argument("--keys", "--topics", dest="keys", default=None, metavar="EXPR",
                   help="only topics this key expression includes (as rig record --keys)")
    p.add_argument("--loop", action="store_true", help="start again at the end, until stopped")
    p.add_argument("--paused", action="store_true", help="start paused (step with s, or a 'step' on the control key)")
    p.add_argument("--wait-subscribers", type=float, default=2.0, metavar="S",
                   help="wait up to S seconds for a subscriber, before the first message and whenever "
                        "none is left (default 2); then go on, counting what reaches nobody")
    p.add_argument("--zenoh-config", metavar="FILE", default=None, help=zenoh_help)
    p.add_argument("--listen", action="store_true", help=listen_help)
    p.set_defaults(handler=_replay)

    p = sub.add_parser("export", parents=[common], help="a log's channels as NPZ or CSV (the files rig diagnose reads)")
    p.add_argument("files", nargs="+", metavar="FILE.mcap", help="a log, or the files of a split recording")
    p.add_argument("--to", required=True, choices=EXPORT_FORMATS, help="output format")
    p.add_argument("--out", default=None, metavar="FILE", help="output file (default: the first input with the new suffix)")
    p.add_argument("--channels", action="append", default=None, metavar="NAMES",
                   help="only these channels (comma-separated, repeatable; default all)")
    p.add_argument("--raw", action="store_true", help="ADC counts instead of engineering units")
    p.set_defaults(handler=_export)

    p = sub.add_parser("recover", parents=[common], help="a damaged or unfinished MCAP → a new, indexed file")
    p.add_argument("input", metavar="IN", help="the damaged file")
    p.add_argument("output", metavar="OUT", help="the new file (.mcap)")
    p.set_defaults(handler=_recover)

    p = sub.add_parser("view", parents=[common], help="Rerun viewer: the rig live from zenoh, or a log")
    p.add_argument("--from", dest="from_log", nargs="+", metavar="F.mcap", default=None,
                   help="build the recording from a log (a file or the files of a split series), as fast as it reads")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--spawn", action="store_true", help="open the native viewer (default where a display exists)")
    where.add_argument("--web", action="store_true", help="serve the web viewer and print its URL (default live, no display)")
    where.add_argument("--save", metavar="F.rrd", default=None,
                       help="record to a file, headless (default for --from without a display: beside the log)")
    p.add_argument("--bind", default="127.0.0.1", metavar="ADDR", help="address the viewer listens on (default loopback)")
    p.add_argument("--port", type=int, default=9876, help="gRPC port of the viewer (default 9876)")
    p.add_argument("--web-port", type=int, default=9090, help="HTTP port of the web viewer (default 9090)")
    p.add_argument("--memory-limit", default="2GB", metavar="SIZE",
                   help="viewer memory, e.g. 2GB or 25%%; beyond it the oldest data go (default 2GB)")
    p.add_argument("--campbell", metavar="JSON", default=None,
                   help="`rig modal --json` output for the Campbell diagram (default: computed in the background, cached)")
    p.add_argument("--fmax", type=float, default=1000.0, metavar="HZ", help="top of spectra and map (default 1000 Hz)")
    p.add_argument("--map-channel", default="frame3_v", metavar="CH",
                   help="channel of the rpm–frequency map and the measured Campbell peaks (default frame3_v)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="live: stop after S seconds")
    p.add_argument("--exit-when-finished", action="store_true", help="live: stop when the rig reports it finished")
    p.add_argument("--nice", type=int, default=MONITOR_NICE, metavar="N",
                   help=f"live: lower the viewer's CPU priority by N (0–19, default {MONITOR_NICE}) "
                        "so that the rig keeps its pace on a busy machine")
    p.add_argument("--zenoh-config", metavar="FILE", default=None, help=zenoh_help)
    p.add_argument("--listen", action="store_true", help=listen_help)
    p.set_defaults(handler=_view)

    p = sub.add_parser("campaign", parents=[common],
                       help="many scenarios offline, detectors applied and scored (ROC, AUC, P_D, delays)")
    p.add_argument("spec", metavar="SPEC.toml", help="campaign spec (classes of scenarios, detectors)")
    p.add_argument("--out", required=True, metavar="DIR", help="results directory (resumed if it holds this campaign)")
    p.add_argument("--workers", type=int, default=2, metavar="N", help="parallel runs (default 2)")
    p.add_argument("--backend", choices=("local", "dask"), default="local",
                   help="local process pool (default) or Dask distributed (extra [dask])")
    p.add_argument("--scheduler", metavar="ADDR", default=None,
                   help="with --backend dask: scheduler address (default: a LocalCluster of N workers)")
    for flag, what in (("--tls-ca-file", "CA certificate the scheduler's is checked against"),
                       ("--tls-cert", "this client's certificate"), ("--tls-key", "its private key")):
        p.add_argument(flag, metavar="FILE", default=None, help=f"with --scheduler: TLS, {what} (PEM)")
    p.add_argument("--allow-code-outside-spec", action="store_true",
                   help="run detector code (file.py:function, module:function) from outside the spec's "
                        "folder tree too")
    p.set_defaults(handler=_campaign)
    return parser


def _modal(cfg: dict[str, Any], args: argparse.Namespace) -> int:
    json_path = _output(args.json, "--json")
    plot_path = _image(args.plot, "--plot")
    commands = importlib.import_module("rig.commands")
    return commands.modal(cfg, json_path=json_path, plot_path=plot_path)


def _simulate(cfg: dict[str, Any], args: argparse.Namespace) -> int:
    if args.scenario is None and args.rpm is None and args.ramp is None:
        raise UsageError("one of --rpm, --ramp or --scenario is required")
    if args.scenario is None and args.duration is None:
        raise UsageError("--duration is required (or give --scenario)")
    ramp = _speeds(cfg, args.rpm, args.ramp)
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise UsageError(f"--duration must be > 0 s (got {args.duration})")
    if args.fs is not None and not (math.isfinite(args.fs) and args.fs > 0):
        raise UsageError(f"--fs must be > 0 Hz (got {args.fs})")
    out = _output(args.out, "--out")
    if out is None or out.suffix.lower() not in (".npz", ".mcap"):
        raise UsageError(f"--out must end in .npz or .mcap (got '{args.out}')")
    if out.suffix.lower() == ".mcap" and args.fs is not None:
        raise UsageError("--fs: an MCAP run uses sim.fs and daq.sample_rate; set those with --set")
    if args.scenario is not None:
        _readable(args.scenario, "--scenario")
        return importlib.import_module("rig.commands").simulate_scenario(
            cfg, args.scenario, out=out, rpm=args.rpm, ramp=ramp, duration=args.duration, fs=args.fs,
            rig_id=cfg["rig"]["id"])
    commands = importlib.import_module("rig.commands")
    return commands.simulate(cfg, rpm=args.rpm, ramp=ramp, duration=args.duration,
                             fs=args.fs, out=out, rig_id=cfg["rig"]["id"])


def _run(cfg: dict[str, Any], args: argparse.Namespace) -> int:
    from sim.simulate import Profile

    nodes = importlib.import_module("rig.nodes")
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise UsageError(f"--duration must be > 0 s (got {args.duration})")
    if not (math.isfinite(args.speed_factor) and 0.01 <= args.speed_factor <= 100):
        raise UsageError(f"--speed-factor must be in 0.01..100 (got {args.speed_factor})")
    cfg["run"]["realtime"] = cfg["run"]["realtime"] or args.realtime
    if cfg["run"]["realtime"]:        # refused before anything starts, not after the recorder has
        from rig.source.pacing import realtime_scheduling

        if why := realtime_scheduling(probe=True):
            raise UsageError(f"{'--realtime' if args.realtime else 'run.realtime'}: {why}")
    _listen(cfg, args)
    if args.scenario is not None:
        _readable(args.scenario, "--scenario")
        record = _output(args.record, "--record")
        if record is not None and record.suffix.lower() != ".mcap":
            raise UsageError(f"--record must end in .mcap (got '{args.record}')")
        _readable(args.zenoh_config, "--zenoh-config")
        ramp = _speeds(cfg, args.rpm, args.ramp)
        return importlib.import_module("rig.commands").run_scenario(
            cfg, args.scenario, rpm=args.rpm, ramp=ramp,
            duration=args.duration, rig_id=cfg["rig"]["id"], speed_factor=args.speed_factor,
            record=record, zenoh_config=args.zenoh_config, view=args.view)
    if args.rpm is not None or args.ramp is not None:
        if args.duration is None:
            raise UsageError("--duration is needed with --rpm or --ramp")
        ramp = _speeds(cfg, args.rpm, args.ramp)
        if ramp is None:
            profile = Profile.constant(args.rpm, args.duration)
        else:
            profile = Profile.ramp(*ramp, args.duration)
    else:
        profile = nodes.cut(nodes.default_profile(cfg), args.duration)
    record = _output(args.record, "--record")
    if record is not None and record.suffix.lower() != ".mcap":
        raise UsageError(f"--record must end in .mcap (got '{args.record}')")
    _readable(args.zenoh_config, "--zenoh-config")
    return nodes.run(cfg, profile=profile, rig_id=cfg["rig"]["id"], speed_factor=args.speed_factor,
                     record=record, zenoh_config=args.zenoh_config, view=args.view)


def _record(cfg: dict[str, Any], args: argparse.Namespace) -> int:
    out = _output(args.out, "--out")
    if out.suffix.lower() != ".mcap":
        raise UsageError(f"--out must end in .mcap (got '{args.out}')")
    for v, flag in ((args.split_mb, "--split-mb"), (args.split_s, "--split-s")):
        if v is not None and not (math.isfinite(v) and v > 0):
            raise UsageError(f"{flag} must be > 0 (got {v})")
    if not args.keys.startswith("rig/"):
        raise UsageError(f"--keys must be a key expression under rig/ (got '{args.keys}')")
    for v, flag in ((args.snapshot_before, "--snapshot-before"), (args.snapshot_after, "--snapshot-after")):
        if v is not None and not (math.isfinite(v) and 0 <= v <= 3600):
            raise UsageError(f"{flag} must be in 0..3600 s (got {v})")
    snapshots = args.snapshot_before is not None or args.snapshot_after is not None
    if snapshots and not (args.snapshot_before or args.snapshot_after):
        raise UsageError("--snapshot-before and --snapshot-after are both 0: a snapshot would be empty")
    if args.snapshot_only and not snapshots:
        raise UsageError("--snapshot-only needs --snapshot-before and/or --snapshot-after")
    _readable(args.zenoh_config, "--zenoh-config")
    _listen(cfg, args)
    nodes = importlib.import_module("rig.nodes")
    return nodes.record(cfg, out=out, key_expr=args.keys, zenoh_config=args.zenoh_config,
                        split_mb=args.split_mb, split_s=args.split_s,
                        snapshot_before_s=args.snapshot_before, snapshot_after_s=args.snapshot_after,
                        snapshot_only=args.snapshot_only)


def _replay(cfg: dict[str, Any], args: argparse.Namespace) -> int:
    from replay.player import PlayOptions

    try:
        options = PlayOptions(rate=args.rate, max_speed=args.max, start_s=args.start, end_s=args.end,
                              loop=args.loop, keys=args.keys)
    except ValueError as e:
        raise UsageError(str(e)) from None
    if args.keys is not None and not args.keys.startswith("rig/"):
        raise UsageError(f"--keys must be a key expression under rig/ (got '{args.keys}')")
    if not (math.isfinite(args.wait_subscribers) and args.wait_subscribers >= 0):
        raise UsageError(f"--wait-subscribers must be >= 0 s (got {args.wait_subscribers})")
    for f in args.files:
        _readable(f, "FILE")
    _readable(args.zenoh_config, "--zenoh-config")
    _listen(cfg, args)
    nodes = importlib.import_module("rig.nodes")
    return nodes.replay(cfg, files=[Path(f) for f in args.files], options=options,
                        zenoh_config=args.zenoh_config, paused=args.paused,
                        wait_subscribers_s=args.wait_subscribers)


def _export(cfg: dict[str, Any], args: argparse.Namespace) -> int:
    for f in args.files:
        _readable(f, "FILE")
    out = _output(args.out, "--out") if args.out else Path(args.files[0]).with_suffix("." + args.to)
    if out.suffix.lower() != "." + args.to:
        raise UsageError(f"--out must end in .{args.to} for --to {args.to} (got '{out}')")
    if any(Path(f).resolve() == out.resolve() for f in args.files):
        raise UsageError(f"--out is an input file: '{out}'")
    channels = None
    if args.channels:
        channels = [c.strip() for group in args.channels for c in group.split(",") if c.strip()]
    logs = importlib.import_module("rig.logs")
    return logs.export([Path(f) for f in args.files], out=out, fmt=args.to, channels=channels, raw=args.raw)


def _recover(cfg: dict[str, Any], args: argparse.Namespace) -> int:
    _readable(args.input, "IN")
    out = _output(args.output, "OUT")
    if out.suffix.lower() != ".mcap":
        raise UsageError(f"OUT must end in .mcap (got '{args.output}')")
    logs = importlib.import_module("rig.logs")
    return logs.recover(Path(args.input), out)


def _view(cfg: dict[str, Any], args: argparse.Namespace) -> int:
    from rig.bus.wire import CHANNELS

    paths = [Path(f) for f in args.from_log] if args.from_log else None
    for f in paths or []:
        _readable(str(f), "--from")
    save = _output(args.save, "--save")
    if save is not None and save.suffix.lower() != ".rrd":
        raise UsageError(f"--save must end in .rrd (got '{args.save}')")
    for v, flag in ((args.port, "--port"), (args.web_port, "--web-port")):
        if not 0 < v < 65536:
            raise UsageError(f"{flag} must be a port in 1..65535 (got {v})")
    if not (math.isfinite(args.fmax) and args.fmax > 0):
        raise UsageError(f"--fmax must be > 0 Hz (got {args.fmax})")
    if args.map_channel not in CHANNELS:
        raise UsageError(f"--map-channel must be one of {', '.join(CHANNELS)} (got '{args.map_channel}')")
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise UsageError(f"--duration must be > 0 s (got {args.duration})")
    _readable(args.campbell, "--campbell")
    _readable(args.zenoh_config, "--zenoh-config")
    if paths is not None and args.listen:
        raise UsageError("--listen is for the live viewer, not --from (a log needs no bus)")
    _listen(cfg, args)
    if paths is None:
        _lower_priority(args.nice)
    from rig.viewer.run import run_view
    from rig.viewer.state import ViewOptions

    mode = "spawn" if args.spawn else "web" if args.web else "save" if save is not None else None
    opt = ViewOptions(fmax_hz=args.fmax, map_channel=args.map_channel,
                             campbell_file=Path(args.campbell) if args.campbell else None)
    return run_view(cfg, from_paths=paths, mode=mode, save=save, bind=args.bind, port=args.port,
                           web_port=args.web_port, memory_limit=args.memory_limit, opt=opt,
                           duration_s=args.duration, exit_when_finished=args.exit_when_finished,
                           zenoh_config=args.zenoh_config)


def _exposure(cfg: dict[str, Any], sets: list[str]) -> None:
    """A bus endpoint beyond loopback only when the command line names it (``--set``): a
    shared ``--config`` file cannot open the rig to the network."""
    ep = cfg["bus"]["endpoint"]
    if not is_loopback(ep) and not any(s.partition("=")[0].strip() == "bus.endpoint" for s in sets):
        raise UsageError(f"bus.endpoint '{ep}' (from --config) listens beyond this machine: give it on the "
                         f"command line (--set bus.endpoint={ep}) to mean it")


def _listen(cfg: dict[str, Any], args: argparse.Namespace) -> None:
    """``--listen`` into ``bus.listen``; refused beside ``--zenoh-config``, whose file says
    where to listen (zenoh fails on a listen endpoint that is taken anyway)."""
    cfg["bus"]["listen"] = cfg["bus"]["listen"] or args.listen
    if cfg["bus"]["listen"] and args.zenoh_config is not None:
        raise UsageError(f"{'--listen' if args.listen else 'bus.listen'} goes with bus.endpoint, not with "
                         f"--zenoh-config (the file's own listen endpoints fail when taken)")


def _speeds(cfg: dict[str, Any], rpm: float | None, ramp: str | None) -> tuple[float, float] | None:
    """``--rpm`` checked against the model's speed range, ``--ramp A:B`` parsed and checked."""
    if rpm is not None:
        check_speeds(cfg, [rpm], "--rpm", constant=True)
    if ramp is None:
        return None
    a, sep, b = ramp.partition(":")
    try:
        speeds = (float(a), float(b))
    except ValueError:
        speeds = None
    if not sep or speeds is None:
        raise UsageError(f"--ramp must be A:B in rpm, e.g. 0:7000 (got '{ramp}')")
    check_speeds(cfg, speeds, "--ramp")
    return speeds


def _readable(path: str | None, flag: str) -> None:
    """An input file that can be read, else the one wording of every command."""
    if path is not None and (why := cannot_read(path)):
        raise UsageError(f"{flag}: cannot read '{path}': {why}")


def _diagnose(cfg: dict[str, Any], args: argparse.Namespace) -> int:
    channels = [c.strip() for v in args.channels for c in v.split(",") if c.strip()] if args.channels else None
    diagnose = importlib.import_module("rig.diagnostics.report")
    if args.live:
        if args.file is not None:
            raise UsageError("give either FILE or --live, not both")
        for v, flag in ((args.window, "--window"), (args.hop, "--hop")):
            if not (math.isfinite(v) and v > 0):
                raise UsageError(f"{flag} must be > 0 s (got {v})")
        _readable(args.zenoh_config, "--zenoh-config")
        _listen(cfg, args)
        _lower_priority(args.nice)
        try:
            params = diagnose._params(cfg, args.band, args.locked_orders, args.pfa)
        except ValueError as e:
            raise UsageError(str(e)) from None
        nodes = importlib.import_module("rig.nodes")
        if args.f_m is not None and not (math.isfinite(args.f_m) and args.f_m > 0):
            raise UsageError(f"--f-m must be > 0 Hz (got {args.f_m})")
        return nodes.diagnose_live(cfg, zenoh_config=args.zenoh_config, window_s=args.window,
                                   hop_s=args.hop, params=params, channels=channels, f_m_hz=args.f_m)
    if args.file is None:
        raise UsageError("diagnose needs FILE (.mcap, .npz, .csv) or --live")
    if args.listen:
        raise UsageError("--listen goes with --live (a recording needs no bus)")
    _readable(args.file, "FILE")
    return diagnose.command(cfg, args.file, json_out=args.json, window_s=args.window, channels=channels,
                            plots_dir=args.plots, band=args.band, locked_orders=args.locked_orders,
                            pfa=args.pfa, f_m_hz=args.f_m)


def _campaign(cfg: dict[str, Any], args: argparse.Namespace) -> int:
    _readable(args.spec, "SPEC")
    tls_files = (args.tls_ca_file, args.tls_cert, args.tls_key)
    if any(tls_files) and not all(tls_files):
        raise UsageError("--tls-ca-file, --tls-cert and --tls-key go together")
    for path, flag in zip(tls_files, ("--tls-ca-file", "--tls-cert", "--tls-key")):
        _readable(path, flag)
    return importlib.import_module("rig.campaign.runners").command(
        cfg, args.spec, out=args.out, workers=args.workers, backend=args.backend, scheduler=args.scheduler,
        allow_code_outside=args.allow_code_outside_spec, tls=tls_files if all(tls_files) else None)


# Live monitors (diagnose --live, view) run niced: on 2 cores shared with the rig, the
# recorder and each other, their bursts (an FFT pass, a Rerun batch) otherwise delay the
# rig's publishing (issue 3: p99 lag < 50 ms). The recorder keeps the default priority: it
# must keep up, or its back-pressure stalls the rig.
MONITOR_NICE = 10


def _lower_priority(n: int) -> None:
    """Lower this process's CPU priority by n (its children inherit it)."""
    if not 0 <= n <= 19:
        raise UsageError(f"--nice must be in 0..19 (got {n})")
    if n:
        os.nice(n)


def _output(path: str | None, flag: str) -> Path | None:
    """An output path whose directory exists."""
    if path is None:
        return None
    p = Path(path)
    if not p.name or not p.parent.is_dir():
        raise UsageError(f"{flag}: directory does not exist for '{path}'")
    return p


def _image(path: str | None, flag: str) -> Path | None:
    """An output image path whose directory exists and whose suffix matplotlib can write."""
    p = _output(path, flag)
    if p is None:
        return None
    from matplotlib.figure import Figure

    kinds = Figure().canvas.get_supported_filetypes()
    if p.suffix.lower().lstrip(".") not in kinds:
        raise UsageError(f"{flag} must end in an image format ({', '.join('.' + k for k in sorted(kinds))}; "
                         f"got '{path}')")
    return p


def _error(message: str) -> int:
    print(f"rig: error: {' '.join(message.split())}", file=sys.stderr)
    return 2


def _internal(e: Exception) -> int:
    if os.environ.get("RIG_DEBUG"):
        raise e
    message = " ".join(str(e).split())
    print(f"rig: internal error: {type(e).__name__}: {message} "
          f"(set RIG_DEBUG=1 for the traceback)", file=sys.stderr)
    return 1


if __name__ == "__main__":
    sys.exit(main())
