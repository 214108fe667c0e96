"""The environment is what pyproject.toml and requirements.lock say it is."""

import re
import tomllib
from importlib import metadata
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _lock() -> dict[str, str]:
    out = {}
    for line in (ROOT / "requirements.lock").read_text().splitlines():
        if line and not line.startswith("#"):
            name, version = line.split("==")
            out[re.sub(r"[-_.]+", "-", name).lower()] = version
    return out


def test_direct_pins_are_exact_and_in_the_lock():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    deps = project["dependencies"] + [d for extra in project["optional-dependencies"].values()
                                      for d in extra]
    lock = _lock()
    for dep in deps:
        name, version = dep.split("==")
        assert lock[re.sub(r"[-_.]+", "-", name).lower()] == version, dep


def test_installed_versions_match_the_lock():
    for name, version in _lock().items():
        installed = metadata.version(name).split("+")[0]
        assert installed == version, f"{name}: installed {installed}, locked {version}"
