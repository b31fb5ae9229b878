"""``python -m rig.cli.warm`` (what ``make install`` runs): fill numba's on-disk cache with
every simulator kernel, built on the rig's default configuration (sim.warm does the work;
sim does not read the rig's config itself)."""

from __future__ import annotations

import sys

import numpy as np

from rig.config import load_config
from sim.warm import dispatchers, warm


def main() -> int:
    np.seterr(all="ignore")
    wall = warm(load_config())
    kinds = {name: len(d.signatures) for name, d in dispatchers().items() if d.signatures}
    print(f"warm: {sum(kinds.values())} kernel signatures compiled or loaded from the cache in {wall:.1f} s",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
