"""Plant speed: the full plant (vehicle, SAT, PMSM, inverter, bus, source, chopper, ledger, sensors)
at its 10 kHz internal step, exchanged with a caller every 1 ms as the CAN node does.

    python bench/plant_speed.py [--seconds 60] [--python]

Last line: realtime_factor=<simulated seconds per wall second>, the median of --repeat runs.
Target >= 300 (compiled path).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from plant_rt.params import PlantParams  # noqa: E402
from plant_rt.plant import Plant  # noqa: E402
from plant_rt.sensors import SensorModel  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="simulated seconds (default 60)")
    ap.add_argument("--python", action="store_true", help="plain-Python kernel instead of numba")
    ap.add_argument("--repeat", type=int, default=3,
                    help="repetitions; the figure is their median (this shared VM is noisy)")
    args = ap.parse_args()
    p = PlantParams()
    factors = []
    for rep in range(max(1, args.repeat)):
        wall, L = run_once(p, args)
        factors.append(args.seconds / wall)
        print(f"run {rep + 1}: simulated {args.seconds:g} s at {1 / p.dt:g} Hz internal step, "
              f"{'python' if args.python else 'numba'} kernel: wall {wall:.3f} s, "
              f"realtime factor {factors[-1]:.1f}; ledger residual {L.residual:.3e} J of E_SAT_ava {L.E_SAT_ava:.3f} J")
    print(f"realtime_factor={float(np.median(factors)):.1f}")
    return 0


def run_once(p: PlantParams, args: argparse.Namespace):
    plant = Plant(p, jit=not args.python)
    sensors = SensorModel(p, seed=1)
    plant.period(1, sensors)  # compile outside the timed region
    plant.reset()
    n_periods = int(round(args.seconds / 1e-3))
    n_sub = int(round(1e-3 / p.dt))
    # the caller's side, precomputed: a cyclic steer / return load (+-6 A q-axis at 0.25 Hz), 10..30 km/h
    t = np.arange(n_periods) * 1e-3
    v = ((20.0 + 10.0 * np.sin(0.05 * t)) / 3.6).tolist()
    i_q = (6.0 * np.sin(2 * math.pi * 0.25 * t)).tolist()
    t0 = time.perf_counter()
    for k in range(n_periods):
        plant.set_vehicle_speed(v[k])
        plant.command_current(i_q[k])
        plant.period(n_sub, sensors)
    return time.perf_counter() - t0, plant.ledger()


if __name__ == "__main__":
    raise SystemExit(main())
