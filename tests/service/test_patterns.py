"""Saved fracture patterns and ``GET /v1/options``, through the real service.

A pattern is saved once and used by id or display name in any job; the job's options carry the
pattern's id, so its job id covers the pattern's content. The scale-out half of the same
contract (a pattern saved on one replica, used by a Celery worker, after a restart) is in
test_contract.py.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from typing import Any

import httpx
import pytest
from service_util import SHARED_ENV, Server, assert_problem, box_glb, submit, unique_seed, wait_job

from fracture.options import MAX_LEVELS, FractureOptions, SavedPattern


def pattern_body(seed: int, count: int = 6, **extra: Any) -> dict[str, Any]:
    """``count`` distinct sites inside ±0.4 (inside a unit box), different for each ``seed``."""
    import numpy as np

    sites = np.random.default_rng(seed).uniform(-0.4, 0.4, size=(count, 3)).round(6).tolist()
    return {"sites": sites, **extra}


def save(c: httpx.Client, body: dict[str, Any]) -> httpx.Response:
    return c.post("/v1/patterns", json=body)


def test_a_saved_pattern_round_trips_and_is_listed(client: httpx.Client) -> None:
    body = pattern_body(unique_seed(), name=f"wall-{unique_seed()}", description="my wall")
    expected_id = SavedPattern.model_validate(body).id
    r = save(client, body)
    assert r.status_code == 201, r.text
    saved = r.json()
    assert saved["id"] == expected_id and r.headers["location"] == f"/v1/patterns/{expected_id}"
    assert saved["kind"] == "saved" and saved["sites"] == body["sites"] and saved["name"] == body["name"]
    assert saved["description"] == "my wall" and saved["noise"] is None and saved["saved_at"]
    got = client.get(f"/v1/patterns/{expected_id}")
    assert got.status_code == 200 and got.json() == saved
    listed = client.get("/v1/patterns").json()["patterns"]
    builtin = [p for p in listed if p["kind"] == "builtin"]
    import fracture

    assert {p["name"] for p in builtin} == set(fracture.PATTERNS)
    mine = [p for p in listed if p["id"] == expected_id]
    assert len(mine) == 1 and mine[0]["sites"] == 6 and mine[0]["name"] == body["name"]
    assert mine[0]["extent"] == [max(abs(s[i]) for s in body["sites"]) for i in range(3)]


def test_the_same_pattern_saved_twice_is_one_id(client: httpx.Client) -> None:
    body = pattern_body(unique_seed(), name=f"twice-{unique_seed()}")
    first = save(client, body)
    again = save(client, body)
    assert first.status_code == 201 and again.status_code == 200, (first.text, again.text)
    assert first.json()["id"] == again.json()["id"]
    # the name is not content: renamed, it is still the same pattern (now under the new name)
    renamed = save(client, {**body, "name": f"renamed-{unique_seed()}"})
    assert renamed.status_code == 200 and renamed.json()["id"] == first.json()["id"]
    assert client.get(f"/v1/patterns/{first.json()['id']}").json()["name"] == renamed.json()["name"]
    ids = [p["id"] for p in client.get("/v1/patterns").json()["patterns"]]
    assert ids.count(first.json()["id"]) == 1
    # noise is content: another id
    noisy = save(client, {**body, "noise": {"amplitude": 0.1}})
    assert noisy.status_code == 201 and noisy.json()["id"] != first.json()["id"]


TOO_MANY = int(SHARED_ENV["FRACTURE_MAX_PIECES"]) + 1


@pytest.mark.parametrize(
    ("raw", "field"),
    [
        ('{"sites": [[NaN, 0, 0], [1, 0, 0]]}', "sites"),
        ('{"sites": [[0, 0, Infinity], [1, 0, 0]]}', "sites"),
        (json.dumps(pattern_body(1, count=TOO_MANY)), "sites"),  # over the server's max pieces
        ('{"sites": []}', "sites"),
        ('{"sites": [[0.1, 0.2, 0.3], [0.1, 0.2, 0.3]]}', "sites"),
        ('{"sites": [[0, 0], [1, 0, 0]]}', "sites.0"),
        ('{"sites": [[0, 0, 0], [1, 0, 0]], "colour": "red"}', "colour"),
        ('{"sites": [[0, 0, 0], [1, 0, 0]], "name": "brick"}', "name"),  # a built-in's name
        ('{"sites": [[0, 0, 0], [1, 0, 0]], "noise": {"amplitude": -1}}', "noise.amplitude"),
        ("[[0, 0, 0], [1, 0, 0]]", "(body)"),
        ("{sites: nope", "(body)"),
    ],
)
def test_a_bad_pattern_is_invalid_options_naming_the_field(raw: str, field: str, client: httpx.Client) -> None:
    r = client.post("/v1/patterns", content=raw, headers={"Content-Type": "application/json"})
    body = assert_problem(r, 422, "invalid-options")
    assert any(e["field"] == field for e in body["errors"]), body["errors"]


def test_unknown_pattern_is_404(client: httpx.Client) -> None:
    assert_problem(client.get(f"/v1/patterns/{'0' * 64}"), 404, "not-found")
    assert_problem(client.get("/v1/patterns/no-such"), 404, "not-found")


def test_a_job_names_a_saved_pattern_by_name_or_id_and_its_options_carry_the_id(client: httpx.Client) -> None:
    import fracture

    body = pattern_body(unique_seed(), count=5, name=f"crate-{unique_seed()}")
    pattern_id = save(client, body).json()["id"]
    mesh, seed = box_glb(), unique_seed()
    by_name = submit(client, mesh, {"seed": seed, "sites": {"mode": "pattern", "name": body["name"]}}, wait=60)
    by_id = submit(client, mesh, {"seed": seed, "sites": {"mode": "pattern", "name": pattern_id}}, wait=60)
    assert by_name.status_code == 200 and by_id.status_code == 200, (by_name.text, by_id.text)
    job = by_name.json()
    assert job["id"] == by_id.json()["id"] and job["status"] == "succeeded", job
    assert job["options"]["sites"]["name"] == pattern_id
    assert job["result"]["pieces"] == 5  # one piece per site: the worker had the pattern
    # the worker's result is the engine's, given the same pattern
    z = client.get(job["links"]["result"]).content
    options = fracture.parse_options(job["options"])
    local = fracture.fracture(mesh, options, patterns={pattern_id: SavedPattern.model_validate(body)})
    assert hashlib.sha256(z).hexdigest() == hashlib.sha256(local.zip_bytes()).hexdigest()


def test_editing_a_pattern_under_the_same_name_makes_a_new_job(client: httpx.Client) -> None:
    name, mesh, seed = f"edited-{unique_seed()}", box_glb(), unique_seed()
    options = {"seed": seed, "sites": {"mode": "pattern", "name": name}}
    first_pattern = save(client, pattern_body(unique_seed(), count=4, name=name)).json()["id"]
    first = submit(client, mesh, options, wait=60).json()
    second_pattern = save(client, pattern_body(unique_seed(), count=7, name=name)).json()["id"]
    second = submit(client, mesh, options, wait=60).json()
    assert first_pattern != second_pattern
    assert first["options"]["sites"]["name"] == first_pattern and second["options"]["sites"]["name"] == second_pattern
    assert first["id"] != second["id"]
    assert first["result"]["pieces"] == 4 and second["result"]["pieces"] == 7


def test_levels_name_saved_patterns_too(client: httpx.Client) -> None:
    body = pattern_body(unique_seed(), count=3, name=f"level-{unique_seed()}")
    pattern_id = save(client, body).json()["id"]
    options = {
        "pieces": 3,
        "seed": unique_seed(),
        "levels": [{"pieces": 3, "sites": {"mode": "pattern", "name": body["name"]}}],
    }
    r = submit(client, box_glb(), options)
    assert r.status_code == 202, r.text
    assert r.json()["options"]["levels"][0]["sites"]["name"] == pattern_id
    client.delete(r.json()["links"]["self"])


@pytest.mark.parametrize(
    ("options", "field"),
    [
        ({"sites": {"mode": "pattern", "name": "no-such-pattern"}}, "sites.name"),
        ({"sites": {"mode": "pattern", "name": "f" * 64}}, "sites.name"),
        ({"levels": [{"pieces": 2, "sites": {"mode": "pattern", "name": "no-such-pattern"}}]}, "levels.0.sites.name"),
    ],
)
def test_an_unknown_pattern_name_is_invalid_options(options: dict[str, Any], field: str, client: httpx.Client) -> None:
    body = assert_problem(submit(client, box_glb(), options), 422, "invalid-options")
    assert [e["field"] for e in body["errors"]] == [field], body


def test_saved_patterns_survive_a_restart(make_server: Callable[..., Server]) -> None:
    srv = make_server(FRACTURE_WORKERS="1")
    body = pattern_body(unique_seed(), name=f"kept-{unique_seed()}")
    saved = save(srv.client(), body).json()
    srv.stop()
    again = make_server(srv.data_dir, FRACTURE_WORKERS="1")
    c = again.client()
    assert c.get(f"/v1/patterns/{saved['id']}").json() == saved
    assert saved["id"] in [p["id"] for p in c.get("/v1/patterns").json()["patterns"]]
    job = submit(c, box_glb(), {"seed": 1, "sites": {"mode": "pattern", "name": body["name"]}}, wait=60).json()
    assert job["status"] == "succeeded" and job["options"]["sites"]["name"] == saved["id"]
    assert wait_job(c, job["id"])["result"]["pieces"] == len(body["sites"])


def test_options_give_the_schema_the_defaults_and_this_servers_limits(client: httpx.Client) -> None:
    r = client.get("/v1/options")
    assert r.status_code == 200
    body = r.json()
    assert body["schema"] == FractureOptions.model_json_schema()
    assert body["defaults"] == FractureOptions().model_dump(mode="json")
    assert body["limits"] == {
        "max_pieces": int(SHARED_ENV["FRACTURE_MAX_PIECES"]),
        "max_triangles": int(SHARED_ENV["FRACTURE_MAX_TRIANGLES"]),
        "max_upload_bytes": int(SHARED_ENV["FRACTURE_MAX_UPLOAD_BYTES"]),
        "max_levels": MAX_LEVELS,
        "max_saved_pattern_sites": int(SHARED_ENV["FRACTURE_MAX_PIECES"]),
        "max_pieces_total": 5000,
    }
    # the defaults are what a job with no options runs with
    job = submit(client, box_glb(), {"seed": unique_seed()}).json()
    assert {k: v for k, v in job["options"].items() if k != "seed"} == {
        k: v for k, v in body["defaults"].items() if k != "seed"
    }
    client.delete(job["links"]["self"])
