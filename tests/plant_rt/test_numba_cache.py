"""numba's on-disk cache is found again by the next process: the compiled plant kernel, the
LADRC period and the frame packer (hil.contract._packing) are module-level functions, not
closures (a closure is compiled anew in every process and appends another ~130 kB file to
__pycache__ each time)."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
CODE = ("import plant_rt.model as M; M.kernel(); M.sampler(); M.period_kernel(); "
        "from hil.controllers.ladrc import _compiled_period; assert _compiled_period() is not None; "
        "from hil.contract import _packing; assert _packing.kernel() is not None")


@pytest.mark.slow
@pytest.mark.skipif(os.environ.get("NUMBA_DISABLE_JIT") == "1", reason="numba disabled")
def test_a_second_process_loads_every_kernel_from_the_cache(tmp_path):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path), NUMBA_DEBUG_CACHE="1")
    first = subprocess.run([sys.executable, "-c", CODE], cwd=ROOT, env=env, capture_output=True, text=True,
                           timeout=600)
    assert first.returncode == 0, first.stderr
    assert "data saved" in first.stdout + first.stderr  # the first process compiled and stored
    files = sorted(p.name for p in tmp_path.rglob("*.nbc"))
    second = subprocess.run([sys.executable, "-c", CODE], cwd=ROOT, env=env, capture_output=True, text=True,
                            timeout=600)
    assert second.returncode == 0, second.stderr
    out = second.stdout + second.stderr
    assert "data saved" not in out and "data loaded" in out, out[-2000:]
    assert sorted(p.name for p in tmp_path.rglob("*.nbc")) == files  # nothing added
