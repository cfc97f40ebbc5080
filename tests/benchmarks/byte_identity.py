"""Behaviour byte for byte: fingerprints of what the commands write and print.

For a refactoring that must change nothing a user sees (issue 14): run it
before the change, keep the JSON, run it after with ``--compare``:

    python -m tests.benchmarks.byte_identity --work /tmp/before --out before.json
    python -m tests.benchmarks.byte_identity --work /tmp/after --compare before.json

It runs the real ``todo`` commands in subprocesses: the simulated ``paper``
preset (every file's sha256), ``info``/``validate --json``, ``split``, fold 1
trained at Nf=3, Nr=1 with the paper's recipe on 2 threads (the checkpoint's
sha256 and its run.json), ``eval``/``baseline --json`` on it, and the
``tiny`` preset's sweep (``results.csv``, ``results.md``). Wall times, which
differ between any two runs, are masked in printed output and dropped from
run.json; nothing else is. About 4 minutes on 2 idle cores.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

# "in 12.1 s", "about 2.0 min": wall times, the only thing allowed to differ
_TIMES = re.compile(r"\b\d+(\.\d+)? (s|min|h)\b")
_TIMING_KEYS = {"epoch_seconds", "seconds"}


def _todo(*argv: str | Path, cwd: Path) -> str:
    done = subprocess.run(
        [sys.executable, "-m", "thermal_odometry_cli", *map(str, argv)],
        cwd=cwd,
        capture_output=True,
        text=True,
    )
    if done.returncode != 0:
        raise SystemExit(f"todo {' '.join(map(str, argv))} failed:\n{done.stderr}")
    return _TIMES.sub("<time>", done.stdout)


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _files(root: Path) -> dict[str, str]:
    """sha256 of every file under ``root`` by relative path (the manifest as parsed JSON
    without its creation time, which is the clock's)."""
    out = {}
    for p in sorted(root.rglob("*")):
        if not p.is_file():
            continue
        rel = str(p.relative_to(root))
        if p.name == "manifest.json":
            m = json.loads(p.read_text())
            m.pop("created_utc", None)
            out[rel] = hashlib.sha256(json.dumps(m, sort_keys=True).encode()).hexdigest()
        else:
            out[rel] = _sha(p)
    return out


def _drop_timings(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _drop_timings(v) for k, v in obj.items() if k not in _TIMING_KEYS}
    if isinstance(obj, list):
        return [_drop_timings(v) for v in obj]
    return obj


def fingerprint(work: Path) -> dict[str, Any]:
    work.mkdir(parents=True, exist_ok=True)
    fp: dict[str, Any] = {}
    fp["simulate paper"] = _todo("simulate", "--preset", "paper", "--data", "paper", cwd=work)
    fp["paper files"] = _files(work / "paper")
    fp["info"] = _todo("info", "--data", "paper", "--json", cwd=work)
    fp["validate"] = _todo("validate", "--data", "paper", "--json", "-q", cwd=work)
    fp["split"] = _todo("split", "--data", "paper", cwd=work)
    fp["train"] = _todo("train", "--nf", "3", "--nr", "1", "--fold", "1", "--threads", "2",
                        "--data", "paper", "--runs", "runs", "-q", cwd=work)  # fmt: skip
    run = work / "runs" / "nf3-nr1" / "fold-1"
    fp["checkpoint.pt"] = _sha(run / "checkpoint.pt")
    fp["run.json"] = _drop_timings(json.loads((run / "run.json").read_text()))
    fp["eval"] = _todo("eval", "--fold", "1", "--data", "paper", "--runs", "runs", "--json",
                       "--plots", "plots", cwd=work)  # fmt: skip
    fp["baseline"] = _todo("baseline", "--fold", "1", "--data", "paper", "--json", cwd=work)
    fp["simulate tiny"] = _todo("simulate", "--preset", "tiny", "--data", "tiny", cwd=work)
    fp["tiny files"] = _files(work / "tiny")
    _todo("split", "--data", "tiny", cwd=work)
    fp["sweep"] = _todo("sweep", "--data", "tiny", "--runs", "sw", "--nf", "2-3", "--nr", "1-2",
                        "--folds", "1,2", "--epochs", "1", "-q", cwd=work)  # fmt: skip
    for name in ("results.csv", "results.md"):
        fp[f"sweep {name}"] = _sha(work / "sw" / "sweep" / name)
    return fp


def compare(now: dict[str, Any], before: dict[str, Any]) -> list[str]:
    """The keys whose values differ, with a short description of how."""
    diffs = []
    for key in sorted(set(now) | set(before)):
        a, b = before.get(key), now.get(key)
        if a == b:
            continue
        if isinstance(a, dict) and isinstance(b, dict):
            inner = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
            diffs.append(f"{key}: {len(inner)} differ, e.g. {inner[:5]}")
        else:
            diffs.append(f"{key}: differs")
    return diffs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, required=True, help="an empty folder to work in")
    ap.add_argument("--out", type=Path, help="write the fingerprints here (JSON)")
    ap.add_argument("--compare", type=Path, help="fingerprints of a run before the change")
    args = ap.parse_args()
    fp = fingerprint(args.work)
    if args.out:
        args.out.write_text(json.dumps(fp, indent=1, sort_keys=True) + "\n")
    if args.compare:
        diffs = compare(fp, json.loads(args.compare.read_text()))
        for d in diffs:
            print(d)
        print(f"{len(fp)} fingerprints, {len(diffs)} differ")
        raise SystemExit(1 if diffs else 0)


if __name__ == "__main__":
    main()
