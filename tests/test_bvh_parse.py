"""The frame rows' compiled parse (:mod:`treeik.retarget.bvh_parse`) gives NumPy's ``loadtxt``
doubles bit for bit where it takes a file, and leaves every other file to NumPy's reader and the
checked one (the same frames or the same one-line error through ``read_bvh``:
``tests/test_clip_fast_paths.py``'s hostile tokens, with the compiled parse and without)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from treeik.retarget import bvh, bvh_parse
from treeik.retarget.samples import sample_clip
from treeik.retarget.synth import make_clip
from treeik.solvers import jit

pytestmark = pytest.mark.skipif(not jit.available(), reason=jit.unavailable_reason())

HOP = Path(bvh.__file__).parent / "clips" / "cmu_131_03_hop.bvh"


def _loadtxt(rows: list[str]) -> np.ndarray:
    return np.loadtxt(rows, dtype=float, comments=None, ndmin=2, encoding=None)


def _bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a).view(np.int64)


def _frame_rows(path: Path) -> list[str]:
    lines = [t for s in path.read_text(encoding="utf-8-sig").splitlines() if (t := s.strip())]
    return lines[next(i for i, s in enumerate(lines) if s.upper() == "MOTION") + 3 :]


def test_real_and_written_clips_parse_to_loadtxt_s_bits(tmp_path):
    """The shipped sample and hop (CMU's ``%.6f``-style rows) and a walk written by treeik's
    own writer (``%.10g``, with exponents such as ``7.29e-15`` that the kernel hands to
    ``float()``): the same doubles as ``loadtxt``, sign of zero included."""
    from treeik.retarget import save_motion

    walk = tmp_path / "walk.bvh"
    save_motion(make_clip("walk", "cmu", fps=120, duration=3.0).motion, walk)
    for path in (Path(sample_clip()), HOP, walk):
        rows = _frame_rows(path)
        ref = _loadtxt(rows)
        got = bvh_parse.compiled_rows(rows, ref.shape[1], jit=True)
        assert got is not None, path
        assert got.shape == ref.shape and np.array_equal(_bits(got), _bits(ref)), path


@pytest.mark.parametrize("fmt", ["%.10g", "%.6f", "%.17g", "%.15e", "%.3e", "%g", "%.1f", "%r"])
def test_random_numbers_parse_to_float_s_bits(fmt):
    """300,000 numbers over 40 decades in each format: each the double ``float()`` makes of
    its token (fast path and handed-over tokens alike)."""
    rng = np.random.default_rng(7)
    values = np.concatenate([
        rng.normal(0.0, 100.0, 100_000),
        rng.normal(0.0, 1.0, 50_000) * 10.0 ** rng.integers(-25, 25, 50_000),
        rng.integers(-10_000, 10_000, 50_000).astype(float),
        np.zeros(100) * -1.0,  # -0.0
        rng.uniform(-1e-3, 1e-3, 99_900),
    ])  # fmt: skip
    tokens = [repr(float(v)) if fmt == "%r" else fmt % v for v in values]
    rows = [" ".join(tokens[i : i + 100]) for i in range(0, len(tokens), 100)]
    ref = np.array([float(t) for t in tokens]).reshape(-1, 100)
    got = bvh_parse.compiled_rows(rows, 100, jit=True)
    assert got is not None
    assert np.array_equal(_bits(got), _bits(ref))


#: Tokens the grammar takes, with what float() makes of them.
TAKEN = ["+.5", "5.", "-0", "-0.0e-400", "00012.500", "1E+05", "1e-00005",
         "0.000000000000000000000001", "123456789012345678901234567890", "1e22", "1e23",
         "9007199254740993", "4.9e-324", "1.7976931348623157e308", "1e400", "\t-3.25"]  # fmt: skip
#: Tokens it refuses (NumPy's reader and the checked one decide).
REFUSED = ["1_0", "0x10", "١٢", "nan", "-inf", "Infinity", "1,5", "--1", "1e", ".", "1.5j",
           "1d5", "0b1", "1.0.0", "+", "1\u00a02", "1\x0b2", "1\r2", "", "e5", "-e5",
           "1e+"]  # fmt: skip


@pytest.mark.parametrize("token", TAKEN, ids=repr)
def test_a_token_of_the_grammar_parses_to_float_s_bits(token):
    rows = [f"1.5 {token} -2", "0 0 0"]
    got = bvh_parse.compiled_rows(rows, 3, jit=True)
    assert got is not None
    ref = np.array([[1.5, float(token), -2.0], [0.0, 0.0, 0.0]])
    assert np.array_equal(_bits(got), _bits(ref))


@pytest.mark.parametrize("token", REFUSED, ids=repr)
def test_a_token_outside_the_grammar_is_refused(token):
    assert bvh_parse.compiled_rows([f"1.5 {token} -2", "0 0 0"], 3, jit=True) is None


@pytest.mark.parametrize("rows", [["1 2 3", "1 2"], ["1 2 3", "1 2 3 4"], ["1 2 3"] * 3])
def test_rows_of_another_length_are_refused(rows):
    n = 3
    got = bvh_parse.compiled_rows(rows, n, jit=True)
    expected_ok = all(len(r.split()) == n for r in rows)
    assert (got is not None) == expected_ok
    if expected_ok:
        assert np.array_equal(got, _loadtxt(rows))


def test_without_numba_loaded_or_asked_off_it_does_not_run():
    assert bvh_parse.compiled_rows(["1 2"], 2, jit=False) is None
