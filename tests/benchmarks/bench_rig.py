"""Benchmarks of the rig: the frame parser's throughput and the recorder's CPU use.

Run on demand (not part of the test suite):

    python -m tests.benchmarks.bench_rig [--repeats 5]

The parser is fed 2,000 frames in 4 KB reads (as a serial port delivers them);
the baseline is ``decode_frames`` on the same bytes already aligned (no
search, no resync). The recorder records 480 frames from the emulated rig at
1x (real time, 60 s) and reports its own process CPU time per second of
recording; the emulated devices run in threads of the same process, so their
CPU is measured alone first and subtracted.
"""

from __future__ import annotations

import argparse
import resource
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from thermal_odometry_cli.rig.camera import FrameParser, decode_frames, encode_frames


def cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def bench_parser(repeats: int) -> None:
    rng = np.random.default_rng(0)
    data = encode_frames(
        rng.integers(1500, 3500, (2000, 24, 32)).astype(np.int16), np.full(2000, 2500)
    )
    parse, plain = [], []
    for _ in range(repeats):
        p = FrameParser()
        t = time.perf_counter()
        n = sum(len(p.feed(data[i : i + 4096])) for i in range(0, len(data), 4096))
        parse.append(n / (time.perf_counter() - t))
        t = time.perf_counter()
        decode_frames(data)
        plain.append(2000 / (time.perf_counter() - t))
    med = statistics.median(parse)
    print(f"parser, 4 KB reads:        {med:9.0f} frames/s (median of {repeats})")
    print(f"baseline, aligned decode:  {statistics.median(plain):9.0f} frames/s")
    print(f"the sensor's fastest, 64 Hz setting = 32 frames/s: {med / 32:.0f}x margin")


def bench_recorder(seconds: float) -> None:
    from thermal_odometry_cli.rig.record import RecordConfig, record
    from thermal_odometry_cli.sim.devices import EmulatedRig, RigWorld

    frames = int(seconds * 8)
    with EmulatedRig(RigWorld("garden", 0, 1), speedup=1.0) as rig:
        c0, t0 = cpu(), time.perf_counter()
        time.sleep(5.0)
        emu = (cpu() - c0) / (time.perf_counter() - t0)
        with tempfile.TemporaryDirectory() as d:
            c0, t0 = cpu(), time.perf_counter()
            r = record(
                RecordConfig(Path(d), "garden", rig.camera_path, rig.servo_path, frames=frames)
            )
            both = (cpu() - c0) / (time.perf_counter() - t0)
    print(
        f"recorder at 1x, {r.frames} frames in {r.seconds:.1f} s: process CPU {both:.1%} "
        f"of a core, emulated devices alone {emu:.1%}: recorder about {both - emu:.1%}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--record-seconds", type=float, default=60.0)
    args = ap.parse_args()
    bench_parser(args.repeats)
    bench_recorder(args.record_seconds)


if __name__ == "__main__":
    main()
