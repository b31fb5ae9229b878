"""Single key presses from the terminal, for interactive nodes (``rig replay``).

Only when stdin is a terminal and the process is in its foreground: the terminal goes to
cbreak mode (termios: no line buffering, no echo) and comes back as it was on exit, also
after an exception. Cbreak rather than full raw mode, so that Ctrl-C still raises SIGINT
and the node finishes its files as on any other interrupt.
"""

from __future__ import annotations

import contextlib
import os
import select
import sys
import threading
from collections.abc import Callable, Iterator


@contextlib.contextmanager
def key_presses(on_key: Callable[[str], None]) -> Iterator[bool]:
    """Call ``on_key(char)`` from a background thread for each key pressed; yields whether
    the keyboard is being read at all (False: stdin is not an interactive terminal)."""
    try:
        fd = sys.stdin.fileno()
        interactive = os.isatty(fd) and os.tcgetpgrp(fd) == os.getpgrp()
    except (OSError, ValueError, AttributeError):
        interactive = False
    if not interactive:
        yield False
        return
    import termios
    import tty

    old = termios.tcgetattr(fd)
    done = threading.Event()

    def read() -> None:
        while not done.is_set():
            ready, _, _ = select.select([fd], [], [], 0.1)
            if ready:
                ch = os.read(fd, 1)
                if not ch:
                    return
                on_key(ch.decode("utf-8", "replace"))

    tty.setcbreak(fd)
    th = threading.Thread(target=read, name="keyboard", daemon=True)
    th.start()
    try:
        yield True
    finally:
        done.set()
        th.join(0.5)
        termios.tcsetattr(fd, termios.TCSADRAIN, old)
