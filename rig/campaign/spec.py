"""A campaign spec (TOML; the format: rig.campaign) to its classes, detectors and the runs it
means (``tasks``): parsed and checked before anything runs."""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rig.campaign.detectors import code_file, resolve
from rig.config import check_speeds, read_toml
from rig.errors import InputError
from rig.source.scenario import parse_scenario


SPEC_VERSION = 1
_DISTS = ("uniform", "loguniform", "normal", "choice")


@dataclass
class DetectorSpec:
    name: str
    use: str
    options: dict = field(default_factory=dict)
    source: str | None = None          # text of a file detector (shipped to workers)


@dataclass
class ClassSpec:
    name: str
    runs: int
    doc: dict                          # scenario document (TOML tables), base merged
    random: dict = field(default_factory=dict)
    grid: dict = field(default_factory=dict)

    @property
    def positive(self) -> bool:
        return bool(self.doc.get("fault"))


@dataclass
class CampaignSpec:
    name: str
    seed: int
    window_s: float
    pfa: float
    classes: list[ClassSpec]
    detectors: list[DetectorSpec]
    base: Path
    text: str
    duration_s: float | None = None
    settle_s: float | None = None
    freq_tolerance: float = 0.02

    @property
    def hash(self) -> str:
        return hashlib.sha256(self.text.encode()).hexdigest()[:16]


# ---------------------------------------------------------------- the spec

def load_spec(path: str | Path, *, allow_code_outside: bool = False,
              log: Callable[[str], None] | None = None) -> CampaignSpec:
    """Read and check a campaign spec; InputError with one line."""
    p = Path(path)
    doc = read_toml(p, "campaign spec", InputError)
    text = p.read_text()
    try:
        return parse_spec(doc, base=p.resolve().parent, text=text, allow_code_outside=allow_code_outside, log=log)
    except ValueError as e:
        raise InputError(f"campaign '{p}': {e}") from None


def parse_spec(doc: dict, *, base: Path, text: str | None = None, allow_code_outside: bool = False,
               log: Callable[[str], None] | None = None) -> CampaignSpec:
    """The spec from its TOML document. A detector that is Python code runs (here, to check
    it, and in every run) only from the spec's folder tree unless ``allow_code_outside``;
    ``log`` hears which file each one runs, before it runs."""
    for k in doc:
        if k not in ("campaign", "class", "detector"):
            raise ValueError(f"unknown table [{k}] (expected campaign, class, detector)")
    head = doc.get("campaign", {})
    allowed = {"name", "seed", "window_s", "pfa", "freq_tolerance", "duration_s", "settle_s", "scenario"}
    for k in head:
        if k not in allowed:
            raise ValueError(f"unknown key campaign.{k} (expected {', '.join(sorted(allowed))})")
    seed = head.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"campaign.seed must be an integer >= 0 (got {seed!r})")
    window_s = _pos(head.get("window_s", 1.0), "campaign.window_s")
    pfa = head.get("pfa", 0.05)
    if isinstance(pfa, bool) or not isinstance(pfa, (int, float)) or not 0 <= pfa < 1:
        raise ValueError(f"campaign.pfa must be in [0, 1) (got {pfa!r})")
    f_tol = head.get("freq_tolerance", 0.02)
    if isinstance(f_tol, bool) or not isinstance(f_tol, (int, float)) or not 0 < f_tol < 1:
        raise ValueError(f"campaign.freq_tolerance must be in (0, 1) (got {f_tol!r})")
    dur = None if head.get("duration_s") is None else _pos(head["duration_s"], "campaign.duration_s")
    settle = None if head.get("settle_s") is None else _pos(head["settle_s"], "campaign.settle_s", strict=False)
    base_doc = _scenario_file(head["scenario"], base) if "scenario" in head else {}
    classes = []
    raw = doc.get("class", [])
    if not isinstance(raw, list) or not raw:
        raise ValueError("needs at least one [[class]]")
    names: dict[str, str] = {}           # file name of its runs → class name
    for i, c in enumerate(raw):
        cs = _class(c, i, base, base_doc, dur, settle)
        if _safe(cs.name) in names:
            raise ValueError(f"class[{i}].name {cs.name!r} is a duplicate of {names[_safe(cs.name)]!r} "
                             f"(as the file name of its runs, {_safe(cs.name)!r})")
        names[_safe(cs.name)] = cs.name
        classes.append(cs)
    if not any(not c.positive for c in classes):
        raise ValueError("needs a class without faults (the healthy runs to score against)")
    dets = []
    for i, d in enumerate(doc.get("detector", [])):
        if not isinstance(d, dict) or "use" not in d:
            raise ValueError(f"detector[{i}] needs use = \"name\" (a built-in, module:function or file.py:function)")
        for k in d:
            if k not in ("name", "use", "options"):
                raise ValueError(f"unknown key detector[{i}].{k} (expected name, use, options)")
        ds = DetectorSpec(name=str(d.get("name", d["use"])), use=str(d["use"]), options=dict(d.get("options", {})))
        code, inside = code_file(ds.use, base=base)
        if not (inside or allow_code_outside):
            raise ValueError(f"detector[{i}] {ds.use!r} runs Python code outside the spec's folder ({code}): "
                             f"move it beside the spec, or give --allow-code-outside-spec")
        if code is not None and log is not None:
            log(f"campaign: detector {ds.name!r} runs Python code from {code}")
        mod, sep, _ = ds.use.rpartition(":")
        if sep and mod.endswith(".py"):
            path = Path(mod) if Path(mod).is_absolute() else base / mod
            try:
                ds.source = path.read_text()
            except OSError as e:
                raise ValueError(f"detector[{i}]: cannot read {path} ({e.strerror})") from None
        resolve(ds.use, base=base, source=ds.source)          # fails now, not in a worker
        dets.append(ds)
    if not dets:
        raise ValueError("needs at least one [[detector]]")
    if len({d.name for d in dets}) != len(dets):
        raise ValueError("detector names must be unique")
    return CampaignSpec(name=str(head.get("name", "campaign")), seed=seed, window_s=window_s, pfa=float(pfa),
                        freq_tolerance=float(f_tol),
                        classes=classes, detectors=dets, base=base,
                        text=text if text is not None else json.dumps(doc, sort_keys=True, default=str),
                        duration_s=dur, settle_s=settle)


def _pos(v, key: str, strict: bool = True) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0 or (strict and v == 0):
        raise ValueError(f"{key} must be a number {'>' if strict else '>='} 0 (got {v!r})")
    return float(v)


def _scenario_file(name, base: Path) -> dict:
    if not isinstance(name, str) or not name:
        raise ValueError(f"scenario must be the path of a scenario file (got {name!r}; a class's own "
                         f"scenario tables are [class.profile], [class.noise], [class.config], [[class.fault]])")
    p = Path(name) if Path(name).is_absolute() else base / name
    return read_toml(p, "scenario", ValueError)


def _merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if k == "fault":
            out["fault"] = copy.deepcopy(v)
        elif isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = {**out[k], **copy.deepcopy(v)}
        else:
            out[k] = copy.deepcopy(v)
    return out


def _class(c: dict, i: int, base: Path, base_doc: dict, duration_s: float | None,
           settle_s: float | None) -> ClassSpec:
    if not isinstance(c, dict):
        raise ValueError(f"class[{i}] must be a table")
    allowed = {"name", "runs", "scenario", "profile", "noise", "config", "fault", "random", "grid"}
    for k in c:
        if k not in allowed:
            raise ValueError(f"unknown key class[{i}].{k} (expected {', '.join(sorted(allowed))})")
    name = str(c.get("name", f"class{i}"))
    runs = c.get("runs", 1)
    if isinstance(runs, bool) or not isinstance(runs, int) or runs < 1:
        raise ValueError(f"class {name!r}: runs must be an integer >= 1 (got {runs!r})")
    doc = _merge(base_doc, _scenario_file(c["scenario"], base)) if "scenario" in c else copy.deepcopy(base_doc)
    doc = _merge(doc, {k: c[k] for k in ("profile", "noise", "config", "fault") if k in c})
    doc.setdefault("scenario", {})["name"] = name
    prof = doc.setdefault("profile", {})
    if duration_s is not None:
        prof["duration_s"] = duration_s
    if settle_s is not None:
        prof["settle_s"] = settle_s
    rnd = c.get("random", {})
    grid = c.get("grid", {})
    for key, d in rnd.items():
        if not isinstance(d, dict) or len(d) != 1 or next(iter(d)) not in _DISTS:
            raise ValueError(f"class {name!r}: random.{key} must be one of "
                             f"{{uniform|loguniform|normal = [a, b]}}, {{choice = [...]}} (got {d!r})")
        kind, args = next(iter(d.items()))
        if not isinstance(args, list) or (kind != "choice" and len(args) != 2) or not args:
            raise ValueError(f"class {name!r}: random.{key}.{kind} needs {'values' if kind == 'choice' else '[a, b]'}")
    for key, v in grid.items():
        if not isinstance(v, list) or not v:
            raise ValueError(f"class {name!r}: grid.{key} must be a non-empty array")
    cs = ClassSpec(name=name, runs=runs, doc=doc, random=rnd, grid=grid)
    # every draw must land somewhere and the scenario must parse
    try:
        parse_scenario(_draw(cs, np.random.default_rng(0), {k: v[0] for k, v in grid.items()}, 0), name=name)
    except ValueError as e:
        raise ValueError(f"class {name!r}: {e}") from None
    return cs


def _set_path(doc: dict, path: str, value) -> None:
    head, _, rest = path.partition(".")
    if not rest:
        raise ValueError(f"path {path!r}: expected table.key")
    if head == "config":
        doc.setdefault("config", {})[rest] = value
    elif head == "fault":
        i, _, key = rest.partition(".")
        faults = doc.get("fault", [])
        if not i.isdigit() or int(i) >= len(faults) or not key:
            raise ValueError(f"path {path!r}: no fault {i} (the class has {len(faults)})")
        faults[int(i)][key] = value
    elif head in ("profile", "noise", "scenario"):
        doc.setdefault(head, {})[rest] = value
    else:
        raise ValueError(f"path {path!r}: expected profile., noise., scenario., config. or fault.<i>.")


def _draw(cs: ClassSpec, rng: np.random.Generator, point: dict, seed: int) -> dict:
    doc = copy.deepcopy(cs.doc)
    doc["scenario"]["seed"] = seed
    for key, v in point.items():
        _set_path(doc, key, v)
    for key in sorted(cs.random):
        kind, args = next(iter(cs.random[key].items()))
        if kind == "uniform":
            v = float(rng.uniform(args[0], args[1]))
        elif kind == "loguniform":
            v = float(math.exp(rng.uniform(math.log(args[0]), math.log(args[1]))))
        elif kind == "normal":
            v = float(rng.normal(args[0], args[1]))
        else:
            v = args[int(rng.integers(len(args)))]
        _set_path(doc, key, v)
    return doc


@dataclass
class Task:
    """One run: everything a worker needs, JSON-able."""
    run_id: str
    cls: str
    index: int
    positive: bool
    doc: dict
    cfg: dict
    detectors: list[dict]
    window_s: float
    base: str


def tasks(spec: CampaignSpec, cfg: dict) -> list[Task]:
    """Every run of the campaign, deterministic from the spec."""
    out = []
    for ci, cs in enumerate(spec.classes):
        keys = sorted(cs.grid)
        points = [dict(zip(keys, vals)) for vals in itertools.product(*(cs.grid[k] for k in keys))] or [{}]
        j = 0
        for point in points:
            for _ in range(cs.runs):
                ss = np.random.SeedSequence([spec.seed, ci, j])
                seed = int(ss.generate_state(1)[0] % (2 ** 31))
                doc = _draw(cs, np.random.default_rng(ss.spawn(1)[0]), point, seed)
                # a draw outside the model's speed range is refused before any run starts
                check_speeds(cfg, parse_scenario(doc, name=cs.name).speed_profile(cfg).rpm,
                             f"class {cs.name!r}: run {j}'s profile (a draw of [class.random])")
                out.append(Task(run_id=f"{_safe(cs.name)}-{j:04d}", cls=cs.name, index=j, positive=cs.positive,
                                doc=doc, cfg=cfg, window_s=spec.window_s, base=str(spec.base),
                                detectors=[{"name": d.name, "use": d.use, "options": d.options,
                                            "source": d.source} for d in spec.detectors]))
                j += 1
    return out


def _safe(name: str) -> str:
    """A name as a file name inside --out: letters, digits, - and _ only, at most 100."""
    return "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in name)[:100]
