"""Benchmarks of the dataset layer: writer throughput, reader time and peak memory.

Run on demand (not part of the test suite):

    python -m tests.benchmarks.bench_dataset [--repeats 5] [--json]

Numbers are medians over ``--repeats`` runs, each reader run in a fresh
process so that its peak resident memory can be read (Linux VmHWM, reset with
/proc/self/clear_refs before the load). Every measurement has a baseline taken
in the same run: the writer against one plain ``pq.write_table`` of the same
frames (no durability), the reader against ``pq.read_table`` of the same shards
(the decode floor, without conversion or assembly). Results go in
docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from tests.factories import PAPER_COUNTS, synthetic_batch, write_dataset
from thermal_odometry_cli.dataset.writer import AcquisitionWriter, WriterConfig

REPO = Path(__file__).resolve().parents[2]

READ_CHILD = """
import gc, json, sys, time
from pathlib import Path
import numpy as np
import pyarrow.parquet as pq
from thermal_odometry_cli.dataset.reader import load_frames
from thermal_odometry_cli.dataset.schema import Manifest

def rss(key):
    for line in open("/proc/self/status"):
        if line.startswith(key):
            return int(line.split()[1]) * 1024
root, mode, warm = Path(sys.argv[1]), sys.argv[2], sys.argv[3] == "warm"
m = Manifest.read(root)
paths = [root / s.path for a in m.acquisitions for s in a.shards]
if warm:  # pay pyarrow's one-time start-up (code pages, thread pools) before measuring
    pq.read_table(paths[0], columns=["frame_index"])
gc.collect()
open("/proc/self/clear_refs", "w").write("5")
base = rss("VmRSS:")
t = time.perf_counter()
if mode == "floor":
    tables = [pq.read_table(p) for p in paths]
    nbytes = sum(t.nbytes for t in tables)
    n = sum(t.num_rows for t in tables)
else:
    f = load_frames(root, pixels=mode)
    nbytes, n = f.nbytes, len(f)
dt = time.perf_counter() - t
peak = rss("VmHWM:") - base
print(json.dumps({"seconds": dt, "peak_extra": peak, "nbytes": nbytes, "frames": n}))
"""


def bench_writer(tmp: Path, frames: int, repeats: int) -> dict[str, float]:
    import pyarrow.parquet as pq

    from thermal_odometry_cli.dataset.shards import WRITE_OPTIONS, batch_to_table

    batch = synthetic_batch(frames, seed=1)
    one_by_one, batched, plain = [], [], []
    for r in range(repeats):
        root = tmp / f"w{r}"
        t = time.perf_counter()
        with AcquisitionWriter.create(root, "lab", config=WriterConfig(durable_frames=8)) as w:
            for i in range(frames):
                w.append(batch.slice(i, i + 1))
        one_by_one.append(frames / (time.perf_counter() - t))
        t = time.perf_counter()
        with AcquisitionWriter.create(root, "lab", config=WriterConfig(durable_frames=8)) as w:
            w.append(batch)
        batched.append(frames / (time.perf_counter() - t))
        t = time.perf_counter()
        pq.write_table(
            batch_to_table(batch, "lab-09", "lab"), tmp / f"plain{r}.parquet", **WRITE_OPTIONS
        )
        plain.append(frames / (time.perf_counter() - t))
    return {
        "frames": frames,
        "durable_frames": 8,
        "append_one_frame_fps": statistics.median(one_by_one),
        "append_batch_fps": statistics.median(batched),
        "plain_write_table_fps": statistics.median(plain),
    }


def bench_reader(root: Path, repeats: int) -> dict[str, dict[str, float]]:
    out = {}
    for mode in ("floor", "celsius", "raw", "none"):
        for warm in ("warm", "cold"):
            runs = []
            for _ in range(repeats):
                res = subprocess.run(
                    [sys.executable, "-c", READ_CHILD, str(root), mode, warm],
                    capture_output=True,
                    text=True,
                    check=True,
                    cwd=REPO,
                    env={**os.environ, "PYTHONPATH": str(REPO)},
                )
                runs.append(json.loads(res.stdout))
            out[f"{mode}/{warm}"] = {
                "frames": runs[0]["frames"],
                "seconds": statistics.median(r["seconds"] for r in runs),
                "seconds_max": max(r["seconds"] for r in runs),
                "array_mb": runs[0]["nbytes"] / 1e6,
                "peak_extra_mb": statistics.median(r["peak_extra"] for r in runs) / 1e6,
                "peak_ratio": statistics.median(r["peak_extra"] / r["nbytes"] for r in runs),
            }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--writer-frames", type=int, default=2000)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        writer = bench_writer(tmp, args.writer_frames, args.repeats)
        root = tmp / "paper"
        t = time.perf_counter()
        write_dataset(root, PAPER_COUNTS, durable_frames=512)
        gen = time.perf_counter() - t
        reader = bench_reader(root, args.repeats)
        size = sum(p.stat().st_size for p in root.rglob("*.parquet"))
    result: dict[str, Any] = {
        "cpus": os.cpu_count(),
        "numpy": np.__version__,
        "writer": writer,
        "paper_dataset": {
            "frames": sum(map(sum, PAPER_COUNTS.values())),
            "bytes_on_disk": size,
            "generate_s": gen,
        },
        "reader": reader,
    }
    if args.json:
        print(json.dumps(result, indent=2))
        return
    w = writer
    print(
        f"writer ({w['frames']} frames, durable unit {w['durable_frames']}, fsync on), "
        f"median of {args.repeats}:"
    )
    print(f"  append one frame at a time  {w['append_one_frame_fps']:9.0f} frames/s")
    print(f"  append one batch            {w['append_batch_fps']:9.0f} frames/s")
    print(
        f"  baseline: one pq.write_table {w['plain_write_table_fps']:8.0f} frames/s (no durability)"
    )
    p = result["paper_dataset"]
    print(f"paper-sized dataset: {p['frames']} frames, {p['bytes_on_disk'] / 1e6:.1f} MB on disk")
    print(f"reader, median of {args.repeats} fresh processes (cold: pyarrow's start-up included):")
    for key, r in reader.items():
        mode, warm = key.split("/")
        label = "baseline pq.read_table" if mode == "floor" else f"load_frames(pixels={mode!r})"
        print(
            f"  {label:30s} {warm}  {r['seconds']:.3f} s (max {r['seconds_max']:.3f})"
            f"  arrays {r['array_mb']:6.1f} MB  peak extra {r['peak_extra_mb']:6.1f} MB"
            f" = {r['peak_ratio']:.2f} x arrays"
        )


if __name__ == "__main__":
    main()
