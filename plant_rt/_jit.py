"""numba, once per process, for every compiled kernel of the project: the plant's period
(plant_rt.model), the LADRC's period (hil.controllers.ladrc) and the packer (hil.contract._packing).
It lives at the bottom layer so that each of them can import it.

compiled(key, build): build(numba, cache) compiles a layer's kernels and returns them; the
result is kept per process under `key`. The first try loads numba's on-disk cache; a cache file
that a concurrent process left half-written (EOFError, OSError, ValueError, seen over 9p
shares) makes a second try compile afresh. None where numba is disabled (NUMBA_DISABLE_JIT=1)
or not installed: the caller then runs its plain Python.

entry(fn): a dispatcher's compiled entry point for its one signature, the call without numba's
typing of the arguments (~0.3-0.4 us a call less, the saving of a kernel called every period).
The arguments must then be of that signature's types: a C-contiguous float64 array where it
says one (a strided view would be read as contiguous), numbers for numbers. Anything that is not
a dispatcher of exactly one signature comes back as it is.

OPTIONS: numba's options for every kernel. error_model "numpy": a float division by zero gives
IEEE inf or nan, which the plant node's non-finite check then stops the run on, instead of a
ZeroDivisionError test before every division; the results are otherwise the same bits (the plant
kernel: ~8 % less time a period). No kernel divides integers. numba's cache does not key on
these options: a change to them needs a change to the kernels' source files too.
"""

from __future__ import annotations

from typing import Any, Callable

OPTIONS: dict[str, Any] = {"error_model": "numpy"}
_MEMO: dict[str, Any] = {}


def compiled(key: str, build: Callable[[Any, bool], Any]) -> Any:
    if key not in _MEMO:
        try:
            import numba
        except ImportError:
            numba = None
        if numba is None or numba.config.DISABLE_JIT:
            _MEMO[key] = None
        else:
            try:
                _MEMO[key] = build(numba, True)
            except (EOFError, OSError, ValueError):
                _MEMO[key] = build(numba, False)
    return _MEMO[key]


def entry(fn: Any) -> Any:
    signatures = getattr(fn, "signatures", None)
    overloads = getattr(fn, "overloads", None)
    if not signatures or len(signatures) != 1 or overloads is None:
        return fn
    return overloads[signatures[0]].entry_point
