"""The map's features do not depend on numba's cache: the first process after
an install (which compiles the kernels) and every later one (which loads
them) fly the same numbers, to the bit. Real subprocesses, a cache
directory of their own."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

SCRIPT = """
import hashlib, numpy as np
from reservoir import DeepPRC
rng = np.random.default_rng(0)
U = np.column_stack([rng.normal(0, 0.3, 400), 32 + rng.normal(0, 2, 400), 1 + rng.normal(0, 0.3, 400)])
R = DeepPRC().run(U)
q = DeepPRC()
S = np.array([q.step(u).copy() for u in U])
assert np.array_equal(R, S), "run and step disagree"
print(hashlib.sha1(R.tobytes()).hexdigest())
"""


def test_a_fresh_compile_and_a_cached_load_give_the_same_features(tmp_path):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba-cache"), PYTHONPATH=str(ROOT))
    got = []
    for _ in range(2):  # the first compiles and writes the cache, the second loads it
        r = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr
        got.append(r.stdout.strip())
    assert any((tmp_path / "numba-cache").rglob("*.nbi")), "the first process wrote no cache"
    assert got[0] == got[1]
