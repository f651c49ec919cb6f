"""Physics-ready glTF: every piece's mass, centre of mass and principal inertia and its collider in
``KHR_physics_rigid_bodies`` or ``OMI_physics_body`` + ``OMI_physics_shape``, hull meshes that
nothing draws, bonds as fixed joints, self-contained piece GLBs, the Khronos validator on all of
them; and a real physics engine (pybullet) that loads the pieces from scene.glb alone."""

from __future__ import annotations

import io
import json
import shutil
import subprocess
import zipfile
from pathlib import Path

import numpy as np
import pytest
from engine_util import VALIDATOR, VALIDATOR_MODULES, generated, glb_parts, khronos, unzip_result
from physics_util import Body, bodies, drawn_meshes, rotation, scene_nodes

import fracture

NO_PREVIEW = {"preview": False}


def _result(source: object, **options: object) -> fracture.FractureResult:
    return fracture.fracture(source, {"output": NO_PREVIEW, **options})


@pytest.mark.parametrize("physics", ["khr", "omi"])
def test_bodies_carry_mass_and_principal_inertia(physics: str) -> None:
    result = _result(generated("torus").glb, pieces=6, seed=2, output={"preview": False, "physics": physics})
    unz = unzip_result(result.zip_bytes())
    infos = unz.manifest["pieces"]
    found = bodies(unz.files["scene.glb"])
    assert len(found) == len(infos)
    density = unz.manifest["density"]
    assert unz.manifest["units"] == {"length": "m", "mass": "kg"} and density == 1000.0
    total = 0.0
    for body, info in zip(found, infos, strict=True):
        motion = body.motion
        if physics == "omi":
            assert motion["type"] == "dynamic"
        assert motion["mass"] == pytest.approx(info["volume"] * density, rel=1e-12) == info["mass"]
        total += motion["mass"]
        # the node sits at the centroid, so the centre of mass is its origin
        assert motion["centerOfMass"] == [0.0, 0.0, 0.0]
        assert np.allclose(body.translation, info["centroid"])
        # R diag(I) Rᵀ is the manifest's tensor
        r = rotation(motion["inertiaOrientation"])
        assert np.allclose(r @ r.T, np.eye(3), atol=1e-12) and np.linalg.det(r) == pytest.approx(1.0)
        tensor = r @ np.diag(motion["inertiaDiagonal"]) @ r.T
        scale = float(np.abs(info["inertia"]).max())
        assert np.allclose(tensor, info["inertia"], atol=1e-9 * scale)
        assert min(motion["inertiaDiagonal"]) > 0
        assert motion["inertiaDiagonal"] == info["principal_moments"]
        assert motion["inertiaOrientation"] == info["principal_axes"]
        assert np.linalg.norm(info["principal_axes"]) == pytest.approx(1.0)
    assert total == pytest.approx(unz.manifest["input"]["volume"] * density, rel=1e-6)


@pytest.mark.parametrize("physics", ["khr", "omi"])
@pytest.mark.parametrize("mode", ["hull", "decompose"])
def test_hulls_are_referenced_not_drawn(physics: str, mode: str) -> None:
    result = _result(
        generated("torus").glb,
        pieces=4,
        seed=1,
        collision={"mode": mode},
        output={"preview": False, "physics": physics},
    )
    for name in ["scene.glb", *(f for f in result.files if f.startswith("pieces/piece_"))]:
        doc, _ = glb_parts(result.files[name])
        hull_meshes = {i for i, m in enumerate(doc["meshes"]) if "_hull_" in m["name"]}
        assert hull_meshes and not hull_meshes & drawn_meshes(result.files[name])
        if physics == "khr":
            assert doc["extensionsUsed"] == ["KHR_physics_rigid_bodies"]
            in_scene = {i for i, _ in scene_nodes(doc)}
            geometry_nodes = {i for i, n in enumerate(doc["nodes"]) if "_hull_" in n["name"]}
            assert geometry_nodes and not geometry_nodes & in_scene
        else:
            assert doc["extensionsUsed"] == ["OMI_physics_body", "OMI_physics_shape"]
            shapes = doc["extensions"]["OMI_physics_shape"]["shapes"]
            assert {s["convex"]["mesh"] for s in shapes} == hull_meshes
        # the piece's drawn triangles are all still there, the hulls on top
        assert sum(len(h[0]) for b in bodies(result.files[name]) for h in b.hulls) > 0


def test_physics_none_writes_no_extension() -> None:
    result = _result(generated("cube").glb, pieces=4, seed=1, output={"preview": False, "physics": "none"})
    for name, data in result.files.items():
        if name.endswith(".glb"):
            doc, _ = glb_parts(data)
            assert "extensionsUsed" not in doc and "extensions" not in doc
            assert all("extensions" not in n for n in doc["nodes"])
            assert not any("_hull_" in m["name"] for m in doc["meshes"])
    # the manifest still says what the colliders are
    assert all(p["collision"]["hulls"] for p in result.manifest["pieces"])


@pytest.mark.parametrize("physics", ["khr", "omi"])
def test_bonds_as_fixed_joints(physics: str) -> None:
    result = _result(
        generated("cube").glb, pieces=6, seed=3, output={"preview": False, "physics": physics, "joints": True}
    )
    infos = result.manifest["pieces"]
    bonds = {(p["id"], n["id"]): n for p in infos for n in p["neighbours"] if p["id"] < n["id"]}
    doc, _ = glb_parts(result.files["scene.glb"])
    placed = dict(scene_nodes(doc))
    body_of = {b.node: i for i, b in enumerate(bodies(result.files["scene.glb"]))}
    seen = set()
    if physics == "khr":
        (joint,) = doc["extensions"]["KHR_physics_rigid_bodies"]["physicsJoints"]
        assert (
            sorted(tuple(lim.get("linearAxes", lim.get("angularAxes"))) for lim in joint["limits"]) == [(0, 1, 2)] * 2
        )
        assert all(lim["min"] == lim["max"] == 0.0 for lim in joint["limits"])
        parent = {c: i for i, n in enumerate(doc["nodes"]) for c in n.get("children", [])}
        for index, node in enumerate(doc["nodes"]):
            spec = node.get("extensions", {}).get("KHR_physics_rigid_bodies", {}).get("joint")
            if spec is None:
                continue
            other = spec["connectedNode"]
            assert spec["joint"] == 0
            a, b = body_of[parent[index]], body_of[parent[other]]
            # both attachment frames at the bond's centroid
            assert np.allclose(placed[index], bonds[(a, b)]["centroid"], atol=1e-9)
            assert np.allclose(placed[other], bonds[(a, b)]["centroid"], atol=1e-9)
            seen.add((a, b))
    else:
        (constraint,) = doc["extensions"]["OMI_physics_joint"]["constraints"]
        assert constraint["linearAxes"] == constraint["angularAxes"] == [0, 1, 2]
        assert constraint["lowerLimit"] == constraint["upperLimit"] == 0.0
        for index, node in enumerate(doc["nodes"]):
            spec = node.get("extensions", {}).get("OMI_physics_joint")
            if spec is None:
                continue
            a, b = body_of[spec["nodeA"]], body_of[spec["nodeB"]]
            assert spec["constraints"] == [0] and index in placed
            assert np.allclose(placed[index], bonds[(a, b)]["centroid"], atol=1e-9)
            seen.add((a, b))
    assert seen == set(bonds) and len(seen) >= len(infos) - 1
    # joints are the scene's: a piece's own GLB has none
    own, _ = glb_parts(result.files[infos[0]["file"]])
    text = json.dumps(own)
    assert "physicsJoints" not in text and "OMI_physics_joint" not in text and '"joint"' not in text


def test_embedded_textures_make_pieces_self_contained() -> None:
    shared = _result(khronos("BoxTextured"), pieces=4, seed=1)
    embedded = _result(khronos("BoxTextured"), pieces=4, seed=1, output={"preview": False, "textures": "embedded"})
    assert any(n.startswith("pieces/texture_") for n in shared.files)
    assert not any(n.startswith("pieces/texture_") for n in embedded.files)
    for p in embedded.manifest["pieces"]:
        doc, binary = glb_parts(embedded.files[p["file"]])
        assert doc["images"] and all("bufferView" in img and "uri" not in img for img in doc["images"])
        view = doc["bufferViews"][doc["images"][0]["bufferView"]]
        data = binary[view["byteOffset"] : view["byteOffset"] + view["byteLength"]]
        (texture,) = [v for k, v in shared.files.items() if k.startswith("pieces/texture_")]
        assert data == texture


# --------------------------------------------------------------------------------------
# The Khronos glTF Validator, for each output.physics
# --------------------------------------------------------------------------------------


@pytest.mark.timeout(600)
@pytest.mark.parametrize(
    "name, options",
    [
        ("cube", {"pieces": 5, "seed": 1, "output": {"joints": True}}),
        ("torus", {"pieces": 4, "seed": 1, "collision": {"mode": "decompose"}, "output": {"joints": True}}),
        ("BoxTextured", {"pieces": 4, "seed": 1, "output": {"textures": "embedded"}}),
        ("Duck", {"pieces": 4, "seed": 2, "collision": {"max_vertices": 8}}),
    ],
)
@pytest.mark.parametrize("physics", ["khr", "omi", "none"])
def test_every_glb_passes_the_validator(name: str, options: dict, physics: str, tmp_path: Path) -> None:
    if shutil.which("node") is None or not VALIDATOR_MODULES.is_dir():
        pytest.skip("node or tests/tools/node_modules/gltf-validator missing (make node-tools)")
    source = generated(name).glb if name in ("cube", "torus") else khronos(name)
    output = {"preview": False, **options.get("output", {}), "physics": physics}
    result = fracture.fracture(source, {**options, "output": output})
    with zipfile.ZipFile(io.BytesIO(result.zip_bytes())) as zf:
        zf.extractall(tmp_path)
    files = sorted(str(p) for p in tmp_path.rglob("*.glb"))
    proc = subprocess.run(["node", str(VALIDATOR), *files], capture_output=True, text=True, timeout=300)
    reports = [json.loads(line) for line in proc.stdout.splitlines() if line.strip()]
    assert len(reports) == len(files), proc.stderr
    bad = [r for r in reports if r["errors"]]
    assert not bad, json.dumps(bad[:3], indent=1)


# --------------------------------------------------------------------------------------
# A real physics engine: pybullet loads every piece from scene.glb alone
# --------------------------------------------------------------------------------------

STEP = 1.0 / 240.0


def _simulate(found: list[Body], folder: Path, *, friction: float = 1.0, inflate: float = 1.0) -> dict[str, float]:
    """Every body on a static ground (the lowest hull point), its mass, centre of mass, principal
    inertia and convex hulls as the glTF gives them. 0.1 s without gravity (only what the start
    pushes apart moves), then 2 s under it. ``inflate`` scales the hulls (a control)."""
    pb = pytest.importorskip("pybullet")
    client = pb.connect(pb.DIRECT)
    try:
        ground_y = min(float((h[0] + b.translation)[:, 1].min()) for b in found for h in b.hulls)
        plane = pb.createCollisionShape(pb.GEOM_PLANE, planeNormal=[0, 1, 0], physicsClientId=client)
        ground = pb.createMultiBody(0, plane, basePosition=[0, ground_y, 0], physicsClientId=client)
        pb.changeDynamics(ground, -1, lateralFriction=friction, physicsClientId=client)
        ids = []
        for k, body in enumerate(found):
            files = []
            for j, (positions, faces) in enumerate(body.hulls):
                path = folder / f"body{k}_hull{j}.obj"
                with path.open("w") as out:
                    out.writelines(f"v {x!r} {y!r} {z!r}\n" for x, y, z in (positions * inflate).tolist())
                    out.writelines(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in faces.tolist())
                files.append(str(path))
            shape = pb.createCollisionShapeArray(
                [pb.GEOM_MESH] * len(files),
                fileNames=files,
                meshScales=[[1, 1, 1]] * len(files),
                physicsClientId=client,
            )
            motion = body.motion
            uid = pb.createMultiBody(
                motion["mass"],
                shape,
                basePosition=body.translation.tolist(),
                baseInertialFramePosition=motion["centerOfMass"],
                baseInertialFrameOrientation=motion["inertiaOrientation"],
                physicsClientId=client,
            )
            pb.changeDynamics(
                uid,
                -1,
                localInertiaDiagonal=motion["inertiaDiagonal"],
                lateralFriction=friction,
                physicsClientId=client,
            )
            ids.append(uid)

        def fastest() -> float:
            return max(float(np.linalg.norm(pb.getBaseVelocity(i, physicsClientId=client)[0])) for i in ids)

        start = 0.0
        for _ in range(24):
            pb.stepSimulation(physicsClientId=client)
            start = max(start, fastest())
        pb.setGravity(0, -9.81, 0, physicsClientId=client)
        speeds = []
        for _ in range(int(2.0 / STEP)):
            pb.stepSimulation(physicsClientId=client)
            speeds.append(fastest())
        return {"start": start, "end": max(speeds[-24:]), "mass": sum(b.motion["mass"] for b in found)}
    finally:
        pb.disconnect(client)


def _flat_torus() -> object:
    import trimesh

    torus = trimesh.creation.torus(major_radius=1.0, minor_radius=0.35, major_sections=48, minor_sections=24)
    torus.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))  # lying on y = min
    return torus


@pytest.mark.timeout(600)
@pytest.mark.parametrize("case", ["convex box", "concave torus, decomposed"])
def test_pybullet_pile_comes_to_rest(case: str, tmp_path: Path) -> None:
    import trimesh

    if case == "convex box":
        mesh = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
        options = {"pieces": 8, "seed": 2}
    else:
        mesh = _flat_torus()
        options = {"pieces": 6, "seed": 1, "collision": {"mode": "decompose", "max_hulls": 6}}
    result = _result(mesh, **options)
    found = bodies(result.files["scene.glb"])  # the glTF alone: no manifest
    assert len(found) == result.manifest["totals"]["pieces"] and all(b.hulls for b in found)
    if case == "convex box":  # pieces = their hulls
        assert all(len(b.hulls) == 1 for b in found)
    else:
        assert max(len(b.hulls) for b in found) > 1
    run = _simulate(found, tmp_path)
    assert run["mass"] == pytest.approx(mesh.volume * 1000.0, rel=1e-6)
    assert run["start"] < 0.25, run  # touching colliders, no interpenetration to push apart
    assert run["end"] < 0.05, run  # at rest after 2 s
    # the same pile with colliders 3 % too large explodes: the start speed measures overlap
    assert _simulate(found, tmp_path, inflate=1.03)["start"] > 0.5
