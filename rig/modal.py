"""The linear model's modal document: the Campbell diagram (frequencies and whirl per
speed), the critical speeds and the 3# Frame local mode. ``rig modal --json`` writes it;
the viewer's Campbell diagram reads the same layout (docs/design.md)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def campbell_doc(model, speeds_rpm: Sequence[float], *, fmax_hz: float = 450.0,
                 with_critical: bool = True):
    """(the document, the ``sim.modal`` Campbell result) for a built ``sim.model.Model`` on
    the speed grid ``speeds_rpm``; critical speeds up to its last speed (or none)."""
    from sim import modal as md

    speeds = np.asarray(speeds_rpm, float)
    camp = md.campbell(model, speeds, fmax_hz=fmax_hz)
    doc = {
        "critical_speeds_rpm": md.critical_speeds(model, max_rpm=float(speeds[-1])) if with_critical else [],
        "stator_mode_hz": md.stator_mode(model, 0.0),
        "stator_mode_hz_at_max_rpm": md.stator_mode(model, float(speeds[-1])),
        "campbell": {"speeds_rpm": speeds.tolist(), "frequencies_hz": camp.frequencies_hz,
                     "whirl": camp.whirl},
    }
    return doc, camp
