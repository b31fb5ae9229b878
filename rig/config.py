"""Rig configuration: the default TOML (the paper's rig), user files, ``--set`` overrides.

The default file is the schema by example: a user file or ``--set`` may only use its keys,
with values of the same type. Exceptions, so that other rigs can be described:

- any array may be replaced whole (``rotor.shaft``, ``rotor.disks``, ``stator.casing.mount_x``);
- new tables ``supportN``, ``bearingN`` and ``stator.frameN`` may be added; keys they omit take
  the values of ``support1``, ``bearing3`` and ``stator.frame3``, except ``supportN.x`` and
  ``stator.frameN.support``, which are required;
- new materials ``materials.NAME`` may be added, with all the keys of ``materials.steel``.

Every problem raises :class:`ConfigError` with a one-line message naming the key or file.
"""

from __future__ import annotations

import copy
import datetime
import functools
import ipaddress
import json
import math
import operator
import re
import tomllib
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from rig.errors import InputError

DEFAULT_CONFIG = Path(__file__).with_name("configs") / "paper_rig.toml"

_ENUMS = {
    "sim.reduction": ("craig-bampton", "none"),
    "stator.model": ("lumped", "modal", "none"),
    "support*.bearing": ("linear", "crb"),
}
# (pattern, template key, keys the new table must give itself); None = all keys required
_NEW_TABLES = (
    (re.compile(r"support[1-9]\d*"), "support1", ("x",)),
    (re.compile(r"bearing[1-9]\d*"), "bearing3", ()),
    (re.compile(r"stator\.frame[1-9]\d*"), "stator.frame3", ("support",)),
    (re.compile(r"materials\.[A-Za-z_][A-Za-z0-9_-]*"), "materials.steel", None),
)
# key patterns ([*] = any array index, * in a table name = any number) → (op, bound)
_BOUNDS: tuple[tuple[str, str, float], ...] = (
    ("materials.*.E", ">", 0), ("materials.*.rho", ">", 0),
    ("materials.*.nu", ">", -1), ("materials.*.nu", "<", 0.5),
    ("rotor.length", ">", 0), ("rotor.max_element_length", ">", 0),
    ("rotor.shaft[*].length", ">", 0), ("rotor.shaft[*].d_out", ">", 0),
    ("rotor.shaft[*].d_in", ">=", 0), ("rotor.shaft[*].x", ">=", 0),
    ("rotor.disks[*].mass", ">", 0), ("rotor.disks[*].Ip", ">=", 0),
    ("rotor.disks[*].Id", ">=", 0),
    ("unbalance.disk1", ">=", 0), ("unbalance.disk2", ">=", 0),
    ("support*.stiffness", ">=", 0), ("support*.bearing_stiffness", ">=", 0),
    ("support*.housing_mass", ">=", 0), ("support*.damping", ">=", 0),
    ("bearing*.outer_diameter", ">=", 0), ("bearing*.inner_diameter", ">=", 0),
    ("bearing*.outer_raceway_diameter", ">=", 0), ("bearing*.inner_raceway_diameter", ">=", 0),
    ("bearing*.rollers", ">=", 1), ("bearing*.roller_diameter", ">", 0),
    ("bearing*.roller_length", ">=", 0), ("bearing*.profile_coefficient", ">=", 0),
    ("bearing*.pitch_diameter", ">", 0), ("bearing*.contact_stiffness", ">=", 0),
    ("bearing*.clearance", ">=", 0), ("bearing*.slices", ">=", 1),
    ("bearing*.roller_density", ">=", 0), ("bearing*.static_load", ">=", 0),
    ("bearing*.film_damping", ">=", 0),
    ("stator.casing.length", ">", 0), ("stator.casing.r_out", ">", 0),
    ("stator.casing.r_in", ">=", 0), ("stator.casing.mount_stiffness", ">=", 0),
    ("stator.frame*.modal_mass", ">=", 0), ("stator.frame*.stiffness", ">=", 0),
    ("stator.frame*.stiffness_scale", ">", 0), ("stator.frame*.damping_ratio", ">=", 0),
    ("damping.ratio", ">=", 0), ("damping.f1", ">", 0), ("gravity.g", ">=", 0),
    ("sim.fs", ">", 0), ("sim.modes", ">=", 0), ("sim.max_rpm", ">", 0), ("daq.sample_rate", ">", 0),
    ("run.rpm_low", ">=", 0), ("run.rpm_high", ">=", 0), ("run.ramp_up_s", ">", 0),
    ("run.ramp_down_s", ">=", 0), ("run.block_s", ">", 0),
    ("sensors.probe.sensitivity", ">", 0), ("sensors.probe.gap_voltage", "<", 0),
    ("sensors.probe.linear_range", ">", 0), ("sensors.probe.supply", "<", 0),
    ("sensors.probe.bandwidth", ">", 0), ("sensors.probe.runout_mechanical[*]", ">=", 0),
    ("sensors.probe.runout_electrical_width_deg", ">", 0),
    ("sensors.probe.noise_density", ">=", 0),
    ("sensors.pickup.sensitivity", ">", 0), ("sensors.pickup.natural_frequency", ">", 0),
    ("sensors.pickup.damping_ratio", ">", 0), ("sensors.pickup.upper_corner", ">", 0),
    ("sensors.pickup.noise_density", ">=", 0),
    ("sensors.speed.noise_rpm", ">=", 0), ("sensors.speed.resolution_rpm", ">=", 0),
    ("daq.bits", ">=", 8), ("daq.bits", "<", 33),
    ("daq.probe_input_range", ">", 0), ("daq.pickup_input_range", ">", 0),
    ("daq.probe_noise_floor", ">=", 0), ("daq.pickup_noise_floor", ">=", 0),
    ("daq.passband", ">", 0), ("daq.passband", "<", 0.5),
    ("daq.passband_ripple", ">", 0), ("daq.stopband_attenuation", ">", 0),
    ("daq.seed", ">=", 0),
)
_OPS = {">": operator.gt, ">=": operator.ge, "<": operator.lt}
_TYPE_NAMES = {float: "a number", int: "an integer", bool: "true or false", str: "a string",
               list: "an array", dict: "a table"}


class ConfigError(InputError):
    """A bad configuration; the message is one line naming the key or file."""


def is_loopback(endpoint: str) -> bool:
    """Does a zenoh endpoint (``proto/host:port``, ``unixsock-stream/path``) stay on this
    machine? A host name other than localhost counts as not (it may resolve anywhere)."""
    proto, _, addr = endpoint.partition("/")
    if proto.startswith("unixsock") or proto == "vsock":
        return True
    host = addr.split("#")[0].rpartition(":")[0].strip("[]").lower()
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def load_config(path: str | Path | None = None, sets: Sequence[str] = ()) -> dict[str, Any]:
    """Default rig, then the TOML file at ``path`` merged on it, then ``sets`` ("a.b=value")."""
    defaults = read_toml(DEFAULT_CONFIG)
    cfg = copy.deepcopy(defaults)
    if path is not None:
        user = read_toml(Path(path))
        _resolve_modal_file(user, Path(path).parent)
        _merge(cfg, user, defaults, "", f"'{path}'")
    for item in sets:
        _apply_set(cfg, defaults, item)
    _check_tree(cfg, defaults, "")
    _check_values(cfg)
    return cfg


def apply_sets(cfg: dict[str, Any], sets: Sequence[str]) -> dict[str, Any]:
    """A copy of the loaded configuration ``cfg`` with ``sets`` ("a.b=value", as --set)
    applied and the whole checked again (ConfigError naming the key)."""
    defaults = read_toml(DEFAULT_CONFIG)
    out = copy.deepcopy(cfg)
    for item in sets:
        _apply_set(out, defaults, item)
    _check_tree(out, defaults, "")
    _check_values(out)
    return out


def config_to_json(cfg: dict[str, Any]) -> str:
    """The configuration as compact JSON with sorted keys (for the ``meta`` queryable)."""
    return json.dumps(cfg, sort_keys=True, separators=(",", ":"), allow_nan=False)


# ---------------------------------------------------------------- reading and merging

def read_toml(path: str | Path, what: str = "config file",
              error: Callable[[str], Exception] = ConfigError) -> dict[str, Any]:
    """A TOML file as a dict; any failure raises ``error(message)``, one line naming
    ``what`` and the file (config, scenario and campaign files all read this way)."""
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except OSError as e:
        raise error(f"{what}: cannot read '{path}': {os_reason(e)}") from None
    except UnicodeDecodeError:
        raise error(f"{what} '{path}' is not UTF-8 text") from None
    except ValueError as e:  # TOMLDecodeError, or an integer too long to convert
        raise error(f"invalid TOML in {what} '{path}': {_line(str(e))}") from None


def cannot_read(path: str | Path) -> str | None:
    """Why ``path`` cannot be read as a file ("no such file", "it is a directory", ...), or
    None when it can: the reason every command gives for an input file, in one wording."""
    p = Path(path)
    if p.is_dir():
        return "it is a directory"
    if not p.exists():
        return "no such file"
    if not p.is_file():
        return "not a regular file"
    try:
        with open(p, "rb"):
            return None
    except OSError as e:
        return os_reason(e)


def os_reason(e: OSError) -> str:
    """An OSError's reason in the wording of :func:`cannot_read`."""
    if isinstance(e, FileNotFoundError):
        return "no such file"
    if isinstance(e, IsADirectoryError):
        return "it is a directory"
    if isinstance(e, PermissionError):
        return "permission denied"
    return (e.strerror or type(e).__name__).lower()


def _resolve_modal_file(user: dict[str, Any], base: Path) -> None:
    """A relative ``stator.modal_file`` in a user file is relative to that file."""
    stator = user.get("stator")
    if isinstance(stator, dict) and isinstance(stator.get("modal_file"), str):
        p = Path(stator["modal_file"])
        if stator["modal_file"] and not p.is_absolute():
            stator["modal_file"] = str(base / p)


def _template(key: str, defaults: dict[str, Any]) -> tuple[dict[str, Any], tuple[str, ...]] | None:
    """The template table and required keys for a new table at dotted ``key``, if allowed."""
    for pattern, tkey, required in _NEW_TABLES:
        if pattern.fullmatch(key):
            table = _get(defaults, tkey.split("."))
            return table, tuple(table) if required is None else required
    return None


def _merge(dst: dict[str, Any], src: dict[str, Any], defaults: dict[str, Any],
           prefix: str, origin: str) -> None:
    for k, v in src.items():
        key = prefix + k
        if k not in dst:
            found = _template(key, defaults)
            if found is None:
                raise ConfigError(f"unknown key '{key}' in {origin}")
            table, required = found
            if not isinstance(v, dict):
                raise ConfigError(f"{key} must be a table (got {_show(v)})")
            dst[k] = copy.deepcopy(table)
            _merge(dst[k], v, defaults, key + ".", origin)
            missing = [n for n in required if n not in v]
            if missing:
                raise ConfigError(f"{key}.{missing[0]} is required for the new table {key}")
        elif isinstance(dst[k], dict) and isinstance(v, dict):
            _merge(dst[k], v, defaults, key + ".", origin)
        else:
            dst[k] = v


_SEGMENT = re.compile(r"([A-Za-z0-9_-]+)((?:\[\d{1,9}\])*)")


def _apply_set(cfg: dict[str, Any], defaults: dict[str, Any], item: str) -> None:
    """Apply one ``dotted.key=value``; ``rotor.shaft[1].d_out=0.03`` indexes arrays."""
    key, eq, raw = item.partition("=")
    key = key.strip()
    path: list[str | int] = []
    for part in key.split("."):
        m = _SEGMENT.fullmatch(part)
        if not m:
            raise ConfigError(f"malformed --set {_show(item)}: expected dotted.key=value")
        path.append(m.group(1))
        path.extend(int(i) for i in re.findall(r"\d+", m.group(2)))
    if not eq:
        raise ConfigError(f"malformed --set {_show(item)}: expected dotted.key=value")
    value = _parse_value(raw.strip())
    if isinstance(value, (int, float, bool, list, dict)) and isinstance(_lookup(cfg, path), str):
        value = raw.strip()  # a string key takes the text as typed: --set rig.name=2025
    if all(isinstance(p, str) for p in path):
        nested: Any = value
        for p in reversed(path):
            nested = {p: nested}
        _merge(cfg, nested, defaults, "", "--set")
        return
    node: Any = cfg
    for p in path[:-1]:
        node = _step(node, p, key)
    _step(node, path[-1], key)  # must exist
    node[path[-1]] = value


def _step(node: Any, p: str | int, key: str) -> Any:
    if isinstance(p, int) and isinstance(node, list) and p < len(node):
        return node[p]
    if isinstance(p, str) and isinstance(node, dict) and p in node:
        return node[p]
    raise ConfigError(f"unknown key '{key}' in --set")


def _lookup(cfg: dict[str, Any], path: list[str | int]) -> Any:
    try:
        node: Any = cfg
        for p in path:
            node = node[p]
        return node
    except (KeyError, IndexError, TypeError):
        return None


def _parse_value(raw: str) -> Any:
    """A TOML value if ``raw`` is one, else the bare string."""
    try:
        parsed = tomllib.loads(f"v = {raw}")
    except ValueError:
        return raw
    v = parsed.get("v")
    if list(parsed) != ["v"] or isinstance(v, (datetime.date, datetime.time)):
        return raw
    return v


def _get(tree: dict[str, Any], path: list[str]) -> Any:
    for p in path:
        tree = tree[p]
    return tree


# ---------------------------------------------------------------- type checking

def _check_tree(cfg: dict[str, Any], schema: dict[str, Any], prefix: str,
                defaults: dict[str, Any] | None = None) -> None:
    """Check ``cfg`` against the default's shape and types; convert ints to floats."""
    defaults = schema if defaults is None else defaults
    for k in list(cfg):
        key = prefix + k
        if k in schema:
            sub = schema[k]
        else:
            found = _template(key, defaults)
            if found is None:
                raise ConfigError(f"unknown key '{key}'")
            sub = found[0]
        cfg[k] = _check_value(cfg[k], sub, key, defaults)
    for k in schema:
        if k not in cfg:
            raise ConfigError(f"missing key '{prefix + k}'")


def _check_value(v: Any, like: Any, key: str, defaults: dict[str, Any]) -> Any:
    if isinstance(like, dict):
        if not isinstance(v, dict):
            raise ConfigError(f"{key} must be a table (got {_show(v)})")
        _check_tree(v, like, key + ".", defaults)
        return v
    if isinstance(like, list):
        if not isinstance(v, list):
            raise ConfigError(f"{key} must be an array (got {_show(v)})")
        if like and not v:
            raise ConfigError(f"{key} must not be empty")
        if not like:
            return v
        if isinstance(like[0], dict):
            for i, entry in enumerate(v):
                if not isinstance(entry, dict):
                    raise ConfigError(f"{key}[{i}] must be a table (got {_show(entry)})")
                for n in entry:
                    if n not in like[0]:
                        expected = ", ".join(like[0])
                        raise ConfigError(f"unknown key '{key}[{i}].{n}' (expected {expected})")
                for n, sub in like[0].items():
                    if n not in entry:
                        raise ConfigError(f"missing key '{key}[{i}].{n}'")
                    entry[n] = _check_value(entry[n], sub, f"{key}[{i}].{n}", defaults)
            return v
        return [_check_value(e, like[0], f"{key}[{i}]", defaults) for i, e in enumerate(v)]
    want = type(like)
    if want is float and isinstance(v, int) and not isinstance(v, bool):
        try:
            v = float(v)
        except OverflowError:
            raise ConfigError(f"{key} must be finite (got {_show(v)})") from None
    if type(v) is not want:
        raise ConfigError(f"{key} must be {_TYPE_NAMES.get(want, want.__name__)} (got {_show(v)})")
    if want is float and not math.isfinite(v):
        raise ConfigError(f"{key} must be finite (got {v})")
    if want is str and ("\n" in v or "\r" in v):
        raise ConfigError(f"{key} must be a single line (got {_show(v)})")
    return v


# ---------------------------------------------------------------- physical validity

def _check_values(cfg: dict[str, Any]) -> None:
    for key, v in _leaves(cfg, ""):
        bounds, enums = _rules(key)
        for op, bound in bounds:
            if not _OPS[op](v, bound):
                raise ConfigError(f"{key} must be {op} {_num(bound)} (got {_num(v)})")
        for allowed in enums:
            if v not in allowed:
                choices = " | ".join(f"'{a}'" for a in allowed)
                raise ConfigError(f"{key} must be one of {choices} (got {_show(v)})")
    ep = cfg["bus"]["endpoint"]
    if not re.fullmatch(r"(tcp|udp|tls|quic|ws)/[^/\s]+:\d{1,5}", ep):
        raise ConfigError(f"bus.endpoint must look like tcp/127.0.0.1:7447 (got {_show(ep)})")
    rid = cfg["rig"]["id"]
    if not rid or re.search(r"[/*$?#\s]", rid):
        raise ConfigError(f"rig.id must be a non-empty zenoh key chunk without / * $ ? # "
                          f"or spaces (got {_show(rid)})")
    for key in ("rpm_low", "rpm_high"):
        check_speeds(cfg, [cfg["run"][key]], f"run.{key}")
    _check_rotor(cfg)
    _check_supports(cfg)
    _check_stator(cfg)
    if cfg["damping"]["f1"] >= cfg["damping"]["f2"]:
        raise ConfigError(f"damping.f1 must be < damping.f2 (got {_num(cfg['damping']['f1'])}"
                          f" >= {_num(cfg['damping']['f2'])})")


def check_speeds(cfg: dict[str, Any], rpm: Sequence[float], what: str, *, constant: bool = False) -> None:
    """Every speed of a run (rpm) within the model's range, 0..``sim.max_rpm``; a
    ``constant`` speed above 0. ConfigError naming ``what`` (a flag or a key) otherwise."""
    top = cfg["sim"]["max_rpm"]
    for v in rpm:
        if not (math.isfinite(v) and (v > 0 if constant else v >= 0) and v <= top):
            low = "> 0" if constant else ">= 0"
            raise ConfigError(f"{what} must be {low} and <= {_num(top)} rpm (sim.max_rpm, the model's "
                              f"speed range) (got {_num(v)})")


def check_sample_rate(fs_hz: float, cutoff_hz: float, what: str) -> None:
    """A step that resolves the model: ``fs_hz`` above twice the highest mode the reduction
    keeps (``cutoff_hz``; none for the unreduced model). ConfigError naming ``what``."""
    if math.isfinite(cutoff_hz) and not fs_hz > 2.0 * cutoff_hz:
        raise ConfigError(f"{what} must be > {2.0 * cutoff_hz:.0f} Hz, twice the highest mode the model keeps "
                          f"({cutoff_hz:.0f} Hz, sim.modes) (got {_num(fs_hz)} Hz)")


def _check_rotor(cfg: dict[str, Any]) -> None:
    rotor, materials = cfg["rotor"], cfg["materials"]
    length = rotor["length"]
    end = 0.0
    for i, s in enumerate(rotor["shaft"]):
        key = f"rotor.shaft[{i}]"
        if s["d_in"] >= s["d_out"]:
            raise ConfigError(f"{key}.d_in must be < d_out (got {_num(s['d_in'])} >= "
                              f"{_num(s['d_out'])})")
        if s["material"] not in materials:
            raise ConfigError(f"{key}.material names no table in [materials] "
                              f"(got {_show(s['material'])})")
        if abs(s["x"] - end) > 1e-9:
            raise ConfigError(f"{key}.x must be {_num(end)}, where the previous section ends "
                              f"(got {_num(s['x'])})")
        end = s["x"] + s["length"]
    if abs(end - length) > 1e-9:
        raise ConfigError(f"rotor.shaft must end at rotor.length = {_num(length)} "
                          f"(ends at {_num(end)})")
    names: set[str] = set()
    for i, d in enumerate(rotor["disks"]):
        _within(f"rotor.disks[{i}].x", d["x"], length)
        if d["name"] in names:
            raise ConfigError(f"rotor.disks[{i}].name is a duplicate (got {_show(d['name'])})")
        names.add(d["name"])


def _check_supports(cfg: dict[str, Any]) -> None:
    length = cfg["rotor"]["length"]
    for name, s in cfg.items():
        if not re.fullmatch(r"support\d+", name):
            continue
        _within(f"{name}.x", s["x"], length)
        bearing = "bearing" + name[len("support"):]
        if s["bearing"] == "crb" and bearing not in cfg:
            raise ConfigError(f"{name}.bearing = 'crb' needs a table [{bearing}]")
    for name, b in cfg.items():
        if not re.fullmatch(r"bearing\d+", name):
            continue
        if "support" + name[len("bearing"):] not in cfg:
            raise ConfigError(f"{name} has no matching [support{name[len('bearing'):]}]")
        for small, big in (("roller_diameter", "pitch_diameter"),
                           ("clearance", "roller_diameter"),     # a gap a roller fits in is no bearing
                           ("inner_diameter", "outer_diameter"),
                           ("inner_raceway_diameter", "outer_raceway_diameter")):
            if b[small] >= b[big]:
                raise ConfigError(f"{name}.{small} must be < {name}.{big} "
                                  f"(got {_num(b[small])} >= {_num(b[big])})")


def _check_stator(cfg: dict[str, Any]) -> None:
    stator = cfg["stator"]
    casing = stator["casing"]
    if casing["r_in"] >= casing["r_out"]:
        raise ConfigError(f"stator.casing.r_in must be < r_out (got {_num(casing['r_in'])} >= "
                          f"{_num(casing['r_out'])})")
    if casing["material"] not in cfg["materials"]:
        raise ConfigError(f"stator.casing.material names no table in [materials] "
                          f"(got {_show(casing['material'])})")
    owner: dict[str, str] = {}
    for name, frame in stator.items():
        if not re.fullmatch(r"frame\d+", name):
            continue
        support = frame["support"]
        if not re.fullmatch(r"support\d+", support) or support not in cfg:
            raise ConfigError(f"stator.{name}.support must name an existing support "
                              f"(got {_show(support)})")
        if support in owner:
            raise ConfigError(f"stator.{name}.support: {support} already has stator."
                              f"{owner[support]}")
        owner[support] = name
    if stator["model"] == "modal" and not Path(stator["modal_file"]).is_file():
        raise ConfigError(f"stator.modal_file must be an existing file when stator.model = "
                          f"'modal' (got {_show(stator['modal_file'])})")


def _within(key: str, x: float, length: float) -> None:
    if not 0.0 <= x <= length:
        raise ConfigError(f"{key} must be within [0, rotor.length = {_num(length)}] "
                          f"(got {_num(x)})")


# ---------------------------------------------------------------- helpers

def _leaves(tree: Any, key: str):
    if isinstance(tree, dict):
        for k, v in tree.items():
            yield from _leaves(v, f"{key}.{k}" if key else k)
    elif isinstance(tree, list):
        for i, v in enumerate(tree):
            yield from _leaves(v, f"{key}[{i}]")
    else:
        yield key, tree


def _match(key: str, pattern: str) -> bool:
    """``pattern`` with ``*`` after a table name = any digits, ``materials.*`` = any name."""
    return _pattern(pattern).fullmatch(key) is not None


@functools.lru_cache(maxsize=4096)
def _rules(key: str) -> tuple[tuple[tuple[str, float], ...], tuple[Any, ...]]:
    """The bounds (op, bound) and the enumerations that apply to ``key``, in table order
    (every campaign run checks the same few hundred keys against every pattern)."""
    return (tuple((op, bound) for pat, op, bound in _BOUNDS if _match(key, pat)),
            tuple(allowed for pat, allowed in _ENUMS.items() if _match(key, pat)))


@functools.lru_cache(maxsize=None)
def _pattern(pattern: str) -> re.Pattern:
    """The compiled regular expression of a ``_match`` pattern (every run's check re-reads
    the same few hundred: a campaign run spent 0.2 s escaping them)."""
    return re.compile(re.escape(pattern).replace(r"materials\.\*", r"materials\.[^.]+").replace(r"\*", r"\d+"))


def _num(v: float) -> str:
    return repr(float(v)) if isinstance(v, float) else repr(v)


def _show(v: Any) -> str:
    """A short one-line rendering of a value for an error message."""
    text = repr(v) if isinstance(v, (str, int, float)) and not isinstance(v, bool) else None
    if isinstance(v, bool):
        text = "true" if v else "false"
    elif text is None:
        text = f"{_TYPE_NAMES.get(type(v), type(v).__name__)} {v!r}"
    return text if len(text) <= 60 else text[:57] + "..."


def _line(text: str) -> str:
    return " ".join(text.split())
