"""Faults in the physics: each one changes the model's forces, stiffnesses or contacts, never
a signal. A fault is a small spec (a frozen dataclass, SI units) with an onset; the
:class:`FaultSchedule` turns a list of them into the kernel parameters of each block
(``Simulator.stream(..., faults=schedule)``).

Time. The kernel integrates 40 ms blocks (``run.block_s``) with fixed parameters, so a fault
acts from the first block that starts at or after its onset: onsets are quantized to the
block (≤ 40 ms late), and a growing fault (clearance wear) grows in steps of one block.
Its label (``rig/<id>/truth``) carries that effective onset.

Built into the rig or appearing during a run. A fault whose onset is ≤ 0 (the profile's
start) and that the rig configuration can express — clearance, a loosened support, a
cracked frame — is built into the rig (:meth:`Fault.modify` on the configuration before
the model is built, so the statics, the 3# housing alignment and the reduction see it).
A fault with a later onset is added between blocks: a stiffness change ΔK of the full model
enters the reduced model as Tᵀ ΔK T on the healthy Craig–Bampton basis T (a Ritz
projection: the state carries over unchanged; against the rebuilt and re-reduced model the
modes below 450 Hz are within 3·10⁻⁵ for a 20 % frame stiffness loss, 3·10⁻⁴ for 50 %,
6·10⁻³ for a support down to 30 %, ``tests/test_faults.py``), with its Rayleigh part
β Tᵀ ΔK T in C. The other faults (unbalance change, misalignment, rub, outer-race defect)
act through the kernel's loads and contacts in either case.

| fault (``type``) | model | severity (label) |
| --- | --- | --- |
| ``clearance`` | radial clearance of the 3# CRB from onset, growing at a wear rate | clearance_m |
| ``unbalance`` | an unbalance added at a disk (mass lost or gained, e.g. a blade) | added_kgm |
| ``misalignment`` | parallel offset across the drive coupling: static + 2X force | offset_m |
| ``rub`` | disk (or seal) against the casing: penalty contact with friction | clearance_m |
| ``support_looseness`` | support stiffness K of Table 1 scaled down | 1 − stiffness_scale |
| ``frame_crack`` | local stiffness of a frame scaled down (f_M falls) | 1 − stiffness_scale |
| ``outer_race`` | a spall in the 3# CRB's outer race (roller-pass impacts) | width_m |
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, fields

import numpy as np

from .bearing import defect_array
from .model import build_model
from .simulate import KernelParams, Simulator

Applier = Callable[[KernelParams, float], None]


@dataclass(frozen=True)
class Fault:
    """Base of the physics faults: ``onset_s`` (s, profile time) and an optional label."""
    onset_s: float = 0.0
    name: str = ""

    TYPE = "fault"

    @property
    def label(self) -> str:
        return self.name or self.TYPE

    @property
    def severity(self) -> float:
        raise NotImplementedError

    def built_in(self) -> bool:
        """Present from the start and expressible in the rig configuration."""
        return self.onset_s <= 0.0 and self.modifies_config

    modifies_config = False

    def modify(self, cfg: dict) -> None:
        """Change the rig configuration ``cfg`` (in place) as the fault would; a no-op for
        faults the configuration cannot express."""

    def bind(self, sim: Simulator, *, built_in: bool) -> Applier:
        """What the fault does to a block's kernel parameters once active: a function
        (params, t_s) → None that changes ``params`` in place. ``built_in``: the
        simulator's configuration already holds :meth:`modify`."""
        raise NotImplementedError

    def truth_frequency_hz(self, cfg: dict, f_r_hz: float) -> float | None:
        """The frequency (Hz) a detector of this fault should report at shaft frequency
        ``f_r_hz`` for the rig ``cfg`` (with the fault applied), None if there is none."""
        return None

    def to_dict(self) -> dict:
        return {"type": self.TYPE, **asdict(self)}

    def _check(self, key: str, ok: bool, what: str) -> None:
        if not ok:
            raise ValueError(f"fault {self.TYPE}: {key} {what} (got {getattr(self, key)!r})")

    def __post_init__(self):
        self._check("onset_s", math.isfinite(self.onset_s), "must be finite")


# ---------------------------------------------------------------- bearing clearance

@dataclass(frozen=True)
class Clearance(Fault):
    """Radial clearance of the 3# CRB: ``clearance_m`` at ``onset_s``, then growing by
    ``growth_m_per_s`` (wear; per block, and counted from onset_s, so the first block that
    feels it has grown for the time between onset_s and its start). The clearance is the c
    of the contact law of sim.bearing
    (paper eq. 21–22, Table 2 gives 0.2 mm); built in (onset ≤ 0), it is
    ``bearing3.clearance`` and the housing is aligned for it (docs/calibration.md);
    appearing later, the housing stays where it was aligned and the journal drops into the
    larger clearance (the rotor's weight share moves to the 2# Support)."""
    clearance_m: float = 2.0e-4
    growth_m_per_s: float = 0.0

    TYPE = "clearance"
    modifies_config = True

    def __post_init__(self):
        super().__post_init__()
        self._check("clearance_m", math.isfinite(self.clearance_m) and self.clearance_m >= 0, "must be >= 0")
        self._check("growth_m_per_s", math.isfinite(self.growth_m_per_s) and self.growth_m_per_s >= 0,
                    "must be >= 0")

    @property
    def severity(self) -> float:
        return self.clearance_m

    def modify(self, cfg: dict) -> None:
        cfg["bearing3"]["clearance"] = float(self.clearance_m)

    def bind(self, sim, *, built_in):
        if sim.model.crb is None:
            raise ValueError("fault clearance: the rig has no clearance CRB")
        t0 = max(self.onset_s, 0.0)

        def apply(p: KernelParams, t_s: float) -> None:
            p.clearance = self.clearance_m + self.growth_m_per_s * max(t_s - t0, 0.0)
        return apply

    def truth_frequency_hz(self, cfg, f_r_hz):
        return stator_mode_hz(cfg, 60.0 * f_r_hz)


# ---------------------------------------------------------------- unbalance change

@dataclass(frozen=True)
class Unbalance(Fault):
    """An unbalance ``added_kgm`` (kg·m) at ``added_phase_deg`` on ``disk``, added to the
    configured one as vectors (a blade lost at that angle, a deposit shed): the force is
    that of the kernel's unbalance, U(Ω² cos(θ+φ) + Ω̇ sin(θ+φ), ...), so it steps the 1X
    vector in magnitude and phase at onset."""
    disk: str = "disk2"
    added_kgm: float = 2.0e-5
    added_phase_deg: float = 90.0

    TYPE = "unbalance"

    def __post_init__(self):
        super().__post_init__()
        self._check("added_kgm", math.isfinite(self.added_kgm) and self.added_kgm >= 0, "must be >= 0")
        self._check("added_phase_deg", math.isfinite(self.added_phase_deg), "must be finite")

    @property
    def severity(self) -> float:
        return self.added_kgm

    def bind(self, sim, *, built_in):
        st = sim.model.stations.get(self.disk)
        names = [d["name"] for d in sim.cfg["rotor"]["disks"]]
        if self.disk not in names or st is None:
            raise ValueError(f"fault unbalance: disk must be one of {', '.join(names)} (got {self.disk!r})")
        iy, iz = int(st[0]), int(st[1])
        T = sim.red.T
        row_y, row_z = T[iy], T[iz]
        k = next((u for u, (jy, _, _, _) in enumerate(sim.model.unbalance) if jy == iy), None)
        add = self.added_kgm * np.exp(1j * np.radians(self.added_phase_deg))

        def apply(p: KernelParams, t_s: float) -> None:
            if k is not None:
                v = p.U[k] * np.exp(1j * p.ph[k]) + add
                p.U[k], p.ph[k] = abs(v), float(np.angle(v))
            else:
                _append_load(p, row_y, row_z, self.added_kgm, np.radians(self.added_phase_deg), 1.0, 0.0, 0.0)
        return apply

    def truth_frequency_hz(self, cfg, f_r_hz):
        return f_r_hz


def _append_load(p: KernelParams, row_y, row_z, U, ph, order, fy, fz) -> None:
    p.By = np.vstack([p.By, row_y[None, :]])
    p.Bz = np.vstack([p.Bz, row_z[None, :]])
    p.U = np.append(p.U, U)
    p.ph = np.append(p.ph, ph)
    p.LD = np.vstack([p.LD, [[order, fy, fz]]])


# ---------------------------------------------------------------- misalignment

@dataclass(frozen=True)
class Misalignment(Fault):
    """Parallel misalignment ``offset_m`` across the drive's flexible coupling, at the rotor
    end ``x_m`` (m; 0 = the 1# end), toward ``direction_deg`` (from +y toward +z).

    The coupling is a radial spring between the motor shaft and the rotor end whose
    stiffness, turning with the shaft, varies twice per revolution: k(θ) = k_c (1 + ε
    cos(2θ + φ)). A flexible disc coupling under parallel offset reacts that way; its
    stiffness has 1X, 2X and 3X harmonics, the 2X one strongest for a 6-bolt disc pack
    (Avendaño-Ovalle, "An analysis of the impact of flexible coupling misalignment on
    rotordynamics", MSc thesis, Texas A&M, 2010). The force on the rotor end is
    k(θ) Δ along the offset: a static part k_c Δ (it preloads the 1# bearing) and a 2X part
    ε k_c Δ cos(2θ + φ) of fixed direction — the 2X of misalignment, made by the force,
    filtered by the rotor's dynamics. ``stiffness_n_m`` k_c (a small disc coupling: 10⁵–10⁶
    N/m radially), ``ratio_2x`` ε, ``phase_deg`` φ."""
    offset_m: float = 1.0e-4
    direction_deg: float = 0.0
    stiffness_n_m: float = 1.0e5
    ratio_2x: float = 0.5
    phase_deg: float = 0.0
    x_m: float = 0.0

    TYPE = "misalignment"

    def __post_init__(self):
        super().__post_init__()
        for k in ("offset_m", "stiffness_n_m", "ratio_2x", "x_m"):
            self._check(k, math.isfinite(getattr(self, k)) and getattr(self, k) >= 0, "must be >= 0")

    @property
    def severity(self) -> float:
        return self.offset_m

    def bind(self, sim, *, built_in):
        rot = sim.model.rotor_nodes
        xs = np.array([sim.model.node_x[n] for n in rot])
        node = rot[int(np.argmin(np.abs(xs - self.x_m)))]
        iy, iz = sim.model.dofs[node][:2]
        T = sim.red.T
        psi = np.radians(self.direction_deg)
        f0 = self.stiffness_n_m * self.offset_m
        e = np.array([math.cos(psi), math.sin(psi)])

        def apply(p: KernelParams, t_s: float) -> None:
            _append_load(p, T[iy], T[iz], 0.0, 0.0, 0.0, *(f0 * e))                    # static
            _append_load(p, T[iy], T[iz], 0.0, np.radians(self.phase_deg), 2.0,
                         *(self.ratio_2x * f0 * e))                                      # 2X
        return apply

    def truth_frequency_hz(self, cfg, f_r_hz):
        return 2.0 * f_r_hz


# ---------------------------------------------------------------- rub

@dataclass(frozen=True)
class Rub(Fault):
    """Rotor–stator rub at ``station`` (a disk): a seal or the disk's rim meets the casing
    when the disk's radial displacement from its rest position (relative to the casing
    there) exceeds ``clearance_m``. Penalty contact N = k δ + d δ̇ with δ the penetration,
    Coulomb friction μN against the surface speed (Muszynska, Rotordynamics, CRC 2005, §5.3;
    the kernel's ``_rub_load``); the reaction acts on the casing (interpolated between its
    two nearest nodes), so the stator is excited too. ``stiffness_n_m`` k (local radial
    stiffness of the casing and seal, 10⁶–10⁷ N/m), ``friction`` μ (0.1–0.3 steel on
    steel, dry), ``damping_n_s_m`` d. The drag torque is taken by the drive (the speed is
    prescribed). Partial rub clips the orbit once per turn: harmonics of 1X, ½X, and a
    sub-synchronous backward whirl (friction drags the contact point against the rotation)
    on a backward mode stiffened by the seal (measured with the defaults on Disk 2 at
    6400–6800 rpm: in contact 28–61 % of the time, 2X 0.002–0.016 → 0.14–2.8 µm, a
    backward whirl at 46, 68 or 101 Hz, 10–76× its forward twin; which mode is multistable,
    changing with the settle time and the libraries' rounding). At 7800 rpm the same rub spreads round the seal and its
    friction feeds a backward whirl (260–320 Hz) that grows without bound (4 of 6 runs
    over ±50 rpm and two settle times; which ones, a numpy release's rounding decides): the
    simulation stops with ``sim.simulate.Diverged``.

    The seal's centre sits ``offset_m`` from the disk's rest position toward
    ``offset_angle_deg`` (a distorted casing, a thermal bow): the rub is partial, once per
    turn on that side. Centred (offset 0) with the orbit beyond the clearance all round it is
    a full annular rub: a steady normal force rotating with the 1X orbit, no harmonics, and
    friction feeding backward whirl (dry whip, unbounded in this penalty model for μ above
    a few per cent with little damping: the sliding direction is taken as that of ΩR)."""
    station: str = "disk2"
    clearance_m: float = 1.5e-5
    offset_m: float = 1.2e-5
    offset_angle_deg: float = 0.0
    stiffness_n_m: float = 2.0e7
    friction: float = 0.1
    damping_n_s_m: float = 200.0

    TYPE = "rub"

    def __post_init__(self):
        super().__post_init__()
        for k in ("clearance_m", "offset_m", "stiffness_n_m", "friction", "damping_n_s_m"):
            self._check(k, math.isfinite(getattr(self, k)) and getattr(self, k) >= 0, "must be >= 0")
        self._check("stiffness_n_m", self.stiffness_n_m > 0, "must be > 0")

    @property
    def severity(self) -> float:
        return self.clearance_m

    def bind(self, sim, *, built_in):
        m = sim.model
        names = [d["name"] for d in sim.cfg["rotor"]["disks"]]
        if self.station not in names:
            raise ValueError(f"fault rub: station must be one of {', '.join(names)} (got {self.station!r})")
        T = sim.red.T
        iy, iz = (int(i) for i in m.stations[self.station])
        Br = np.stack([T[iy], T[iz]])
        x = m.node_x[next(nm for nm in m.rotor_nodes if m.dofs[nm][0] == iy)]
        cas = [nm for nm in m.stator_nodes if nm.startswith("casing")]
        if cas:   # the casing at x, linear between its two nearest nodes
            xc = np.array([m.node_x[nm] for nm in cas])
            j = int(np.clip(np.searchsorted(xc, x) - 1, 0, len(xc) - 2))
            w = float(np.clip((x - xc[j]) / (xc[j + 1] - xc[j]), 0.0, 1.0))
            for nm, share in ((cas[j], 1.0 - w), (cas[j + 1], w)):
                cy, cz = m.dofs[nm][:2]
                Br = Br - share * np.stack([T[cy], T[cz]])
        a = np.radians(self.offset_angle_deg)
        r0 = Br @ sim.q_static + self.offset_m * np.array([math.cos(a), math.sin(a)])
        rub = np.array([self.stiffness_n_m, self.clearance_m, self.friction, r0[0], r0[1],
                        self.damping_n_s_m])

        def apply(p: KernelParams, t_s: float) -> None:
            p.Br, p.rub = Br, rub
        return apply

    def truth_frequency_hz(self, cfg, f_r_hz):
        return f_r_hz


# ---------------------------------------------------------------- stiffness faults

@dataclass(frozen=True)
class _StiffnessLoss(Fault):
    """Base of the faults that scale a stiffness of the rig's config by ``stiffness_scale``
    (a field of each subclass): its check, severity 1 − scale, and the reduced-model update
    of :func:`_stiffness_applier`."""

    modifies_config = True

    def __post_init__(self):
        super().__post_init__()
        self._check("stiffness_scale", math.isfinite(self.stiffness_scale) and 0 < self.stiffness_scale,
                    "must be > 0")

    @property
    def severity(self) -> float:
        return 1.0 - self.stiffness_scale

    def bind(self, sim, *, built_in):
        return _stiffness_applier(sim, self, built_in)


@dataclass(frozen=True)
class SupportLooseness(_StiffnessLoss):
    """A loosened support: the stiffness K of ``support`` (Table 1, housing to frame)
    scaled by ``stiffness_scale`` < 1, as loose bolts or a cracked pedestal give (the
    linear part of pedestal looseness; the bilinear lift-off of a loose foot is not
    modelled). Lowers the support's modes; with the 3# support it changes the load path of
    the clearance bearing."""
    support: str = "support3"
    stiffness_scale: float = 0.5

    TYPE = "support_looseness"

    def modify(self, cfg: dict) -> None:
        if self.support not in cfg or not isinstance(cfg[self.support], dict) or "stiffness" not in cfg[self.support]:
            raise ValueError(f"fault support_looseness: support {self.support!r} is not in the rig")
        cfg[self.support]["stiffness"] = float(cfg[self.support]["stiffness"] * self.stiffness_scale)

    def truth_frequency_hz(self, cfg, f_r_hz):
        return f_r_hz


@dataclass(frozen=True)
class FrameCrack(_StiffnessLoss):
    """A crack in ``frame`` (3# Frame): its local stiffness scaled by ``stiffness_scale``
    < 1 (``stator.frameN.stiffness_scale``, the config key the paper's 1.21 stiffening
    uses). The frame's local mode, f_M, falls about as √scale; the paper's mechanism then
    shows f_M ± f_r at the lower f_M."""
    frame: str = "frame3"
    stiffness_scale: float = 0.8

    TYPE = "frame_crack"

    def modify(self, cfg: dict) -> None:
        fr = cfg.get("stator", {}).get(self.frame)
        if not isinstance(fr, dict):
            raise ValueError(f"fault frame_crack: frame {self.frame!r} is not in the rig's stator")
        fr["stiffness_scale"] = float(fr["stiffness_scale"] * self.stiffness_scale)

    def truth_frequency_hz(self, cfg, f_r_hz):
        return stator_mode_hz(cfg, 60.0 * f_r_hz, frame=self.frame)


def _stiffness_applier(sim: Simulator, fault: Fault, built_in: bool) -> Applier:
    if built_in:
        return lambda p, t_s: None
    cfg2 = copy.deepcopy(sim.cfg)
    fault.modify(cfg2)
    m2 = build_model(cfg2)
    if m2.ndof != sim.model.ndof:
        raise ValueError(f"fault {fault.TYPE}: the changed rig has another mesh")
    T = sim.red.T
    dK = T.T @ (m2.K - sim.model.K) @ T
    dK = 0.5 * (dK + dK.T)
    dC = sim.model.rayleigh[1] * dK

    def apply(p: KernelParams, t_s: float) -> None:
        p.K = p.K + dK
        p.C = p.C + dC
    return apply


# ---------------------------------------------------------------- outer-race defect

@dataclass(frozen=True)
class OuterRace(Fault):
    """A spall in the outer race of the 3# CRB: circumferential ``width_m``, ``depth_m``,
    at ``angle_deg`` (from +y toward +z; 180 = bottom, in the load zone under gravity).
    The roller path over it is that of sim.bearing (module docstring): each roller passing
    loses load and picks it up at the exit edge, Z f_c times a second (BPFO); the impacts
    ring the supports' resonances, so the lines sit in the envelope spectrum."""
    width_m: float = 1.0e-3
    depth_m: float = 1.0e-4
    angle_deg: float = 180.0

    TYPE = "outer_race"

    def __post_init__(self):
        super().__post_init__()
        for k in ("width_m", "depth_m"):
            self._check(k, math.isfinite(getattr(self, k)) and getattr(self, k) >= 0, "must be >= 0")
        self._check("angle_deg", math.isfinite(self.angle_deg), "must be finite")

    @property
    def severity(self) -> float:
        return self.width_m

    def bind(self, sim, *, built_in):
        c = sim.model.crb
        if c is None:
            raise ValueError("fault outer_race: the rig has no clearance CRB")
        d_o = float(sim.cfg["bearing3"]["outer_raceway_diameter"])
        if self.width_m >= c.roller_diameter:
            raise ValueError(f"fault outer_race: width_m must be below the roller diameter "
                             f"{c.roller_diameter:g} m (got {self.width_m:g})")
        arr = defect_array(c, np.radians(self.angle_deg), self.width_m, self.depth_m, d_o)

        def apply(p: KernelParams, t_s: float) -> None:
            p.defect = arr
        return apply

    def truth_frequency_hz(self, cfg, f_r_hz):
        b = cfg["bearing3"]
        return 0.5 * b["rollers"] * (1.0 - b["roller_diameter"] / b["pitch_diameter"]) * f_r_hz


FAULTS: dict[str, type[Fault]] = {c.TYPE: c for c in (Clearance, Unbalance, Misalignment, Rub,
                                                       SupportLooseness, FrameCrack, OuterRace)}


def fault_from_dict(d: dict) -> Fault:
    """A physics fault from its table (``type`` plus its fields); ValueError naming the key."""
    d = dict(d)
    kind = d.pop("type", None)
    cls = FAULTS.get(kind)
    if cls is None:
        raise ValueError(f"fault type must be one of {', '.join(FAULTS)} (got {kind!r})")
    names = {f.name: f for f in fields(cls)}
    for k, v in d.items():
        if k not in names:
            raise ValueError(f"fault {kind}: unknown key {k!r} (expected {', '.join(names)})")
        want = str if names[k].type in ("str", str) else float
        if want is float and (isinstance(v, bool) or not isinstance(v, (int, float))):
            raise ValueError(f"fault {kind}: {k} must be a number (got {v!r})")
        if want is str and not isinstance(v, str):
            raise ValueError(f"fault {kind}: {k} must be a string (got {v!r})")
        d[k] = float(v) if want is float else v
    return cls(**d)


def apply_to_config(cfg: dict, faults: Sequence[Fault], *, t_s: float | None = None) -> dict:
    """A copy of ``cfg`` with the built-in faults applied (``t_s`` None), or every fault
    active at ``t_s`` (for the rig as it is then: truth frequencies)."""
    out = copy.deepcopy(cfg)
    for f in faults:
        if (f.built_in() if t_s is None else f.onset_s <= t_s):
            f.modify(out)
    return out


def stator_mode_hz(cfg: dict, speed_rpm: float = 0.0, frame: str = "frame3") -> float:
    """The frame's local mode (Hz) of the rig ``cfg``: the paper's f_M (sim.modal)."""
    from .modal import stator_mode

    return stator_mode(build_model(cfg), speed_rpm, frame=frame)


class FaultSchedule:
    """The kernel parameters of each block: the healthy ones of ``sim`` with every fault
    active at the block's start applied in list order. ``sim`` must be built from
    ``apply_to_config(cfg, faults)`` (the built-in faults in its configuration)."""

    def __init__(self, sim: Simulator, faults: Sequence[Fault]):
        self.sim = sim
        self.faults = list(faults)
        self._appliers = [f.bind(sim, built_in=f.built_in()) for f in self.faults]

    def active(self, t_s: float) -> list[bool]:
        """Which faults act in a block starting at ``t_s`` (a nanosecond of tolerance, so an
        onset on a block boundary is met whatever the rounding of the block times)."""
        return [t_s >= f.onset_s - 1e-9 for f in self.faults]

    def __call__(self, t_s: float) -> KernelParams:
        p = self.sim.params.copy()
        for on, apply in zip(self.active(t_s), self._appliers):
            if on:
                apply(p, t_s)
        return p
