"""Fill numba's on-disk cache: every compiled kernel of the simulator, called once with the
argument types the product passes, so that the first ``rig simulate``, ``rig run`` or
campaign after an install loads compiled code instead of compiling it (tens of seconds).

    python -m rig.cli.warm        # what `make install` runs (the rig's default config)

The kernels are ``cache=True``: numba keeps them next to their source (``sim/__pycache__``)
keyed by the source file's stamp, so a changed source compiles again on its next call, and
running this again refills the cache. Prints what it compiled and how long it took.
"""

from __future__ import annotations

import time


def dispatchers() -> dict[str, object]:
    """The numba dispatchers of the simulator, by qualified name."""
    from numba.core.registry import CPUDispatcher

    from . import bearing, integrate
    mods = [integrate, bearing]
    out = {}
    for mod in mods:
        for name, obj in vars(mod).items():
            if isinstance(obj, CPUDispatcher) and obj.__module__ == mod.__name__:
                out[f"{mod.__name__}.{name}"] = obj
    return out


def warm(cfg: dict) -> float:
    """Build the rig of ``cfg`` and run every path the product uses, briefly: ``run`` with a
    settle, ``stream`` in blocks, healthy and with each kind of fault in the kernel's
    arguments (rub, race defect, added loads), each integration method, both schemes.
    Returns seconds."""
    from .faults import FaultSchedule, Misalignment, OuterRace, Rub, Unbalance
    from .simulate import Profile, Simulator

    t0 = time.perf_counter()
    sim = Simulator(cfg)
    fs = float(cfg["sim"]["fs"])
    short = Profile.ramp(1000.0, 1010.0, 64 / fs)
    for method in ("event", "frozen", "implicit", "event-exact"):
        sim.run(short, settle=8 / fs, method=method)
    for _ in sim.stream(short, block=16, settle=8 / fs):
        pass
    faults = [Rub(onset_s=0.0), OuterRace(onset_s=0.0), Unbalance(onset_s=0.0), Misalignment(onset_s=0.0)]
    for _ in sim.stream(short, block=32, settle=8 / fs, faults=FaultSchedule(sim, faults)):
        pass
    sim.run(Profile.constant(1000.0, 64 / fs), settle=8 / fs)      # a constant speed: exact factorisations
    # the reference scheme (the tests' and benchmarks' yardstick)
    Simulator(cfg, scheme="reference", reduced=sim.red).run(short, settle=8 / fs)
    return time.perf_counter() - t0
