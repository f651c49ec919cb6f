"""``geometry.stable_order``: the stable argsort, through a packed-key SIMD sort where it fits."""

from __future__ import annotations

import numpy as np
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
