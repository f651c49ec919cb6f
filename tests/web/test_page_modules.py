"""The page's modules without a browser: syntax (node --check), local-only references, and the
pure parts (problem messages, closedness check) run under Node against the committed three.js
(``service/web/vendor/``, resolved as the page's import map does)."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest

WEB = Path(__file__).resolve().parents[2] / "service" / "web"
MODULES = sorted(WEB.glob("*.js"))
NODE = shutil.which("node")
#: what a module imports: ``import ... 'x'``, ``export ... from 'x'`` and ``import('x')``
IMPORTS = re.compile(
    r"""^\s*(?:import\b[^'"]*|export\b[^'"]*\bfrom\s*)['"]([^'"]+)['"]|\bimport\(\s*['"]([^'"]+)['"]\s*\)""", re.M
)
#: a Node resolve hook doing what index.html's import map does for the browser
IMPORT_MAP_HOOK = """
export async function resolve(spec, context, next) {
  const vendor = process.env.FRACTURE_VENDOR_URL;
  if (spec === 'three') return { url: new URL('three.module.js', vendor).href, shortCircuit: true };
  if (spec.startsWith('three/addons/')) {
    return { url: new URL(`addons/${spec.slice(13)}`, vendor).href, shortCircuit: true };
  }
  return next(spec, context);
}
"""


def test_index_references_only_local_files() -> None:
    html = (WEB / "index.html").read_text()
    refs = re.findall(r'(?:src|href)="([^"#]+)"', html)
    refs += re.findall(r'"(/static/[^"]+)"', html)  # the import map
    assert refs
    for ref in refs:
        assert not re.match(r"^(https?:)?//", ref), f"index.html fetches from elsewhere: {ref}"
    for ref in refs:
        if ref.startswith("/static/") and not ref.startswith("/static/vendor/"):
            assert (WEB / ref.removeprefix("/static/")).is_file(), ref


def test_modules_import_only_the_import_map_and_local_files() -> None:
    seen = set()
    for path in MODULES:
        for static, dynamic in IMPORTS.findall(path.read_text()):
            spec = static or dynamic
            seen.add(spec)
            if spec.startswith("./"):
                assert (WEB / spec).is_file(), f"{path.name}: {spec}"
            else:
                assert spec == "three" or spec.startswith("three/addons/"), f"{path.name}: {spec}"
                if spec.startswith("three/addons/"):
                    target = WEB / "vendor" / "addons" / spec.removeprefix("three/addons/")
                    assert target.is_file(), f"{path.name} imports {spec}, which install.sh does not vendor"
    assert {"three", "./view3d.js", "./api.js"} <= seen, seen


def test_app_loads_three_only_through_view3d() -> None:
    """app.js and what it imports statically need no three.js: the page works without its 3D view."""
    static: set[str] = set()
    todo = ["app.js"]
    while todo:
        name = todo.pop()
        for spec, dynamic in IMPORTS.findall((WEB / name).read_text()):
            if dynamic or not spec:
                continue
            assert not spec.startswith("three"), f"{name} imports {spec} statically"
            if spec.removeprefix("./") not in static:
                static.add(spec.removeprefix("./"))
                todo.append(spec.removeprefix("./"))
    assert "view3d.js" not in static and "viewer.js" not in static, static
    assert "./view3d.js" in [d for _, d in IMPORTS.findall((WEB / "app.js").read_text())]


@pytest.fixture(scope="module")
def node_import_map(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A module that registers IMPORT_MAP_HOOK, for ``node --import``."""
    folder = tmp_path_factory.mktemp("node-hooks")
    (folder / "hooks.mjs").write_text(IMPORT_MAP_HOOK)
    register = folder / "register.mjs"
    register.write_text(
        f"import {{ register }} from 'node:module';\nregister({json.dumps((folder / 'hooks.mjs').as_uri())});\n"
    )
    return register


def _node(script: str, register: Path) -> str:
    if NODE is None:
        pytest.skip("node is not installed")
    env: dict[str, Any] = {"PATH": str(Path(NODE).parent), "FRACTURE_VENDOR_URL": (WEB / "vendor").as_uri() + "/"}
    out = subprocess.run(
        [NODE, "--import", register.as_uri(), "--input-type=module", "-e", script],
        cwd=WEB,
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
    )
    assert out.returncode == 0, out.stderr
    return out.stdout


@pytest.mark.parametrize("path", MODULES, ids=[p.name for p in MODULES])
def test_module_syntax(path: Path) -> None:
    if NODE is None:
        pytest.skip("node is not installed")
    out = subprocess.run([NODE, "--check", str(path)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr


def test_problem_messages(node_import_map: Path) -> None:
    cases = {
        "closed": {"code": "mesh-not-closed", "detail": "mesh is not closed", "holes": 3, "boundary_edges": 412},
        "type_only": {"type": "/problems/mesh-not-closed", "details": {"holes": 1, "boundary_edges": 3}},
        "too_large": {"code": "too-large", "triangles": 3000000, "limit": 2000000},
        "options": {
            "code": "invalid-options",
            "errors": [
                {"field": "sites.impact.radius", "message": "must be > 0"},
                {"field": "simplify.ratio", "message": "too big"},
            ],
        },
        # the service's real body (429 + Retry-After); 503 is what services before it sent
        "queue": {"code": "queue-full", "status": 429, "detail": "the queue is full (1 jobs waiting); retry later"},
        "queue_503": {"code": "queue-full", "status": 503, "detail": "the queue is full (1 jobs waiting); retry later"},
        "bare_401": {"status": 401},
        "bare_429": {"status": 429},
        "unknown": {"status": 500, "title": "Internal Server Error", "detail": "boom"},
        # the service's real bodies (detail repeats what the page builds from the fields)
        "options_detail": {
            "code": "invalid-options",
            "detail": "invalid options: pieces: Input should be less than or equal to 1000",
            "errors": [{"field": "pieces", "message": "Input should be less than or equal to 1000"}],
        },
        "top_field": {
            "code": "invalid-options",
            "field": "sites.point",
            "detail": "sites.point: the impact sphere does not reach inside the mesh",
        },
        "too_large_detail": {
            "code": "too-large",
            "triangles": 4212,
            "limit": 1000,
            "detail": "mesh has 4212 triangles; the limit is 1000",
        },
        "draco": {
            "code": "unsupported-feature",
            "extension": "KHR_draco_mesh_compression",
            "detail": "this file uses Draco-compressed geometry (KHR_draco_mesh_compression)",
        },
        "unreadable": {"code": "unreadable-file", "detail": "accessor 0 reads past the end of buffer view 1"},
        # service/jobs/worker.py's error for a worker over FRACTURE_WORKER_MAX_MEMORY_MB
        "oom": {
            "type": "/problems/out-of-memory",
            "code": "out-of-memory",
            "status": 500,
            "memory_limit_mb": 1024,
            "detail": "the job needed more memory than a worker may use (1024 MiB, FRACTURE_WORKER_MAX_MEMORY_MB): "
            "try fewer pieces or a smaller mesh",
        },
        "oom_no_limit": {"code": "out-of-memory", "status": 500, "detail": "the job ran out of memory"},
    }
    script = (
        "import { describeProblem, fieldKey } from './errors.js';\n"
        f"const cases = {json.dumps(cases)};\n"
        "const out = {};\n"
        "for (const [k, p] of Object.entries(cases)) out[k] = describeProblem(p, { status: p.status, retryAfter: k.startsWith('queue') ? 12 : null, mode: 'impact' });\n"  # noqa: E501
        "out.pattern_point = fieldKey('sites.pattern.point.1', 'pattern');\n"
        "console.log(JSON.stringify(out));\n"
    )
    out = json.loads(_node(script, node_import_map))
    assert out["closed"]["target"] == "file" and out["closed"]["action"] == "repair"
    assert "3 holes" in out["closed"]["message"] and "412 open edges" in out["closed"]["message"]
    assert "Repair" in out["closed"]["message"]
    assert "1 hole (3 open edges)" in out["type_only"]["message"]
    assert "3,000,000 triangles" in out["too_large"]["message"] and "2,000,000" in out["too_large"]["message"]
    assert out["options"]["target"] == "options"
    assert [f["field"] for f in out["options"]["fields"]] == ["sites.radius", "simplify"]
    assert out["queue"]["target"] == "submit" and "12 seconds" in out["queue"]["message"]
    assert out["queue"]["title"] == "The server is busy" and "queue is full" in out["queue"]["message"]
    assert out["queue_503"] == out["queue"]
    assert out["bare_401"]["target"] == "auth"
    assert out["bare_429"]["target"] == "submit"
    assert out["unknown"]["message"] == "boom"
    assert out["pattern_point"] == "sites.pattern-point"
    # No "Server: …" line that says the message again (the old "Server: invalid options …").
    for key in ("closed", "options", "options_detail", "top_field", "too_large_detail", "draco", "queue", "queue_503"):
        assert out[key]["detail"] == "", (key, out[key])
    assert out["top_field"]["fields"] == [
        {"field": "sites.point", "path": "sites.point", "message": "the impact sphere does not reach inside the mesh"}
    ]
    assert "Draco mesh compression (KHR_draco_mesh_compression)" in out["draco"]["message"]
    # where the page's sentence is generic, the server's specifics stay
    assert out["unreadable"]["detail"] == "accessor 0 reads past the end of buffer view 1"
    # out of memory: what happened and what to try, the limit once (no repeated server sentence)
    oom = out["oom"]
    assert oom["target"] == "job" and oom["title"] == "Out of memory" and oom["detail"] == ""
    assert "1,024 MiB" in oom["message"] and "fewer pieces" in oom["message"]
    assert "smaller" in oom["message"] and "raise the limit" in oom["message"]
    assert "fewer pieces" in out["oom_no_limit"]["message"] and "MiB" not in out["oom_no_limit"]["message"]


#: codes the page deliberately leaves to the server's own sentence (bugs, malformed requests)
GENERIC_CODES = {
    "invalid-input",
    "invalid-mesh",
    "fracture-error",
    "invalid-request",
    "method-not-allowed",
    "internal-error",
}


def test_every_problem_code_has_its_own_message(node_import_map: Path) -> None:
    """Each code the service can answer (service/problems.py) gets the page's own message."""
    from service.problems import STATUS_BY_CODE

    cases = {
        code: {"code": code, "status": status, "title": "SERVER TITLE", "detail": "server detail"}
        for code, (status, _title) in STATUS_BY_CODE.items()
    }
    script = (
        "import { describeProblem } from './errors.js';\n"
        f"const cases = {json.dumps(cases)};\n"
        "const out = {};\n"
        "for (const [k, p] of Object.entries(cases)) out[k] = describeProblem(p, { status: p.status });\n"
        "console.log(JSON.stringify(out));\n"
    )
    out = json.loads(_node(script, node_import_map))
    generic = {code for code, d in out.items() if d["message"] == "server detail"}
    assert generic == GENERIC_CODES, "codes without a message of their own in service/web/errors.js"
    for code, d in out.items():
        assert d["code"] == code and d["message"], (code, d)
        if code not in GENERIC_CODES:
            assert d["title"] != "SERVER TITLE", (code, d)


def test_closedness_check(node_import_map: Path) -> None:
    script = """
import { BoxGeometry, BufferGeometry, Float32BufferAttribute, Group, Mesh } from 'three';
import { analyseObject } from './meshcheck.js';
const box = () => new Mesh(new BoxGeometry(1, 2, 3));
const open = new Mesh(new BoxGeometry(1, 2, 3));
open.geometry.setIndex(Array.from(open.geometry.index.array).slice(3));   // one triangle removed
const two = new Group(); const a = box(); const b = box(); b.position.set(5, 0, 0); two.add(a, b);
const strip = new Mesh(new BufferGeometry().setAttribute('position', new Float32BufferAttribute(
  [0,0,0, 1,0,0, 0,1,0, 1,0,0, 1,1,0, 0,1,0], 3)));                       // a flat square: 1 hole, 4 edges
const r = {};
for (const [k, o] of Object.entries({ box: box(), open, two, strip })) {
  const x = analyseObject(o); delete x.box; x.openEdgeSegments = x.openEdgeSegments.length; r[k] = x;
}
console.log(JSON.stringify(r));
"""
    r = json.loads(_node(script, node_import_map))
    assert r["box"] == {
        "triangles": 12,
        "vertices": 8,
        "boundaryEdges": 0,
        "holes": 0,
        "nonManifoldEdges": 0,
        "meshes": 1,
        "closed": True,
        "openEdgeSegments": 0,
    }
    assert r["open"]["closed"] is False and r["open"]["holes"] == 1 and r["open"]["boundaryEdges"] == 3
    assert r["open"]["openEdgeSegments"] == 3 * 2 * 3
    assert r["two"]["closed"] is True and r["two"]["triangles"] == 24 and r["two"]["vertices"] == 16
    assert r["strip"]["holes"] == 1 and r["strip"]["boundaryEdges"] == 4


def test_builtin_fallback_is_the_engines(node_import_map: Path) -> None:
    """options.js's BUILTIN (used when a service has no GET /v1/options) is the engine's model."""
    from fracture import options as engine

    script = (
        "import { BUILTIN, OptionSchema, bounds, checkNumber } from './options.js';\n"
        f"const schema = new OptionSchema({json.dumps(engine.FractureOptions.model_json_schema())});\n"
        "const b = (m, k) => bounds(schema.prop(m, k));\n"
        "console.log(JSON.stringify({ builtin: BUILTIN,\n"
        "  pieces: b('FractureOptions', 'pieces'), density: b('FractureOptions', 'density'),\n"
        "  volume: b('FractureOptions', 'min_piece_volume'), rays: b('RadialParams', 'rays'),\n"
        "  size: b('BrickParams', 'size'), noise: schema.refOf('FractureOptions', 'noise'),\n"
        "  nullable: schema.prop('FractureOptions', 'noise').nullable,\n"
        "  checks: [checkNumber(1, b('FractureOptions', 'min_piece_volume')),\n"
        "           checkNumber(2.5, b('FractureOptions', 'pieces')),\n"
        "           checkNumber(1001, b('FractureOptions', 'pieces')),\n"
        "           checkNumber(16, b('FractureOptions', 'pieces'))] }));\n"
    )
    out = json.loads(_node(script, node_import_map))
    defaults = engine.FractureOptions().model_dump(mode="json")
    builtin = out["builtin"]
    assert builtin["defaults"] == {k: defaults[k] for k in builtin["defaults"]}
    assert builtin["limits"]["max_pieces"] == engine.MAX_PIECES
    assert builtin["limits"]["max_levels"] == engine.MAX_LEVELS
    assert out["pieces"] == {"integer": True, "min": 2, "max": engine.MAX_PIECES}
    assert out["density"] == {"integer": False, "min": 0, "minExclusive": True}
    assert out["volume"] == {"integer": False, "min": 0, "max": 1, "maxExclusive": True}
    assert out["rays"]["integer"] is True and out["rays"]["min"] == 3
    assert out["size"] == {"integer": False}  # an array's bounds are its items'
    assert out["noise"] == "NoiseOptions" and out["nullable"] is True
    assert out["checks"] == ["Must be less than 1.", "Enter a whole number.", "Must be at most 1000.", ""]


def test_placement_is_the_engines(node_import_map: Path) -> None:
    """placement.js places sites as fracture.sites.place does, its Euler angles are three.js's,
    and a saved pattern's unit frame gives the sites back when placed at its origin and scale."""
    import numpy as np

    from fracture.patterns import PATTERNS
    from fracture.sites import place

    rng = np.random.default_rng(5)
    cases = []
    for name in sorted(PATTERNS):
        q = rng.normal(size=4)
        cases.append(
            {
                "points": PATTERNS[name].points.tolist(),
                "point": rng.normal(size=3).tolist(),
                "scale": float(rng.uniform(0.1, 3)),
                "rotation": (q * rng.uniform(0.5, 2)).tolist(),  # not normalised: place() normalises
            }
        )
    degrees = rng.uniform(-180, 180, size=(6, 3)).tolist()
    world = rng.normal(size=(12, 3)).tolist()
    script = (
        "import { Euler, Quaternion } from 'three';\n"
        "import { place, quaternionFromDegrees, toPatternFrame } from './placement.js';\n"
        f"const cases = {json.dumps(cases)};\n"
        f"const degrees = {json.dumps(degrees)}; const world = {json.dumps(world)};\n"
        "const placed = cases.map((c) => place(c.points, c.point, c.scale, c.rotation));\n"
        "const ours = degrees.map((d) => quaternionFromDegrees(d));\n"
        "const rad = (d) => d.map((x) => (x * Math.PI) / 180);\n"
        "const three = degrees.map((d) => new Quaternion().setFromEuler(new Euler(...rad(d), 'XYZ')).toArray());\n"
        "const frame = toPatternFrame(world);\n"
        "const back = place(frame.sites, frame.origin, frame.scale, [0, 0, 0, 1]);\n"
        "console.log(JSON.stringify({ placed, ours, three, frame, back }));\n"
    )
    out = json.loads(_node(script, node_import_map))
    for case, got in zip(cases, out["placed"], strict=True):
        want = place(np.asarray(case["points"]), case["point"], case["scale"], case["rotation"])
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    np.testing.assert_allclose(out["ours"], out["three"], atol=1e-12)
    np.testing.assert_allclose(out["back"], world, atol=1e-12)
    radii = np.linalg.norm(out["frame"]["sites"], axis=1)
    assert radii.max() == pytest.approx(1.0) and np.all(radii <= 1 + 1e-12)


def test_field_keys_of_round_2_options(node_import_map: Path) -> None:
    """The service's error locations map to the fields the page makes for them."""
    paths = {
        "sites.pattern.params.rays": "sites.params.rays",
        "sites.pattern.params.size.1": "sites.params.size",
        "levels.1.pieces": "levels.1.pieces",
        "levels.0.sites.impact.radius": "levels.0.sites",
        "levels": "levels",
        "noise.amplitude": "noise.amplitude",
        "collision.max_vertices": "collision.max_vertices",
        "sites.impact.radius": "sites.radius",
        "sites.explicit.points.3.1": "sites.points",
        "simplify.ratio": "simplify",
    }
    script = (
        "import { fieldKey } from './errors.js';\n"
        f"const paths = {json.dumps(list(paths))};\n"
        "console.log(JSON.stringify(paths.map((p) => fieldKey(p, 'impact'))));\n"
    )
    assert json.loads(_node(script, node_import_map)) == list(paths.values())
