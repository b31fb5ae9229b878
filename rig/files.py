"""Files the rig writes: whole or not at all (through a temporary file made safely beside
them), at a path whose directory exists, JSON without NaN."""

from __future__ import annotations

import contextlib
import math
import os
from pathlib import Path

from rig.errors import InputError


def temporary_beside(path: Path, suffix: str = ".tmp") -> Path:
    """A new empty file in ``path``'s directory, of a name nobody can guess or have planted
    (``mkstemp``: created exclusively), with the mode ``path`` has or a new file would get."""
    import tempfile      # here: the CLI's start imports this module for output_path

    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=suffix)
    os.close(fd)
    try:
        mode = path.stat().st_mode & 0o777
    except OSError:
        mode = 0o666 & ~_umask()
    os.chmod(tmp, mode)
    return Path(tmp)


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def write_atomic(path: str | Path, data: bytes) -> None:
    """``data`` into ``path``: written to a ``temporary_beside`` it, then renamed over it;
    a reader sees the old file or the new one, never a part."""
    p = Path(path)
    tmp = temporary_beside(p)
    try:
        with open(tmp, "wb") as f:
            f.write(data)
        os.replace(tmp, p)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def output_path(path: str | None, flag: str) -> Path | None:
    """An output path whose directory exists (None for None); InputError naming ``flag``."""
    if path is None:
        return None
    p = Path(path)
    if not p.name or not p.parent.is_dir():
        raise InputError(f"{flag}: directory does not exist for '{path}'")
    return p


def output_dir(path: str | Path, flag: str) -> Path:
    """A directory to write into, made when it is not there (its parent must be);
    InputError naming ``flag``."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise InputError(f"{flag}: '{path}' is not a directory")
    if not p.parent.is_dir():
        raise InputError(f"{flag}: directory does not exist for '{path}'")
    p.mkdir(exist_ok=True)
    return p


def json_safe(v):
    """``v`` as plain JSON values: non-finite floats become null, numpy scalars Python's."""
    import numpy as np     # here, not at the top: the CLI's start (rig --help) imports this module

    def clean(x):
        if isinstance(x, dict):
            return {k: clean(y) for k, y in x.items()}
        if isinstance(x, (list, tuple)):
            return [clean(y) for y in x]
        if isinstance(x, (float, np.floating)):
            return float(x) if math.isfinite(x) else None
        if isinstance(x, np.integer):
            return int(x)
        if isinstance(x, np.bool_):
            return bool(x)
        return x

    return clean(v)
