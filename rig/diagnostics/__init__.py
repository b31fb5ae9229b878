"""The diagnostics room: recordings or the live bus in, the run's lines out.

``dsp`` (spectra, shaft angle, orders, envelopes), ``detect`` (one window of one channel),
``lines`` (the f_M line detector: tracks across the run, their kinds, the decision per
window), ``loaders`` (MCAP/NPZ/CSV to arrays), ``analysis`` (a whole run, offline),
``report`` (``rig diagnose``: table, JSON, plots), ``live`` (``rig diagnose --live``), ``plots``.
"""
