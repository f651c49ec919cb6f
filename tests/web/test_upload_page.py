"""The upload page (``GET /``) in a real browser against the real service."""

from __future__ import annotations

import json
import random
import time
import zipfile
from pathlib import Path
from typing import Any

import httpx
import pytest
from web_util import (
    API_KEY,
    ASSETS,
    LIMITED_TRIANGLES,
    LIMITED_UPLOAD_BYTES,
    assert_drawn,
    assert_no_sideways_scroll,
    draco_glb,
    image_difference,
    open_box_glb,
    request_options,
    sphere_glb,
    surface_distance,
)

pytestmark = pytest.mark.browser

DUCK = ASSETS / "khronos" / "Duck.glb"
JOB_TIMEOUT_MS = 240_000


def expect(*args: Any, **kwargs: Any) -> Any:
    from playwright.sync_api import expect as _expect

    return _expect(*args, **kwargs)


@pytest.fixture(scope="module")
def duck() -> Path:
    if not DUCK.is_file():
        pytest.skip(f"{DUCK} is missing (the shared Khronos sample assets)")
    return DUCK


@pytest.fixture(scope="module")
def duck_mesh(duck: Path) -> Any:
    import trimesh

    return trimesh.load(duck, force="mesh")


def open_page(page: Any, url: str) -> None:
    page.goto(url + "/")
    expect(page.locator("body")).not_to_have_attribute("data-state", "loading")
    expect(page.locator("#boot-error")).to_be_hidden()


def upload(page: Any, path: Path, *, preview: str = "shown") -> None:
    page.set_input_files("#file", str(path))
    expect(page.locator("body")).to_have_attribute("data-preview", preview)


def wait_for_result(page: Any) -> None:
    expect(page.locator("body")).to_have_attribute("data-state", "succeeded", timeout=JOB_TIMEOUT_MS)
    expect(page.locator("body")).to_have_attribute("data-scene", "shown")


def test_duck_upload_fracture_explode_download(
    page: Any, service_url: str, duck: Path, duck_mesh: Any, artifacts: Path, tmp_path: Path
) -> None:
    open_page(page, service_url)
    upload(page, duck)
    expect(page.locator("#info-triangles")).to_have_text(f"{len(duck_mesh.faces):,}")
    expect(page.locator("#info-closed")).to_have_text("Yes")
    page.wait_for_timeout(300)  # a frame after the camera fit
    page.screenshot(path=str(artifacts / "duck-loaded.png"))
    loaded = page.locator("#view").screenshot()
    assert_drawn(loaded, "loaded model")

    advanced = page.locator("#advanced")
    expect(advanced).not_to_have_attribute("open", "")  # folded away until asked for
    expect(page.get_by_label("Gap", exact=True)).to_be_hidden()
    page.get_by_text("Advanced options").click()
    expect(page.get_by_label("Gap", exact=True)).to_be_visible()
    page.get_by_text("Advanced options").click()
    page.get_by_label("Pieces", exact=True).fill("8")
    with page.expect_response(lambda r: r.request.method == "POST" and r.url.endswith("/v1/fractures")) as posted:
        page.get_by_role("button", name="Fracture").click()
    assert posted.value.status in (200, 202), posted.value.text()
    job = posted.value.json()
    assert request_options(posted.value.request)["pieces"] == 8
    wait_for_result(page)

    manifest = httpx.get(f"{service_url}/v1/fractures/{job['id']}/manifest").json()
    n = len(manifest["pieces"])
    assert n >= 2
    rows = page.locator("#pieces-table tbody tr")
    expect(rows).to_have_count(n)
    assert page.evaluate("window.fracture.scenePieces") == n
    assert page.evaluate("window.fracture.viewer.interiorMeshes") > 0, "no interior material in scene.glb"
    first = manifest["pieces"][0]
    expect(rows.first).to_contain_text(f"{first['triangles']:,}")
    expect(page.locator("#result-summary")).to_contain_text(f"{n} pieces")
    preview = page.locator("#preview")
    expect(preview).to_be_visible()
    assert page.evaluate("document.getElementById('preview').naturalWidth") > 0

    # Hovering a row highlights that piece (row class and the viewer's state).
    rows.nth(1).hover()
    expect(rows.nth(1)).to_have_class("highlight")
    assert page.evaluate("window.fracture.viewer.highlighted") == 1
    page.mouse.move(2, 2)
    expect(rows.nth(1)).not_to_have_class("highlight")

    page.wait_for_timeout(300)
    together = page.locator("#view").screenshot()
    assert_drawn(together, "pieces")
    page.get_by_label("Explode", exact=True).fill("100")
    expect(page.locator("#explode-value")).to_have_text("100%")
    page.wait_for_timeout(300)
    page.screenshot(path=str(artifacts / "duck-exploded.png"), full_page=True)
    exploded = page.locator("#view").screenshot()
    assert_drawn(exploded, "exploded pieces")
    assert image_difference(together, exploded) > 0.01, "the explode slider did not move the pieces"
    # The interior colour can be turned off (cut faces then keep the scene's own material) and on.
    page.get_by_label("Interior colour").uncheck()
    page.wait_for_timeout(300)
    plain = page.locator("#view").screenshot()
    assert image_difference(exploded, plain) > 0.005, "the interior colour toggle changed nothing"
    page.get_by_label("Interior colour").check()
    page.wait_for_timeout(300)
    # Focus highlights like hover (and survives the scrolling that an element screenshot does).
    page.mouse.move(2, 2)
    rows.nth(1).focus()
    expect(rows.nth(1)).to_have_class("highlight")
    page.wait_for_timeout(300)
    highlighted = page.locator("#view").screenshot()
    page.screenshot(path=str(artifacts / "duck-highlight.png"))
    assert image_difference(exploded, highlighted) > 0.01, "highlighting a piece changed nothing in the view"
    rows.nth(1).blur()

    with page.expect_download() as download:
        page.get_by_role("link", name="Download zip").click()
    assert download.value.suggested_filename.endswith(".zip"), download.value.suggested_filename
    path = tmp_path / "result.zip"
    download.value.save_as(path)
    with zipfile.ZipFile(path) as zf:
        assert zf.testzip() is None
        names = set(zf.namelist())
        in_zip = json.loads(zf.read("manifest.json"))
        assert len(in_zip["pieces"]) == n
        assert {"scene.glb", "preview.png"} <= names
        glbs = sorted(x for x in names if x.startswith("pieces/") and x.endswith(".glb"))
        assert len(glbs) == n
        for name in glbs:
            assert zf.read(name)[:4] == b"glTF", name
        for piece in in_zip["pieces"]:
            assert piece["file"] in names


def test_impact_point_is_the_clicked_point(
    page: Any, service_url: str, duck: Path, duck_mesh: Any, artifacts: Path
) -> None:
    open_page(page, service_url)
    upload(page, duck)
    page.get_by_role("radio", name="Impact").check()
    expect(page.locator("#mode-impact")).to_be_visible()
    box = page.locator("#view").bounding_box()
    page.mouse.click(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    expect(page.locator("#point-x")).not_to_have_value("")
    clicked = [float(page.locator(f"#point-{c}").input_value()) for c in "xyz"]
    radius = float(page.locator("#radius").input_value())
    assert radius > 0
    # The point lies on the duck's surface (it came from a ray hit, in the model's coordinates).
    distance = surface_distance(duck_mesh, clicked)
    assert distance < 1e-3 * duck_mesh.extents.max(), (clicked, distance)
    # The marker sits at the point and the radius sphere follows the radius field.
    marker = "(v => [v.marker.visible, v.marker.position.toArray(), v.radiusSphere.visible, v.radiusSphere.scale.x])"
    shown, at, sphere, scale = page.evaluate(marker + "(window.fracture.viewer)")
    assert shown and sphere and at == pytest.approx(clicked, abs=1e-4) and scale == pytest.approx(radius)
    page.wait_for_timeout(200)
    before = page.locator("#view").screenshot()
    page.locator("#radius").fill(str(radius * 2))
    assert page.evaluate(marker + "(window.fracture.viewer)")[3] == pytest.approx(radius * 2)
    page.wait_for_timeout(200)
    assert image_difference(before, page.locator("#view").screenshot()) > 0.005, "the radius sphere did not grow"
    page.locator("#radius").fill(str(radius))
    page.wait_for_timeout(200)
    page.screenshot(path=str(artifacts / "duck-impact-marker.png"))

    page.get_by_label("Pieces", exact=True).fill("12")
    sent: list[Any] = []
    page.on("request", lambda r: sent.append(r) if r.method == "POST" and r.url.endswith("/v1/fractures") else None)
    with page.expect_response(lambda r: r.request.method == "POST" and r.url.endswith("/v1/fractures")) as posted:
        page.get_by_role("button", name="Fracture").click()
    assert len(sent) == 1
    options = request_options(sent[0])
    assert options["sites"]["mode"] == "impact"
    assert options["sites"]["point"] == pytest.approx(clicked, abs=1e-9)
    assert options["sites"]["radius"] == pytest.approx(radius)
    job = posted.value.json()
    assert job["options"]["sites"]["point"] == pytest.approx(clicked)
    wait_for_result(page)


def test_open_mesh_without_repair_says_holes_and_repair(
    page: Any, service_url: str, tmp_path: Path, artifacts: Path
) -> None:
    mesh = open_box_glb(tmp_path / "open-box.glb")
    open_page(page, service_url)
    upload(page, mesh)
    expect(page.locator("#info-closed")).to_contain_text("No: 1 hole")
    page.get_by_role("button", name="Fracture").click()
    error = page.locator("#file-error")
    expect(error).to_be_visible(timeout=JOB_TIMEOUT_MS)
    expect(error).to_have_attribute("data-code", "mesh-not-closed")
    expect(error).to_contain_text("not closed")
    expect(error).to_contain_text("1 hole")
    expect(error).to_contain_text("Repair")
    page.screenshot(path=str(artifacts / "open-mesh-error.png"), full_page=True)

    # The hint's button turns repair on; the repaired box then fractures.
    page.get_by_role("button", name="Turn on repair").click()
    expect(page.get_by_label("Repair mesh")).to_be_checked()
    expect(page.locator("#advanced")).to_have_attribute("open", "")
    page.get_by_role("button", name="Fracture").click()
    expect(page.locator("body")).to_have_attribute("data-state", "succeeded", timeout=JOB_TIMEOUT_MS)
    expect(error).to_be_hidden()


@pytest.mark.parametrize("name", ["noise.glb", "noise.bin"])
def test_random_bytes_show_a_file_error(
    page: Any, service_url: str, tmp_path: Path, artifacts: Path, name: str
) -> None:
    path = tmp_path / name
    path.write_bytes(random.Random(7).randbytes(8192))
    open_page(page, service_url)
    upload(page, path, preview="unavailable")
    expect(page.locator("#info-closed")).to_have_text("checked on submit")
    page.get_by_role("button", name="Fracture").click()
    error = page.locator("#file-error")
    expect(error).to_be_visible(timeout=JOB_TIMEOUT_MS)
    code = error.get_attribute("data-code")
    assert code in {"unreadable-file", "unsupported-format"}, code
    expect(error).to_contain_text("cannot be read" if code == "unreadable-file" else "not supported")
    expect(page.locator("#submit-error")).to_be_hidden()
    page.screenshot(path=str(artifacts / f"random-bytes-{name.replace('.', '-')}.png"), full_page=True)


def test_invalid_option_is_shown_next_to_its_field(page: Any, service_url: str, duck: Path) -> None:
    """An option only the engine can judge (a gap wider than the cells: the job fails with
    invalid-options naming ``gap``) is shown at its field, inside the folded advanced options."""
    open_page(page, service_url)
    upload(page, duck)
    page.get_by_text("Advanced options").click()
    page.get_by_label("Gap", exact=True).fill("1000")
    page.get_by_text("Advanced options").click()  # folded again: the error must open it
    page.get_by_label("Pieces", exact=True).fill("4")
    page.get_by_role("button", name="Fracture").click()
    expect(page.locator("#gap-error")).to_be_visible(timeout=JOB_TIMEOUT_MS)
    expect(page.locator("#gap-error")).to_contain_text("leaves no piece")
    expect(page.get_by_label("Gap", exact=True)).to_have_attribute("aria-invalid", "true")
    expect(page.locator("#advanced")).to_have_attribute("open", "")
    expect(page.locator("#submit-error")).to_have_attribute("data-code", "invalid-options")


def test_patterns_are_listed(page: Any, service_url: str, duck: Path) -> None:
    listed = httpx.get(f"{service_url}/v1/patterns").json()
    listed = listed["patterns"] if isinstance(listed, dict) else listed
    open_page(page, service_url)
    upload(page, duck)
    page.get_by_role("radio", name="Pattern").check()
    options = page.locator("#pattern option")
    expect(options).to_have_count(len(listed))
    values = [options.nth(i).get_attribute("value") for i in range(len(listed))]
    # built-ins by name, saved patterns (another test may have saved one) by id
    assert values == [p["id"] if p.get("kind") == "saved" else p["name"] for p in listed]
    box = page.locator("#view").bounding_box()
    page.mouse.click(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    expect(page.locator("#ppoint-x")).not_to_have_value("0")
    sent: list[Any] = []
    page.on("request", lambda r: sent.append(r) if r.method == "POST" and r.url.endswith("/v1/fractures") else None)
    page.get_by_role("button", name="Fracture").click()
    expect(page.locator("body")).to_have_attribute("data-state", "succeeded", timeout=JOB_TIMEOUT_MS)
    sites = request_options(sent[0])["sites"]
    assert sites["mode"] == "pattern" and sites["name"] == listed[0]["name"]
    assert sites["scale"] > 0 and len(sites["rotation"]) == 4


def test_explicit_points_from_clicks(page: Any, service_url: str, duck: Path) -> None:
    open_page(page, service_url)
    upload(page, duck)
    page.get_by_role("radio", name="Explicit").check()
    box = page.locator("#view").bounding_box()
    for dx in (-0.08, 0.0, 0.08):
        page.mouse.click(box["x"] + box["width"] * (0.5 + dx), box["y"] + box["height"] * 0.55)
    lines = [x for x in page.locator("#points").input_value().splitlines() if x.strip()]
    assert len(lines) == 3, lines
    assert all(len(line.split()) == 3 for line in lines)


def test_api_key_is_asked_for_and_sent(make_page: Any, keyed_service_url: str, duck: Path, artifacts: Path) -> None:
    page = make_page()
    open_page(page, keyed_service_url)
    # The page asks the server for the patterns at once, so the 401 shows the key field.
    auth = page.locator("#auth")
    expect(auth).to_be_visible()
    expect(page.locator("#auth-message")).to_contain_text("API key")
    expect(page.get_by_role("textbox", name="API key")).to_be_focused()
    page.screenshot(path=str(artifacts / "api-key-prompt.png"))
    page.get_by_role("textbox", name="API key").fill(API_KEY)
    page.get_by_role("button", name="Save key").click()
    expect(page.locator("#pattern option").first).not_to_have_text("Patterns could not be loaded")
    assert page.evaluate("localStorage.getItem('fracture.apiKey')") == API_KEY

    upload(page, duck)
    page.get_by_label("Pieces", exact=True).fill("4")
    with page.expect_request(lambda r: r.method == "POST" and r.url.endswith("/v1/fractures")) as req:
        page.get_by_role("button", name="Fracture").click()
    assert req.value.headers.get("authorization") == f"Bearer {API_KEY}"
    wait_for_result(page)
    expect(page.locator("#pieces-table tbody tr").first).to_be_visible()

    # A reload keeps the key (localStorage) and needs no prompt.
    page.reload()
    expect(page.locator("#auth-message")).to_contain_text("saved")
    expect(page.locator("#pattern option").first).not_to_have_text("Patterns could not be loaded")


@pytest.mark.parametrize("late", ["/v1/options", "/v1/patterns"])
def test_the_key_retries_every_request_it_was_asked_for(make_page: Any, keyed_service_url: str, late: str) -> None:
    """The page asks for the options and the patterns at once; whichever 401 comes last, saving
    the key loads both (one retry slot kept only the last, so the patterns stayed unloaded)."""
    page = make_page()

    def slow(route: Any) -> None:
        time.sleep(0.4)  # this one's 401 arrives after the other's
        route.continue_()

    page.route(f"**{late}", slow)
    open_page(page, keyed_service_url)
    expect(page.locator("#auth")).to_be_visible()
    expect(page.locator("#pattern option").first).to_have_text("Patterns could not be loaded")
    page.unroute(f"**{late}")
    page.get_by_role("textbox", name="API key").fill(API_KEY)
    page.get_by_role("button", name="Save key").click()
    expect(page.locator("#pattern option").first).not_to_have_text("Patterns could not be loaded")
    expect(page.locator("body")).to_have_attribute("data-options", "service")


def submit_for_problem(page: Any, status: int, code: str) -> Any:
    """Click Fracture and return the service's error response (asserting its status and code)."""
    with page.expect_response(lambda r: r.request.method == "POST" and r.url.endswith("/v1/fractures")) as posted:
        page.get_by_role("button", name="Fracture").click()
    response = posted.value
    assert response.status == status, response.text()
    assert response.json()["code"] == code, response.text()
    return response


def assert_error_box(page: Any, where: str, code: str, texts: list[str]) -> None:
    box = page.locator(where)
    expect(box).to_be_visible(timeout=60_000)
    expect(box).to_have_attribute("data-code", code)
    for text in texts:
        expect(box).to_contain_text(text)
    # The server's sentence is shown only where it adds to the page's own (no repeated message).
    expect(box.locator(".error-detail")).to_have_count(0)


def test_too_many_triangles_is_too_large(page: Any, limited_service: Any, tmp_path: Path, artifacts: Path) -> None:
    mesh = sphere_glb(tmp_path / "sphere.glb", 3)  # 1,280 triangles, 23 KB
    open_page(page, limited_service.url)
    upload(page, mesh)
    expect(page.locator("#info-triangles")).to_have_text("1,280")
    page.get_by_label("Pieces", exact=True).fill("4")
    page.get_by_role("button", name="Fracture").click()
    assert_error_box(page, "#file-error", "too-large", ["too large", "1,280 triangles", f"{LIMITED_TRIANGLES:,}"])
    expect(page.locator("#submit-error")).to_be_hidden()
    page.screenshot(path=str(artifacts / "problem-too-large.png"), full_page=True)


def test_upload_over_the_size_limit(page: Any, limited_service: Any, tmp_path: Path, artifacts: Path) -> None:
    mesh = sphere_glb(tmp_path / "sphere.glb", 5)  # 369 KB
    assert mesh.stat().st_size > LIMITED_UPLOAD_BYTES
    open_page(page, limited_service.url)
    upload(page, mesh)
    submit_for_problem(page, 413, "payload-too-large")
    assert_error_box(page, "#file-error", "payload-too-large", ["too large to upload", "100.0 KB"])
    page.screenshot(path=str(artifacts / "problem-payload-too-large.png"), full_page=True)


def test_draco_file_is_unsupported(page: Any, service_url: str, tmp_path: Path, artifacts: Path) -> None:
    mesh = draco_glb(tmp_path / "draco.glb")
    open_page(page, service_url)
    upload(page, mesh, preview="unavailable")  # the page has no Draco decoder either
    expect(page.locator("#viewer-empty")).to_contain_text("Draco")
    # The service takes the upload (202) and the job fails reading it: the job's error.
    page.get_by_role("button", name="Fracture").click()
    assert_error_box(page, "#file-error", "unsupported-feature", ["Draco", "KHR_draco_mesh_compression"])
    page.screenshot(path=str(artifacts / "problem-draco.png"), full_page=True)


def test_server_rejects_a_site_option(page: Any, service_url: str, duck: Path, artifacts: Path) -> None:
    """A site option that passes the form's checks but not the engine's, shown at its field."""
    mode = "impact"
    open_page(page, service_url)
    upload(page, duck)
    page.get_by_role("radio", name="Impact").check()
    for c in "xyz":  # a point far off the model: the impact sphere misses it
        page.locator(f"#point-{c}").fill("100")
    page.locator("#radius").fill("0.01")
    where, field, text = "#point-error", "#point-x", "does not reach"
    page.get_by_role("button", name="Fracture").click()
    expect(page.locator(where)).to_be_visible(timeout=60_000)
    expect(page.locator(where)).to_contain_text(text)
    expect(page.locator(field)).to_have_attribute("aria-invalid", "true")
    summary = page.locator("#submit-error")
    expect(summary).to_have_attribute("data-code", "invalid-options")
    # The summary by the button points at the field instead of repeating its message.
    expect(summary).not_to_contain_text(text)
    expect(summary.locator(".error-detail")).to_have_count(0)
    page.screenshot(path=str(artifacts / f"problem-invalid-{mode}.png"), full_page=True)


def test_full_queue_says_when_to_retry(
    page: Any, busy_service: Any, paused_worker: Any, duck: Path, artifacts: Path
) -> None:
    running = paused_worker.submit()
    assert running.status_code == 202, running.text
    assert paused_worker.until_running(running.json()["id"]) == "running"  # sent to the (stopped) worker
    queued = paused_worker.submit()
    assert queued.status_code == 202 and queued.json()["status"] == "queued", queued.text
    open_page(page, busy_service.url)
    upload(page, duck)
    response = submit_for_problem(page, 429, "queue-full")  # the service's own 429, not a fake
    retry = int(response.headers["retry-after"])
    assert retry > 0
    box = page.locator("#submit-error")
    expect(box).to_be_visible()
    expect(box).to_contain_text("queue is full")
    expect(box).to_contain_text(f"Try again in {retry} second")
    expect(box.locator(".error-detail")).to_have_count(0)
    expect(page.locator("#file-error")).to_be_hidden()
    expect(page.get_by_role("button", name="Fracture")).to_be_disabled()
    page.screenshot(path=str(artifacts / "problem-queue-full.png"), full_page=True)
    # The countdown ends and submitting is possible again.
    expect(page.get_by_role("button", name="Fracture")).to_be_enabled(timeout=(retry + 5) * 1000)
    expect(box).to_contain_text("try again now")


def test_a_gateways_bare_429_counts_down(page: Any, service_url: str, duck: Path) -> None:
    """Faked: a 429 with no problem code, as a proxy or gateway in front of the service sends.
    The service's own 429 (a full queue, with its ``queue-full`` code) is real in the test above;
    the service cannot send a 429 without the code, so this one stays a ``page.route`` fake. The
    page treats it as a full queue: the same message and countdown."""

    def handle(route: Any) -> None:
        if route.request.method != "POST":
            route.continue_()
            return
        body = {"type": "about:blank", "title": "Too Many Requests", "status": 429}
        route.fulfill(
            status=429, body=json.dumps(body), content_type="application/problem+json", headers={"Retry-After": "3"}
        )

    page.route("**/v1/fractures", handle)
    open_page(page, service_url)
    upload(page, duck)
    page.get_by_role("button", name="Fracture").click()
    box = page.locator("#submit-error")
    expect(box).to_contain_text("queue is full")
    expect(box).to_contain_text("Try again in")
    expect(page.get_by_role("button", name="Fracture")).to_be_disabled()
    expect(page.get_by_role("button", name="Fracture")).to_be_enabled(timeout=8000)
    expect(box).to_contain_text("try again now")


@pytest.mark.parametrize("where", ["queued", "running"])
def test_cancel_a_job(
    page: Any, busy_service: Any, paused_worker: Any, duck: Path, artifacts: Path, where: str
) -> None:
    """Cancel a job waiting in the real queue (behind a job on the stopped worker) or running on it."""
    if where == "queued":
        blocker = paused_worker.submit()
        assert paused_worker.until_running(blocker.json()["id"]) == "running"
    open_page(page, busy_service.url)
    upload(page, duck)
    page.get_by_label("Seed", exact=True).fill(str(time.monotonic_ns() % 10**9))  # a new job
    with page.expect_response(lambda r: r.request.method == "POST" and r.url.endswith("/v1/fractures")) as posted:
        page.get_by_role("button", name="Fracture").click()
    job_id = posted.value.json()["id"]
    paused_worker.jobs.append(job_id)
    label = "Waiting in the queue" if where == "queued" else "Working"
    expect(page.locator("#progress-label")).to_have_text(label)
    expect(page.locator("#progress-box")).to_be_visible()
    assert paused_worker.status(job_id) == where
    page.screenshot(path=str(artifacts / f"cancel-{where}-before.png"))
    with page.expect_request(lambda r: r.method == "DELETE") as deleted:
        page.get_by_role("button", name="Cancel").click()
    assert deleted.value.url.endswith(f"/v1/fractures/{job_id}")
    expect(page.locator("body")).to_have_attribute("data-state", "cancelled")
    expect(page.locator("#status")).to_have_text("Cancelled.")
    expect(page.get_by_role("button", name="Cancel")).to_be_hidden()
    expect(page.locator("#progress-box")).to_be_hidden()
    expect(page.get_by_role("button", name="Fracture")).to_be_enabled()
    assert paused_worker.status(job_id) == "cancelled"


def test_phone_width_keyboard_and_labels(make_page: Any, service_url: str, duck: Path, artifacts: Path) -> None:
    page = make_page(390, 844, device_scale_factor=2, is_mobile=True, has_touch=True)
    open_page(page, service_url)
    upload(page, duck)
    assert_no_sideways_scroll(page, 390)
    view = page.locator("#view").bounding_box()
    assert view["width"] <= 390 and view["height"] >= 200
    page.wait_for_timeout(300)
    page.screenshot(path=str(artifacts / "phone-loaded.png"), full_page=True)
    assert_drawn(page.locator("#view").screenshot(), "phone view")

    # Every control has an accessible name.
    unnamed = page.evaluate("""() => [...document.querySelectorAll('input, select, textarea, button, canvas[tabindex]')]
        .filter(e => e.type !== 'hidden')
        .filter(e => !(e.labels && e.labels.length) && !e.getAttribute('aria-label')
                     && !e.getAttribute('aria-labelledby') && !(e.tagName === 'BUTTON' && e.textContent.trim()))
        .map(e => e.id || e.name || e.outerHTML.slice(0, 60))""")
    assert unnamed == []

    # Keyboard: Tab reaches the file picker, the options and the submit button; arrows switch the mode.
    page.evaluate("document.activeElement && document.activeElement.blur()")
    seen = []
    for _ in range(40):
        page.keyboard.press("Tab")
        seen.append(page.evaluate("(e => e.id || e.name || e.tagName)(document.activeElement)"))
    assert {"file", "view", "pieces", "seed", "mode-uniform-radio", "submit"} <= set(seen), seen
    page.focus("input[name=mode]:checked")
    page.keyboard.press("ArrowRight")
    expect(page.locator("#mode-impact")).to_be_visible()
    page.focus("#pieces")
    page.keyboard.press("Enter")  # Enter in a field submits the form
    expect(page.locator("#point-error")).to_be_visible()
    expect(page.locator("#point-error")).to_contain_text("Click the model")
    assert_no_sideways_scroll(page, 390)
    page.screenshot(path=str(artifacts / "phone-point-error.png"), full_page=True)


@pytest.mark.parametrize("file_type", ["stl", "ply", "obj"])
def test_other_formats_preview_locally(page: Any, service_url: str, tmp_path: Path, file_type: str) -> None:
    import trimesh

    path = tmp_path / f"box.{file_type}"
    trimesh.creation.box(extents=(1, 2, 3)).export(path)
    open_page(page, service_url)
    upload(page, path)
    expect(page.locator("#info-triangles")).to_have_text("12")
    expect(page.locator("#info-closed")).to_have_text("Yes")
    assert_drawn(page.locator("#view").screenshot(), f"{file_type} preview")


KHRONOS_PARITY = ["Duck.glb", "Box.glb", "BoxTextured.glb", "BoxVertexColors.glb", "Avocado.zip"]


@pytest.mark.parametrize("name", KHRONOS_PARITY)
def test_local_closedness_matches_the_engine(page: Any, service_url: str, tmp_path: Path, name: str) -> None:
    """The page's triangle count and closed verdict are the engine's (fracture.inspect)."""
    import fracture

    khronos = ASSETS / "khronos"
    if name.endswith(".zip"):
        folder = khronos / name.removesuffix(".zip")
        if not folder.is_dir():
            pytest.skip(f"{folder} is missing")
        path = tmp_path / name
        with zipfile.ZipFile(path, "w") as zf:
            for f in sorted(folder.iterdir()):
                zf.write(f, f"{folder.name}/{f.name}")
        engine = fracture.inspect(next(folder.glob("*.gltf")))
    else:
        path = khronos / name
        if not path.is_file():
            pytest.skip(f"{path} is missing")
        engine = fracture.inspect(path)
    topo = engine["topology"]
    open_page(page, service_url)
    upload(page, path)
    expect(page.locator("#info-triangles")).to_have_text(f"{engine['triangles']:,}")
    local = page.evaluate("window.fracture.analysis")
    assert local["closed"] == topo["closed"], (local, topo)
    if not topo["closed"]:
        assert local["boundaryEdges"] == topo["boundary_edges"], (local, topo)
        assert local["holes"] == topo["holes"], (local, topo)
        expect(page.locator("#info-closed")).to_contain_text(f"{topo['holes']} hole")


def test_progress_comes_from_the_event_stream(page: Any, service_url: str, duck: Path) -> None:
    open_page(page, service_url)
    upload(page, duck)
    page.get_by_label("Seed", exact=True).fill("11")  # a new job, not the cached one
    page.get_by_role("button", name="Fracture").click()
    wait_for_result(page)
    assert page.evaluate("window.fracture.transport") == "sse"
    log = page.evaluate("window.fracture.progressLog")
    assert log[-1][0] == "succeeded"
    assert all(0 <= (p or 0) <= 1 for _, _, p in log)


def test_progress_falls_back_to_polling(page: Any, service_url: str, duck: Path) -> None:
    page.route("**/v1/fractures/*/events", lambda route: route.fulfill(status=404, body="no streams here"))
    open_page(page, service_url)
    upload(page, duck)
    page.get_by_label("Seed", exact=True).fill("12")
    page.get_by_role("button", name="Fracture").click()
    wait_for_result(page)
    assert page.evaluate("window.fracture.transport") == "poll"
    expect(page.locator("#pieces-table tbody tr").first).to_be_visible()


def test_phone_width_result(make_page: Any, service_url: str, duck: Path, artifacts: Path) -> None:
    page = make_page(390, 844, device_scale_factor=2, is_mobile=True, has_touch=True)
    open_page(page, service_url)
    upload(page, duck)
    page.get_by_label("Pieces", exact=True).fill("8")
    page.get_by_role("button", name="Fracture").click()
    wait_for_result(page)
    page.get_by_label("Explode", exact=True).fill("60")
    page.locator("#pieces-table tbody tr").first.tap()
    page.wait_for_timeout(300)
    page.screenshot(path=str(artifacts / "phone-result.png"), full_page=True)
    assert_no_sideways_scroll(page, 390)
    # Every value of every row is on screen: nothing hides behind the table's own scrolling.
    overflow = page.evaluate("""() => {
        const wrap = document.querySelector('.table-wrap').getBoundingClientRect();
        return [...document.querySelectorAll('#pieces-table tbody th, #pieces-table tbody td')]
            .map((c) => [c.textContent, c.getBoundingClientRect()])
            .filter(([, r]) => r.width === 0 || r.left < wrap.left - 0.5 || r.right > wrap.right + 0.5)
            .map(([t, r]) => `${t} at ${Math.round(r.left)}..${Math.round(r.right)}`);
    }""")
    assert overflow == [], f"table cells outside the table at phone width: {overflow[:5]}"
    first = page.locator("#pieces-table tbody tr").first
    for label in ("Volume", "Mass", "Triangles", "Neighbours"):
        expect(first.locator(f"[data-label={label}]")).to_be_visible()
    assert_drawn(page.locator("#view").screenshot(), "phone result")


def test_drop_a_file_on_the_page(page: Any, service_url: str, tmp_path: Path) -> None:
    import base64

    path = open_box_glb(tmp_path / "dropped.glb")
    open_page(page, service_url)
    page.evaluate(
        """([name, b64]) => {
            const bytes = Uint8Array.from(atob(b64), (c) => c.charCodeAt(0));
            const dt = new DataTransfer();
            dt.items.add(new File([bytes], name, { type: 'model/gltf-binary' }));
            const zone = document.getElementById('dropzone');
            zone.dispatchEvent(new DragEvent('dragenter', { dataTransfer: dt, bubbles: true }));
            zone.dispatchEvent(new DragEvent('drop', { dataTransfer: dt, bubbles: true }));
        }""",
        [path.name, base64.b64encode(path.read_bytes()).decode()],
    )
    expect(page.locator("body")).to_have_attribute("data-preview", "shown")
    expect(page.locator("#info-file")).to_contain_text("dropped.glb")
    expect(page.locator("#info-closed")).to_contain_text("1 hole")


def test_orbit_and_zoom_in_the_view(page: Any, service_url: str, duck: Path) -> None:
    open_page(page, service_url)
    upload(page, duck)
    camera = "window.fracture.viewer.camera.position.toArray()"
    distance = "(v => v.camera.position.distanceTo(v.controls.target))(window.fracture.viewer)"
    # Drag to orbit: the camera moves around the target at the same distance.
    start, d0 = page.evaluate(camera), page.evaluate(distance)
    box = page.locator("#view").bounding_box()
    page.mouse.move(box["x"] + box["width"] * 0.5, box["y"] + box["height"] * 0.5)
    page.mouse.down()
    page.mouse.move(box["x"] + box["width"] * 0.7, box["y"] + box["height"] * 0.45, steps=8)
    page.mouse.up()
    moved = page.evaluate(camera)
    assert max(abs(a - b) for a, b in zip(start, moved, strict=True)) > 0.05 * d0, (start, moved)
    assert page.evaluate(distance) == pytest.approx(d0, rel=0.02)
    # The wheel zooms in.
    page.mouse.wheel(0, -400)
    page.wait_for_timeout(300)
    assert page.evaluate(distance) < d0 * 0.97
    # And the keyboard: + and - in the focused view.
    before = page.evaluate(distance)
    page.focus("#view")
    page.keyboard.press("+")
    page.keyboard.press("+")
    closer = page.evaluate(distance)
    page.keyboard.press("-")
    assert closer < before * 0.9
    assert closer < page.evaluate(distance) < before


def test_without_three_js_the_page_still_fractures(
    page: Any, service_url: str, tmp_path: Path, artifacts: Path
) -> None:
    """The page's fallback when its third-party modules are missing: no 3D view, a line that says
    why, and the upload, the fracture and the result table still work."""
    page.route("**/static/vendor/**", lambda route: route.fulfill(status=404, body="not found"))
    page.goto(service_url + "/")
    expect(page.locator("body")).to_have_attribute("data-three", "missing")
    expect(page.locator("#boot-error")).to_be_hidden()
    expect(page.locator("#view")).to_be_hidden()
    expect(page.locator("#viewer-empty")).to_be_visible()
    expect(page.locator("#viewer-empty")).to_contain_text("three.js modules")
    expect(page.locator("#viewer-empty")).to_contain_text("You can still upload and fracture")
    page.set_input_files("#file", str(sphere_glb(tmp_path / "sphere.glb", 2)))
    expect(page.locator("body")).to_have_attribute("data-preview", "unavailable")
    expect(page.locator("#info-closed")).to_have_text("checked on submit")
    page.get_by_label("Pieces", exact=True).fill("3")
    with page.expect_response(lambda r: r.request.method == "POST" and r.url.endswith("/v1/fractures")) as posted:
        page.get_by_role("button", name="Fracture").click()
    assert request_options(posted.value.request)["pieces"] == 3
    expect(page.locator("body")).to_have_attribute("data-state", "succeeded", timeout=JOB_TIMEOUT_MS)
    expect(page.locator("body")).to_have_attribute("data-scene", "unavailable")
    expect(page.locator("#pieces-table tbody tr")).to_have_count(3)
    expect(page.get_by_role("link", name="Download zip")).to_be_visible()
    expect(page.locator("#viewer-empty")).to_contain_text("three.js modules")
    page.screenshot(path=str(artifacts / "no-three-result.png"), full_page=True)
