"""Benchmark: the MLX90640 calibration pipeline's subpages/s against the sensor's fastest
rate (64 Hz), and against a per-pixel Python implementation of the same equations.

Run on demand (not part of the test suite):

    python -m tests.benchmarks.bench_melexis [--repeats 7] [--subpages 200]

Both decode the vendor's test vector's two subpages (tests/data/mlx90640/) over and
over; the per-pixel version is checked to give the same To (1e-9 degC) before it is
timed. ``--repeats`` rounds alternate the two, so both see the same machine; the
median round is reported, and the ratio within each round. Results go in
docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from pathlib import Path

import numpy as np

from thermal_odometry_cli.rig import melexis as m

VECTOR = Path(__file__).resolve().parent.parent / "data" / "mlx90640"


def to_per_pixel(frame: np.ndarray, cal: m.Calibration, emissivity: float = 1.0) -> list[float]:
    """The same equations as :func:`melexis.object_temperature`, one pixel at a time, in
    plain Python (floats and ``math``), as a straightforward port of the datasheet would."""
    f = [int(x) for x in frame]

    def s16(w: int) -> int:
        return w - 65536 if w > 32767 else w

    vdd = m.supply_voltage(frame, cal)
    ta = m.ambient_temperature(frame, cal, vdd)
    tr = ta - 8
    ta_tr = (tr + 273.15) ** 4 - ((tr + 273.15) ** 4 - (ta + 273.15) ** 4) / emissivity
    sub = f[833]
    gain = cal.gain_ee / s16(f[778])
    cp_scale = (1 + cal.cp_kta * (ta - 25)) * (1 + cal.cp_kv * (vdd - 3.3))
    cp = [s16(f[776]) * gain - cal.cp_offset[0] * cp_scale,
          s16(f[808]) * gain - cal.cp_offset[1] * cp_scale]  # fmt: skip
    ks, ct = [float(x) for x in cal.ks_to], [float(x) for x in cal.ct]
    r2 = 1 + ks[1] * (ct[2] - ct[1])
    corr = [1 / (1 + ks[0] * (ct[1] - ct[0])), 1.0, r2, r2 * (1 + ks[2] * (ct[3] - ct[2]))]
    out = [math.nan] * 768
    for p in range(768):
        row, col = divmod(p, 32)
        if ((row % 2) ^ (col % 2)) != sub:  # chess
            continue
        ir = s16(f[p]) * gain
        ir -= cal.offset[p] * (1 + cal.kta[p] * (ta - 25)) * (1 + cal.kv[p] * (vdd - 3.3))
        ir -= cal.tgc * cp[sub]
        ir /= emissivity
        a = cal.alpha[p] * (1 + cal.ks_ta * (ta - 25))
        sx = ks[1] * math.sqrt(math.sqrt(a**3 * (ir + a * ta_tr)))
        to = math.sqrt(math.sqrt(ir / (a * (1 - ks[1] * 273.15) + sx) + ta_tr)) - 273.15
        r = 0 if to < ct[1] else 1 if to < ct[2] else 2 if to < ct[3] else 3
        out[p] = math.sqrt(math.sqrt(ir / (a * corr[r] * (1 + ks[r] * (to - ct[r]))) + ta_tr))
        out[p] -= 273.15
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--subpages", type=int, default=200)
    args = ap.parse_args()
    cal = m.extract_parameters(m.load_words(VECTOR / "eeprom_832.txt", "EEPROM"))
    frames = [m.load_words(VECTOR / f"frame{k}_834.txt", "frame") for k in (0, 1)]
    for f in frames:
        vec = m.object_temperature(f, cal, correct_bad=False).to.reshape(-1)
        ref = np.array(to_per_pixel(f, cal))
        assert np.allclose(vec, ref, atol=1e-9, equal_nan=True)
    rates: dict[str, list[float]] = {"numpy": [], "per-pixel": []}
    ratios = []
    for _ in range(args.repeats):
        t = time.perf_counter()
        for i in range(args.subpages):
            m.object_temperature(frames[i % 2], cal)
        vec_rate = args.subpages / (time.perf_counter() - t)
        n = max(10, args.subpages // 20)
        t = time.perf_counter()
        for i in range(n):
            to_per_pixel(frames[i % 2], cal)
        py_rate = n / (time.perf_counter() - t)
        rates["numpy"].append(vec_rate)
        rates["per-pixel"].append(py_rate)
        ratios.append(vec_rate / py_rate)
    for name, r in rates.items():
        med = statistics.median(r)
        print(f"{name:10s} median {med:9.0f} subpages/s = {med / 64:7.1f} x the sensor's 64 Hz")
    print(f"ratio numpy / per-pixel: median {statistics.median(ratios):.0f}x "
          f"(min {min(ratios):.0f}, max {max(ratios):.0f})")  # fmt: skip


if __name__ == "__main__":
    main()
