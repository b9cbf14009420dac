"""Sampled sweeps (issue 15): a distribution per plan key, Monte Carlo or Latin-hypercube points,
and a plan seed per point. Pure functions; every random number comes from a numpy Generator made
here from the seed, none from global state.

    parse_dist("scenario.speed", "uniform:10,60 km/h")   -> Dist(kind="uniform", ...)
    draw({d.key: d, ...}, n=200, seed=1, method="lhs")    -> [{"scenario.speed": "37.2... km/h"}, ...]
    point_seed(1, 17)                                     -> the plan seed of point 17

The text after the distribution's name is read as `hil sweep --param` reads its values
(hil.plans._sweep.parse_param: a unit after the last value applies to the bare numbers before it)
and each number with a unit is checked and converted by hil.units, as the plan loader converts
it. A Dist holds its parameters in SI. A drawn value goes back into the plan in the unit the
user wrote ("37.2 km/h"), so the plan loader converts it as it converts a grid value: a speed
keeps the unit the loader requires, and a plant parameter stored in km/h (sensors.dv_kmh) is not
taken for m/s. A value without a unit is a plain float.

Reproducible on every machine: each key draws from its own PCG64 stream, seeded by the sweep seed
and a hash of the key (not Python's salted hash()), and every draw is a uniform double of that
stream mapped through the distribution's inverse CDF. So the points do not depend on the order
of the keys, adding a key leaves the others' values alone, and a Monte Carlo sweep of n points is
the first n of a longer one with the same seed.
"""

from __future__ import annotations

import hashlib
import math
import re
from dataclasses import dataclass
from statistics import NormalDist
from typing import Any

import numpy as np

from hil.errors import SweepError, UnitError, did_you_mean
from hil.units import dimension_of, split, to_si

__all__ = ["DISTRIBUTIONS", "METHODS", "SEED_MAX", "Dist", "draw", "is_dist", "parse_dist", "point_seed"]

DISTRIBUTIONS = ("uniform", "normal", "loguniform", "choice")
METHODS = ("mc", "lhs")
SEED_MAX = 2**32 - 1  # a plan's `seed:` (hil.plans._plan: an integer 0 .. 2**32 - 1)

_FORMS = {
    "uniform": "uniform:LO,HI [UNIT]",
    "normal": "normal:MU,SIGMA [UNIT]",
    "loguniform": "loguniform:LO,HI [UNIT]",
    "choice": "choice:A,B,C [UNIT]",
}
_HEAD = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_-]*)\s*:(.*)$", re.DOTALL)


@dataclass(frozen=True)
class Dist:
    """One key's distribution. a, b: (LO, HI) for uniform and loguniform, (MU, SIGMA) for normal,
    in SI; values: the choices, as a plan takes them (choice only)."""

    key: str  # the plan key (an alias such as `speed` resolved)
    kind: str  # one of DISTRIBUTIONS
    text: str  # as written, for messages
    a: float = math.nan
    b: float = math.nan
    dimension: str = "dimensionless"  # hil.units' dimension of the unit written
    unit: str = ""  # the unit written ('' for a plain number): drawn values are written in it
    scale: float = 1.0  # SI per `unit`
    values: tuple[Any, ...] = ()

    def ppf(self, u: np.ndarray) -> list[Any]:
        """The values at the uniform quantiles u in [0, 1), as the plan takes them."""
        if self.kind == "choice":
            idx = np.minimum((u * len(self.values)).astype(np.int64), len(self.values) - 1)
            return [self.values[i] for i in idx]
        if self.kind == "uniform":
            si = self.a + u * (self.b - self.a)
        elif self.kind == "loguniform":
            si = np.exp(math.log(self.a) + u * (math.log(self.b) - math.log(self.a)))
        else:  # normal: inv_cdf wants (0, 1) open
            nd = NormalDist(self.a, self.b)
            si = np.array([nd.inv_cdf(q) for q in np.clip(u, 2.0**-54, 1.0 - 2.0**-53)])
        return [self.plan_value(float(x)) for x in si]

    def plan_value(self, si: float) -> Any:
        """An SI value as the plan takes it: a float, or '<x> <unit>' in the unit written."""
        return f"{si / self.scale!r} {self.unit}" if self.unit else si


def is_dist(text: str) -> bool:
    """Whether a --param value names a distribution ('uniform:...', also a misspelt one) rather
    than a grid's comma list."""
    return bool(_HEAD.match(text))


def parse_dist(key: str, text: str) -> Dist:
    """`uniform:LO,HI UNIT`, `normal:MU,SIGMA UNIT`, `loguniform:LO,HI UNIT`, `choice:A,B,C`;
    SweepError, one line naming the key and what is wrong."""
    from ._sweep import parse_param  # here, not at the top: _sweep imports this module

    where = f"--param {key}={text.strip()}"
    m = _HEAD.match(text)
    if not m:
        raise SweepError(f"{where}: expected a distribution, one of {', '.join(_FORMS.values())}")
    kind, rest = m.group(1), m.group(2).strip()
    if kind not in DISTRIBUTIONS:
        raise SweepError(f"{where}: unknown distribution {kind!r}{did_you_mean(kind, DISTRIBUTIONS)} "
                         f"(one of {', '.join(DISTRIBUTIONS)})")
    try:
        param = parse_param(f"{key}={rest}")
    except SweepError:  # its message names the text without the distribution: say it whole
        raise SweepError(f"{where}: expected {_FORMS[kind]}, e.g. {kind}:{_EXAMPLE[kind]}") from None
    if kind == "choice":
        for v in param.values:
            _si(where, v)  # a unit it does not know, or a magnitude out of range, fails here
        return Dist(param.key, kind, text.strip(), values=param.values)
    if len(param.values) != 2:
        raise SweepError(f"{where}: expected {_FORMS[kind]} (two values), found {len(param.values)} value(s)")
    (lo, lo_unit), (hi, hi_unit) = (_si(where, v) for v in param.values)
    names = ("MU", "SIGMA") if kind == "normal" else ("LO", "HI")
    for name, x, v in zip(names, (lo, hi), param.values):
        if math.isnan(x):
            raise SweepError(f"{where}: expected {name} to be a number with an optional unit, found {v!r}")
    dims = [dimension_of(u) for u in (lo_unit, hi_unit)]
    if dims[0] is None or dims[1] is None or dims[0][0] != dims[1][0]:
        raise SweepError(f"{where}: {names[0]} and {names[1]} have different dimensions "
                         f"({param.values[0]!r}, {param.values[1]!r})")
    dimension, scale = dims[1]  # drawn values are written in the last value's unit
    a, b = param.values
    if kind == "normal" and not hi > 0.0:
        raise SweepError(f"{where}: expected SIGMA > 0, found {b!r}")
    if kind != "normal" and not hi > lo:
        raise SweepError(f"{where}: expected HI > LO, found LO={a!r}, HI={b!r}")
    if kind == "loguniform" and not lo > 0.0:
        raise SweepError(f"{where}: expected LO > 0 for a log-uniform distribution, found LO={a!r}")
    return Dist(param.key, kind, text.strip(), lo, hi, dimension, hi_unit.strip(), scale)


_EXAMPLE = {"uniform": "10,60 km/h", "normal": "4700,470 uF", "loguniform": "1,100 mohm", "choice": "ladrc,pi"}


def _si(where: str, value: Any) -> tuple[float, str]:
    """A number with an optional unit in SI, and its unit as written; other scalars (a choice's
    'ladrc', True) pass as (nan, '')."""
    parts = split(value)
    if parts is None:
        return math.nan, ""
    x, unit = parts
    if not math.isfinite(x):
        raise SweepError(f"{where}: expected a finite number, found {value!r}")
    dim = dimension_of(unit)
    if dim is None:
        raise SweepError(f"{where}: unknown unit {unit!r} in {value!r}")
    try:
        return to_si(value, dim[0], unit_required=False), unit
    except UnitError as e:
        raise SweepError(f"{where}: expected {e.expected}, found {e.found}") from None


def _stream(seed: int, key: str) -> np.random.Generator:
    """The key's own PCG64 stream: the seed, and the key's SHA-256 as the spawn key."""
    digest = hashlib.sha256(key.encode("utf-8")).digest()
    words = tuple(int.from_bytes(digest[i:i + 4], "little") for i in range(0, 16, 4))
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed, spawn_key=words)))


def draw(dists: dict[str, Dist], n: int, seed: int, method: str = "mc") -> list[dict[str, Any]]:
    """n points, each {key: value as the plan takes it}. "mc": independent draws; "lhs": a Latin
    hypercube, each key's [0, 1) cut into n strata with one point in each, the strata in a random
    order per key (numpy's own: scipy is not a dependency)."""
    if method not in METHODS:
        raise SweepError(f"sampling method {method!r}: expected one of {', '.join(METHODS)}"
                         f"{did_you_mean(method, METHODS)}")
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise SweepError(f"--samples {n!r}: expected an integer >= 1")
    _check_seed("sweep seed", seed)
    if not dists:
        raise SweepError("nothing to sample: give a distribution for at least one key, e.g. speed=uniform:10,60 km/h")
    columns = {}
    for key, dist in dists.items():
        rng = _stream(seed, key)
        if method == "mc":
            u = rng.random(n)
        else:  # argsort of uniforms: a permutation from the stream's doubles alone
            strata = np.argsort(rng.random(n), kind="stable")
            u = (strata + rng.random(n)) / n
        columns[key] = dist.ppf(u)
    return [{key: col[i] for key, col in columns.items()} for i in range(n)]


def point_seed(sweep_seed: int, index: int) -> int:
    """Point `index`'s plan seed, 0 .. SEED_MAX: SeedSequence(sweep_seed).spawn()'s index-th child,
    so it depends on neither the number of points nor any other point."""
    _check_seed("sweep seed", sweep_seed)
    if isinstance(index, bool) or not isinstance(index, int) or index < 0:
        raise SweepError(f"point index {index!r}: expected an integer >= 0")
    child = np.random.SeedSequence(sweep_seed, spawn_key=(index,))
    return int(child.generate_state(1, np.uint32)[0])


def _check_seed(what: str, seed: Any) -> None:
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= SEED_MAX:
        raise SweepError(f"{what} {seed!r}: expected an integer 0 .. {SEED_MAX}")
