"""Run ``rig`` command lines in one process under a memory cap (tests/test_hostile.py).

Reads a JSON list of argument lists on stdin, runs each through ``rig.cli.main`` in this
process, and prints one JSON line per run: the exit code and what went to stderr. The
cap (``RLIMIT_AS``) is set by the caller before this interpreter starts, so a reader that
asks for the memory a hostile file declares fails here as MemoryError (an internal error,
exit 1) instead of swapping the machine.
"""

from __future__ import annotations

import contextlib
import io
import json
import sys


def main() -> int:
    from rig.cli import main as rig

    for argv in json.load(sys.stdin):
        err = io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            try:
                code = rig(argv)
            except SystemExit as e:          # argparse
                code = e.code
            except BaseException as e:       # noqa: BLE001 - reported to the test, not raised
                code, err = -1, io.StringIO(f"{type(e).__name__}: {e}")
        print(json.dumps({"argv": argv, "code": code, "stderr": err.getvalue()[-2000:]}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
