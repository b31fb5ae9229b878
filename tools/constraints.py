"""Print the pins of ``constraints.txt``: the version installed now of every distribution
that pyproject.toml pulls in (its dependencies and the ``test`` and ``dask`` extras,
followed through their own requirements), so that ``make install`` on a fresh clone gets
what CI tested. Run by ``make constraints``; anything installed by hand is left out."""

from __future__ import annotations

import re
import sys
import tomllib
from importlib import metadata
from pathlib import Path

from packaging.markers import default_environment
from packaging.requirements import Requirement

ROOT = Path(__file__).resolve().parents[1]


def _canon(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def closure(requirements: list[str], extras: set[str]) -> dict[str, str]:
    """name → installed version of every distribution the requirements reach here."""
    env = default_environment()
    todo = [(Requirement(r), extras) for r in requirements]
    seen: dict[str, str] = {}
    while todo:
        req, wanted = todo.pop()
        if req.marker is not None and not any(req.marker.evaluate({**env, "extra": e}) for e in wanted | {""}):
            continue
        name = _canon(req.name)
        if name in seen:
            continue
        try:
            dist = metadata.distribution(req.name)
        except metadata.PackageNotFoundError:
            sys.exit(f"constraints: {req.name} is required but not installed: run make install first")
        seen[name] = f"{dist.metadata['Name']}=={dist.version}"
        todo += [(Requirement(r), set(req.extras)) for r in dist.requires or []]
    return seen


def main() -> int:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    reqs = list(project["dependencies"])
    for extra in project.get("optional-dependencies", {}).values():
        reqs += extra
    print("# Versions CI tested, for `make install` (pip -c); refresh with `make constraints`.")
    print(f"# Made on Python {sys.version_info.major}.{sys.version_info.minor}.")
    for _, pin in sorted(closure(reqs, set()).items()):
        print(pin)
    return 0


if __name__ == "__main__":
    sys.exit(main())
