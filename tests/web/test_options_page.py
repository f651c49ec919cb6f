"""The page reads its options' limits and defaults from the service (``GET /v1/options``), and
keeps working on its own defaults, saying so, where the route is missing (issue 10)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import httpx
import pytest
from web_util import LIMITED_PIECES, request_options, sphere_glb

pytestmark = pytest.mark.browser

JOB_TIMEOUT_MS = 240_000


def expect(*args: Any, **kwargs: Any) -> Any:
    from playwright.sync_api import expect as _expect

    return _expect(*args, **kwargs)


def open_page(page: Any, url: str, source: str) -> None:
    page.goto(url + "/")
    expect(page.locator("body")).to_have_attribute("data-options", source)
    expect(page.locator("#boot-error")).to_be_hidden()


def test_limits_and_defaults_come_from_the_service(page: Any, limited_service: Any, tmp_path: Path) -> None:
    described = httpx.get(f"{limited_service.url}/v1/options").json()
    limits, defaults = described["limits"], described["defaults"]
    assert limits["max_pieces"] == LIMITED_PIECES
    posts: list[Any] = []
    page.on("request", lambda r: posts.append(r) if r.method == "POST" else None)
    open_page(page, limited_service.url, "service")
    expect(page.locator("#options-note")).to_be_hidden()
    pieces = page.get_by_label("Pieces", exact=True)
    expect(pieces).to_have_attribute("max", str(LIMITED_PIECES))
    expect(pieces).to_have_value(str(defaults["pieces"]))
    expect(page.locator("#pieces-help")).to_have_text(f"2 to {LIMITED_PIECES} on this server.")
    page.get_by_text("Advanced options").click()
    assert float(page.get_by_label("Density", exact=True).input_value()) == defaults["density"]
    assert float(page.get_by_label("Min piece volume", exact=True).input_value()) == defaults["min_piece_volume"]
    assert float(page.get_by_label("Gap", exact=True).input_value()) == defaults["gap"]

    page.set_input_files("#file", str(sphere_glb(tmp_path / "sphere.glb", 2)))
    expect(page.locator("body")).to_have_attribute("data-preview", "shown")
    # Over the server's limit: the page says so at the field and sends nothing.
    pieces.fill(str(LIMITED_PIECES + 1))
    page.get_by_role("button", name="Fracture").click()
    expect(page.locator("#pieces-error")).to_have_text(f"Must be at most {LIMITED_PIECES}.")
    expect(pieces).to_have_attribute("aria-invalid", "true")
    page.get_by_role("radio", name="Explicit").check()
    page.locator("#points").fill("\n".join(f"{i * 0.01:.2f} 0 0" for i in range(LIMITED_PIECES + 1)))
    page.get_by_role("button", name="Fracture").click()
    expect(page.locator("#points-error")).to_contain_text(f"At most {LIMITED_PIECES} points on this server")
    assert posts == []


def test_without_the_options_route_the_page_says_so_and_still_fractures(
    page: Any, service_url: str, tmp_path: Path, artifacts: Path
) -> None:
    page.route("**/v1/options", lambda route: route.fulfill(status=404, body="not here"))
    open_page(page, service_url, "builtin")
    note = page.locator("#options-note")
    expect(note).to_be_visible()
    expect(note).to_contain_text("GET /v1/options answered 404")
    expect(note).to_contain_text("its own defaults")
    expect(page.get_by_label("Pieces", exact=True)).to_have_value("16")
    page.set_input_files("#file", str(sphere_glb(tmp_path / "sphere.glb", 2)))
    page.get_by_label("Pieces", exact=True).fill("3")
    with page.expect_response(lambda r: r.request.method == "POST" and r.url.endswith("/v1/fractures")) as posted:
        page.get_by_role("button", name="Fracture").click()
    sent = request_options(posted.value.request)
    assert sent["pieces"] == 3 and sent["density"] == 1000
    expect(page.locator("body")).to_have_attribute("data-state", "succeeded", timeout=JOB_TIMEOUT_MS)
    expect(page.locator("#pieces-table tbody tr")).to_have_count(3)
    page.screenshot(path=str(artifacts / "options-builtin.png"), full_page=True)
