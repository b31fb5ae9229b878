"""The ``rig`` command: parse the arguments (``parser``), load the configuration, run the
command's handler (``handlers``; the offline commands' work in ``commands`` and ``logs``, the
bus nodes ``rig run``, ``record``, ``replay``, ``diagnose --live`` in ``nodes``). Bad input is
an ``InputError``: one line, exit 2."""

from __future__ import annotations

import argparse
import os
import sys
import warnings
from collections.abc import Sequence

from rig.cli.handlers import exposure, readable
from rig.cli.parser import build_parser
from rig.config import load_config, os_reason
from rig.errors import input_message


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``rig`` command; returns the exit code."""
    args = build_parser().parse_args(argv)
    with warnings.catch_warnings():
        warnings.showwarning = _warning_line
        return _main(args)


def _warning_line(message, category, filename, lineno, file=None, line=None) -> None:
    """A Python warning as one line for the user: what it says, not where in our code."""
    print(f"rig: warning: {' '.join(str(message).split())}", file=sys.stderr)


def _main(args: argparse.Namespace) -> int:
    try:
        config = args.config if args.config is not None else args.top_config
        readable(config, "--config")
        cfg = load_config(config, [*args.top_set, *args.set])
        exposure(cfg, [*args.top_set, *args.set])
        return int(args.handler(cfg, args))
    except ValueError as e:                       # InputError is one
        if (line := input_message(e)) is not None:
            return _error(line)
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


