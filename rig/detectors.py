"""The campaign detectors under the name campaign specs use (``use = "rig.detectors:fm_sideband"``)
and user detectors import (``from rig.detectors import Detection``): rig.campaign.detectors'."""

from rig.campaign.detectors import (  # noqa: F401
    BUILTIN,
    PROBES,
    STATOR_PICKUPS,
    Detection,
    RunData,
    envelope,
    fm_margin,
    fm_sideband,
    order_2x,
    resolve,
    run_detector,
    vector_1x_change,
)
