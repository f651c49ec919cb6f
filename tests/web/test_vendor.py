"""The page's committed third-party modules (``service/web/vendor/``) are what
``service/web/package-lock.json`` pins: the versions and tarball integrity hashes recorded in
``vendor/MANIFEST.json`` are the lock's, every committed file has the hash recorded for it, and
(where npm's cache or ``node_modules`` holds them) the bytes are those of the pinned tarballs."""

from __future__ import annotations

import base64
import hashlib
import io
import json
import os
import tarfile
from pathlib import Path
from typing import Any

import pytest

WEB = Path(__file__).resolve().parents[2] / "service" / "web"
VENDOR = WEB / "vendor"


def sri(data: bytes) -> str:
    """A Subresource Integrity string (what npm's lock records), sha512."""
    return "sha512-" + base64.b64encode(hashlib.sha512(data).digest()).decode()


@pytest.fixture(scope="module")
def manifest() -> dict[str, Any]:
    return dict(json.loads((VENDOR / "MANIFEST.json").read_text()))


@pytest.fixture(scope="module")
def lock() -> dict[str, Any]:
    return dict(json.loads((WEB / "package-lock.json").read_text()))


def test_manifest_is_the_lock(manifest: dict[str, Any], lock: dict[str, Any]) -> None:
    declared = json.loads((WEB / "package.json").read_text())["dependencies"]
    assert set(manifest["packages"]) == set(declared), "vendor/ is not from exactly the packages package.json pins"
    for name, pkg in manifest["packages"].items():
        locked = lock["packages"][f"node_modules/{name}"]
        assert declared[name] == locked["version"], f"{name}: package.json must pin an exact version"
        assert pkg["version"] == locked["version"], name
        assert pkg["integrity"] == locked["integrity"], name
        assert pkg["integrity"].startswith("sha512-"), name


def test_committed_files_have_their_recorded_hashes(manifest: dict[str, Any]) -> None:
    committed = {p.relative_to(VENDOR).as_posix() for p in VENDOR.rglob("*") if p.is_file()}
    assert committed == set(manifest["files"]) | {"MANIFEST.json"}, "files in vendor/ that install.sh did not write"
    for dest, entry in manifest["files"].items():
        assert sri((VENDOR / dest).read_bytes()) == entry["sha512"], f"vendor/{dest} was changed by hand"
    # every package's licence travels with its code
    for name in manifest["packages"]:
        licences = [d for d, e in manifest["files"].items() if e["package"] == name and d.endswith("LICENSE")]
        assert licences, f"no licence of {name} in vendor/"
        assert "Permission is hereby granted" in (VENDOR / licences[0]).read_text(), name


def _npm_cache() -> Path:
    cache = os.environ.get("npm_config_cache")  # noqa: SIM112 - npm reads it in lower case
    return Path(cache) if cache else Path.home() / ".npm"


def _tarball(integrity: str) -> bytes | None:
    """The tarball with this integrity from npm's content-addressed cache (cacache), or None."""
    digest = base64.b64decode(integrity.removeprefix("sha512-")).hex()
    path = _npm_cache() / "_cacache" / "content-v2" / "sha512" / digest[:2] / digest[2:4] / digest[4:]
    return path.read_bytes() if path.is_file() else None


def test_committed_files_are_the_pinned_tarballs(manifest: dict[str, Any]) -> None:
    checked = 0
    for name, pkg in manifest["packages"].items():
        files = {d: e for d, e in manifest["files"].items() if e["package"] == name}
        tarball = _tarball(pkg["integrity"])
        if tarball is not None:
            # the cache is keyed by the hash, but a damaged entry must not pass as the pinned tarball
            assert sri(tarball) == pkg["integrity"], f"npm's cached {name} tarball is damaged"
            with tarfile.open(fileobj=io.BytesIO(tarball), mode="r:gz") as tar:
                for dest, entry in files.items():
                    member = tar.extractfile(entry["path"])
                    assert member is not None, f"{entry['path']} is not in {name}@{pkg['version']}"
                    assert member.read() == (VENDOR / dest).read_bytes(), f"vendor/{dest} differs from {name}'s tarball"
                    checked += 1
            continue
        # npm ci verified node_modules against the lock's integrity when it installed it
        installed = WEB / "node_modules" / name
        if (installed / "package.json").is_file() and json.loads((installed / "package.json").read_text())[
            "version"
        ] == pkg["version"]:
            for dest, entry in files.items():
                source = installed / entry["path"].removeprefix("package/")
                assert source.read_bytes() == (VENDOR / dest).read_bytes(), f"vendor/{dest} differs from {name}"
                checked += 1
    if not checked:
        pytest.skip("neither npm's cache nor service/web/node_modules holds the pinned tarballs (make web-check)")
