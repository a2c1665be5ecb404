"""requirements.lock is what a fresh machine installs: it must agree with pyproject.toml.

A lock that drifts from pyproject (a dependency added without `make lock`, a range tightened
past the locked version) installs something that was never tested, or fails on a clean
machine; these checks catch it before CI does.
"""

from __future__ import annotations

import re
import tomllib
from importlib import metadata
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

ROOT = Path(__file__).resolve().parents[1]
LOCK = ROOT / "requirements.lock"
PIN = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)==([^\s;#]+)")


def _project_requirements() -> dict[str, Requirement]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    reqs = list(project["dependencies"])
    for extra in project.get("optional-dependencies", {}).values():
        reqs.extend(extra)
    out = {}
    for text in reqs:
        req = Requirement(text)
        out[canonicalize_name(req.name)] = req
    return out


def _lock() -> tuple[dict[str, Version], set[str]]:
    """(pinned versions, names the lock says come from pyproject itself)."""
    pins: dict[str, Version] = {}
    top: set[str] = set()
    current = None
    for line in LOCK.read_text().splitlines():
        m = PIN.match(line)
        if m:
            current = canonicalize_name(m.group(1))
            pins[current] = Version(m.group(2))
            continue
        stripped = line.strip()
        if stripped and not stripped.startswith("#") and not stripped.startswith("--"):
            raise AssertionError(f"requirements.lock: not an exact pin: {line!r}")
        if current and "springcam (pyproject.toml)" in line:
            top.add(current)
    return pins, top


def test_every_project_requirement_is_locked_inside_its_range():
    pins, _ = _lock()
    for name, req in _project_requirements().items():
        assert name in pins, f"{name} is in pyproject.toml but not in requirements.lock: make lock"
        assert req.specifier.contains(pins[name], prereleases=True), (
            f"{name}=={pins[name]} in requirements.lock is outside pyproject's {req.specifier}"
        )


def test_every_locked_top_level_package_is_a_project_requirement():
    _, top = _lock()
    reqs = _project_requirements()
    assert top, "requirements.lock names no package 'via springcam (pyproject.toml)'"
    assert top == set(reqs), (
        f"lock and pyproject disagree: only in lock {sorted(top - set(reqs))}, "
        f"only in pyproject {sorted(set(reqs) - top)}"
    )


def test_lock_pins_the_geometry_stack():
    pins, _ = _lock()
    for name in ("numpy", "scipy", "trimesh", "shapely", "manifold3d", "cyipopt", "highspy"):
        assert name in pins


def test_installed_environment_is_the_lock():
    """The suite is testing the locked versions (make install installs from the lock)."""
    pins, _ = _lock()
    wrong = []
    for name, version in pins.items():
        try:
            have = Version(metadata.version(name))
        except metadata.PackageNotFoundError:
            wrong.append(f"{name} missing")
            continue
        if have != version:
            wrong.append(f"{name} {have} (lock {version})")
    if wrong:
        pytest.fail("installed packages differ from requirements.lock (run make install): "
                    + ", ".join(wrong))
