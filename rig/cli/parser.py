"""The ``rig`` command line: every command's flags and help, and the handler each calls
(``rig.cli.handlers``). Parsing imports nothing heavy."""

from __future__ import annotations

import argparse

from rig.cli import handlers

# what rig export writes (replay.export.FORMATS, kept here so that parsing imports nothing)
EXPORT_FORMATS = ("npz", "csv")
# Live monitors (diagnose --live, view) run niced: on 2 cores shared with the rig, the
# recorder and each other, their bursts (an FFT pass, a Rerun batch) otherwise delay the
# rig's publishing (its p99 lag stays < 50 ms so). The recorder keeps the default priority:
# it must keep up, or its back-pressure stalls the rig.
MONITOR_NICE = 10
ZENOH_HELP = "zenoh JSON5 config (router, several hosts, TLS); default: peer on tcp/127.0.0.1:7447"
LISTEN_HELP = ("listen on bus.endpoint, or fail (exit 2) when its port is taken, instead of joining "
               "whoever holds it (= --set bus.listen=true)")


def build_parser() -> argparse.ArgumentParser:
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
    _offline(sub, common)
    _nodes(sub, common)
    _logs(sub, common)
    return parser


def _offline(sub, common: argparse.ArgumentParser) -> None:
    """The commands that read and write files: modal, simulate, diagnose, campaign."""
    p = sub.add_parser("modal", parents=[common],
                       help="Campbell diagram, critical speeds, stator local mode")
    p.add_argument("--json", metavar="OUT", default=None, help="write the results as JSON")
    p.add_argument("--plot", metavar="PNG", default=None, help="save the Campbell diagram")
    p.set_defaults(handler=handlers.modal)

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
    p.set_defaults(handler=handlers.simulate)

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
    p.add_argument("--zenoh-config", metavar="FILE", default=None, help=ZENOH_HELP)
    p.add_argument("--listen", action="store_true", help=LISTEN_HELP)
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
    p.set_defaults(handler=handlers.diagnose)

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
    p.set_defaults(handler=handlers.campaign)


def _nodes(sub, common: argparse.ArgumentParser) -> None:
    """The commands that run on the bus: run, record, view."""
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
    p.add_argument("--zenoh-config", metavar="FILE", default=None, help=ZENOH_HELP)
    p.add_argument("--listen", action="store_true", help=LISTEN_HELP)
    p.add_argument("--realtime", action="store_true",
                   help="pace and publish under SCHED_RR (Linux; CAP_SYS_NICE or ulimit -r >= 10), "
                        "so blocks leave on time with every core busy (= --set run.realtime=true)")
    p.add_argument("--scenario", metavar="FILE", default=None,
                   help="scenario TOML (profile, faults, noise, seed); --rpm/--ramp/--duration override its profile")
    p.set_defaults(handler=handlers.run)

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
    p.add_argument("--zenoh-config", metavar="FILE", default=None, help=ZENOH_HELP)
    p.add_argument("--listen", action="store_true", help=LISTEN_HELP)
    p.set_defaults(handler=handlers.record)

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
    p.add_argument("--zenoh-config", metavar="FILE", default=None, help=ZENOH_HELP)
    p.add_argument("--listen", action="store_true", help=LISTEN_HELP)
    p.set_defaults(handler=handlers.view)


def _logs(sub, common: argparse.ArgumentParser) -> None:
    """The commands on logs: replay, export, recover."""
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
    p.add_argument("--zenoh-config", metavar="FILE", default=None, help=ZENOH_HELP)
    p.add_argument("--listen", action="store_true", help=LISTEN_HELP)
    p.set_defaults(handler=handlers.replay)

    p = sub.add_parser("export", parents=[common], help="a log's channels as NPZ or CSV (the files rig diagnose reads)")
    p.add_argument("files", nargs="+", metavar="FILE.mcap", help="a log, or the files of a split recording")
    p.add_argument("--to", required=True, choices=EXPORT_FORMATS, help="output format")
    p.add_argument("--out", default=None, metavar="FILE", help="output file (default: the first input with the new suffix)")
    p.add_argument("--channels", action="append", default=None, metavar="NAMES",
                   help="only these channels (comma-separated, repeatable; default all)")
    p.add_argument("--raw", action="store_true", help="ADC counts instead of engineering units")
    p.set_defaults(handler=handlers.export)

    p = sub.add_parser("recover", parents=[common], help="a damaged or unfinished MCAP → a new, indexed file")
    p.add_argument("input", metavar="IN", help="the damaged file")
    p.add_argument("output", metavar="OUT", help="the new file (.mcap)")
    p.set_defaults(handler=handlers.recover)
