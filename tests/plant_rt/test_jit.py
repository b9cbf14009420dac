"""plant_rt._jit: the one loader of the compiled kernels, and the entry points they are called by."""

import numpy as np
import pytest

from plant_rt import _jit

numba = pytest.importorskip("numba")
jit_off = pytest.mark.skipif(numba.config.DISABLE_JIT, reason="numba disabled")


def _axpy(a, x, y):
    return a * x[0] + y


@jit_off
def test_entry_calls_the_one_compiled_signature_without_the_dispatcher():
    fn = numba.njit("float64(float64, float64[::1], float64)")(_axpy)
    call = _jit.entry(fn)
    assert call is not fn and call is fn.overloads[fn.signatures[0]].entry_point
    x = np.array([3.0])
    assert call(2.0, x, 0.5) == fn(2.0, x, 0.5) == 6.5
    with pytest.raises(TypeError):  # another item size is refused (the same size is not checked: _jit's docstring)
        call(2.0, x.astype(np.float32), 0.5)


@jit_off
def test_entry_leaves_what_is_not_a_one_signature_dispatcher():
    assert _jit.entry(_axpy) is _axpy  # plain Python (numba disabled)
    lazy = numba.njit(_axpy)
    assert _jit.entry(lazy) is lazy  # nothing compiled yet
    lazy(2.0, np.array([1.0]), 1.0)
    lazy(2, np.array([1]), 1)
    assert len(lazy.signatures) == 2 and _jit.entry(lazy) is lazy  # which one is for the caller


def test_compiled_builds_once_and_retries_a_half_written_cache(monkeypatch):
    monkeypatch.setattr(_jit, "_MEMO", {})
    calls = []

    def build(nb, cache):
        calls.append(cache)
        if cache:
            raise EOFError("a cache file half-written by another process")
        return "kernels"

    expected = None if numba.config.DISABLE_JIT else "kernels"
    assert _jit.compiled("k", build) == expected
    assert _jit.compiled("k", build) == expected
    assert calls == ([] if numba.config.DISABLE_JIT else [True, False])


def test_compiled_is_none_where_numba_is_disabled(monkeypatch):
    monkeypatch.setattr(_jit, "_MEMO", {})
    monkeypatch.setattr(numba.config, "DISABLE_JIT", True)
    assert _jit.compiled("k", lambda nb, cache: pytest.fail("built with numba disabled")) is None


@jit_off
def test_the_hot_kernels_are_entry_points():
    import plant_rt.model as M
    from hil.contract import packer_kernel
    from hil.controllers.ladrc import _compiled_period

    for k in (M.period_kernel(), _compiled_period(), *packer_kernel().values()):
        assert not hasattr(k, "signatures"), k  # a compiled entry point, not a dispatcher


def test_options_refuse_a_kernel_file_that_names_other_ones(monkeypatch):
    stamp = repr(sorted(_jit.OPTIONS.items()))
    assert _jit.options(stamp) == _jit.OPTIONS
    monkeypatch.setattr(_jit, "OPTIONS", {**_jit.OPTIONS, "fastmath": True})  # changed here alone
    with pytest.raises(RuntimeError, match="stamp"):
        _jit.options(stamp)
