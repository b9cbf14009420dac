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
The arguments must then be of that signature's types, for the entry point checks little: an
array of another item size is refused, but one of the same size (int64 for float64), of other
dimensions or strides is read as if it were the signature's; a float for an int is truncated.
So only the kernels' own callers use them, on arrays they made (C-contiguous float64). Anything
that is not a dispatcher of exactly one signature comes back as it is.

options(stamp): numba's options for every kernel, OPTIONS, for a kernel module that writes them
out as `stamp` (repr of their sorted items). numba's cache keys on a kernel file's code, not on
the options it was compiled with, so a change to OPTIONS alone would load machine code built
with the old ones: the stamp makes such a change fail here until each kernel file changes too.
error_model "numpy": a float division by zero gives IEEE inf or nan instead of a
ZeroDivisionError test before every division; the results are otherwise the same bits (the
plant kernel: ~8 % less time a period). Every divisor the kernels have is a validated parameter
or guarded; a non-finite plant state stops the run (the plant node), as does a non-finite
controller output (the ECU node). No kernel divides integers. The plain-Python paths (jit=False)
would raise ZeroDivisionError where a kernel gives inf.
"""

from __future__ import annotations

from typing import Any, Callable

OPTIONS: dict[str, Any] = {"error_model": "numpy"}
_MEMO: dict[str, Any] = {}


def options(stamp: str) -> dict[str, Any]:
    if stamp != repr(sorted(OPTIONS.items())):
        raise RuntimeError(f"plant_rt._jit.OPTIONS is {sorted(OPTIONS.items())!r}, a kernel module says {stamp}: "
                           f"change its stamp with them, so that numba's cache compiles it afresh")
    return OPTIONS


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
