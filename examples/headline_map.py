"""The headline picture: rpm–frequency maps of the 3# Support and 3# Frame pickups over the
paper's run-up (1000 → 7000 rpm in 60 s, through the sensors and DAQ, as `rig simulate
--ramp 1000:7000 --duration 60 --out F.mcap` records it), with the frame mode f_M and the
lines f_M ± f_r (the V of the paper's Fig. 16 and 24) drawn as guides.

    .venv/bin/python examples/headline_map.py docs/headline_map.png [--set KEY=VALUE ...]
"""

import argparse
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from rig.config import load_config  # noqa: E402
from rig.diagnostics.loaders import load_channels  # noqa: E402
from rig.diagnostics.dsp import rpm_frequency_map  # noqa: E402
from rig.cli.commands import simulate_to_mcap  # noqa: E402
from rig.source.scenario import Plan  # noqa: E402
from sim.modal import stator_mode  # noqa: E402
from sim.model import build_model  # noqa: E402
from sim.simulate import Profile  # noqa: E402

ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
ap.add_argument("out", nargs="?", default="headline_map.png")
ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
a = ap.parse_args()
cfg = load_config(sets=a.set)
f_m = stator_mode(build_model(cfg))
with tempfile.TemporaryDirectory() as tmp:
    log = Path(tmp) / "ramp.mcap"
    simulate_to_mcap(Plan(cfg, Profile.ramp(1000.0, 7000.0, 60.0)), log, rig_id=cfg["rig"]["id"])
    chans, fs, rpm, _, _ = load_channels(log, ["support3_v", "frame3_v"])
fig, axs = plt.subplots(1, 2, figsize=(15, 6.5), sharey=True)
for ax, name in zip(axs, chans):
    r, f, amp = rpm_frequency_map(chans[name], fs, rpm, nperseg=int(fs), noverlap=int(fs) // 2, rpm_step=50.0)
    k = f <= 700.0
    db = 20 * np.log10(np.maximum(amp[:, k], 1e-30))
    mesh = ax.pcolormesh(f[k], r, db, shading="nearest", cmap="viridis", vmin=db.max() - 70, vmax=db.max())
    fig.colorbar(mesh, ax=ax, label="amplitude (dB re 1 m/s peak)")
    speeds = np.linspace(1000.0, 7000.0, 50)
    ax.plot(np.full_like(speeds, f_m), speeds, color="tab:red", lw=1.3, ls=(0, (6, 6)), label=f"f_M = {f_m:.1f} Hz (model)")
    for sign in (-1, 1):
        ax.plot(f_m + sign * speeds / 60.0, speeds, color="magenta", lw=1.3, ls=(0, (6, 6)),
                label="f_M ± f_r" if sign > 0 else None)
    for n in range(1, 8):
        ax.plot(n * speeds / 60.0, speeds, color="w", lw=0.5, ls=":", alpha=0.7, label="orders 1–7" if n == 1 else None)
    ax.set_xlim(0, 700)
    ax.set_xlabel("frequency (Hz)")
    ax.set_title(f"{name}: run-up 1000 → 7000 rpm in 60 s")
    ax.legend(loc="upper left", fontsize=8, facecolor="0.3", labelcolor="w")
axs[0].set_ylabel("speed (rpm)")
fig.tight_layout()
fig.savefig(a.out, dpi=80)
print(f"wrote {a.out}")
