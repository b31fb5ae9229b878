"""Scenarios: a speed profile, faults with onsets and severities, noise and a seed, in one
TOML file; ``rig run --scenario F`` and ``rig simulate --scenario F`` run it, ``rig
campaign`` runs many. The format (every table optional but ``[profile]``)::

    [scenario]
    name = "clearance-wear"           # default: the file's stem
    description = "..."
    seed = 7                          # daq.seed and the sensor faults' random draws

    [profile]                         # one of:
    rpm = 5600.0                      #   a constant speed (needs duration_s)
    # ramp = [1000.0, 7000.0]         #   a linear ramp (needs duration_s)
    # t_s = [0, 5, 10]                #   knots of a piecewise-linear profile, with
    # rpm = [1000, 5600, 5600]        #   rpm one per knot
    # paper = true                    #   the paper's run of the config's [run] table
    duration_s = 10.0
    settle_s = 1.0                    # default sim.settle

    [noise]
    scale = 1.0                       # × every sensor and DAQ noise level

    [config]                          # rig config overrides, as --set (dotted keys or tables)
    "bearing3.clearance" = 0.0        # never bus.*, rig.id or run.*: where a session listens,
                                      # its keys and how it runs are the command line's

    [[fault]]                         # physics (sim.faults) or sensor (sensors.faults)
    type = "clearance"
    onset_s = 2.0                     # s from the profile's start; <= 0: built into the rig
    clearance_m = 2.0e-4
    growth_m_per_s = 1.0e-6

Fault types, their parameters and models: ``sim/faults.py`` (clearance, unbalance,
misalignment, rub, support_looseness, frame_crack, outer_race) and ``sensors/faults.py``
(probe_saturation, dropout, noise_burst, keyphasor_miss). Physics faults act from the first
40 ms block starting at or after their onset. ``examples/scenarios/`` holds a library.
A bad file stops before anything runs, with one line naming the key (exit code 2).
"""

from __future__ import annotations

import copy
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rig.config import apply_sets, check_speeds, read_toml
from rig.errors import InputError
from sensors.faults import SENSOR_FAULTS, SensorFault, sensor_fault_from_dict
from sim.faults import FAULTS, Fault, apply_to_config, fault_from_dict
from sim.simulate import Profile

NOISE_KEYS = (("sensors", "probe", "noise_density"), ("sensors", "pickup", "noise_density"),
              ("daq", "probe_noise_floor"), ("daq", "pickup_noise_floor"), ("sensors", "speed", "noise_rpm"))
_TABLES = {"scenario", "profile", "noise", "config", "fault"}
# what a shared file may not set: the bus (where a session listens), the rig's id (its keys)
# and the run (pacing, real-time scheduling)
_COMMAND_LINE_ONLY = ("bus", "rig.id", "run")


@dataclass
class Scenario:
    """A parsed scenario (see the module docstring)."""
    name: str
    profile: dict[str, Any]
    description: str = ""
    seed: int | None = None
    noise_scale: float = 1.0
    config: dict[str, Any] = field(default_factory=dict)   # dotted key → value
    faults: list[Fault | SensorFault] = field(default_factory=list)
    source: str | None = None

    # ------------------------------------------------------------ the rig it runs on
    def config_sets(self) -> list[str]:
        return [f"{k}={_toml_value(v)}" for k, v in self.config.items()]

    def rig_config(self, cfg: dict) -> dict:
        """The rig of this scenario: ``cfg`` with the [config] overrides, the noise scale,
        the seed and the built-in faults (onset ≤ 0) applied."""
        out = apply_sets(cfg, self.config_sets()) if self.config else copy.deepcopy(cfg)
        for path in NOISE_KEYS:
            node = out
            for p in path[:-1]:
                node = node[p]
            node[path[-1]] = float(node[path[-1]]) * self.noise_scale
        if self.seed is not None:
            out["daq"]["seed"] = int(self.seed)
        return apply_to_config(out, self.physics_faults)

    @property
    def physics_faults(self) -> list[Fault]:
        return [f for f in self.faults if isinstance(f, Fault)]

    @property
    def sensor_faults(self) -> list[SensorFault]:
        return [f for f in self.faults if isinstance(f, SensorFault)]

    def speed_profile(self, cfg: dict) -> Profile:
        """The speed profile (rpm, s from 0) on the rig ``cfg``."""
        p = self.profile
        dur = p.get("duration_s")
        if p.get("paper"):
            prof = paper_profile(cfg)
        elif "t_s" in p:
            prof = Profile(np.asarray(p["t_s"], float), np.asarray(p["rpm"], float))
        elif "ramp" in p:
            prof = Profile.ramp(float(p["ramp"][0]), float(p["ramp"][1]), float(dur))
        else:
            prof = Profile.constant(float(p["rpm"]), float(dur))
        if dur is not None and not math.isclose(prof.t[-1], dur):
            prof = with_duration(prof, float(dur))
        return prof

    def settle_s(self, cfg: dict) -> float:
        return float(self.profile.get("settle_s", cfg["sim"]["settle"]))

    def to_dict(self) -> dict:
        """JSON-able: what the run's ``meta`` and a campaign's results record."""
        return {"name": self.name, "description": self.description, "seed": self.seed,
                "profile": self.profile, "noise": {"scale": self.noise_scale}, "config": self.config,
                "faults": [f.to_dict() for f in self.faults], "source": self.source}


def paper_profile(cfg: dict) -> Profile:
    """The paper's run (Fig. 22): rpm_low → rpm_high → rpm_low, ramps from ``[run]``."""
    r = cfg["run"]
    t_up, t_down = float(r["ramp_up_s"]), float(r["ramp_down_s"])
    return Profile(np.array([0.0, t_up, t_up + t_down]),
                   np.array([r["rpm_low"], r["rpm_high"], r["rpm_low"]], float))


def with_duration(profile: Profile, duration_s: float) -> Profile:
    """The profile cut at ``duration_s``, or held at its last speed up to it."""
    t, rpm = np.asarray(profile.t, float), np.asarray(profile.rpm, float)
    if duration_s <= t[-1]:
        keep = t < duration_s
        tt = np.concatenate([t[keep], [duration_s]])
        return Profile(tt, np.interp(tt, t, rpm))
    return Profile(np.append(t, duration_s), np.append(rpm, rpm[-1]))


# ---------------------------------------------------------------- reading

def load_scenario(path: str | Path) -> Scenario:
    """Read and check a scenario file; InputError naming the file and key."""
    p = Path(path)
    doc = read_toml(p, "scenario file", InputError)
    try:
        return parse_scenario(doc, name=p.stem, source=str(p))
    except ValueError as e:
        raise InputError(f"scenario '{p}': {e}") from None


def parse_scenario(doc: dict, *, name: str = "scenario", source: str | None = None) -> Scenario:
    """A scenario from its TOML document (a dict); ValueError naming the key."""
    for k in doc:
        if k not in _TABLES:
            raise ValueError(f"unknown table [{k}] (expected {', '.join(sorted(_TABLES))})")
    head = _table(doc, "scenario")
    for k in head:
        if k not in ("name", "description", "seed"):
            raise ValueError(f"unknown key scenario.{k}")
    seed = head.get("seed")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or seed < 0):
        raise ValueError(f"scenario.seed must be an integer >= 0 (got {seed!r})")
    prof = _profile(_table(doc, "profile", required=True))
    noise = _table(doc, "noise")
    for k in noise:
        if k != "scale":
            raise ValueError(f"unknown key noise.{k}")
    scale = noise.get("scale", 1.0)
    if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not (math.isfinite(scale) and scale >= 0):
        raise ValueError(f"noise.scale must be a number >= 0 (got {scale!r})")
    config = _flatten(_table(doc, "config"), "")
    for k in config:
        if any(k == p or k.startswith(p + ".") for p in _COMMAND_LINE_ONLY):
            raise ValueError(f"config.{k}: a scenario cannot set bus.*, rig.id or run.* (the command line "
                             f"does: --set, --zenoh-config)")
    faults_raw = doc.get("fault", [])
    if not isinstance(faults_raw, list) or not all(isinstance(f, dict) for f in faults_raw):
        raise ValueError("fault must be an array of tables ([[fault]])")
    faults: list[Fault | SensorFault] = []
    for i, f in enumerate(faults_raw):
        try:
            faults.append(make_fault(f))
        except ValueError as e:
            raise ValueError(f"fault[{i}]: {e}") from None
    return Scenario(name=str(head.get("name", name)), description=str(head.get("description", "")),
                    seed=seed, profile=prof, noise_scale=float(scale), config=config, faults=faults,
                    source=source)


def make_fault(d: dict) -> Fault | SensorFault:
    """A physics or sensor fault from its table (by ``type``)."""
    kind = d.get("type")
    if kind in FAULTS:
        return fault_from_dict(d)
    if kind in SENSOR_FAULTS:
        return sensor_fault_from_dict(d)
    raise ValueError(f"type must be one of {', '.join([*FAULTS, *SENSOR_FAULTS])} (got {kind!r})")


def _table(doc: dict, key: str, required: bool = False) -> dict:
    v = doc.get(key)
    if v is None:
        if required:
            raise ValueError(f"[{key}] is required")
        return {}
    if not isinstance(v, dict):
        raise ValueError(f"{key} must be a table (got {v!r})")
    return v


def _num(v, key: str, lo: float = 0.0, strict: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < lo or (strict and v <= lo):
        raise ValueError(f"{key} must be a number {'>' if strict else '>='} {lo:g} (got {v!r})")
    return float(v)


def _profile(p: dict) -> dict:
    allowed = {"rpm", "ramp", "t_s", "paper", "duration_s", "settle_s"}
    for k in p:
        if k not in allowed:
            raise ValueError(f"unknown key profile.{k} (expected {', '.join(sorted(allowed))})")
    kinds = [k for k in ("ramp", "t_s", "paper") if k in p]
    if "rpm" in p and not isinstance(p["rpm"], list) and "t_s" not in p:
        kinds.append("rpm")
    if len(kinds) != 1:
        raise ValueError("profile needs exactly one of rpm = R, ramp = [A, B], t_s = [...] with rpm = [...], "
                         "paper = true")
    out = dict(p)
    if "duration_s" in p:
        out["duration_s"] = _num(p["duration_s"], "profile.duration_s", strict=True)
    if "settle_s" in p:
        out["settle_s"] = _num(p["settle_s"], "profile.settle_s")
    kind = kinds[0]
    if kind == "rpm":
        out["rpm"] = _num(p["rpm"], "profile.rpm")
    elif kind == "ramp":
        r = p["ramp"]
        if not isinstance(r, list) or len(r) != 2:
            raise ValueError(f"profile.ramp must be [A, B] in rpm (got {r!r})")
        out["ramp"] = [_num(v, "profile.ramp") for v in r]
    elif kind == "t_s":
        t, rpm = p["t_s"], p.get("rpm")
        if not isinstance(t, list) or not isinstance(rpm, list) or len(t) != len(rpm) or len(t) < 2:
            raise ValueError("profile.t_s and profile.rpm must be arrays of one length >= 2")
        out["t_s"] = [_num(v, "profile.t_s") for v in t]
        out["rpm"] = [_num(v, "profile.rpm") for v in rpm]
        if out["t_s"][0] != 0.0 or any(b <= a for a, b in zip(out["t_s"], out["t_s"][1:])):
            raise ValueError("profile.t_s must start at 0 and increase")
    elif p["paper"] is not True:
        raise ValueError(f"profile.paper must be true (got {p['paper']!r})")
    if kind in ("rpm", "ramp") and "duration_s" not in p:
        raise ValueError(f"profile.duration_s is needed with profile.{kind}")
    return out


def _flatten(d: dict, prefix: str) -> dict:
    out = {}
    for k, v in d.items():
        key = prefix + k
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise ValueError(f"config: unsupported value {v!r}")


# ---------------------------------------------------------------- running

@dataclass
class Plan:
    """What a run runs, the one input of ``rig run`` and ``rig simulate`` alike: the rig
    (for a scenario: its overrides, noise, seed, built-in faults and settle applied), the
    speed profile, and the scenario, or None for a plain run, which is a scenario without
    faults that records no scenario document."""
    cfg: dict
    profile: Profile
    scenario: Scenario | None = None

    @property
    def faults(self) -> list[Fault | SensorFault]:
        """The scenario's faults (physics and sensor); none in a plain run."""
        return list(self.scenario.faults) if self.scenario is not None else []

    @property
    def physics_faults(self) -> list[Fault]:
        return self.scenario.physics_faults if self.scenario is not None else []

    @property
    def sensor_faults(self) -> list[SensorFault]:
        return self.scenario.sensor_faults if self.scenario is not None else []

    @property
    def document(self) -> dict | None:
        """The scenario as the run's ``meta`` and an NPZ's ``scenario`` record it."""
        return self.scenario.to_dict() if self.scenario is not None else None

    @property
    def settle_s(self) -> float:
        return float(self.cfg["sim"]["settle"])

    @property
    def duration_s(self) -> float:
        return float(self.profile.t[-1] - self.profile.t[0])

    def describe(self) -> str | None:
        """The line that names the scenario and its faults (None for a plain run)."""
        return describe(self.scenario) if self.scenario is not None else None

    def source(self, *, rig_id: str, start_ns: int, simulator=None):
        """The RigSource of this run (its messages, live, into a file or as arrays);
        ``simulator``: one already built for ``cfg`` (a campaign reuses its reduction)."""
        from rig.source.simulated import RigSource

        return RigSource(self.cfg, self.profile, rig_id=rig_id, start_ns=start_ns,
                         block_s=float(self.cfg["run"]["block_s"]), simulator=simulator, faults=self.faults,
                         fault_seed=int(self.cfg["daq"]["seed"]), scenario=self.document)


def plan(cfg: dict, scenario: str | Path | None = None, *, rpm: float | None = None,
         ramp: tuple[float, float] | None = None, duration: float | None = None) -> Plan:
    """The run of the command line: the scenario file ``scenario`` on the rig ``cfg``, or
    without one the rig ``cfg`` as it is; the speed profile from ``profile_for``. InputError
    for a bad scenario file, or ``--rpm``/``--ramp`` without ``--duration``."""
    if scenario is None:
        return Plan(cfg, profile_for(None, cfg, rpm, ramp, duration))
    return scenario_plan(cfg, load_scenario(scenario), rpm=rpm, ramp=ramp, duration=duration)


def scenario_plan(cfg: dict, scenario: Scenario, *, rpm: float | None = None,
                  ramp: tuple[float, float] | None = None, duration: float | None = None) -> Plan:
    """The run of ``scenario`` on the rig ``cfg`` (as loaded, before the scenario): its rig
    with the settle it asks for, and its speed profile or the command line's."""
    rig = scenario.rig_config(cfg)
    profile = profile_for(scenario, rig, rpm, ramp, duration)
    rig["sim"] = {**rig["sim"], "settle": scenario.settle_s(rig)}
    return Plan(rig, profile, scenario)


def describe(scenario: Scenario) -> str:
    parts = [f"{f.label} at {f.onset_s:g} s (severity {f.severity:g})" for f in scenario.faults]
    return f"scenario '{scenario.name}': " + ("; ".join(parts) if parts else "no faults")


def profile_for(scenario: Scenario | None, rig: dict, rpm, ramp, duration) -> Profile:
    """The run's speed profile: the command line's ``--rpm``/``--ramp`` (with ``--duration``),
    else the scenario's own, cut to ``--duration`` when given (or held at its last speed up
    to it); without a scenario the paper's run of ``rig``, cut to ``--duration`` when that
    is shorter."""
    if rpm is not None or ramp is not None:
        if duration is None:
            raise InputError("--duration is needed with --rpm or --ramp")
        return Profile.constant(rpm, duration) if ramp is None else Profile.ramp(ramp[0], ramp[1], duration)
    if scenario is None:
        prof = paper_profile(rig)
        return with_duration(prof, duration) if duration is not None and duration < prof.t[-1] else prof
    prof = scenario.speed_profile(rig)
    check_speeds(rig, prof.rpm, f"scenario '{scenario.source}': profile.rpm")
    return with_duration(prof, duration) if duration is not None else prof
