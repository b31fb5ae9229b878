"""The log commands: ``rig export`` and ``rig recover`` (a file in, a file out, a summary
printed). The work is in ``replay.export`` and ``replay.recover``."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from rig.errors import InputError


def export(files: list[Path], *, out: Path, fmt: str, channels: list[str] | None, raw: bool) -> int:
    from replay.export import export as export_log

    from rig.cli.terminal import quoted

    t0 = time.perf_counter()
    grid, damaged = export_log(files, out, fmt=fmt, channels=channels, engineering=not raw)
    for line in damaged:
        print(f"export: {line}", file=sys.stderr)
    units = sorted(set(grid.units.values()))
    print(f"wrote {quoted(out)}: {len(grid.values)} channels × {grid.n} samples at {grid.fs_hz:g} Hz "
          f"({grid.n / grid.fs_hz:.2f} s, {', '.join(units)}) in {time.perf_counter() - t0:.1f} s")
    return 0


def recover(src: Path, dst: Path) -> int:
    """``rig recover``: written to a temporary file beside ``dst`` and moved there only when it
    holds a message, so that a file with nothing to recover leaves no empty log behind (and
    an existing ``dst`` untouched)."""
    from replay.recover import recover as recover_log

    from rig.cli.terminal import quoted

    if dst.exists() and dst.resolve() == src.resolve():
        recover_log(src, dst)                 # its refusal, in its words (OUT is IN)
    part = dst.with_name(f".{dst.name}.part")
    try:
        report = recover_log(src, part)
        if report.messages == 0:
            raise InputError(f"IN: nothing to recover in '{src}' ({report.describe()}); "
                             f"OUT not written")
        part.replace(dst)
    finally:
        part.unlink(missing_ok=True)
    print(f"recover: {report.describe()}", file=sys.stderr)
    print(f"wrote {quoted(dst)}: {report.messages} messages, a finished and indexed MCAP file")
    return 0
