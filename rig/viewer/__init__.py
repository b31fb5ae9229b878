"""The viewer room: ``rig view``, the rig in Rerun, live from zenoh or straight from an MCAP log.

Messages come in as (key, schema, payload, receive time) — from ``bus.Inbox`` or from a log,
a consumer cannot tell which — and go out as a Rerun recording laid out by ``blueprint``:
time series (min/max envelopes and a full-rate timebase), spectra with 1X, 2X, ... and
f_M ± k·f_r markers, an rpm–frequency map, the Campbell diagram with the measured peaks,
1X Bode plots, orbits, the 1X operating deflection shape in 3D, alerts and status.

``app`` (``RigViewer``: messages in) composes ``state`` (what is held: rings, clock,
counts), ``panels`` (what is drawn) and ``model`` (the linear model's shape and Campbell,
from a child process); ``data`` and ``axes`` are its numerics and plot geometry (pure);
``blueprint`` the layout, ``sink`` where it shows, ``run`` the command's loops. The only
room that imports rerun.

Memory: temporal data are bounded by rate (≈ 0.1 MB/s) and the viewer drops its oldest
data at ``--memory-limit``; plots that are not over time are *static* entities overwritten
in place, so they cost their size once; this process keeps fixed-size ring buffers.
"""

import os

# `--save` streams without the footer and Sink.close writes it (rerun rrd optimize), so the
# file sink's warning that the file has none is off, unless the user sets RUST_LOG (read
# when rerun is imported; "warn" is the level of rerun's Python SDK without it)
os.environ.setdefault("RUST_LOG", "warn,re_log_encoding::rrd::file_sink=error")
