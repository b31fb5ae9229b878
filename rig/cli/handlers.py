"""What each ``rig`` command does with its parsed arguments: check them (a bad value is a
one-line UsageError, exit 2), then call the room that does the work. The rooms are imported
inside each function, so that ``rig --help`` and a command's start load only what it uses."""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path
from typing import Any

from rig.config import check_speeds, cannot_read, is_loopback
from rig.errors import UsageError
from rig.files import output_path


def modal(cfg: dict[str, Any], args: argparse.Namespace) -> int:
    json_path = output_path(args.json, "--json")
    plot_path = _image(args.plot, "--plot")
    from rig.cli import commands

    return commands.modal(cfg, json_path=json_path, plot_path=plot_path)


def simulate(cfg: dict[str, Any], args: argparse.Namespace) -> int:
    if args.scenario is None and args.rpm is None and args.ramp is None:
        raise UsageError("one of --rpm, --ramp or --scenario is required")
    if args.scenario is None and args.duration is None:
        raise UsageError("--duration is required (or give --scenario)")
    ramp = _speeds(cfg, args.rpm, args.ramp)
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise UsageError(f"--duration must be > 0 s (got {args.duration})")
    if args.fs is not None and not (math.isfinite(args.fs) and args.fs > 0):
        raise UsageError(f"--fs must be > 0 Hz (got {args.fs})")
    out = output_path(args.out, "--out")
    if out is None or out.suffix.lower() not in (".npz", ".mcap"):
        raise UsageError(f"--out must end in .npz or .mcap (got '{args.out}')")
    if out.suffix.lower() == ".mcap" and args.fs is not None:
        raise UsageError("--fs: an MCAP run uses sim.fs and daq.sample_rate; set those with --set")
    readable(args.scenario, "--scenario")
    from rig.cli import commands
    from rig.source.scenario import plan

    what = plan(cfg, args.scenario, rpm=args.rpm, ramp=ramp, duration=args.duration)
    return commands.simulate(what, fs=args.fs, out=out, rig_id=cfg["rig"]["id"])


def run(cfg: dict[str, Any], args: argparse.Namespace) -> int:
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
    readable(args.scenario, "--scenario")
    if (args.rpm is not None or args.ramp is not None) and args.duration is None:
        raise UsageError("--duration is needed with --rpm or --ramp")
    ramp = _speeds(cfg, args.rpm, args.ramp)
    record = output_path(args.record, "--record")
    if record is not None and record.suffix.lower() != ".mcap":
        raise UsageError(f"--record must end in .mcap (got '{args.record}')")
    readable(args.zenoh_config, "--zenoh-config")
    from rig.cli import nodes
    from rig.source.scenario import plan

    what = plan(cfg, args.scenario, rpm=args.rpm, ramp=ramp, duration=args.duration)
    return nodes.run(what, rig_id=cfg["rig"]["id"], speed_factor=args.speed_factor, record=record,
                     zenoh_config=args.zenoh_config, view=args.view)


def record(cfg: dict[str, Any], args: argparse.Namespace) -> int:
    out = output_path(args.out, "--out")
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
    readable(args.zenoh_config, "--zenoh-config")
    _listen(cfg, args)
    from rig.cli import nodes

    return nodes.record(cfg, out=out, key_expr=args.keys, zenoh_config=args.zenoh_config,
                        split_mb=args.split_mb, split_s=args.split_s,
                        snapshot_before_s=args.snapshot_before, snapshot_after_s=args.snapshot_after,
                        snapshot_only=args.snapshot_only)


def replay(cfg: dict[str, Any], args: argparse.Namespace) -> int:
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
        readable(f, "FILE")
    readable(args.zenoh_config, "--zenoh-config")
    _listen(cfg, args)
    from rig.cli import nodes

    return nodes.replay(cfg, files=[Path(f) for f in args.files], options=options,
                        zenoh_config=args.zenoh_config, paused=args.paused,
                        wait_subscribers_s=args.wait_subscribers)


def export(cfg: dict[str, Any], args: argparse.Namespace) -> int:
    for f in args.files:
        readable(f, "FILE")
    out = output_path(args.out, "--out") if args.out else Path(args.files[0]).with_suffix("." + args.to)
    if out.suffix.lower() != "." + args.to:
        raise UsageError(f"--out must end in .{args.to} for --to {args.to} (got '{out}')")
    if any(Path(f).resolve() == out.resolve() for f in args.files):
        raise UsageError(f"--out is an input file: '{out}'")
    channels = None
    if args.channels:
        channels = [c.strip() for group in args.channels for c in group.split(",") if c.strip()]
    from rig.cli import logs

    return logs.export([Path(f) for f in args.files], out=out, fmt=args.to, channels=channels, raw=args.raw)


def recover(cfg: dict[str, Any], args: argparse.Namespace) -> int:
    readable(args.input, "IN")
    out = output_path(args.output, "OUT")
    if out.suffix.lower() != ".mcap":
        raise UsageError(f"OUT must end in .mcap (got '{args.output}')")
    from rig.cli import logs

    return logs.recover(Path(args.input), out)


def view(cfg: dict[str, Any], args: argparse.Namespace) -> int:
    from rig.bus.wire import CHANNELS

    paths = [Path(f) for f in args.from_log] if args.from_log else None
    for f in paths or []:
        readable(str(f), "--from")
    save = output_path(args.save, "--save")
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
    readable(args.campbell, "--campbell")
    readable(args.zenoh_config, "--zenoh-config")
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


def exposure(cfg: dict[str, Any], sets: list[str]) -> None:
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


def readable(path: str | None, flag: str) -> None:
    """An input file that can be read, else the one wording of every command."""
    if path is not None and (why := cannot_read(path)):
        raise UsageError(f"{flag}: cannot read '{path}': {why}")


def diagnose(cfg: dict[str, Any], args: argparse.Namespace) -> int:
    channels = [c.strip() for v in args.channels for c in v.split(",") if c.strip()] if args.channels else None
    from rig.diagnostics import report as diagnose

    if args.live:
        if args.file is not None:
            raise UsageError("give either FILE or --live, not both")
        for v, flag in ((args.window, "--window"), (args.hop, "--hop")):
            if not (math.isfinite(v) and v > 0):
                raise UsageError(f"{flag} must be > 0 s (got {v})")
        readable(args.zenoh_config, "--zenoh-config")
        _listen(cfg, args)
        _lower_priority(args.nice)
        try:
            params = diagnose._params(cfg, args.band, args.locked_orders, args.pfa)
        except ValueError as e:
            raise UsageError(str(e)) from None
        from rig.cli import nodes

        if args.f_m is not None and not (math.isfinite(args.f_m) and args.f_m > 0):
            raise UsageError(f"--f-m must be > 0 Hz (got {args.f_m})")
        return nodes.diagnose_live(cfg, zenoh_config=args.zenoh_config, window_s=args.window,
                                   hop_s=args.hop, params=params, channels=channels, f_m_hz=args.f_m)
    if args.file is None:
        raise UsageError("diagnose needs FILE (.mcap, .npz, .csv) or --live")
    if args.listen:
        raise UsageError("--listen goes with --live (a recording needs no bus)")
    readable(args.file, "FILE")
    return diagnose.command(cfg, args.file, json_out=args.json, window_s=args.window, channels=channels,
                            plots_dir=args.plots, band=args.band, locked_orders=args.locked_orders,
                            pfa=args.pfa, f_m_hz=args.f_m)


def campaign(cfg: dict[str, Any], args: argparse.Namespace) -> int:
    readable(args.spec, "SPEC")
    tls_files = (args.tls_ca_file, args.tls_cert, args.tls_key)
    if any(tls_files) and not all(tls_files):
        raise UsageError("--tls-ca-file, --tls-cert and --tls-key go together")
    for path, flag in zip(tls_files, ("--tls-ca-file", "--tls-cert", "--tls-key")):
        readable(path, flag)
    from rig.campaign.runners import command

    return command(
        cfg, args.spec, out=args.out, workers=args.workers, backend=args.backend, scheduler=args.scheduler,
        allow_code_outside=args.allow_code_outside_spec, tls=tls_files if all(tls_files) else None)


def _lower_priority(n: int) -> None:
    """Lower this process's CPU priority by n (its children inherit it)."""
    if not 0 <= n <= 19:
        raise UsageError(f"--nice must be in 0..19 (got {n})")
    if n:
        os.nice(n)


def _image(path: str | None, flag: str) -> Path | None:
    """An output image path whose directory exists and whose suffix matplotlib can write."""
    p = output_path(path, flag)
    if p is None:
        return None
    from matplotlib.figure import Figure

    kinds = Figure().canvas.get_supported_filetypes()
    if p.suffix.lower().lstrip(".") not in kinds:
        raise UsageError(f"{flag} must end in an image format ({', '.join('.' + k for k in sorted(kinds))}; "
                         f"got '{path}')")
    return p
