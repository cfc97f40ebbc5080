"""The crash test: SIGKILL a writing process at random instants, repair, validate.

A child process appends frames one at a time (as ``todo record`` does) and
prints how many it has appended after each call returns. The parent kills it
with SIGKILL right after reading a random count, so the kill lands anywhere in
the write cycle: mid-append, mid-flush of a part, during compaction or the
manifest write, or after close. After ``todo repair`` every directory must
validate cleanly and hold an exact prefix of the frames, missing at most one
durable unit of the frames the child had appended.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tests.factories import synthetic_batch
from thermal_odometry_cli.dataset.reader import load_frames
from thermal_odometry_cli.dataset.repair import repair_dataset
from thermal_odometry_cli.dataset.validate import validate_dataset

REPO = Path(__file__).resolve().parents[1]
UNIT = 4
TOTAL = 48

CHILD = """
import sys
from pathlib import Path
from tests.factories import synthetic_batch
from thermal_odometry_cli.dataset.writer import AcquisitionWriter, WriterConfig

root, mode, start, total = Path(sys.argv[1]), sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
config = WriterConfig(durable_frames=int(sys.argv[5]), shard_frames=16)
batch = synthetic_batch(total, seed=7)
if mode == "create":
    w = AcquisitionWriter.create(root, "garden", config=config)
else:
    w = AcquisitionWriter.resume(root, "garden-01", config=config)
print("open", flush=True)
for i in range(start, total):
    w.append(batch.slice(i, i + 1))
    print(i + 1, flush=True)
w.close()
print("closed", flush=True)
"""


def run_and_kill(root: Path, mode: str, start: int, kill_after: int, jitter_s: float = 0.0) -> int:
    """Run the child; SIGKILL it ``jitter_s`` after it reports ``kill_after`` frames.

    The jitter is not there to wait for anything: it moves the instant of the
    kill off the child's print statement, into the append, flush or close that
    follows. Returns the frames the child had acknowledged.
    """
    proc = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(root), mode, str(start), str(TOTAL), str(UNIT)],
        cwd=REPO,
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": str(REPO)},
    )
    assert proc.stdout is not None
    acked = start
    assert proc.stdout.readline().strip() == "open"
    for line in proc.stdout:
        word = line.strip()
        if word == "closed":
            acked = TOTAL
            break
        acked = int(word)
        if acked >= kill_after:
            break
    if jitter_s:
        time.sleep(jitter_s)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    return acked


def check_recovered(root: Path, acked: int) -> int:
    report = repair_dataset(root)
    assert report.exit_code in (0, 3)
    problems = validate_dataset(root).problems
    assert problems == [], "\n".join(map(str, problems))
    frames = load_frames(root, pixels="raw")
    n = len(frames)
    assert acked - UNIT <= n <= TOTAL, f"acked {acked}, recovered {n}"
    expected = synthetic_batch(TOTAL, seed=7)
    np.testing.assert_array_equal(frames.frame_index, np.arange(n))
    assert frames.pixels is not None
    np.testing.assert_array_equal(frames.pixels, expected.pixels[:n])
    np.testing.assert_array_equal(frames.speed_dps, expected.speed_dps[:n])
    return n


@pytest.mark.parametrize("seed", range(24))
def test_sigkill_at_any_instant_loses_at_most_one_durable_unit(tmp_path: Path, seed: int) -> None:
    rng = random.Random(seed)
    root = tmp_path / "data"
    acked = run_and_kill(
        root, "create", 0, kill_after=rng.randint(0, TOTAL + 2), jitter_s=rng.uniform(0, 0.004)
    )
    n = check_recovered(root, acked)
    if seed % 2 and n and n < TOTAL:
        # Resume the repaired acquisition, crash again, repair again.
        acked = run_and_kill(
            root, "resume", n, kill_after=rng.randint(n, TOTAL + 2), jitter_s=rng.uniform(0, 0.004)
        )
        check_recovered(root, acked)
