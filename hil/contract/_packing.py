"""The compiled path of a generated packer (MessageCodec.packer(names, jit=True)): one numba
kernel for every message, driven by a layout array, compiled once for each number of values
(1 to MAX_VALUES) and loaded from numba's on-disk cache.

Where it applies (`layout` returns an array): E2E Profile 2 at its standard layout, a classic
frame (at most 8 bytes, one uint64), at most MAX_VALUES values, Intel integer signals whose raw
values fit well inside int64 (|raw| < 2**52, so every float in range converts exactly) and whose
[min|max] lie below 2**53 (so an int out of range never converts onto it). Elsewhere the packer
is the plain generated Python. Like encode() and its counter, a packer is for one thread.

The kernel does what the generated Python does for values in range: the same comparisons with
the DBC's [min|max], the same division by the scale, round half to even, mask and shift, and the
P02 CRC (CRC8H2F over bytes 1..DLC-1, then DataIDList[counter]). For any value out of range or
NaN it writes nothing and says which; the Python packer then encodes that frame, with its
saturation counts. docs/can.md: the timings.
"""

from __future__ import annotations

import numpy as np

from plant_rt._jit import compiled, options

from ._e2e import _CRC8H2F  # CRC8H2F of each byte value (start and final XOR 0xFF in the kernel)

# layout: [n values (for a reader: the kernel counts the tuple it is given), dlc, base low 32
#          bits, base high 32 bits, DataIDList[0..15], CRC8H2F table[0..255], then 6 per value:
#          minimum, maximum, offset, scale (0: an integer signal, no division), mask, start bit]
_N, _DLC, _BASE_LO, _BASE_HI, _DID, _TABLE, _ROWS = 0, 1, 2, 3, 4, 20, 276
_ROW = 6
_RAW_LIMIT = float(1 << 52)
_PHYS_LIMIT = float(1 << 53)  # an int beyond it converts to a float that may sit on the range's edge


MAX_VALUES = 8  # the compiled path packs up to this many values a frame (one signature each)


def _pack_kernel(xs, lay, c):  # pragma: no cover - compiled by numba; tests compare its frames
    """(frame as a uint64, 0) for the values xs (a tuple of floats, the layout's order) and
    counter c; (0, j + 1) when value j is out of range (NaN included)."""
    dlc = int(lay[1])
    raw = np.uint64(lay[2]) | (np.uint64(lay[3]) << np.uint64(32)) | (np.uint64(c) << np.uint64(8))
    for j in range(len(xs)):
        o = 276 + 6 * j
        x = xs[j]
        if not lay[o] <= x <= lay[o + 1]:
            return np.uint64(0), j + 1
        scale = lay[o + 3]
        if scale == 0.0:
            r = round(x)
        elif lay[o + 2] == 0.0:
            r = round(x / scale)
        else:
            r = round((x - lay[o + 2]) / scale)
        raw |= np.uint64(r & np.int64(lay[o + 4])) << np.uint64(lay[o + 5])
    w = (raw >> np.uint64(8)) | (np.uint64(lay[4 + c]) << np.uint64(8 * (dlc - 1)))
    crc = 0xFF
    for i in range(dlc):
        crc = int(lay[20 + (crc ^ int((w >> np.uint64(8 * i)) & np.uint64(0xFF)))])
    return raw | np.uint64(crc ^ 0xFF), 0


def kernel():
    """{n: _pack_kernel compiled by numba for n values, as its entry point} for n up to
    MAX_VALUES (from numba's on-disk cache when it can), or None where numba is disabled
    (NUMBA_DISABLE_JIT=1) or missing. The values go in as a tuple: the wrapper builds it in one
    step, where writing them into an array cost ~0.1 us each."""
    return compiled("hil.contract._packing", _build)


def _build(numba, cache: bool) -> dict:
    from numba import types

    fn = numba.njit(cache=cache, **options("[('error_model', 'numpy')]"))(_pack_kernel)  # plant_rt._jit.options
    out = {}
    for n in range(1, MAX_VALUES + 1):
        sig = types.Tuple((types.uint64, types.int64))(types.UniTuple(types.float64, n), types.float64[::1],
                                                        types.int64)
        fn.compile(sig.args)
        # the entry point: the generated packers pass a tuple of plain floats and ints, their own
        # layout array and an int
        out[n] = fn.overloads[sig.args].entry_point
    return out


def layout(spec, names: tuple[str, ...]) -> np.ndarray | None:
    """The kernel's layout for packing `names` (payload signals of `spec`, positional), or None
    where the compiled path does not apply (module docstring)."""
    prot = spec.protection
    if not prot.standard_p02 or spec.dlc > 8 or not 0 < len(names) <= MAX_VALUES:
        return None
    by_name = {s.name: s for s in spec.signals}
    base = 0
    for s in spec.signals:  # the payload signals not named: their default raw, as the packer has it
        if s.name not in names and s.name not in spec.owned:
            base |= (s.to_raw(0.0) & ((1 << s.length) - 1)) << s.start
    rows = []
    for name in names:
        s = by_name[name]
        lo, hi = float(s.minimum), float(s.maximum)
        if lo != s.minimum or hi != s.maximum or s.length > 52 or s.start + s.length > 64:
            return None
        if not (abs(lo) < _PHYS_LIMIT and abs(hi) < _PHYS_LIMIT):
            return None  # an int just past the range could convert onto it: not counted as saturated
        scale = 0.0 if s.is_integer else float(s.scale)
        if not s.is_integer and (scale != s.scale or float(s.offset) != s.offset or scale == 0.0):
            return None
        raw_bounds = (lo, hi) if s.is_integer else ((lo - s.offset) / scale, (hi - s.offset) / scale)
        if not all(abs(b) < _RAW_LIMIT for b in raw_bounds):
            return None  # a raw value this large would not convert exactly: the Python packer
        rows.append((lo, hi, 0.0 if s.is_integer else float(s.offset), scale, float((1 << s.length) - 1),
                     float(s.start)))
    lay = np.zeros(_ROWS + _ROW * len(rows))
    lay[_N], lay[_DLC] = len(rows), spec.dlc
    lay[_BASE_LO], lay[_BASE_HI] = base & 0xFFFFFFFF, base >> 32
    ids = spec.data_id_list
    lay[_DID:_DID + len(ids)] = np.frombuffer(ids, np.uint8)
    lay[_TABLE:_ROWS] = _CRC8H2F
    lay[_ROWS:] = np.array(rows).ravel()
    return lay
