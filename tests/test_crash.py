"""The crash test: SIGKILL a writing process at random instants, repair, validate.

A child process appends frames one at a time (as ``todo record`` does), now
and then flushing a short part (as a stalled camera would), and prints how
many frames it has appended after each call returns. The parent kills it with
SIGKILL a random moment after a random count, so the kill lands anywhere:
while the dataset and its first manifest are created, mid-append, mid-flush of
a part, during compaction or the manifest write, or after close. Whatever the
child printed before it died is read back afterwards, so the loss is measured
against what had really been appended. After ``todo repair`` every directory
must validate cleanly and hold an exact prefix of the frames, missing at most
one durable unit.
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
from thermal_odometry_cli.dataset.schema import MANIFEST_FILE
from thermal_odometry_cli.dataset.validate import validate_dataset

REPO = Path(__file__).resolve().parents[1]
UNIT = 4
SHARD = 10  # not a multiple of UNIT, and parts of odd sizes: shards end mid-sequence
TOTAL = 48

CHILD = """
import sys
from pathlib import Path
from tests.factories import synthetic_batch
from thermal_odometry_cli.dataset.writer import AcquisitionWriter, WriterConfig

root, mode, start, total = Path(sys.argv[1]), sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
config = WriterConfig(durable_frames=int(sys.argv[5]), shard_frames=int(sys.argv[6]))
flush_at = {int(v) for v in sys.argv[7].split(",") if v}
batch = synthetic_batch(total, seed=7)
print("ready", flush=True)
if mode == "create":
    w = AcquisitionWriter.create(root, "garden", config=config)
else:
    w = AcquisitionWriter.resume(root, "garden-01", config=config)
print("open", flush=True)
for i in range(start, total):
    w.append(batch.slice(i, i + 1))
    if i in flush_at:
        w.flush()
    print(i + 1, flush=True)
w.close()
print("closed", flush=True)
"""


def run_and_kill(
    root: Path, mode: str, start: int, kill_after: int, jitter_s: float, flush_at: set[int]
) -> int:
    """Run the child; SIGKILL it ``jitter_s`` after it reports ``kill_after`` frames
    (-1: after it is ready to open the writer). Returns the frames it had appended.

    The jitter is not there to wait for anything: it moves the instant of the
    kill off the child's print statement, into whatever the child does next.
    """
    args = [str(root), mode, str(start), str(TOTAL), str(UNIT), str(SHARD)]
    proc = subprocess.Popen(
        [sys.executable, "-c", CHILD, *args, ",".join(map(str, sorted(flush_at)))],
        cwd=REPO,
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": str(REPO)},
    )
    assert proc.stdout is not None
    assert proc.stdout.readline().strip() == "ready"
    seen: list[str] = []
    if kill_after >= 0:
        for line in proc.stdout:
            seen.append(line.strip())
            if seen[-1] == "closed" or (seen[-1].isdigit() and int(seen[-1]) >= kill_after):
                break
    if jitter_s:
        time.sleep(jitter_s)
    proc.send_signal(signal.SIGKILL)
    seen += proc.stdout.read().split()  # what it printed before the kill landed
    proc.wait()
    acked = start
    for word in seen:
        if word.isdigit():
            acked = int(word)
        elif word == "closed":
            acked = TOTAL
    return acked


def check_recovered(root: Path, acked: int) -> int:
    report = repair_dataset(root)
    assert report.exit_code in (0, 3)
    if not (root / MANIFEST_FILE).exists():
        # Killed before the first manifest was complete: nothing was ever written.
        assert acked == 0 and report.frames == 0
        return 0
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
    flush_at = {rng.randrange(TOTAL) for _ in range(4)}
    # One seed in four dies while the dataset is being created.
    kill_after = -1 if seed % 4 == 0 else rng.randint(0, TOTAL + 2)
    jitter = rng.uniform(0, 0.03 if kill_after < 0 else 0.004)
    acked = run_and_kill(root, "create", 0, kill_after, jitter, flush_at)
    n = check_recovered(root, acked)
    if seed % 2 and n and n < TOTAL:
        # Resume the repaired acquisition, crash again, repair again.
        acked = run_and_kill(
            root, "resume", n, rng.randint(n, TOTAL + 2), rng.uniform(0, 0.004), flush_at
        )
        check_recovered(root, acked)
