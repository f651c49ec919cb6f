"""Saved fracture patterns: the store's port, the service's checks, and naming them in a job.

An artist saves a pattern once (``POST /v1/patterns``) and uses it by id or display name in any
job (``sites: {"mode": "pattern", "name": ...}``, also in ``levels[i].sites``). The name is
resolved at submit time (``resolve``): the job's canonical options carry the pattern's id, the
sha256 of its sites and noise, so the job id covers the pattern's content and an edited pattern
(a new id, even under the same display name) never gets a stale cached result. The worker gets
the patterns its options name (``patterns_of``) and hands them to the engine.

Patterns live in the job store (SQLite embedded, the S3 store with an index in Redis in
scale-out) and are never deleted, so a queued job's pattern is there when its worker starts.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from typing import Any, Protocol

from pydantic import ValidationError

from fracture.errors import OptionsError
from fracture.options import FractureOptions, SavedPattern, parse_options
from fracture.patterns import PATTERNS

_PATTERN_ID = re.compile(r"[0-9a-f]{64}")


@dataclass(frozen=True)
class StoredPattern:
    """A saved pattern with its id and when it was last saved (the newest wins a display name)."""

    id: str
    pattern: SavedPattern
    saved_at: str

    def summary(self) -> dict[str, Any]:
        """The pattern as ``GET /v1/patterns`` lists it, beside the built-in ones."""
        sites = self.pattern.sites
        extent = [round(max(abs(p[axis]) for p in sites), 6) for axis in range(3)]
        return {
            "kind": "saved",
            "id": self.id,
            "name": self.pattern.name,
            "description": self.pattern.description,
            "sites": len(sites),
            "extent": extent,
            "saved_at": self.saved_at,
        }

    def resource(self) -> dict[str, Any]:
        """The whole pattern (``POST`` and ``GET /v1/patterns/{id}``): what was saved, plus its id."""
        return {
            "kind": "saved",
            "id": self.id,
            **self.pattern.model_dump(mode="json"),
            "saved_at": self.saved_at,
        }


class PatternStore(Protocol):
    def save(self, pattern: SavedPattern) -> tuple[StoredPattern, bool]:
        """Store ``pattern`` under its id (a second save updates its name and description); the
        stored pattern and whether the id is new."""
        ...

    def get(self, pattern_id: str) -> StoredPattern | None: ...

    def all(self) -> list[StoredPattern]:
        """Every saved pattern, the most recently saved first."""
        ...


def read_pattern(text: bytes | str) -> SavedPattern:
    """A ``SavedPattern`` from its JSON, or the ``OptionsError`` naming each bad field.

    Read with Python's JSON reader, which takes ``NaN`` and ``Infinity``, so that such a site is
    refused by the pattern's own check ("must be a finite number") rather than as bad JSON.
    """
    try:
        data = json.loads(text)
    except (ValueError, RecursionError) as exc:  # JSONDecodeError, a number over 4300 digits, nesting
        raise OptionsError(
            f"the pattern is not valid JSON: {exc}", errors=[{"field": "(body)", "message": "not valid JSON"}]
        ) from None
    if not isinstance(data, dict):
        message = "must be a JSON object with `sites`"
        raise OptionsError(f"invalid pattern: {message}", errors=[{"field": "(body)", "message": message}])
    try:
        return SavedPattern.model_validate(data)
    except ValidationError as exc:
        errors = [
            {"field": ".".join(str(p) for p in e["loc"]) or "(body)", "message": e["msg"]}
            for e in exc.errors(include_url=False)
        ]
        summary = "; ".join(f"{e['field']}: {e['message']}" for e in errors)
        raise OptionsError(f"invalid pattern: {summary}", errors=errors) from None


def check(pattern: SavedPattern, max_sites: int) -> None:
    """What the service adds to the engine's own checks of a pattern (those ran when it was read)."""
    if len(pattern.sites) > max_sites:
        message = f"at most {max_sites} sites on this server (its FRACTURE_MAX_PIECES)"
        raise OptionsError(f"invalid pattern: sites: {message}", errors=[{"field": "sites", "message": message}])
    if pattern.name is not None:
        if pattern.name in PATTERNS:
            message = f"{pattern.name!r} is a built-in pattern's name"
        elif _PATTERN_ID.fullmatch(pattern.name):
            message = "a display name must not look like a pattern id (64 hex digits)"
        else:
            return
        raise OptionsError(f"invalid pattern: name: {message}", errors=[{"field": "name", "message": message}])


def lookup(store: PatternStore, name: str) -> StoredPattern | None:
    """The saved pattern ``name`` stands for: an id, or the display name of the newest one."""
    if _PATTERN_ID.fullmatch(name):
        return store.get(name)
    return next((p for p in store.all() if p.pattern.name == name), None)


def _site_specs(data: dict[str, Any]) -> list[tuple[str, dict[str, Any]]]:
    """(field path, sites JSON) of the job and of each of its levels (absent ones: uniform)."""
    specs = [("sites", data.get("sites") or {})]
    specs += [(f"levels.{i}.sites", level.get("sites") or {}) for i, level in enumerate(data.get("levels") or [])]
    return specs


def _names_saved_pattern(spec: dict[str, Any]) -> bool:
    return spec.get("mode") == "pattern" and spec.get("name") not in PATTERNS


def resolve(options: FractureOptions, store: PatternStore, max_sites: int) -> FractureOptions:
    """``options`` with every saved pattern named by its id (see the module docstring)."""
    data = options.model_dump(mode="json")
    changed = False
    for field, spec in _site_specs(data):
        if not _names_saved_pattern(spec):
            continue
        name = str(spec["name"])
        stored = lookup(store, name)
        if stored is None:
            message = f"no built-in or saved pattern {name!r}; built-in: {', '.join(sorted(PATTERNS))}"
            raise OptionsError(
                f"invalid options: {field}.name: {message}", errors=[{"field": f"{field}.name", "message": message}]
            )
        if len(stored.pattern.sites) > max_sites:
            message = f"the pattern has {len(stored.pattern.sites)} sites; at most {max_sites} pieces on this server"
            raise OptionsError(
                f"invalid options: {field}.name: {message}", errors=[{"field": f"{field}.name", "message": message}]
            )
        if name != stored.id:
            spec["name"] = stored.id
            changed = True
    return parse_options(data) if changed else options


def patterns_of(options: dict[str, Any], store: PatternStore) -> dict[str, SavedPattern]:
    """The saved patterns a job's canonical options name (by id), for its worker."""
    found: dict[str, SavedPattern] = {}
    for _, spec in _site_specs(options):
        if _names_saved_pattern(spec):
            stored = store.get(str(spec["name"]))
            if stored is not None:  # never deleted; were it lost, the engine names it unknown
                found[stored.id] = stored.pattern
    return found
