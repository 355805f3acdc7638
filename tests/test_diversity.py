"""dataset.diversity: near-duplicate windows found exactly (against brute force), featureless."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from autopath_data.dataset.diversity import near_duplicates


def brute(codes: np.ndarray, tol: float) -> np.ndarray:
    flat = codes.reshape(len(codes), -1).astype(np.int32)
    out = np.zeros(len(codes), dtype=bool)
    for i in range(len(codes)):
        d = np.abs(flat - flat[i]).mean(1)
        d[i] = np.inf
        out[i] = bool((d <= tol).any())
    return out


@settings(max_examples=20, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(2, 40),
    dups=st.integers(0, 5),
    tol=st.sampled_from([0.5, 1.0, 3.0]),
    side=st.sampled_from([5, 21, 105]),
)
def test_near_duplicates_equal_brute_force(seed, n, dups, tol, side):
    rng = np.random.default_rng(seed)
    base = rng.integers(0, 250, (n, side, side)).astype(np.int32)
    for _ in range(dups):  # plant near copies: a copy plus small noise
        i, j = rng.integers(0, n, 2)
        base[j] = np.clip(base[i] + rng.integers(-2, 3, base[i].shape), 0, 250)
    codes = base.astype(np.uint8)
    assert np.array_equal(near_duplicates(codes, tol), brute(codes, tol))


def test_identical_and_distinct_windows():
    a = np.zeros((4, 105, 105), np.uint8)
    a[1] = 1  # mean difference 1 code from a[0]
    a[2] = 200
    a[3, :50] = 100  # far from all
    assert list(near_duplicates(a, 1.0)) == [True, True, False, False]
    assert list(near_duplicates(a, 0.5)) == [False, False, False, False]
