"""A user detector for `rig campaign` (the interface of rig.detectors): the crest factor
(peak / RMS) of the support pickups per window, a classic indicator of impacts — a spalled
bearing, a rattling journal. Use it in a campaign spec as

    [[detector]]
    name = "crest"
    use = "detectors/crest_factor.py:crest_factor"   # relative to the spec, inside its folder
    [detector.options]
    channels = ["support3_v", "support3_h"]
"""

import numpy as np

from rig.campaign.detectors import Detection


def crest_factor(data, channels=("support3_v", "support3_h"), window_s=None):
    """One Detection per window: the largest crest factor over ``channels``."""
    for i0, i1, t_end in data.windows(window_s or data.meta.get("window_s", 1.0)):
        best, where = 0.0, None
        for c in channels:
            x = data.channel(c)[i0:i1]
            x = x - x.mean()
            rms = float(np.sqrt(np.mean(x * x)))
            cf = float(np.max(np.abs(x)) / rms) if rms > 0 else 0.0
            if cf > best:
                best, where = cf, c
        yield Detection(t_s=t_end, score=best, channel=where)
