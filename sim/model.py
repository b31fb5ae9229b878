"""Assembly of the rotor–stator system (paper §2.4, eq. 26–32) from a rig configuration.

The rotor is a Timoshenko beam FE model with rigid disks; each support joins a rotor
journal to a bearing housing (through the bearing) and the housing to the stator (through
the support stiffness). The stator is a casing beam with frames whose local modes hang on
the housings (``stator.model = "lumped"``), a user's modal model (``"modal"``), or ground
(``"none"``). A CRB support is left out of K: its force is nonlinear (sim.bearing).

    M q̈ + (C + Ω G) q̇ + K q = Q(t) + f_crb(q)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .elements import disk_element, shaft_element
from .errors import ModelInputError

STATIONS = ("disk1", "disk2", "support3", "frame3")


@dataclass
class CRBParams:
    """Geometry and contact law of a cylindrical roller bearing (paper §2.3, Table 2)."""
    rollers: int
    roller_diameter: float
    roller_length: float
    pitch_diameter: float
    profile_coefficient: float
    contact_stiffness: float
    clearance: float
    slices: int
    roller_mass: float
    initial_cage_angle: float
    static_load: float
    linear_stiffness: float
    align_tilt: bool = True

    @property
    def cage_ratio(self) -> float:
        """ω_c / ω = ½ (1 − d_b / d_m)  (inner race rotating, outer fixed)."""
        return 0.5 * (1.0 - self.roller_diameter / self.pitch_diameter)


@dataclass
class Model:
    """Linear matrices plus the maps the integrator and the analyses need."""
    M: np.ndarray
    K: np.ndarray
    G: np.ndarray
    C: np.ndarray
    K_crb_linear: np.ndarray            # K + linearised CRB (the paper's "linear model")
    node_x: dict[str, float]            # node name → axial position (m)
    dofs: dict[str, np.ndarray]         # node name → its DOF indices
    stations: dict[str, np.ndarray]     # station → (y, z) DOF indices
    unbalance: list[tuple[int, int, float, float]]   # (iy, iz, U kg·m, phase rad)
    gravity: np.ndarray                 # static load vector (N)
    crb: CRBParams | None = None
    crb_journal: np.ndarray | None = None   # (y, z, θy, θz) DOFs
    crb_housing: np.ndarray | None = None   # (y, z) DOFs
    rotor_nodes: list[str] = field(default_factory=list)
    stator_nodes: list[str] = field(default_factory=list)
    rayleigh: tuple[float, float] = (0.0, 0.0)
    frame_dofs: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def ndof(self) -> int:
        return self.M.shape[0]

    def station_rows(self, name: str) -> np.ndarray:
        """(2, ndof): the rows that read station ``name``'s (y, z) displacement from q (a
        modal stator's station reads its mode shapes off the modal coordinates)."""
        st = self.stations[name]
        rows = np.zeros((2, self.ndof))
        if isinstance(st, tuple):
            rows[:, self.dofs["stator_modal"]] = st[1]
        else:
            rows[0, int(st[0])] = rows[1, int(st[1])] = 1.0
        return rows


class _Assembler:
    def __init__(self) -> None:
        self.n = 0
        self.dofs: dict[str, np.ndarray] = {}
        self.node_x: dict[str, float] = {}
        self.entries: list[tuple[str, np.ndarray, np.ndarray]] = []

    def node(self, name: str, x: float, ndof: int) -> np.ndarray:
        idx = np.arange(self.n, self.n + ndof)
        self.n += ndof
        self.dofs[name] = idx
        self.node_x[name] = x
        return idx

    def add(self, which: str, idx: np.ndarray, mat: np.ndarray) -> None:
        self.entries.append((which, np.asarray(idx), np.asarray(mat, float)))

    def spring(self, a: np.ndarray | None, b: np.ndarray | None, k: float, which: str = "K") -> None:
        """Translational spring k between the (y, z) DOFs a and b (None = ground)."""
        kk = np.diag([k, k])
        if a is not None:
            self.add(which, a, kk)
        if b is not None:
            self.add(which, b, kk)
        if a is not None and b is not None:
            self.add(which, np.concatenate([a, b]), np.block([[np.zeros((2, 2)), -kk], [-kk, np.zeros((2, 2))]]))

    def matrices(self) -> dict[str, np.ndarray]:
        out = {w: np.zeros((self.n, self.n)) for w in ("M", "K", "G", "Kcrb", "Cf", "Mfr", "Kfr", "Cfr")}
        for which, idx, mat in self.entries:
            out[which][np.ix_(idx, idx)] += mat
        return out


def _mesh(points: list[float], x0: float, x1: float, hmax: float) -> np.ndarray:
    """Node positions: all key points plus uniform subdivision to elements ≤ hmax."""
    keys = np.unique(np.round([x0, x1, *[p for p in points if x0 <= p <= x1]], 9))
    xs = [keys[0]]
    for a, b in zip(keys[:-1], keys[1:]):
        n = max(1, int(np.ceil((b - a) / hmax - 1e-9)))
        xs.extend(a + (b - a) * np.arange(1, n + 1) / n)
    return np.array(xs)


def _section_at(sections: list[dict], x: float) -> dict:
    for s in sections:
        if s["x"] - 1e-12 <= x <= s["x"] + s["length"] + 1e-12:
            return s
    raise ModelInputError(f"rotor.shaft has no section at x = {x:.4f} m")


def _supports(cfg: dict) -> list[str]:
    return sorted((k for k in cfg if k.startswith("support") and isinstance(cfg[k], dict)),
                  key=lambda s: int(s[len("support"):] or 0))


def crb_params(cfg: dict, name: str, support: dict) -> CRBParams:
    b = cfg[name]
    roller_mass = b["roller_density"] * np.pi / 4 * b["roller_diameter"] ** 2 * b["roller_length"]
    return CRBParams(
        rollers=int(b["rollers"]), roller_diameter=b["roller_diameter"],
        roller_length=b["roller_length"], pitch_diameter=b["pitch_diameter"],
        profile_coefficient=b["profile_coefficient"], contact_stiffness=b["contact_stiffness"],
        clearance=b["clearance"], slices=int(b["slices"]), roller_mass=roller_mass,
        initial_cage_angle=np.deg2rad(b["initial_cage_angle_deg"]), static_load=b["static_load"],
        linear_stiffness=support["bearing_stiffness"], align_tilt=bool(b.get("align_tilt", True)),
    )


def load_modal_stator(path: str | Path, supports: list[str]) -> tuple[np.ndarray, np.ndarray, dict]:
    """A user's modal stator from an ``.npz``: ``frequencies_hz`` and ``modal_masses`` (n each,
    finite, > 0), ``<support>_shape`` (2 × n: the seat's y and z per unit modal coordinate;
    at least one, or the stator would not touch the rotor) and optional ``<station>_shape``
    (2 × n, a point to read, e.g. ``frame3_shape``). Returns (f, m, shapes by name); anything
    else is a ``ValueError`` naming the file and the array."""
    def bad(why: str) -> ValueError:
        return ModelInputError(f"stator.modal_file {path}: {why}")

    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: np.asarray(data[k]) for k in data.files}
    except Exception as exc:  # noqa: BLE001 - one line to the user
        # numpy takes a file that is not an archive for a pickle, and says so
        raise bad("not an .npz archive (numpy.savez)" if "pickle" in str(exc) else str(exc)) from None
    for key in ("frequencies_hz", "modal_masses"):
        if key not in arrays:
            raise bad(f"no array {key!r}")
    try:
        f = np.asarray(arrays.pop("frequencies_hz"), float)
        m = np.asarray(arrays.pop("modal_masses"), float)
    except (TypeError, ValueError):
        raise bad("frequencies_hz and modal_masses must be numbers") from None
    if f.ndim != 1 or f.shape != m.shape or len(f) == 0:
        raise bad(f"frequencies_hz {f.shape} and modal_masses {m.shape} must be two lists of the same length n >= 1")
    for key, a in (("frequencies_hz", f), ("modal_masses", m)):
        if not (np.all(np.isfinite(a)) and np.all(a > 0)):
            raise bad(f"{key} must be finite and > 0 (got {a.tolist()})")
    shapes = {}
    for key, a in arrays.items():
        name = key[:-len("_shape")] if key.endswith("_shape") else None
        if not name:
            raise bad(f"unknown array {key!r} (expected frequencies_hz, modal_masses, <support>_shape, "
                      f"<station>_shape)")
        if name.startswith("support") and name not in supports:
            raise bad(f"{key}: no such support (the rig has {', '.join(supports)})")
        try:
            a = np.asarray(a, float)
        except (TypeError, ValueError):
            raise bad(f"{key} must be numbers") from None
        if a.size != 2 * len(f) or not np.all(np.isfinite(a)):
            raise bad(f"{key} must be 2 x {len(f)} finite numbers (y and z per mode), got shape {a.shape}")
        shapes[name] = a.reshape(2, len(f))
    if not any(name in supports for name in shapes):
        raise bad(f"no <support>_shape array ({', '.join(s + '_shape' for s in supports)}): "
                  "the stator would not touch the rotor")
    return f, m, shapes


_CRB = tuple[CRBParams, np.ndarray, np.ndarray]    # the CRB's params, journal and housing DOFs


@dataclass
class _Rotor:
    """The rotor's FE nodes (names and axial positions) and its disk stations."""
    x: np.ndarray
    nodes: list[str]
    stations: dict[str, np.ndarray]                 # disk → its (y, z) DOFs

    def node_at(self, x: float) -> str:
        """The rotor node nearest ``x``: disks and journals sit on nodes of the mesh."""
        return self.nodes[int(np.argmin(np.abs(self.x - x)))]


@dataclass
class _Stator:
    """What the supports stand on, per support: its seat's (y, z) DOFs on the casing (None:
    ground) or, for a modal stator, the seat's rows of mode shapes over the modal DOFs."""
    kind: str                                       # "lumped" | "modal" | "none"
    table: dict                                     # cfg["stator"]
    seat_of: dict[str, np.ndarray | None]
    seat_map: dict[str, np.ndarray] = field(default_factory=dict)
    modal_idx: np.ndarray | None = None
    nodes: list[str] = field(default_factory=list)  # casing, then housings and frames as they join

    def modal_seat(self, s: str) -> bool:
        """Whether support ``s`` stands on the modal stator (else on the casing or ground)."""
        return self.kind == "modal" and s in self.seat_map


def _rotor(asm: _Assembler, cfg: dict, supports: dict[str, dict]) -> _Rotor:
    """Timoshenko shaft elements on a mesh with a node at every disk, support and section
    change, plus the rigid disks: the rotor's M, K and G (paper §2.1)."""
    mats, rot = cfg["materials"], cfg["rotor"]
    disks = rot["disks"]
    sections = sorted(rot["shaft"], key=lambda s: s["x"])
    x_end = max(s["x"] + s["length"] for s in sections)
    keys = [d["x"] for d in disks] + [s["x"] for s in supports.values()] + [s["x"] for s in sections]
    xr = _mesh(keys, sections[0]["x"], x_end, rot["max_element_length"])
    nodes = []
    for i, x in enumerate(xr):
        name = f"rotor{i}"
        asm.node(name, float(x), 4)
        nodes.append(name)
    rotor = _Rotor(x=xr, nodes=nodes, stations={})
    for a, b in zip(nodes[:-1], nodes[1:]):
        xa, xb = asm.node_x[a], asm.node_x[b]
        sec = _section_at(sections, 0.5 * (xa + xb))
        mat = mats[sec["material"]]
        Me, Ke, Ge = shaft_element(xb - xa, sec["d_out"], sec["d_in"], mat["E"], mat["rho"], mat["nu"])
        idx = np.concatenate([asm.dofs[a], asm.dofs[b]])
        asm.add("M", idx, Me)
        asm.add("K", idx, Ke)
        asm.add("G", idx, Ge)
    for d in disks:
        n = rotor.node_at(d["x"])
        Md, Gd = disk_element(d["mass"], d["Ip"], d["Id"])
        asm.add("M", asm.dofs[n], Md)
        asm.add("G", asm.dofs[n], Gd)
        rotor.stations[d["name"]] = asm.dofs[n][:2]
    return rotor


def _unbalance(asm: _Assembler, cfg: dict, rotor: _Rotor) -> list[tuple[int, int, float, float]]:
    """(iy, iz, U, phase) of each disk with a nonzero ``unbalance.<disk>`` (kg·m): the
    integrator turns them into the rotating force U Ω² at the disk's node."""
    unb = cfg.get("unbalance", {})
    out = []
    for d in cfg["rotor"]["disks"]:
        U = float(unb.get(d["name"], 0.0))
        if U:
            n = rotor.node_at(d["x"])
            out.append((int(asm.dofs[n][0]), int(asm.dofs[n][1]), U,
                        np.deg2rad(float(unb.get(d["name"] + "_phase_deg", 0.0)))))
    return out


def _stator(asm: _Assembler, cfg: dict, supports: dict[str, dict]) -> _Stator:
    """The stator the supports stand on: a casing beam on its mounts (``"lumped"``), a
    user's modal model (``"modal"``: diagonal modal mass and stiffness) or ground (``"none"``)."""
    st = cfg.get("stator", {"model": "none"})
    stator = _Stator(kind=st.get("model", "none"), table=st, seat_of={s: None for s in supports})
    if stator.kind == "lumped":
        _casing(asm, cfg, supports, stator)
    elif stator.kind == "modal":
        f, m, stator.seat_map = load_modal_stator(st["modal_file"], list(supports))
        stator.modal_idx = asm.node("stator_modal", float("nan"), len(f))
        asm.add("M", stator.modal_idx, np.diag(m))
        asm.add("K", stator.modal_idx, np.diag(m * (2 * np.pi * f) ** 2))
    return stator


def _casing(asm: _Assembler, cfg: dict, supports: dict[str, dict], stator: _Stator) -> None:
    """The casing as a tube of beam elements (no gyroscopic term: it does not spin) sprung
    to the base at its mounts; each support's seat is the casing node nearest it."""
    cas = stator.table["casing"]
    mat = cfg["materials"][cas["material"]]
    pts = [s["x"] for s in supports.values()] + list(cas["mount_x"])
    xc = _mesh(pts, cas["x"], cas["x"] + cas["length"], cfg["rotor"]["max_element_length"] * 2)
    cnodes = []
    for i, x in enumerate(xc):
        name = f"casing{i}"
        asm.node(name, float(x), 4)
        cnodes.append(name)
        stator.nodes.append(name)
    for a, b in zip(cnodes[:-1], cnodes[1:]):
        Me, Ke, _ = shaft_element(asm.node_x[b] - asm.node_x[a], 2 * cas["r_out"], 2 * cas["r_in"],
                                  mat["E"], mat["rho"], mat["nu"])
        idx = np.concatenate([asm.dofs[a], asm.dofs[b]])
        asm.add("M", idx, Me)
        asm.add("K", idx, Ke)
    for xm in cas["mount_x"]:
        n = cnodes[int(np.argmin(np.abs(xc - xm)))]
        asm.spring(asm.dofs[n][:2], None, cas["mount_stiffness"])
    for s, sup in supports.items():
        stator.seat_of[s] = asm.dofs[cnodes[int(np.argmin(np.abs(xc - sup["x"])))]][:2]


def _carried(stator: _Stator) -> set[str]:
    """The supports whose stiffness K stands on their frame's modal mass
    (``stator.frameN.carries_support`` on a lumped stator's live frame)."""
    return {fr["support"] for fname, fr in stator.table.items()
            if stator.kind == "lumped" and fname.startswith("frame") and isinstance(fr, dict)
            and fr.get("carries_support", False) and fr["modal_mass"] > 0 and fr["stiffness"] > 0}


def _join_supports(asm: _Assembler, cfg: dict, supports: dict[str, dict], rotor: _Rotor, stator: _Stator,
                   carried: set[str]) -> tuple[dict[str, np.ndarray], _CRB | None]:
    """Each support as journal —bearing— housing —K— seat (the casing, the modal stator or
    ground; a carried support's K is joined with its frame instead). Returns the housings'
    (y, z) DOFs by support and the CRB (params, journal, housing DOFs), if there is one."""
    housings: dict[str, np.ndarray] = {}
    crb = None
    for s, sup in supports.items():
        j = asm.dofs[rotor.node_at(sup["x"])]
        h = asm.node(f"housing_{s}", sup["x"], 2)
        stator.nodes.append(f"housing_{s}")
        asm.add("M", h, np.diag([sup["housing_mass"]] * 2))
        if sup["bearing"] == "crb":
            bname = "bearing" + s[len("support"):]
            crb = (crb_params(cfg, bname, sup), j.copy(), h.copy())
            asm.spring(j[:2], h, sup["bearing_stiffness"], which="Kcrb")
            # lubricant in the clearance: a linear dashpot on the journal's motion relative to
            # the housing, in and out of contact (bearingN.film_damping, N·s/m)
            film = float(cfg[bname].get("film_damping", 0.0))
            if film > 0:
                asm.spring(j[:2], h, film, which="Cf")
        else:
            asm.spring(j[:2], h, sup["bearing_stiffness"])
        if stator.kind == "lumped" and s in carried:
            pass   # K stands on the frame's modal mass: joined with the frame (_frames)
        elif stator.modal_seat(s):
            _modal_seat_spring(asm, h, stator.modal_idx, stator.seat_map[s], sup["stiffness"])
        else:
            asm.spring(h, stator.seat_of[s], sup["stiffness"])
        if sup.get("damping", 0.0) > 0 and s not in carried and not stator.modal_seat(s):
            asm.spring(h, stator.seat_of[s], sup["damping"], which="Cf")
        housings[s] = h
    return housings, crb


def _modal_seat_spring(asm: _Assembler, h: np.ndarray, modal_idx: np.ndarray, shape: np.ndarray, k: float) -> None:
    """Spring k between housing ``h`` and a modal stator's seat, whose (y, z) is ``shape``
    (2 × n) times the modal coordinates: K += k Bᵀ B with B = [−I, shape]."""
    B = np.zeros((2, asm.n))
    B[:, h] = -np.eye(2)
    B[:, modal_idx] = shape
    idx = np.concatenate([h, modal_idx])
    Bl = B[:, idx]
    asm.add("K", idx, k * Bl.T @ Bl)


def _frames(asm: _Assembler, supports: dict[str, dict], housings: dict[str, np.ndarray], stator: _Stator,
            carried: set[str]) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """The frames' local modes and the stations they give: returns (stations, frame DOFs).
    Lumped: a modal mass per live frame in the load path housing → frame → casing; modal:
    each non-support shape of the file is a station read off the modal coordinates."""
    stations: dict[str, np.ndarray] = {}
    frame_dofs: dict[str, np.ndarray] = {}
    if stator.kind == "lumped":
        for fname, fr in stator.table.items():
            if not fname.startswith("frame") or not isinstance(fr, dict):
                continue
            if fr["modal_mass"] <= 0 or fr["stiffness"] <= 0:
                continue
            fn = asm.node(fname, supports[fr["support"]]["x"], 2)
            stator.nodes.append(fname)
            asm.add("M", fn, np.diag([fr["modal_mass"]] * 2))
            asm.add("Mfr", fn, np.diag([fr["modal_mass"]] * 2))
            # the frame's local mass sits in the load path housing → frame → casing: a share
            # `coupling` of its stiffness ties it to the housing, the rest to the casing
            k = fr["stiffness"] * fr["stiffness_scale"]
            beta_f = 2.0 * fr["damping_ratio"] / np.sqrt(k / fr["modal_mass"])
            h = housings[fr["support"]]
            for which, kk in (("K", k), ("Kfr", k), ("Cfr", beta_f * k)):
                asm.spring(fn, h, kk * fr["coupling"], which=which)
                asm.spring(fn, stator.seat_of[fr["support"]], kk * (1.0 - fr["coupling"]), which=which)
            if fr["support"] in carried:
                asm.spring(h, fn, supports[fr["support"]]["stiffness"])
                asm.spring(h, fn, supports[fr["support"]].get("damping", 0.0), which="Cf")
            stations[fname] = fn
            frame_dofs[fname] = fn
    elif stator.kind == "modal":
        for name, shape in stator.seat_map.items():
            if name not in supports:
                stations[name] = ("modal", shape)  # type: ignore[assignment]
                # a frame's energy share (sim.modal): the modal stator's, all of it
                frame_dofs[name] = stator.modal_idx
    return stations, frame_dofs


def _rayleigh(dmp: dict, mats: dict[str, np.ndarray]) -> tuple[np.ndarray, float, float]:
    """C = α M + β K (eq. 30-31, α and β from ξ at f1 and f2) over all but the frames' local
    modes, which carry their own ξ (Cfr), plus the discrete dashpots (Cf). Returns (C, α, β)."""
    w1, w2 = 2 * np.pi * dmp["f1"], 2 * np.pi * dmp["f2"]
    alpha = 2 * dmp["ratio"] * w1 * w2 / (w1 + w2)
    beta = 2 * dmp["ratio"] / (w1 + w2)
    C = (alpha * (mats["M"] - mats["Mfr"]) + beta * (mats["K"] - mats["Kfr"]) + mats["Cfr"]
         + mats["Cf"])
    return C, alpha, beta


def _gravity(asm: _Assembler, M: np.ndarray, g: float) -> np.ndarray:
    """The static load −g M e_y: gravity along −y on every node's translational y DOF (modal
    coordinates have no direction, so none on them)."""
    ydir = np.zeros(asm.n)
    for name, idx in asm.dofs.items():
        if name != "stator_modal":
            ydir[idx[0]] = 1.0
    return -g * (M @ ydir)


def build_model(cfg: dict) -> Model:
    """Assemble M, K, G, C and the DOF maps of the rig described by ``cfg``: the rotor, the
    stator, the supports joining them, the frames' local modes, damping and gravity."""
    asm = _Assembler()
    supports = {s: cfg[s] for s in _supports(cfg)}
    rotor = _rotor(asm, cfg, supports)
    stator = _stator(asm, cfg, supports)
    carried = _carried(stator)
    housings, crb = _join_supports(asm, cfg, supports, rotor, stator, carried)
    frame_stations, frame_dofs = _frames(asm, supports, housings, stator, carried)
    mats = asm.matrices()
    M, K, G = mats["M"], mats["K"], mats["G"]
    C, alpha, beta = _rayleigh(cfg["damping"], mats)
    crb_p, crb_j, crb_h = crb if crb is not None else (None, None, None)
    g = cfg.get("gravity", {}).get("g", 0.0)
    return Model(M=M, K=K, G=G, C=C, K_crb_linear=K + mats["Kcrb"], node_x=asm.node_x,
                 dofs=asm.dofs, stations={**rotor.stations, **housings, **frame_stations},
                 unbalance=_unbalance(asm, cfg, rotor), gravity=_gravity(asm, M, g),
                 crb=crb_p, crb_journal=crb_j, crb_housing=crb_h, rotor_nodes=rotor.nodes,
                 stator_nodes=stator.nodes, rayleigh=(alpha, beta), frame_dofs=frame_dofs)


def station_matrix(model: Model, names=STATIONS) -> tuple[list[str], np.ndarray]:
    """Rows that read (y, z) of each station from q: returns labels and a (2k × ndof) matrix."""
    present = [s for s in names if s in model.stations]
    labels = [f"{s}_{ax}" for s in present for ax in "yz"]
    rows = [model.station_rows(s) for s in present]
    return labels, np.vstack(rows) if rows else np.zeros((0, model.ndof))
