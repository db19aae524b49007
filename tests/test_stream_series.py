"""A streamed clip's whole-clip series (every frame's limb angles, every stance foot-frame's
slide, the legs' lengths of the plan) stay on disk (issue 24 item 4): :class:`Series` gives
the mean, median, maximum and percentiles of the array in memory to the bit, reading a block
at a time, and the figures' one implementation runs on it unchanged."""

from __future__ import annotations

import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from treeik.retarget.metrics import slide_figures
from treeik.retarget.quality import limb_angle_figures
from treeik.retarget.stream_plan import Columns, Series


def _series(tmp_path: Path, x: np.ndarray, cuts: list[int], block: int, name: str) -> Series:
    """``x`` cut into files at ``cuts``, each piece a row of a two-row file (the other row
    junk), joined into one series."""
    parts = []
    for i, (a, b) in enumerate(zip([0, *cuts], [*cuts, x.size], strict=True)):
        cols = Columns(tmp_path / f"{name}_{i}.npy", (2, b - a + 3), "<f8")
        cols.write(0, 0, np.full(b - a + 3, 7.0))
        cols.write(1, 0, x[a:b])
        parts.append((cols, 1, b - a))
    return Series(parts, block)


def _data(rng: np.random.Generator, n: int, kind: int) -> np.ndarray:
    if kind == 0:  # spread over decades
        return rng.random(n) * 10.0 ** rng.uniform(-4, 2, n)
    if kind == 1:  # ties: most values exactly 0 (held feet), a few repeated
        x = np.zeros(n)
        x[rng.random(n) < 0.3] = 1e-3
        some = rng.random(n) < 0.1
        x[some] = rng.random(int(some.sum()))
        return x
    return rng.normal(size=n) * 30.0  # signs both ways


@pytest.mark.parametrize("kind", [0, 1, 2])
def test_series_figures_equal_numpys_to_the_bit(tmp_path: Path, kind: int) -> None:
    rng = np.random.default_rng(kind)
    for trial in range(12):
        n = int(rng.integers(1, 40_000)) if trial else 1
        x = _data(rng, n, kind)
        cuts = sorted(set(rng.integers(0, n, size=int(rng.integers(0, 6))).tolist()))
        block = int(rng.choice([128, 200, 1024, 8192]))
        s = _series(tmp_path, x, cuts, block, f"t{trial}")
        assert s.size == n
        assert np.array_equal(s.read(0, n), x)
        assert s.mean() == np.mean(x), (n, block)
        assert s.max() == np.max(x)
        assert s.median() == np.median(x), (n, block)
        for q in (0.0, 5.0, 50.0, 95.0, 99.5, 100.0, float(rng.uniform(0, 100))):
            assert np.percentile(s, q) == np.percentile(x, q), (n, block, q)


def test_nan_reads_as_numpys(tmp_path: Path) -> None:
    x = np.arange(1000.0)
    x[417] = np.nan
    s = _series(tmp_path, x, [300], 128, "nan")
    assert np.isnan(np.percentile(s, 95)) and np.isnan(s.median())
    assert np.isnan(s.max()) and np.isnan(s.mean())


def test_limb_and_slide_figures_of_series_are_the_arrays(tmp_path: Path) -> None:
    """The unchunked clip's own figure functions, on series on disk and on the arrays."""
    rng = np.random.default_rng(5)
    limbs = {f"limb{i}": rng.random(5_000 + 37 * i) * 40.0 for i in range(4)}
    limbs["empty"] = np.zeros(0)
    on_disk = {k: _series(tmp_path, v, [v.size // 3], 256, k) for k, v in limbs.items()}
    assert limb_angle_figures(on_disk) == limb_angle_figures(limbs)
    slides = np.abs(rng.normal(size=9_000)) * 1e-3
    slides[rng.random(slides.size) < 0.4] = 0.0
    got = slide_figures(_series(tmp_path, slides, [4_000], 256, "slides"), 0.25)
    assert got == slide_figures(slides, 0.25)


def test_series_reads_a_block_at_a_time(tmp_path: Path) -> None:
    """2M values (16 MB) on disk: the figures' traced peak stays under 3 MB (the radix
    passes' counts, 65,536 of 8 bytes, a few times over; blocks of 4,096 values, 32 kB)."""
    rng = np.random.default_rng(3)
    n = 2_000_000
    x = rng.random(n) * 10.0
    s = _series(tmp_path, x, [n // 2], 4096, "big")
    expected = (np.mean(x), np.percentile(x, 95), np.max(x))
    del x
    tracemalloc.start()
    try:
        got = (s.mean(), np.percentile(s, 95), s.max())
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert got == expected
    assert peak < 3 << 20, peak
