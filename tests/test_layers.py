"""The layers of docs/design.md, read off the code's imports (every import statement,
module level or inside a function): each package and each room of rig/ imports only what
its row there allows, so a lower room never reaches up into a higher one."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BASE = {"rig", "rig.config", "rig.errors", "rig.files", "rig.modal", "rig.wire_pb2"}
# what each place may import of the product (outside packages are free); a room of rig/
# always may import itself
ALLOWED = {
    "sim": {"sim"},
    "sensors": {"sensors", "sim"},
    "replay": {"replay", "rig.bus"} | BASE,
    "rig.base": BASE | {"sim"},
    "rig.bus": {"rig.bus"} | BASE,
    "rig.source": {"rig.source", "rig.bus", "sim", "sensors"} | BASE,
    "rig.diagnostics": {"rig.diagnostics", "rig.bus", "replay", "sim"} | BASE,
    "rig.campaign": {"rig.campaign", "rig.source", "rig.diagnostics", "rig.bus", "sim", "sensors", "replay"} | BASE,
    "rig.viewer": {"rig.viewer", "rig.diagnostics", "rig.bus", "replay", "sim"} | BASE,
}
PRODUCT = ("sim", "sensors", "replay", "rig")


def _module(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path) -> set[str]:
    """Every product module ``path`` imports, relative imports resolved; ``from rig import
    bus`` counts as ``rig.bus``."""
    return _imports_of(path.read_text(encoding="utf-8"), _module(path), path.name == "__init__.py")


def _imports_of(source: str, mod: str, is_package: bool) -> set[str]:
    package = mod if is_package else mod.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            out |= {f"{base}.{a.name}" for a in node.names} | {base}
    return {m for m in out if m.split(".")[0] in PRODUCT}


def _place(mod: str) -> str | None:
    top = mod.split(".")[0]
    if top in ("sim", "sensors", "replay"):
        return top
    room = ".".join(mod.split(".")[:2])
    if room in ALLOWED:
        return room
    if mod in BASE:
        return "rig.base"
    return None                      # rig.cli, rig.__main__ and the rig.detectors name: everything


def _allowed(imported: str, allowed: set[str]) -> bool:
    return any(imported == a or imported.startswith(a + ".") for a in allowed)


def _sources() -> list[Path]:
    return [p for top in PRODUCT for p in sorted((ROOT / top).rglob("*.py")) if not p.name.endswith("_pb2.py")]


def test_the_scan_sees_the_whole_product_and_resolves_relative_imports():
    files = _sources()
    assert len(files) > 60 and any(_place(_module(p)) == "rig.viewer" for p in files)
    assert "sim.bearing" in _imports(ROOT / "sim" / "warm.py")        # ``from . import bearing``


@pytest.mark.parametrize("path", _sources(), ids=lambda p: str(p.relative_to(ROOT)))
def test_each_module_imports_only_what_its_layer_allows(path):
    place = _place(_module(path))
    if place is None:
        return
    # a module that names itself (rig.modal importing rig.modal) is within its place
    wrong = sorted(m for m in _imports(path) if not _allowed(m, ALLOWED[place] | {_module(path)}))
    assert not wrong, f"{path.relative_to(ROOT)} ({place}) imports {wrong}"


def test_a_wrong_import_is_caught():
    """The check itself can fail: sim importing rig's config (inside a function, relative
    imports beside it) is a layer broken."""
    got = _imports_of("from . import bearing\ndef f():\n    from rig.config import load_config\n", "sim.probe", False)
    assert got == {"sim", "sim.bearing", "rig.config", "rig.config.load_config"}
    assert _place("sim.probe") == "sim"
    assert [m for m in sorted(got) if not _allowed(m, ALLOWED["sim"])] == ["rig.config", "rig.config.load_config"]
