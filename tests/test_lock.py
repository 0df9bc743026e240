"""The lock (requirements.lock, made by ``make lock``) and pyproject.toml agree.

pyproject keeps ranges for people who ``pip install`` the library; ``make demo``, ``make
test`` and CI install the lock's exact versions.  These tests fail when the two drift
apart: a dependency added to pyproject but not locked, a range tightened past the locked
version, a locked line without a hash (pip's hash-checking mode would refuse the whole
install), or, in the repository's own .venv, an installed version that is not the lock's.
"""

from __future__ import annotations

import re
import sys
import tomllib
from importlib import metadata
from pathlib import Path

import pytest
from packaging.markers import Marker
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

ROOT = Path(__file__).resolve().parents[1]
LOCK = ROOT / "requirements.lock"
LOCKED_EXTRAS = ("test", "lint", "cluster", "interop")
"""The extras ``make`` installs (``cluster`` and ``interop`` are inside ``test``); every one is locked."""
UNLOCKED_EXTRAS = ("peer",)
"""The extras kept out of the lock on purpose: ``peer`` (crocoddyl, the iLQR peer, about
900 MB of wheels and none for Windows; make installs the whole lock), installed by hand in a
venv of its own (docs/solvers.md)."""

_PIN = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)==([^\s;\\]+)\s*(?:;\s*([^\\]+?))?\s*\\?$")


def parse_lock(text: str) -> list[tuple[str, Version, Marker | None, int]]:
    """(name, version, marker, number of hashes) of every pinned line of a lock."""
    pins: list[tuple[str, Version, Marker | None, int]] = []
    for line in text.splitlines():
        if line.startswith((" ", "#")) or not line.strip():
            if line.strip().startswith("--hash=") and pins:
                name, version, marker, hashes = pins[-1]
                pins[-1] = (name, version, marker, hashes + 1)
            continue
        m = _PIN.match(line)
        assert m, f"requirements.lock: a line that is not 'name==version [; marker]': {line!r}"
        pins.append((canonicalize_name(m[1]), Version(m[2]), Marker(m[3]) if m[3] else None, 0))
    return pins


def declared() -> list[Requirement]:
    """Every requirement pyproject declares for what make installs, with the build backend
    and the tools of requirements-build.in."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    reqs = list(project["project"]["dependencies"])
    for extra in LOCKED_EXTRAS:
        reqs += project["project"]["optional-dependencies"][extra]
    reqs += project["build-system"]["requires"]
    reqs += [ln for ln in (ROOT / "requirements-build.in").read_text(encoding="utf-8").splitlines()
             if ln.strip() and not ln.startswith("#")]
    return [Requirement(r) for r in reqs]


def disagreements(lock_text: str, requirements: list[Requirement]) -> list[str]:
    """What of ``requirements`` the lock does not satisfy, one sentence each."""
    pins = parse_lock(lock_text)
    by_name: dict[str, list[Version]] = {}
    for name, version, _marker, _hashes in pins:
        by_name.setdefault(name, []).append(version)
    out = [f"{name}=={v} has no --hash line" for name, v, _m, hashes in pins if hashes == 0]
    for req in requirements:
        names = [canonicalize_name(req.name)]
        if req.extras and req.name == "dask":  # dask[distributed] brings distributed, at dask's version
            names.append("distributed")
        for name in names:
            if name not in by_name:
                out.append(f"{req} is declared but {name} is not in requirements.lock (run make lock)")
                continue
            out += [f"{req} is declared but requirements.lock pins {name}=={v} (run make lock)"
                    for v in by_name[name] if name == canonicalize_name(req.name) and v not in req.specifier]
    return out


def test_every_declared_dependency_is_locked_within_its_range():
    assert disagreements(LOCK.read_text(encoding="utf-8"), declared()) == []


def test_every_extra_is_locked_or_deliberately_left_out():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    assert set(project["project"]["optional-dependencies"]) == set(LOCKED_EXTRAS) | set(UNLOCKED_EXTRAS)
    locked = {name for name, *_ in parse_lock(LOCK.read_text(encoding="utf-8"))}
    for extra in UNLOCKED_EXTRAS:  # so make (which installs the whole lock) never installs them
        for spec in project["project"]["optional-dependencies"][extra]:
            assert canonicalize_name(Requirement(spec).name) not in locked, spec


def test_lint_tools_are_pinned_exactly():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    for spec in project["project"]["optional-dependencies"]["lint"]:
        req = Requirement(spec)
        assert len(req.specifier) == 1 and next(iter(req.specifier)).operator == "==", spec


def test_the_check_catches_drift():
    """The check fails on each kind of drift (so the test above can fail)."""
    lock = "numpy==2.0.1 \\\n    --hash=sha256:00\n    # via escortopt\n"
    assert disagreements(lock, [Requirement("numpy>=1.26")]) == []
    assert disagreements(lock, [Requirement("numpy>=2.1")]) == [
        "numpy>=2.1 is declared but requirements.lock pins numpy==2.0.1 (run make lock)"]
    assert disagreements(lock, [Requirement("tqdm>=4")]) == [
        "tqdm>=4 is declared but tqdm is not in requirements.lock (run make lock)"]
    assert disagreements(lock + "scipy==1.11.0\n", []) == ["scipy==1.11.0 has no --hash line"]


def test_lock_says_how_it_was_made():
    head = LOCK.read_text(encoding="utf-8").splitlines()[:4]
    assert any('"make lock"' in line for line in head)
    assert any("uv==" in line for line in head)
    assert "UV     := " + head[1].split()[1] in (ROOT / "Makefile").read_text(encoding="utf-8")


@pytest.mark.skipif(Path(sys.prefix).resolve() != (ROOT / ".venv").resolve(),
                    reason="installed versions are checked in the repository's own .venv (make test)")
def test_installed_versions_are_the_locked_ones():
    wrong = []
    for name, version, marker, _hashes in parse_lock(LOCK.read_text(encoding="utf-8")):
        if marker is not None and not marker.evaluate():
            continue
        installed = Version(metadata.version(name))
        if installed != version:
            wrong.append(f"{name}: installed {installed}, locked {version}")
    assert wrong == []
