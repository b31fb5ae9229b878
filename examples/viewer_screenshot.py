"""docs/viewer.png: the viewer's overview of the paper's run-up, rendered on this machine.

    .venv/bin/python examples/viewer_screenshot.py [OUT.png]

Simulates 20 s of 1000 → 7000 rpm to an MCAP, builds the Rerun recording from it (`rig view
--from`), and renders the native viewer under Xvfb with software Vulkan (Debian packages
xvfb, mesa-vulkan-drivers).
"""

import subprocess
import sys
import tempfile
from pathlib import Path

from rig.viewer.sink import screenshot

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "docs" / "viewer.png"
    with tempfile.TemporaryDirectory() as d:
        mcap, rrd = Path(d) / "ramp.mcap", Path(d) / "ramp.rrd"
        rig = [sys.executable, "-m", "rig"]
        subprocess.run(rig + ["simulate", "--ramp", "1000:7000", "--duration", "20", "--out", str(mcap)], check=True)
        subprocess.run(rig + ["view", "--from", str(mcap), "--save", str(rrd)], check=True)
        print(f"wrote {screenshot(rrd, out, size='1600x1000')}")


if __name__ == "__main__":
    main()
