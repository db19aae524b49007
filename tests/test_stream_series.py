"""A streamed clip's whole-clip series (every frame's limb angles, every stance foot-frame's
slide) stay on disk while the chunks run (issue 24 item 4): the end of the run joins them from
the chunk files into ``.npy`` files of the work folder and reads them back memory-mapped, so the
figures are NumPy's own on the joined arrays."""

from __future__ import annotations

import tracemalloc
from pathlib import Path

import numpy as np

from treeik.retarget.metrics import slide_figures
from treeik.retarget.quality import limb_angle_figures
from treeik.retarget.stream_output import _spooled


def _chunks(tmp_path: Path, pieces: list[dict[str, np.ndarray]]) -> list[Path]:
    out = []
    for j, arrays in enumerate(pieces):
        path = tmp_path / f"chunk_{j:05d}.npz"
        np.savez(path, **arrays, other=np.full(5, 7.0))
        out.append(path)
    return out


def _keep(k: str) -> bool:
    return k == "slides" or k.startswith("limb_")


def test_spool_joins_the_chunks_in_order_and_gives_the_arrays_figures(tmp_path: Path) -> None:
    """Pieces of uneven lengths (one empty, a series absent from one chunk): each spooled
    series is the chunks' pieces joined in their order, and the unchunked clip's figure
    functions give the same bits on it as on the arrays in memory."""
    rng = np.random.default_rng(5)
    sizes = [3_001, 0, 12_345, 7]
    pieces = []
    for n in sizes:
        d = {f"limb_l{i}": rng.random(n) * 40.0 for i in range(3)}
        slides = np.abs(rng.normal(size=2 * n)) * 1e-3
        slides[rng.random(slides.size) < 0.4] = 0.0  # held feet: ties
        d["slides"] = slides
        pieces.append(d)
    pieces[2]["limb_late"] = rng.random(500) * 10.0  # in one chunk only
    pieces[3]["limb_none"] = np.zeros(0)  # never a value
    work = tmp_path / "work"
    work.mkdir()
    got = _spooled(work, _chunks(tmp_path, pieces), _keep)
    assert sorted(got) == ["limb_l0", "limb_l1", "limb_l2", "limb_late", "limb_none", "slides"]
    whole = {k: np.concatenate([p[k] for p in pieces if k in p]) for k in got}
    for k, v in got.items():
        assert isinstance(v, np.memmap) and Path(v.filename).parent == work
        assert v.dtype == np.float64 and np.array_equal(v, whole[k]), k
    limbs = {k[5:]: v for k, v in got.items() if k != "slides"}
    in_memory = {k[5:]: v for k, v in whole.items() if k != "slides"}
    figures = limb_angle_figures(limbs)
    assert figures == limb_angle_figures(in_memory)
    assert figures["limb_angle_mean_each_deg"].keys() == {"l0", "l1", "l2", "late"}
    assert slide_figures(got["slides"], 0.25) == slide_figures(whole["slides"], 0.25)


def test_spool_holds_a_chunks_piece_at_a_time(tmp_path: Path) -> None:
    """8 chunks of 250,000 values (16 MB in all): joining them traces under 6 MB at its peak
    (a chunk's 2 MB piece, as the zip member's bytes and the array read from them)."""
    rng = np.random.default_rng(3)
    pieces = [{"limb_x": rng.random(250_000)} for _ in range(8)]
    chunks = _chunks(tmp_path, pieces)
    expected = np.concatenate([p["limb_x"] for p in pieces])
    del pieces
    tracemalloc.start()
    try:
        got = _spooled(tmp_path, chunks, _keep)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert np.array_equal(got["limb_x"], expected)
    assert peak < 6 << 20, peak
