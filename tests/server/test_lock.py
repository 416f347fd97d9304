"""docker/requirements.lock, what the image installs, against what the projects ask for.

The lock is written from .venv by `.ci/setup lock`. Checked here: every dependency of
tedi-stream and tedi-stream-client (their [project.dependencies]) is pinned with `==` at a
version its specifier allows; torch is pinned where .ci/setup and the Dockerfile pin it; and
the lock is closed: what a locked package needs (read from the installed distribution, where
.venv holds the locked version) is locked too, at an allowed version. The image installs the
lock with --no-deps and runs `pip check`, so a gap would fail its build.
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Iterable
from importlib import metadata

import pytest
from packaging.requirements import Requirement
from packaging.utils import NormalizedName, canonicalize_name
from packaging.version import Version

from tests.helpers.paths import REPO

LOCK = REPO / "docker" / "requirements.lock"
PROJECTS = (REPO / "pyproject.toml", REPO / "clients" / "python" / "pyproject.toml")
OWN = {"tedi-stream", "tedi-stream-client"}  # installed from the source, not the lock


def locked() -> dict[NormalizedName, Version]:
    pins: dict[NormalizedName, Version] = {}
    for line in LOCK.read_text().splitlines():
        if not line.strip() or line.startswith("#"):
            continue
        req = Requirement(line)
        (spec,) = req.specifier  # exactly one clause, an exact pin, nothing else
        assert spec.operator == "==" and req.marker is None and not req.extras, line
        name = canonicalize_name(req.name)
        assert name not in pins, f"{name} pinned twice"
        pins[name] = Version(spec.version)
    return pins


def direct_requirements() -> list[Requirement]:
    reqs = []
    for path in PROJECTS:
        for spec in tomllib.loads(path.read_text())["project"]["dependencies"]:
            req = Requirement(spec)
            if canonicalize_name(req.name) not in OWN:
                reqs.append(req)
    return reqs


def test_every_dependency_of_both_projects_is_pinned_at_an_allowed_version() -> None:
    pins = locked()
    for req in direct_requirements():
        name = canonicalize_name(req.name)
        assert name in pins, f"{req} is not in the lock: run .ci/setup lock"
        assert req.specifier.contains(pins[name], prereleases=True), (
            f"the lock's {name}=={pins[name]} is outside {req}: run .ci/setup lock"
        )
    assert not OWN & set(pins)


def test_torch_is_pinned_alike_in_the_lock_ci_setup_and_the_dockerfile() -> None:
    torch = str(locked()[canonicalize_name("torch")])
    setup = set(re.findall(r"torch==([0-9][^\s\"']*)", (REPO / ".ci" / "setup").read_text()))
    dockerfile = (REPO / "docker" / "Dockerfile").read_text()
    assert setup == {torch}, setup
    assert f"ARG TORCH_VERSION={torch}\n" in dockerfile


def test_what_each_locked_package_needs_is_locked_too() -> None:
    pins = locked()
    installed = {name: installed_requirements(name, v) for name, v in pins.items()}
    extras: dict[NormalizedName, set[str]] = {name: set() for name in pins}
    asked = [r for reqs in installed.values() for r in reqs or [] if applies(r, ())]
    for req in [*direct_requirements(), *asked]:  # the extras someone asks for
        extras.setdefault(canonicalize_name(req.name), set()).update(req.extras)
    for name, reqs in installed.items():
        if reqs is None:
            continue  # .venv holds another version, whose requirements may differ
        for req in reqs:
            if not applies(req, extras[name]):
                continue  # an extra nobody asks for, or another platform's
            need = canonicalize_name(req.name)
            assert need in pins, f"{name} needs {req}, which the lock lacks: run .ci/setup lock"
            assert req.specifier.contains(pins[need], prereleases=True), (
                f"{name} needs {req}, the lock has {need}=={pins[need]}: run .ci/setup lock"
            )


def applies(req: Requirement, extras: Iterable[str]) -> bool:
    """Whether `req` holds on this platform for a package installed with `extras`."""
    return req.marker is None or any(req.marker.evaluate({"extra": e}) for e in ("", *extras))


def installed_requirements(name: NormalizedName, version: Version) -> list[Requirement] | None:
    """What the installed `name` requires, or None where .venv holds another version than the
    lock's `version` (its requirements may differ). Not installed at all: .venv is not set up."""
    try:
        dist = metadata.distribution(name)
    except metadata.PackageNotFoundError:
        pytest.fail(f"{name} is locked but not installed: run .ci/setup")
    if Version(dist.version).public != str(version):
        return None
    return [Requirement(spec) for spec in dist.requires or []]
