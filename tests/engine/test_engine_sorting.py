"""Faster sorts and classes that must give what the slower ones gave: ``geometry.stable_order``,
the weld's hashed exact classes, and vertex normals summed by bincount."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from fracture.geometry import stable_order


@settings(max_examples=200, deadline=None, derandomize=True)
@given(
    st.sampled_from([np.int64, np.int32, np.uint32, np.int8]).flatmap(
        lambda dtype: hnp.arrays(dtype, st.integers(0, 400), elements=hnp.from_dtype(np.dtype(dtype)))
    )
    | hnp.arrays(np.int64, st.integers(0, 400), elements=st.integers(0, 40))  # many equal keys
)
def test_stable_order_is_the_stable_argsort(key: np.ndarray) -> None:
    """Equal keys keep their input order (callers pair half-edges by it), on narrow keys, which are
    packed with their index, and on wide ones (past 2^63 / n), which fall back."""
    order, ks = stable_order(key)
    want = np.argsort(key, kind="stable")
    assert np.array_equal(order, want)
    assert np.array_equal(ks, key[want]) and ks.dtype == key.dtype


def test_many_equal_keys_keep_their_order() -> None:
    key = np.repeat(np.array([5, -3, 5, 0], dtype=np.int64), 10_000)
    order, ks = stable_order(key)
    assert np.array_equal(order, np.argsort(key, kind="stable"))
    assert np.all(np.diff(order[ks == 5]) > 0)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.integers(1, 500), st.integers(0, 2**32 - 1))
def test_exact_classes_are_same_positions_classes(n: int, seed: int) -> None:
    """The hashed classes group exactly the bit-equal positions (-0.0 with 0.0), each with its
    lowest vertex, as the 24-byte row sort does."""
    from fracture.geometry import exact_classes as _exact_classes
    from fracture.validate import same_position

    rng = np.random.default_rng(seed)
    base = rng.choice([-1.0, -0.0, 0.0, 0.5, 1e-300, 3.0], size=(max(1, n // 3), 3))
    pos = base[rng.integers(0, len(base), n)]
    first, cls = _exact_classes(pos)
    ref_first, ref_cls = same_position(pos)
    assert np.array_equal(first[cls], ref_first[ref_cls])
    assert len(first) == len(ref_first)


def test_vertex_normals_add_in_the_order_add_at_did() -> None:
    """Bit for bit: the normals of inputs without them go into every piece file."""
    import trimesh

    from fracture.validate import vertex_normals, weld_by_position

    mesh = trimesh.creation.torus(1.0, 0.3)
    pos = np.asarray(mesh.vertices) * np.random.default_rng(2).uniform(0.5, 2.0, 3)
    weld = weld_by_position(pos)
    faces = weld[np.asarray(mesh.faces)]
    tri = pos[faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    acc = np.zeros_like(pos)
    for k in range(3):
        np.add.at(acc, faces[:, k], fn)
    acc = acc[weld]
    want = acc / np.linalg.norm(acc, axis=1, keepdims=True)
    assert np.array_equal(vertex_normals(pos, faces, weld), want)


def test_exact_classes_of_no_rows_are_empty() -> None:
    """A piece wholly inside one cell has no cut faces: no rows give no classes, of any width."""
    from fracture.geometry import exact_classes

    for k in (1, 2, 3, 4):
        first, cls = exact_classes(np.zeros((0, k)))
        assert first.shape == (0,) and cls.shape == (0,)
        first, cls = exact_classes(np.zeros((0, k), dtype=np.int64))
        assert first.shape == (0,) and cls.shape == (0,)


@pytest.mark.parametrize("multipliers", [(1, 1, 1, 1), (0, 0, 0, 0)])
def test_exact_classes_when_rows_share_the_hashs_high_bits(
    monkeypatch: pytest.MonkeyPatch, multipliers: tuple[int, int, int, int]
) -> None:
    """Rows one ulp apart under a hash that tells them apart only in its low bits (the packed
    sort ties, the whole hash does not), or under no hash at all (every row ties): the same
    classes, each led by its first row, as numpy's unique of the rows' bytes."""
    from fracture import geometry

    rng = np.random.default_rng(9)
    xs = [1.0]
    for _ in range(63):
        xs.append(float(np.nextafter(xs[-1], 2.0)))
    rows = np.zeros((500, 3))
    rows[:, 0] = np.array(xs)[rng.integers(0, 64, 500)]
    rows[:, 2] = rng.integers(0, 3, 500).astype(np.float64)
    monkeypatch.setattr(geometry, "_HASH_MULTIPLIERS", multipliers)
    first, inverse = geometry.exact_classes(rows)
    _, want_first, want_inverse = np.unique(
        rows.view(np.dtype((np.void, 24))).reshape(-1), return_index=True, return_inverse=True
    )
    assert np.array_equal(first[inverse], want_first[want_inverse.reshape(-1)])
    assert len(first) == len(want_first)
