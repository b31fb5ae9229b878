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


def build_model(cfg: dict) -> Model:
    """Assemble M, K, G, C and the DOF maps of the rig described by ``cfg``."""
    mats = cfg["materials"]
    rot = cfg["rotor"]
    asm = _Assembler()
    sup_names = _supports(cfg)
    supports = {s: cfg[s] for s in sup_names}
    disks = rot["disks"]

    # ---- rotor
    sections = sorted(rot["shaft"], key=lambda s: s["x"])
    x_end = max(s["x"] + s["length"] for s in sections)
    keys = [d["x"] for d in disks] + [s["x"] for s in supports.values()] + [s["x"] for s in sections]
    xr = _mesh(keys, sections[0]["x"], x_end, rot["max_element_length"])
    rotor_nodes = []
    for i, x in enumerate(xr):
        name = f"rotor{i}"
        asm.node(name, float(x), 4)
        rotor_nodes.append(name)

    def rotor_node_at(x: float) -> str:
        i = int(np.argmin(np.abs(xr - x)))
        return rotor_nodes[i]

    for a, b in zip(rotor_nodes[:-1], rotor_nodes[1:]):
        xa, xb = asm.node_x[a], asm.node_x[b]
        sec = _section_at(sections, 0.5 * (xa + xb))
        mat = mats[sec["material"]]
        Me, Ke, Ge = shaft_element(xb - xa, sec["d_out"], sec["d_in"], mat["E"], mat["rho"], mat["nu"])
        idx = np.concatenate([asm.dofs[a], asm.dofs[b]])
        asm.add("M", idx, Me)
        asm.add("K", idx, Ke)
        asm.add("G", idx, Ge)
    stations: dict[str, np.ndarray] = {}
    for d in disks:
        n = rotor_node_at(d["x"])
        Md, Gd = disk_element(d["mass"], d["Ip"], d["Id"])
        asm.add("M", asm.dofs[n], Md)
        asm.add("G", asm.dofs[n], Gd)
        stations[d["name"]] = asm.dofs[n][:2]
    unb = cfg.get("unbalance", {})
    unbalance = []
    for d in disks:
        U = float(unb.get(d["name"], 0.0))
        if U:
            n = rotor_node_at(d["x"])
            unbalance.append((int(asm.dofs[n][0]), int(asm.dofs[n][1]), U,
                              np.deg2rad(float(unb.get(d["name"] + "_phase_deg", 0.0)))))

    # ---- stator
    st = cfg.get("stator", {"model": "none"})
    model_kind = st.get("model", "none")
    seat_of: dict[str, np.ndarray | None] = {s: None for s in sup_names}   # (y,z) DOFs or ground
    seat_map: dict[str, np.ndarray] = {}   # modal stator: support → 2×n shape rows
    stator_nodes: list[str] = []
    modal_idx = None
    if model_kind == "lumped":
        cas = st["casing"]
        mat = mats[cas["material"]]
        pts = [s["x"] for s in supports.values()] + list(cas["mount_x"])
        xc = _mesh(pts, cas["x"], cas["x"] + cas["length"], rot["max_element_length"] * 2)
        cnodes = []
        for i, x in enumerate(xc):
            name = f"casing{i}"
            asm.node(name, float(x), 4)
            cnodes.append(name)
            stator_nodes.append(name)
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
            seat_of[s] = asm.dofs[cnodes[int(np.argmin(np.abs(xc - sup["x"])))]][:2]
    elif model_kind == "modal":
        f, m, seat_map = load_modal_stator(st["modal_file"], sup_names)
        modal_idx = asm.node("stator_modal", float("nan"), len(f))
        asm.add("M", modal_idx, np.diag(m))
        asm.add("K", modal_idx, np.diag(m * (2 * np.pi * f) ** 2))

    # ---- supports: journal —bearing— housing —K— seat (the casing, or with
    # stator.frameN.carries_support the frame's modal mass: housing —K— frame —k— casing)
    carried = {fr["support"] for fname, fr in st.items()
               if model_kind == "lumped" and fname.startswith("frame") and isinstance(fr, dict)
               and fr.get("carries_support", False) and fr["modal_mass"] > 0 and fr["stiffness"] > 0}
    crb = crb_j = crb_h = None
    frame_dofs: dict[str, np.ndarray] = {}
    for s, sup in supports.items():
        jn = rotor_node_at(sup["x"])
        j = asm.dofs[jn]
        h = asm.node(f"housing_{s}", sup["x"], 2)
        stator_nodes.append(f"housing_{s}")
        asm.add("M", h, np.diag([sup["housing_mass"]] * 2))
        if sup["bearing"] == "crb":
            bname = "bearing" + s[len("support"):]
            crb = crb_params(cfg, bname, sup)
            crb_j, crb_h = j.copy(), h.copy()
            asm.spring(j[:2], h, sup["bearing_stiffness"], which="Kcrb")
            # lubricant in the clearance: a linear dashpot on the journal's motion relative to
            # the housing, in and out of contact (bearingN.film_damping, N·s/m)
            film = float(cfg[bname].get("film_damping", 0.0))
            if film > 0:
                asm.spring(j[:2], h, film, which="Cf")
        else:
            asm.spring(j[:2], h, sup["bearing_stiffness"])
        if model_kind == "lumped" and s in carried:
            pass   # K stands on the frame's modal mass: joined below, with the frame
        elif model_kind == "modal" and s in seat_map:
            B = np.zeros((2, asm.n))
            B[:, h] = -np.eye(2)
            B[:, modal_idx] = seat_map[s]
            idx = np.concatenate([h, modal_idx])
            Bl = B[:, idx]
            asm.add("K", idx, sup["stiffness"] * Bl.T @ Bl)
        else:
            asm.spring(h, seat_of[s], sup["stiffness"])
        if sup.get("damping", 0.0) > 0 and s not in carried and not (model_kind == "modal" and s in seat_map):
            asm.spring(h, seat_of[s], sup["damping"], which="Cf")
        stations[s] = h
    if model_kind == "lumped":
        for fname, fr in st.items():
            if not fname.startswith("frame") or not isinstance(fr, dict):
                continue
            if fr["modal_mass"] <= 0 or fr["stiffness"] <= 0:
                continue
            fn = asm.node(fname, supports[fr["support"]]["x"], 2)
            stator_nodes.append(fname)
            asm.add("M", fn, np.diag([fr["modal_mass"]] * 2))
            asm.add("Mfr", fn, np.diag([fr["modal_mass"]] * 2))
            # the frame's local mass sits in the load path housing → frame → casing: a share
            # `coupling` of its stiffness ties it to the housing, the rest to the casing
            k = fr["stiffness"] * fr["stiffness_scale"]
            beta_f = 2.0 * fr["damping_ratio"] / np.sqrt(k / fr["modal_mass"])
            for which, kk in (("K", k), ("Kfr", k), ("Cfr", beta_f * k)):
                asm.spring(fn, stations[fr["support"]], kk * fr["coupling"], which=which)
                asm.spring(fn, seat_of[fr["support"]], kk * (1.0 - fr["coupling"]), which=which)
            if fr["support"] in carried:
                asm.spring(stations[fr["support"]], fn, supports[fr["support"]]["stiffness"])
                asm.spring(stations[fr["support"]], fn, supports[fr["support"]].get("damping", 0.0), which="Cf")
            stations[fname] = fn
            frame_dofs[fname] = fn
    elif model_kind == "modal":
        for name, shape in seat_map.items():
            if name not in sup_names:
                stations[name] = ("modal", shape)  # type: ignore[assignment]
                # a frame's energy share (sim.modal): the modal stator's, all of it
                frame_dofs[name] = modal_idx

    mats_out = asm.matrices()
    M, K, G = mats_out["M"], mats_out["K"], mats_out["G"]
    # ---- Rayleigh damping, eq. (30)-(31)
    dmp = cfg["damping"]
    w1, w2 = 2 * np.pi * dmp["f1"], 2 * np.pi * dmp["f2"]
    alpha = 2 * dmp["ratio"] * w1 * w2 / (w1 + w2)
    beta = 2 * dmp["ratio"] / (w1 + w2)
    C = (alpha * (M - mats_out["Mfr"]) + beta * (K - mats_out["Kfr"]) + mats_out["Cfr"]
         + mats_out["Cf"])
    # ---- gravity along -y on every translational y DOF with mass
    g = cfg.get("gravity", {}).get("g", 0.0)
    ydir = np.zeros(asm.n)
    for name, idx in asm.dofs.items():
        if name != "stator_modal":
            ydir[idx[0]] = 1.0
    Fg = -g * (M @ ydir)
    return Model(M=M, K=K, G=G, C=C, K_crb_linear=K + mats_out["Kcrb"], node_x=asm.node_x,
                 dofs=asm.dofs, stations=stations, unbalance=unbalance, gravity=Fg,
                 crb=crb, crb_journal=crb_j, crb_housing=crb_h, rotor_nodes=rotor_nodes,
                 stator_nodes=stator_nodes, rayleigh=(alpha, beta), frame_dofs=frame_dofs)


def station_matrix(model: Model, names=STATIONS) -> tuple[list[str], np.ndarray]:
    """Rows that read (y, z) of each station from q: returns labels and a (2k × ndof) matrix."""
    present = [s for s in names if s in model.stations]
    labels = [f"{s}_{ax}" for s in present for ax in "yz"]
    rows = [model.station_rows(s) for s in present]
    return labels, np.vstack(rows) if rows else np.zeros((0, model.ndof))
