"""The page's controls for the round-2 options (issues 12 and 14) in a real browser against the
real service: pattern previews placed as the engine places them, fields made from the option
schema with their errors beside them, levels, noise and collision controls, keyboard and phone."""

from __future__ import annotations

import json
from pathlib import Path
from time import time_ns
from typing import Any

import httpx
import numpy as np
import pytest
from web_util import (
    assert_drawn,
    assert_no_sideways_scroll,
    image_difference,
    request_options,
    sphere_glb,
)

pytestmark = pytest.mark.browser

JOB_TIMEOUT_MS = 240_000


def expect(*args: Any, **kwargs: Any) -> Any:
    from playwright.sync_api import expect as _expect

    return _expect(*args, **kwargs)


def open_with_mesh(page: Any, url: str, mesh: Path) -> None:
    page.goto(url + "/")
    expect(page.locator("body")).not_to_have_attribute("data-options", "loading")
    expect(page.locator("body")).to_have_attribute("data-three", "loaded")
    page.set_input_files("#file", str(mesh))
    expect(page.locator("body")).to_have_attribute("data-preview", "shown")


@pytest.fixture
def sphere(tmp_path: Path) -> Path:
    return sphere_glb(tmp_path / "sphere.glb", 3)


def test_pattern_preview_is_where_the_engine_cuts(page: Any, service_url: str, sphere: Path, artifacts: Path) -> None:
    from fracture.patterns import PATTERNS
    from fracture.sites import place

    open_with_mesh(page, service_url, sphere)
    page.wait_for_timeout(300)
    before = page.locator("#view").screenshot()
    page.get_by_role("radio", name="Pattern").check()
    page.get_by_role("combobox", name="Pattern").select_option("shatter")
    for axis, value in zip("xyz", ("0.1", "-0.2", "0.05"), strict=True):
        page.locator(f"#ppoint-{axis}").fill(value)
    page.get_by_label("Scale", exact=True).fill("0.9")
    for axis, value in zip("xyz", ("20", "35", "-10"), strict=True):
        page.locator(f"#prot-{axis}").fill(value)
    status = page.locator("#pattern-preview-status")
    n = len(PATTERNS["shatter"].points)
    expect(status).to_contain_text(f"Preview: {n} sites")
    page.wait_for_timeout(300)
    shown = page.locator("#view").screenshot()
    page.screenshot(path=str(artifacts / "pattern-preview.png"))
    assert_drawn(shown, "pattern preview")
    assert image_difference(before, shown) > 0.002, "the previewed sites are not drawn"

    with page.expect_response(lambda r: r.request.method == "POST" and r.url.endswith("/v1/fractures")) as posted:
        page.get_by_role("button", name="Fracture").click()
    sites = request_options(posted.value.request)["sites"]
    assert sites["mode"] == "pattern" and sites["name"] == "shatter"
    assert sites["point"] == [0.1, -0.2, 0.05] and sites["scale"] == 0.9
    previewed = np.array(page.evaluate("window.fracture.preview.sites"))
    engine = place(PATTERNS["shatter"].points, sites["point"], sites["scale"], sites["rotation"])
    np.testing.assert_allclose(previewed, engine, atol=1e-9)
    # the engine cuts at the previewed sites: every piece's site is one of them
    expect(page.locator("body")).to_have_attribute("data-state", "succeeded", timeout=JOB_TIMEOUT_MS)
    job = posted.value.json()
    manifest = httpx.get(f"{service_url}/v1/fractures/{job['id']}/manifest").json()
    cut = np.array([p["site"] for p in manifest["pieces"]])
    distance = np.linalg.norm(cut[:, None, :] - previewed[None, :, :], axis=2).min(axis=1)
    assert distance.max() < 1e-9, distance.max()


def test_params_fields_come_from_the_schema_and_errors_sit_beside_them(
    page: Any, service_url: str, sphere: Path, artifacts: Path
) -> None:
    schema = httpx.get(f"{service_url}/openapi.json").json()["components"]["schemas"]
    open_with_mesh(page, service_url, sphere)
    page.get_by_role("radio", name="Pattern").check()
    for name, model in (("radial", "RadialParams"), ("brick", "BrickParams"), ("slice", "SliceParams")):
        page.get_by_role("combobox", name="Pattern").select_option(name)
        fields = page.locator("#pattern-params [data-field]")
        expected = [f"sites.params.{key}" for key in schema[model]["properties"]]
        expect(fields).to_have_count(len(expected))
        assert [fields.nth(i).get_attribute("data-field") for i in range(len(expected))] == expected
    rays = schema["RadialParams"]["properties"]["rays"]
    page.get_by_role("combobox", name="Pattern").select_option("radial")
    field = page.get_by_label("Rays", exact=True)
    expect(field).to_have_attribute("min", str(rays["minimum"]))
    expect(field).to_have_attribute("max", str(rays["maximum"]))
    expect(field).to_have_value(str(rays["default"]))
    expect(page.locator('[data-field="sites.params.rays"] .help')).to_contain_text(rays["description"][1:])

    posts: list[Any] = []
    page.on("request", lambda r: posts.append(r) if r.method == "POST" else None)
    field.fill("2")  # under the schema's minimum: the page says so and sends nothing
    page.get_by_role("button", name="Fracture").click()
    expect(page.locator("#f-sites-params-rays-error")).to_have_text(f"Must be at least {rays['minimum']}.")
    expect(field).to_have_attribute("aria-invalid", "true")
    assert posts == []

    # slices whose product is over the engine's piece cap: only the model's validator knows
    page.get_by_role("combobox", name="Pattern").select_option("slice")
    for i, v in enumerate(("64", "64", "1")):
        page.locator("#f-sites-params-counts" + (f"-{i}" if i else "")).fill(v)
    with page.expect_response(lambda r: r.request.method == "POST" and r.url.endswith("/v1/fractures")) as posted:
        page.get_by_role("button", name="Fracture").click()
    assert request_options(posted.value.request)["sites"]["params"]["counts"] == [64, 64, 1]
    assert posted.value.status == 422
    errors = posted.value.json()["errors"]
    assert [e["field"] for e in errors] == ["sites.pattern.params.counts"], errors
    error = page.locator('[data-field="sites.params.counts"] .field-error')
    expect(error).to_be_visible()
    expect(error).to_contain_text("1000 pieces in all")
    expect(page.locator("#f-sites-params-counts")).to_have_attribute("aria-invalid", "true")
    expect(page.locator("#submit-error")).to_contain_text("Counts")
    page.screenshot(path=str(artifacts / "params-error.png"), full_page=True)


def test_levels_noise_and_collision_send_their_options(
    page: Any, service_url: str, sphere: Path, artifacts: Path
) -> None:
    limits = httpx.get(f"{service_url}/v1/options").json()["limits"]
    open_with_mesh(page, service_url, sphere)
    expect(page.locator("body")).to_have_attribute("data-options", "service")
    add = page.get_by_role("button", name="Add a level")
    for _ in range(limits["max_levels"]):
        add.click()
    expect(page.locator("#levels-list li")).to_have_count(limits["max_levels"])
    expect(page.locator("#level-add")).to_be_disabled()
    page.get_by_role("button", name=f"Remove level {limits['max_levels'] + 1}").click()
    expect(page.get_by_role("button", name="Add a level")).to_be_enabled()
    page.get_by_label("Level 2: pieces in each piece").fill("3")
    page.get_by_label("Level 3: pieces in each piece").fill("2")

    page.get_by_label("Noisy cracks", exact=True).check()
    expect(page.get_by_label("Amplitude", exact=True)).to_be_focused()
    page.get_by_label("Amplitude", exact=True).fill("0.9")  # over the schema's maximum
    page.get_by_label("Level 3: pieces in each piece").fill("1")  # under LevelOptions' minimum
    page.get_by_label("Shape", exact=True).select_option("decompose")
    expect(page.get_by_label("Max Hulls", exact=True)).to_be_visible()
    page.get_by_label("Max Hulls", exact=True).fill("4")
    page.get_by_label("Pieces", exact=True).fill("3")
    page.get_by_role("button", name="Fracture").click()
    expect(page.locator("#f-noise-amplitude-error")).to_have_text("Must be at most 0.5.")
    expect(page.locator("#level-1-pieces-error")).to_have_text("Must be at least 2.")
    expect(page.locator("#submit-error")).to_be_hidden()

    page.get_by_label("Amplitude", exact=True).fill("0.05")
    page.get_by_label("Octaves", exact=True).fill("2")
    page.get_by_label("Level 3: pieces in each piece").fill("2")
    page.screenshot(path=str(artifacts / "round2-controls.png"), full_page=True)
    with page.expect_response(lambda r: r.request.method == "POST" and r.url.endswith("/v1/fractures")) as posted:
        page.get_by_role("button", name="Fracture").click()
    sent = request_options(posted.value.request)
    assert sent["levels"] == [{"pieces": 3}, {"pieces": 2}]
    assert sent["noise"] == {"amplitude": 0.05, "frequency": 1, "octaves": 2, "detail": 16}
    assert sent["collision"] == {"mode": "decompose", "max_vertices": 64, "max_hulls": 4}
    assert posted.value.status in (200, 202), posted.value.text()
    job = posted.value.json()
    assert job["options"]["levels"][0]["pieces"] == 3 and job["options"]["collision"]["mode"] == "decompose"


def test_keyboard_and_phone_width_with_the_new_controls(make_page: Any, service_url: str, sphere: Path) -> None:
    page = make_page(390, 844, device_scale_factor=2, is_mobile=True, has_touch=True)
    open_with_mesh(page, service_url, sphere)
    page.focus("#level-add")
    page.keyboard.press("Enter")
    expect(page.locator("#levels-list li")).to_have_count(1)
    # the new row comes before the button: Shift+Tab reaches its Remove button, then its input
    page.keyboard.press("Shift+Tab")
    page.keyboard.press("Shift+Tab")
    assert page.evaluate("document.activeElement.id") == "level-0-pieces"
    page.focus("#noise-on")
    page.keyboard.press("Space")
    expect(page.get_by_label("Amplitude", exact=True)).to_be_visible()
    page.focus("input[name=mode]:checked")
    for _ in range(3):
        page.keyboard.press("ArrowRight")
    expect(page.locator("#mode-pattern")).to_be_visible()
    page.get_by_role("combobox", name="Pattern").select_option("brick")
    expect(page.locator("#pattern-params [data-field]")).not_to_have_count(0)
    # every new control has a name, and nothing scrolls sideways at 390 px
    unnamed = page.evaluate("""() => [...document.querySelectorAll('input, select, textarea, button')]
        .filter(e => e.offsetParent !== null)
        .filter(e => !(e.labels && e.labels.length) && !e.getAttribute('aria-label')
                     && !e.getAttribute('aria-labelledby') && !(e.tagName === 'BUTTON' && e.textContent.trim()))
        .map(e => e.id || e.outerHTML.slice(0, 60))""")
    assert unnamed == []
    assert_no_sideways_scroll(page, 390)


EXPLICIT = [[0.3, 0.1, 0.0], [-0.3, 0.2, 0.1], [0.0, -0.4, 0.2], [0.1, 0.3, -0.4], [-0.2, -0.1, -0.3]]


def test_save_explicit_sites_as_a_pattern_and_cut_with_it(
    page: Any, service_url: str, sphere: Path, artifacts: Path
) -> None:
    open_with_mesh(page, service_url, sphere)
    page.get_by_role("radio", name="Explicit").check()
    page.locator("#points").fill("\n".join(" ".join(str(x) for x in p) for p in EXPLICIT))
    with page.expect_response(lambda r: r.request.method == "POST" and r.url.endswith("/v1/fractures")) as first:
        page.get_by_role("button", name="Fracture").click()
    expect(page.locator("body")).to_have_attribute("data-state", "succeeded", timeout=JOB_TIMEOUT_MS)
    explicit = httpx.get(f"{service_url}/v1/fractures/{first.value.json()['id']}/manifest").json()

    # A built-in's name is refused, at the name field.
    page.get_by_role("button", name="Save as pattern…").click()
    expect(page.locator("#save-pattern-what")).to_contain_text("5 sites")
    expect(page.get_by_label("Name (optional)")).to_be_focused()
    page.get_by_label("Name (optional)").fill("shatter")
    with page.expect_response(lambda r: r.request.method == "POST" and r.url.endswith("/v1/patterns")) as refused:
        page.keyboard.press("Enter")
    assert refused.value.status == 422
    expect(page.locator("#save-name-error")).to_contain_text("built-in")
    expect(page.get_by_label("Name (optional)")).to_have_attribute("aria-invalid", "true")

    name = f"web-five-{time_ns()}"
    page.get_by_label("Name (optional)").fill(name)
    with page.expect_response(lambda r: r.request.method == "POST" and r.url.endswith("/v1/patterns")) as saved:
        page.get_by_role("button", name="Save pattern").click()
    assert saved.value.status in (200, 201), saved.value.text()
    body = json.loads(saved.value.request.post_data or "{}")
    unit = np.array(body["sites"])
    assert body["name"] == name and len(unit) == len(EXPLICIT)
    assert np.linalg.norm(unit, axis=1).max() == pytest.approx(1.0)  # the unit frame
    stored = saved.value.json()
    expect(page.locator("#save-done")).to_contain_text(name)
    listed = httpx.get(f"{service_url}/v1/patterns").json()["patterns"]
    assert stored["id"] in [p.get("id") for p in listed]
    expect(page.locator(f'#pattern optgroup[label="Saved"] option[value="{stored["id"]}"]')).to_have_count(1)

    # Used where it came from, the saved pattern cuts at the same sites into the same pieces.
    page.get_by_role("button", name="Use it now").click()
    expect(page.locator("#mode-pattern")).to_be_visible()
    expect(page.get_by_role("combobox", name="Pattern")).to_have_value(stored["id"])
    expect(page.locator("#pattern-preview-status")).to_contain_text(f"Preview: {len(EXPLICIT)} sites")
    np.testing.assert_allclose(page.evaluate("window.fracture.preview.sites"), EXPLICIT, atol=1e-9)
    page.screenshot(path=str(artifacts / "saved-pattern-preview.png"))
    with page.expect_response(lambda r: r.request.method == "POST" and r.url.endswith("/v1/fractures")) as again:
        page.get_by_role("button", name="Fracture").click()
    sites = request_options(again.value.request)["sites"]
    assert sites["mode"] == "pattern" and sites["name"] == stored["id"]
    expect(page.locator("body")).to_have_attribute("data-state", "succeeded", timeout=JOB_TIMEOUT_MS)
    patterned = httpx.get(f"{service_url}/v1/fractures/{again.value.json()['id']}/manifest").json()
    a = sorted((tuple(np.round(p["site"], 9)), p["volume"]) for p in explicit["pieces"])
    b = sorted((tuple(np.round(p["site"], 9)), p["volume"]) for p in patterned["pieces"])
    assert [s for s, _ in a] == [s for s, _ in b]
    np.testing.assert_allclose([v for _, v in a], [v for _, v in b], rtol=1e-9)


def test_save_an_impacts_sites_from_the_result(page: Any, service_url: str, sphere: Path) -> None:
    open_with_mesh(page, service_url, sphere)
    page.get_by_role("radio", name="Impact").check()
    for axis, value in zip("xyz", ("0.5", "0.5", "0"), strict=True):
        page.locator(f"#point-{axis}").fill(value)
    page.get_by_label("Pieces", exact=True).fill("7")
    page.get_by_role("button", name="Fracture").click()
    expect(page.locator("body")).to_have_attribute("data-state", "succeeded", timeout=JOB_TIMEOUT_MS)
    manifest = page.evaluate("window.fracture.manifest")
    sites = {tuple(p["site"]) for p in manifest["pieces"]}
    page.get_by_role("button", name="Save these sites as a pattern…").click()
    expect(page.locator("#save-pattern-what")).to_contain_text(f"{len(sites)} sites of this result (impact placement)")
    expect(page.locator("#save-pattern-what")).to_contain_text("framed around 0.5, 0.5, 0")
    with page.expect_response(lambda r: r.request.method == "POST" and r.url.endswith("/v1/patterns")) as saved:
        page.get_by_role("button", name="Save pattern").click()
    assert saved.value.status in (200, 201), saved.value.text()
    stored = httpx.get(f"{service_url}/v1/patterns/{saved.value.json()['id']}").json()
    unit = np.array(stored["sites"])
    scale = max(np.linalg.norm(np.array(list(sites)) - [0.5, 0.5, 0], axis=1))
    back = {tuple(np.round(p, 9)) for p in np.array([0.5, 0.5, 0]) + unit * scale}
    assert back == {tuple(np.round(s, 9)) for s in sites}


# each wireframe: its piece, the vertices of the hull mesh it was made from, the vertices it draws
# (an edge between faces within 1 degree of each other is left out, so a few may not be drawn)
WIRES = """() => window.fracture.viewer.hulls.map((h) => {
    const p = h.geometry.attributes.position;
    const seen = new Set();
    for (let i = 0; i < p.count; i += 1) seen.add([p.getX(i), p.getY(i), p.getZ(i)].map((v) => v.toFixed(6)).join());
    return [h.userData.pieceIndex, h.userData.hullVertices, seen.size];
})"""


@pytest.mark.parametrize("mode", ["hull", "decompose"])
def test_collision_hulls_from_scene_glb_drawn_as_wireframe(
    page: Any, service_url: str, tmp_path: Path, artifacts: Path, mode: str
) -> None:
    """The hulls the engine writes into scene.glb (KHR_physics_rigid_bodies colliders whose
    geometry node is in no scene; a decomposed piece has one collider child per hull) are read
    from the GLB and drawn over the pieces: as many as the manifest lists, with its vertex counts."""
    import trimesh

    mesh = tmp_path / "torus.glb"
    mesh.write_bytes(trimesh.creation.torus(major_radius=1, minor_radius=0.3).export(file_type="glb"))
    open_with_mesh(page, service_url, mesh)
    page.get_by_label("Pieces", exact=True).fill("3")
    page.get_by_label("Shape", exact=True).select_option(mode)
    page.get_by_role("button", name="Fracture").click()
    expect(page.locator("body")).to_have_attribute("data-state", "succeeded", timeout=JOB_TIMEOUT_MS)
    expect(page.locator("body")).to_have_attribute("data-scene", "shown")
    manifest = page.evaluate("window.fracture.manifest")
    hulls = [(i, h["vertices"]) for i, p in enumerate(manifest["pieces"]) for h in p["collision"]["hulls"]]
    if mode == "decompose":
        assert len(hulls) > len(manifest["pieces"]), "the torus's pieces were not decomposed"
    expect(page.locator("#hulls-note")).to_have_text(f"{len(hulls)} collision hulls in scene.glb.")
    toggle = page.get_by_label("Collision shapes")
    expect(toggle).to_be_enabled()
    wires = page.evaluate(WIRES)
    assert sorted((piece, n) for piece, n, _ in wires) == sorted(hulls)
    assert all(0.9 * n <= drawn <= n for _, n, drawn in wires), wires
    page.get_by_label("Explode", exact=True).fill("60")
    page.wait_for_timeout(300)
    plain = page.locator("#view").screenshot()
    toggle.check()
    page.wait_for_timeout(300)
    wired = page.locator("#view").screenshot()
    page.screenshot(path=str(artifacts / f"hulls-{mode}.png"))
    assert image_difference(plain, wired) > 0.005, "the hull wireframes are not drawn"
    # nothing draws the hull meshes as solids: only the wireframe shows them
    assert page.evaluate("window.fracture.viewer.hulls.every((h) => h.isLineSegments)")
    toggle.uncheck()
    page.wait_for_timeout(300)
    assert image_difference(plain, page.locator("#view").screenshot()) < 0.002


def test_no_collision_shapes_says_so(page: Any, service_url: str, sphere: Path) -> None:
    open_with_mesh(page, service_url, sphere)
    page.get_by_label("Pieces", exact=True).fill("3")
    page.get_by_label("Shape", exact=True).select_option("none")
    expect(page.get_by_label("Max Vertices", exact=True)).to_be_hidden()
    with page.expect_response(lambda r: r.request.method == "POST" and r.url.endswith("/v1/fractures")) as posted:
        page.get_by_role("button", name="Fracture").click()
    assert request_options(posted.value.request)["collision"]["mode"] == "none"
    expect(page.locator("body")).to_have_attribute("data-scene", "shown", timeout=JOB_TIMEOUT_MS)
    expect(page.locator("#hulls-note")).to_have_text("No collision shapes: the collision option is “none”.")
    expect(page.get_by_label("Collision shapes")).to_be_disabled()


LEVELLED_SCENE = """async ([nested]) => {
  const THREE = await import('three');
  const root = new THREE.Group();
  const box = (name, size, x) => {
    const m = new THREE.Mesh(new THREE.BoxGeometry(size, size, size), new THREE.MeshStandardMaterial());
    m.name = name; m.position.set(x, 0, 0); return m;
  };
  // two level-1 pieces at x = -1 and +1, each with two level-2 pieces beside its centre
  const a = box('piece_0000', 1, -1), b = box('piece_0001', 1, 1);
  const kids = [box('piece_0002', 0.4, -1.25), box('piece_0003', 0.4, -0.75), box('piece_0004', 0.4, 0.75),
                box('piece_0005', 0.4, 1.25)];
  root.add(a, b);
  kids.forEach((k, i) => {
    const parent = i < 2 ? a : b;
    if (nested) { k.position.x -= parent.position.x; parent.add(k); } else root.add(k);
  });
  const manifest = [{ id: 0, level: 1, parent: null }, { id: 1, level: 1, parent: null },
    { id: 2, level: 2, parent: 0 }, { id: 3, level: 2, parent: 0 }, { id: 4, level: 2, parent: 1 },
    { id: 5, level: 2, parent: 1 }];
  const v = window.fracture.viewer;
  v.showPieces(root, manifest);
  const x = () => v.pieces.map((p) => { p.node.updateWorldMatrix(true, false);
    return new THREE.Vector3().setFromMatrixPosition(p.node.matrixWorld).x; });
  const drawn = () => v.pieces.map((p) => p.materials.every((m) => m.visible));
  const out = { levels: v.levels, shown: v.shownLevel, drawn: drawn(), rest: x() };
  v.setLevelExplode(1, 1); out.one = x();
  v.setLevelExplode(2, 1); out.both = x();
  v.setLevelExplode(1, 0); out.two = x();
  v.showLevel(1); out.drawnOne = drawn();
  return out;
}"""


def test_a_fracture_with_levels_shows_each_level_and_explodes_it(
    page: Any, service_url: str, sphere: Path, artifacts: Path
) -> None:
    """End to end: a job with a second level (the engine writes level, parent and children in the
    manifest and nests the pieces in scene.glb): the page offers the levels, draws the deepest,
    and its level-2 slider moves level-2 pieces apart within their parents."""
    open_with_mesh(page, service_url, sphere)
    page.get_by_label("Pieces", exact=True).fill("3")
    page.get_by_role("button", name="Add a level").click()
    page.get_by_label("Level 2: pieces in each piece").fill("2")
    page.get_by_role("button", name="Fracture").click()
    expect(page.locator("body")).to_have_attribute("data-state", "succeeded", timeout=JOB_TIMEOUT_MS)
    expect(page.locator("body")).to_have_attribute("data-scene", "shown")
    manifest = page.evaluate("window.fracture.manifest")
    levels = sorted({p["level"] for p in manifest["pieces"]})
    assert levels == [1, 2], levels
    assert all(p["parent"] is not None for p in manifest["pieces"] if p["level"] == 2)
    expect(page.locator("#level-controls")).to_be_visible()
    expect(page.locator("#show-level option")).to_have_count(2)
    expect(page.locator("#show-level")).to_have_value("2")
    assert page.evaluate("window.fracture.viewer.levels") == 2
    # the level-2 slider moves the level-2 pieces (and only them)
    positions = """() => window.fracture.viewer.pieces.map((p) => { p.node.updateWorldMatrix(true, false);
        return [p.level ?? null, p.node.matrixWorld.elements[12], p.node.matrixWorld.elements[13],
                p.node.matrixWorld.elements[14]]; })"""
    before = page.evaluate(positions)
    page.get_by_label("Explode level 2").fill("100")
    page.get_by_label("Explode level 2").dispatch_event("input")
    page.wait_for_timeout(200)
    after = page.evaluate(positions)
    moved = [not np.allclose(b[1:], a[1:]) for b, a in zip(before, after, strict=True)]
    level_of = [p["level"] for p in manifest["pieces"]]
    assert len(moved) == len(level_of)
    assert any(m for m, lv in zip(moved, level_of, strict=True) if lv == 2), "the level-2 slider moved nothing"
    assert not any(m for m, lv in zip(moved, level_of, strict=True) if lv == 1), "it moved level-1 pieces"
    page.screenshot(path=str(artifacts / "levels-end-to-end.png"))
    # drawing level 1 shows the level-1 pieces only
    page.get_by_label("Show level").select_option("1")
    drawn = page.evaluate("window.fracture.viewer.pieces.map((p) => p.materials.every((m) => m.visible))")
    n1 = sum(1 for p in manifest["pieces"] if p["level"] == 1)
    assert sum(drawn) == n1, (drawn, n1)


@pytest.mark.parametrize("nested", [True, False], ids=["nested", "flat"])
def test_viewer_explodes_each_level(page: Any, service_url: str, nested: bool) -> None:
    """The viewer's explode per level, on a two-level scene built in the page: level-1 pieces move
    from the whole's centre and take their children along; level-2 pieces move from their
    parent's centre; whether scene.glb nests children under parents (as the engine will write
    levels) or not. The engine's levels are not there yet, so this drives the viewer directly."""
    page.goto(service_url + "/")
    expect(page.locator("body")).to_have_attribute("data-three", "loaded")
    out = page.evaluate(LEVELLED_SCENE, [nested])
    assert out["levels"] == 2 and out["shown"] == 2
    assert out["drawn"] == [False, False, True, True, True, True]  # the deepest level is drawn
    assert out["drawnOne"] == [True, True, False, False, False, False]
    rest = np.array(out["rest"])
    np.testing.assert_allclose(rest, [-1, 1, -1.25, -0.75, 0.75, 1.25], atol=1e-9)
    scale = 1.2  # viewer.js EXPLODE_SCALE
    # level 1 at 100 %: each level-1 piece moves by its offset from the centre, children with it
    moved1 = np.array([-1, 1, -1, -1, 1, 1]) * scale
    np.testing.assert_allclose(np.array(out["one"]) - rest, moved1, atol=1e-9)
    # level 2 too: each child moves away from its parent's centre as well
    moved2 = np.array([0, 0, -0.25, 0.25, -0.25, 0.25]) * scale
    np.testing.assert_allclose(np.array(out["both"]) - rest, moved1 + moved2, atol=1e-9)
    np.testing.assert_allclose(np.array(out["two"]) - rest, moved2, atol=1e-9)


def test_a_pattern_saved_with_the_noise_on_keeps_it(page: Any, service_url: str, sphere: Path) -> None:
    open_with_mesh(page, service_url, sphere)
    page.get_by_role("radio", name="Explicit").check()
    page.locator("#points").fill("\n".join(" ".join(str(x) for x in p) for p in EXPLICIT[:3]))
    page.get_by_label("Noisy cracks", exact=True).check()
    page.get_by_label("Amplitude", exact=True).fill("0.04")
    page.get_by_role("button", name="Save as pattern…").click()
    keep = page.get_by_label("Save the noisy cracks with it")
    expect(keep).to_be_checked()
    with page.expect_response(lambda r: r.request.method == "POST" and r.url.endswith("/v1/patterns")) as saved:
        page.get_by_role("button", name="Save pattern").click()
    assert saved.value.status in (200, 201), saved.value.text()
    stored = httpx.get(f"{service_url}/v1/patterns/{saved.value.json()['id']}").json()
    assert stored["noise"] == {"amplitude": 0.04, "frequency": 1.0, "octaves": 3, "detail": 16}
    # without it: another pattern (the id covers the noise)
    page.get_by_role("button", name="Save as pattern…").click()
    keep.uncheck()
    with page.expect_response(lambda r: r.request.method == "POST" and r.url.endswith("/v1/patterns")) as plain:
        page.get_by_role("button", name="Save pattern").click()
    assert "noise" not in json.loads(plain.value.request.post_data or "{}")
    assert plain.value.json()["id"] != saved.value.json()["id"]


def test_parametric_patterns_preview_what_the_engine_makes(
    page: Any, service_url: str, sphere: Path, artifacts: Path
) -> None:
    """radial's sites and slice's faces come from the engine's generators with the page's params
    and the job's seed; the job then cuts there. A brick size the engine refuses for this mesh is
    shown at the size field before anything is submitted."""
    from fracture.options import FractureOptions, RadialParams
    from fracture.patterns import PATTERNS
    from fracture.sites import pattern_tiling, place

    open_with_mesh(page, service_url, sphere)
    page.get_by_label("Seed", exact=True).fill("5")
    page.get_by_role("radio", name="Pattern").check()
    page.get_by_role("combobox", name="Pattern").select_option("radial")
    page.get_by_label("Rays", exact=True).fill("6")
    page.get_by_label("Rings", exact=True).fill("3")
    expect(page.locator("#pattern-preview-status")).to_contain_text("Preview: 19 sites")
    page.get_by_label("Scale", exact=True).fill("0.9")
    page.locator("#prot-x").fill("90")
    page.wait_for_timeout(400)
    with page.expect_response(lambda r: r.request.method == "POST" and r.url.endswith("/v1/fractures")) as posted:
        page.get_by_role("button", name="Fracture").click()
    sent = request_options(posted.value.request)["sites"]
    assert sent["params"]["rays"] == 6 and sent["params"]["rings"] == 3
    unit = PATTERNS["radial"].generate(RadialParams(**sent["params"]), np.random.default_rng(5))
    engine = place(unit, sent["point"], sent["scale"], sent["rotation"])
    previewed = np.array(page.evaluate("window.fracture.preview.sites"))
    np.testing.assert_allclose(previewed, engine, atol=1e-9)
    expect(page.locator("body")).to_have_attribute("data-state", "succeeded", timeout=JOB_TIMEOUT_MS)
    cut = np.array([p["site"] for p in page.evaluate("window.fracture.manifest")["pieces"]])
    assert np.linalg.norm(cut[:, None, :] - previewed[None], axis=2).min(axis=1).max() < 1e-9

    # slice: the faces between its cells over the model's box, as the engine builds them
    page.get_by_role("combobox", name="Pattern").select_option("slice")
    page.locator("#f-sites-params-counts").fill("3")
    page.locator("#f-sites-params-counts-1").fill("2")
    page.locator("#f-sites-params-counts-2").fill("1")
    status = page.locator("#pattern-preview-status")
    expect(status).to_contain_text("cut faces")
    expect(page.get_by_role("button", name="Show pieces")).to_be_visible()  # back on the model, for the preview
    page.wait_for_timeout(400)
    page.locator("#view").screenshot(path=str(artifacts / "slice-preview.png"))
    preview = page.evaluate("window.fracture.preview")
    box = page.evaluate("(b => [b.min.toArray(), b.max.toArray()])(window.fracture.viewer.sourceBox)")
    options = FractureOptions.model_validate(
        {"seed": 5, "sites": {**sent, "name": "slice", "params": {"counts": [3, 2, 1]}}}
    )
    tiling = pattern_tiling(options, np.array(box[0]), np.array(box[1]), np.zeros(3))
    inner = [f for f in tiling.faces if f is not None and f.b >= 0]  # faces between two cells
    assert preview["cells"] == len(tiling.cells) and preview["sites"] == []
    assert len(preview["polygons"]) == len(inner) > 0
    np.testing.assert_allclose(
        sorted(np.mean(p, axis=0).round(9).tolist() for p in preview["polygons"]),
        sorted(np.mean([tiling.points[v] for v in f.ring], axis=0).round(9).tolist() for f in inner),
        atol=1e-9,
    )

    # brick: bricks this small over this mesh are refused by the engine, at the size field
    page.get_by_role("combobox", name="Pattern").select_option("brick")
    for i, v in enumerate(("0.01", "0.01", "0.01")):
        page.locator("#f-sites-params-size" + (f"-{i}" if i else "")).fill(v)
    error = page.locator('[data-field="sites.params.size"] .field-error')
    expect(error).to_contain_text("Bricks this small")
    expect(status).to_contain_text("parameters need fixing")
    page.locator("#f-sites-params-size").fill("0.5")
    page.locator("#f-sites-params-size-1").fill("0.25")
    page.locator("#f-sites-params-size-2").fill("2")
    expect(status).to_contain_text("cut faces")
    expect(error).to_be_hidden()


def test_viewer_reads_omi_hulls(page: Any, service_url: str) -> None:
    """The OMI_physics_body + OMI_physics_shape hulls (output.physics "omi", which the page does
    not ask for itself) of a GLB the engine wrote: the viewer finds as many as the manifest lists."""
    import base64

    import trimesh

    import fracture

    torus = trimesh.creation.torus(major_radius=1, minor_radius=0.3).export(file_type="glb")
    result = fracture.fracture(torus, {"pieces": 3, "output": {"physics": "omi"}})
    hulls = sorted((i, h["vertices"]) for i, p in enumerate(result.manifest["pieces"]) for h in p["collision"]["hulls"])
    page.goto(service_url + "/")
    expect(page.locator("body")).to_have_attribute("data-three", "loaded")
    wires = page.evaluate(
        """async ([b64, pieces]) => {
            const bytes = Uint8Array.from(atob(b64), (c) => c.charCodeAt(0));
            const gltf = await new window.fracture.three.GLTFLoader().parseAsync(bytes.buffer, '');
            const v = window.fracture.viewer;
            v.showPieces(gltf.scene, pieces);
            await v.showHulls(gltf);
            return v.hulls.map((h) => [h.userData.pieceIndex, h.userData.hullVertices]);
        }""",
        [base64.b64encode(result.scene_glb or b"").decode(), result.manifest["pieces"]],
    )
    assert hulls and sorted(tuple(w) for w in wires) == hulls
