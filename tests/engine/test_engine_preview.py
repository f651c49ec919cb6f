"""The exploded-view preview: every triangle drawn, nearest in front, at any triangle count.

(Triangles over a few pixels are still ordered among themselves by mean depth, as a painter
would; what is checked here is what the depth buffer guarantees.)"""

from __future__ import annotations

import io

import numpy as np
import pytest
import trimesh
from PIL import Image

from fracture.preview import BACKGROUND, render_exploded

RED, BLUE = np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 0.0, 1.0]])


def _image(parts: list[tuple[np.ndarray, np.ndarray]], size: tuple[int, int] = (200, 200)) -> np.ndarray:
    png = render_exploded([(t, c, np.zeros(len(t))) for t, c in parts], [np.zeros(3)] * len(parts), size)
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)


def _to_world(camera: np.ndarray) -> np.ndarray:
    """Points given in the preview camera's frame (x right, y up, +z towards the viewer) in world space."""
    yaw, pitch = np.radians(35.0), np.radians(-25.0)  # the camera of fracture.preview
    ry = np.array([[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0], [-np.sin(yaw), 0, np.cos(yaw)]])
    rx = np.array([[1, 0, 0], [0, np.cos(pitch), -np.sin(pitch)], [0, np.sin(pitch), np.cos(pitch)]])
    return np.asarray(camera @ (rx @ ry))  # the inverse of a rotation is its transpose


def _square(z: float, half: float, splits: int = 1) -> np.ndarray:
    """A square facing the camera at depth z, as 2 * splits² triangles."""
    g = np.linspace(-half, half, splits + 1)
    quads = [
        ((g[i], g[j]), (g[i + 1], g[j]), (g[i + 1], g[j + 1]), (g[i], g[j + 1]))
        for i in range(splits)
        for j in range(splits)
    ]
    tris = [t for q in quads for t in ((q[0], q[1], q[2]), (q[0], q[2], q[3]))]
    camera = np.array([[[x, y, z] for x, y in t] for t in tris])
    return _to_world(camera)


@pytest.mark.parametrize("order", ["near-first", "far-first"])
@pytest.mark.parametrize("splits", [1, 60])  # big triangles (filled by Pillow) and ones a pixel across
def test_the_nearest_triangle_is_in_front_whatever_the_order(order: str, splits: int) -> None:
    near, far = _square(1.0, 0.5, splits), _square(0.0, 1.0)  # the far square frames the near one
    parts = [(near, np.repeat(RED, len(near), 0)), (far, np.repeat(BLUE, len(far), 0))]
    img = _image(parts if order == "near-first" else parts[::-1])
    centre = img[90:110, 90:110].reshape(-1, 3)
    assert np.all(centre[:, 0] > 0) and np.all(centre[:, 2] == 0), "the far square shows through"
    corner = img[15, 15]  # only the far square covers the image's corners
    assert corner[2] > 0 and corner[0] == 0


def test_a_dense_sphere_has_no_holes() -> None:
    # 328k triangles, most under a pixel: the old renderer thinned anything over 150k out
    sphere = trimesh.creation.icosphere(subdivisions=7)
    tris = np.asarray(sphere.triangles)
    img = _image([(tris, np.full((len(tris), 3), 0.7))], size=(320, 240))
    background = np.all(img == np.array(BACKGROUND), axis=2)
    ys, xs = np.nonzero(~background)
    cy, cx = ys.mean(), xs.mean()
    radius = 0.5 * (ys.max() - ys.min())
    yy, xx = np.mgrid[: img.shape[0], : img.shape[1]]
    disk = (yy - cy) ** 2 + (xx - cx) ** 2 < (0.95 * radius) ** 2
    assert disk.sum() > 10_000
    assert int(background[disk].sum()) == 0, "background pixels inside the sphere's outline"


def test_the_preview_shows_the_base_colour_texture() -> None:
    """A box with a plain green texture (and a white base colour) shows green where it is not cut."""
    import fracture

    box = trimesh.creation.box(extents=(2.0, 2.0, 2.0))
    uv = np.random.default_rng(0).uniform(0, 1, (len(box.vertices), 2))
    box.visual = trimesh.visual.TextureVisuals(uv=uv, image=Image.new("RGB", (8, 8), (20, 200, 30)))
    glb = box.export(file_type="glb")
    result = fracture.fracture(glb, {"pieces": 6, "seed": 2, "output": {"scene": False}})
    img = np.asarray(Image.open(io.BytesIO(result.files["preview.png"])).convert("RGB")).astype(int)
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    green = (g > 2 * r) & (g > 2 * b)
    assert green.sum() > 2000, int(green.sum())


def test_small_triangles_between_pixel_centres_draw_nothing() -> None:
    """Triangles that cover no pixel centre leave the image as it was (there are no fragments to
    sort: this raised an IndexError before, on a fuzzed Duck whose pieces came out as slivers)."""
    from fracture.preview import _rasterise

    pixels = np.full((8, 8, 3), 7, dtype=np.uint8)
    # boxes holding the centres (0.5, 0.5) and (3.5, 2.5); the triangles pass beside them
    tri = np.array([[[0.0, 0.0], [0.9, 0.0], [0.0, 0.9]], [[3.0, 2.0], [3.95, 2.0], [3.0, 2.95]]])
    _rasterise(tri, np.zeros((2, 3)), np.full((2, 3), 200, dtype=np.uint8), pixels)
    assert (pixels == 7).all()
    tri[1] = [[1.2, 1.2], [2.8, 1.2], [1.2, 2.8]]  # covers the centre (1.5, 1.5): drawn
    _rasterise(tri, np.zeros((2, 3)), np.full((2, 3), 200, dtype=np.uint8), pixels)
    assert (pixels[1, 1] == 200).all() and (pixels == 200).all(axis=2).sum() >= 1


@pytest.mark.parametrize("units", [1e-12, 1e12])
def test_the_preview_is_the_same_in_any_units(units: float) -> None:
    """The render works in pixels, so a mesh of any size draws the same pixels (float32 normals
    of the world's edges would underflow to nothing at 1e-12 and overflow at 1e12)."""
    tris = np.asarray(trimesh.creation.icosphere(subdivisions=3).triangles)
    rgb = np.full((len(tris), 3), 0.7)
    metres = _image([(tris, rgb)])
    scaled = _image([(tris * units, rgb)])
    drawn = [np.any(img != np.array(BACKGROUND), axis=2) for img in (metres, scaled)]
    assert np.array_equal(drawn[0], drawn[1])
    assert np.abs(metres.astype(int) - scaled.astype(int)).max() <= 2
