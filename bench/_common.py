"""What the benchmarks share: a free loopback endpoint and the plain-text result table.

Imported as ``from _common import ...``: a bench runs as a script, ``bench/`` first on its path.
"""

from __future__ import annotations

import socket


def free_endpoint() -> str:
    """A loopback endpoint on a port the OS says is free (never 7447, the default rig's)."""
    while True:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        if port != 7447:
            return f"tcp/127.0.0.1:{port}"


def table(title: str, header: list[str], rows: list[list], notes=()) -> None:
    """Print ``rows`` under ``header``: the first column left, the others right-aligned."""
    cells = [[str(c) for c in r] for r in [header, *rows]]
    w = [max(len(r[i]) for r in cells) for i in range(len(header))]
    print(f"\n{title}")
    for j, r in enumerate(cells):
        print("  " + "  ".join(c.ljust(w[i]) if i == 0 else c.rjust(w[i]) for i, c in enumerate(r)))
        if j == 0:
            print("  " + "  ".join("-" * x for x in w))
    for n in notes:
        print(f"  {n}")
