"""The source room: the simulated rig as messages.

``simulated`` (``RigSource``: the simulator, sensors and DAQ turned into wire messages
block by block), ``pacing`` (the live loop: blocks computed ahead and published to the
wall clock, the link ledger), ``scenario`` (a scenario file: faults, profile, config).
"""
