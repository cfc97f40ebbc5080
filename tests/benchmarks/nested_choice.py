"""Nested model selection: for each held-out fold, the candidate its own ``--inner-val``
runs choose, and what that choice reads on the fold's held-out acquisition.

Run on demand (not part of the test suite):

    python -m tests.benchmarks.nested_choice --data paper-real --folds 13-18 \\
        --recipe sp 'runs-iv{fold}-sp' runs-sp --recipe spz 'runs-iv{fold}-spz' runs-spz

Each ``--recipe NAME INNER HELD_OUT`` names a recipe, the ``--runs`` of its
``--inner-val`` training for each fold (``{fold}`` is replaced by the fold's number;
several, joined by commas, for inner runs of several ``--inner-val-offset``) and the
``--runs`` of its held-out training (every training acquisition). The candidates of a
fold are every recipe alone and the mean of every subset of them (``todo eval``'s
ensemble), each member as trained or with its gain refitted on its own training
acquisitions (:func:`~thermal_odometry_cli.training.gain.refit_gain`, as ``todo train
--refit-gain`` does), with at most ``--max-macs`` multiply-accumulates in all (default:
the paper CNN's at Nf=3, Nr=1). A fold's score of a candidate is the geometric mean of
its RMSE (deg/s) on the fold's inner acquisitions of the held-out acquisition's
environment (one garden acquisition for a garden fold: the one just before it,
:func:`inner_validation_split`; with ``--score-on all``, on all of them; with inner runs
of offsets 1 and 2, on the acquisitions of both). Runs joined by ``+`` (in INNER, within
each offset, and in HELD_OUT) are seeds of one recipe, its member the mean of their
speeds (each seed refitted on its own): their multiply-accumulates add up, and runs
whose recipes differ in more than the seed, or share one, are refused. With
``--share-inner`` a fold also takes the inner runs of the other folds of its environment
that never trained on its held-out acquisition: a run trained without acquisitions a and
b (fold a's, validating on b) validates fold b on a, so that offsets 1 and 2 of every
garden fold and offset 3 of half of them cover each fold's five training gardens. Its
score is then on each of them, each by a model that never trained on it. The fold's own
runs come first: another fold's run on an acquisition they already validate is left out,
and two of its own on one acquisition are refused.
The fold takes the lowest; within ``--tolerance`` (1%) of it, the fewest MACs. Only then
is the held-out acquisition read: the same candidate, from the held-out runs, gives its
RMSE on the segment windows and its heading error after 60 s over every frame. No
held-out window reaches the choice: each fold's choice rests on runs that never read its
held-out acquisition. A run that is unfinished (fewer epochs done than its recipe's) or
not the fold's own (its held-out and inner acquisitions) is refused, the held-out runs as
well as the inner ones. With ``--choose-only`` it stops before the held-out acquisition:
each fold's choice and the held-out runs it needs, so that only those need training. The
numbers are simulated.
"""

from __future__ import annotations

import argparse
import itertools
import math
import statistics
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from tests.benchmarks.flat_gain import _both, _heading, _rmse, _Windows
from tests.benchmarks.physics_results import _folds
from thermal_odometry_cli.dataset.schema import Manifest
from thermal_odometry_cli.dataset.split import Fold, read_folds
from thermal_odometry_cli.dataset.split import fold as get_fold
from thermal_odometry_cli.model.checkpoint import load_model, read_run_info, run_dir
from thermal_odometry_cli.model.zoo import build_model, count_macs
from thermal_odometry_cli.training.fit import inner_validation_split


@dataclass(frozen=True)
class Candidate:
    """Members as ``(recipe, refitted)``; its score and multiply-accumulates."""

    members: tuple[tuple[str, bool], ...]
    score: float
    macs: int

    @property
    def name(self) -> str:
        parts = [f"{r}{' refitted' if f else ''}" for r, f in self.members]
        return parts[0] if len(parts) == 1 else "mean of " + " + ".join(parts)


def choose(candidates: list[Candidate], tolerance: float = 0.01) -> Candidate:
    """The lowest score; among those within ``tolerance`` of it, the fewest MACs (then
    the lower score)."""
    best = min(c.score for c in candidates)
    near = [c for c in candidates if c.score <= best * (1 + tolerance)]
    return min(near, key=lambda c: (c.macs, c.score))


def candidates(
    preds: dict[tuple[str, bool], dict[str, np.ndarray]],
    ys: dict[str, np.ndarray],
    macs: dict[str, int],
    max_macs: int,
) -> list[Candidate]:
    """Every subset of the recipes, each member as trained or refitted, within
    ``max_macs``, scored by the geometric mean over ``ys``'s acquisitions of the RMSE of
    the members' mean speed."""
    recipes = sorted({r for r, _ in preds}, key=list(macs).index)
    out = []
    for n in range(1, len(recipes) + 1):
        for sub in itertools.combinations(recipes, n):
            if sum(macs[r] for r in sub) > max_macs:
                continue
            for flags in itertools.product((False, True), repeat=n):
                members = tuple(zip(sub, flags, strict=True))
                logs = [
                    math.log(_rmse(np.mean([preds[m][a] for m in members], axis=0), y))
                    for a, y in ys.items()
                ]
                score = math.exp(sum(logs) / len(logs))
                out.append(Candidate(members, score, sum(macs[r] for r in sub)))
    return out


def _check(d: Path, info: dict[str, Any], inner: list[str] | None, test: str, what: str) -> None:
    """Refuse a run that is unfinished, or not ``what`` (its inner acquisitions, held out)."""
    if not info or info.get("epochs_done") != info.get("recipe", {}).get("epochs"):
        raise SystemExit(f"{d} is not a finished run")
    held = info.get("inner_validation", {}).get("acquisitions")
    if (held, info.get("test_acquisitions")) != (inner, [test]):
        raise SystemExit(f"{d} is not {what}")


def _seeds(root: str, k: int) -> tuple[Path, ...]:
    """Fold ``k``'s run dirs of ``root`` (``{fold}`` for the fold; seeds joined by
    ``+``)."""
    return tuple(
        run_dir(Path(r.replace("{fold}", str(k))), 3, 1, k, "shift") for r in root.split("+")
    )


def _check_seeds(dirs: tuple[Path, ...]) -> tuple[int, ...]:
    """The seeds of one member's runs, sorted; refused where their recipes differ in more
    than the seed, or two share one."""
    recipes = [dict((read_run_info(d) or {}).get("recipe", {})) for d in dirs]
    seeds = [int(r.pop("seed", 0)) for r in recipes]
    if len(set(seeds)) != len(seeds) or any(r != recipes[0] for r in recipes):
        raise SystemExit(f"{' + '.join(map(str, dirs))} are not seeds of one recipe")
    return tuple(sorted(seeds))


def _mean_both(
    dirs: tuple[Path, ...], fit: list[str], xs: dict[str, np.ndarray], windows: _Windows
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """The mean over the seeds ``dirs`` of their speeds on ``xs``, as trained and with
    each seed's gain refitted on ``fit``."""
    both = [_both(d, fit, xs, windows) for d in dirs]
    before = {a: np.mean([b[0][a] for b in both], axis=0) for a in xs}
    after = {a: np.mean([b[1][a] for b in both], axis=0) for a in xs}
    return before, after


def _inner_runs(
    m: Manifest, folds: dict[int, Fold], k: int, inner: str, share: list[int] | None
) -> list[tuple[tuple[Path, ...], list[str], list[str], str, bool]]:
    """Fold ``k``'s inner runs among ``inner`` (roots joined by commas, ``{fold}`` for
    the fold, seeds joined by ``+``), its own first: each as ``(run dirs, one per seed,
    its fit acquisitions, the acquisitions it validates fold k on, a label, whether it
    is fold k's own)``. Without ``share`` fold k's own, each required; with it (the
    folds of k's environment), every one of those folds' runs that exists and never
    trained on fold k's held-out acquisition, fold k's own included. ``folds``: the
    manifest's folds by number."""
    held = folds[k].test[0]
    out = []
    for j in sorted(share or [k], key=lambda j: j != k):
        for root in inner.split(","):
            dirs = _seeds(root, j)
            if share and not all(d.exists() for d in dirs):
                if j == k:
                    print(
                        f"fold {k}: no run {' + '.join(map(str, dirs))}; other folds' runs stand in"
                    )
                continue
            info = read_run_info(dirs[0]) or {}
            offset = int(info.get("recipe", {}).get("inner_val_offset", 1))
            f = folds[j]
            fit, val = inner_validation_split(m, list(f.train), f.test, offset)
            if j != k and held not in val:
                continue  # it trained on fold k's held-out acquisition
            assert held not in fit  # nor in what a refitted member is refitted on
            for d in dirs:
                _check(d, read_run_info(d) or {}, val, f.test[0], f"fold {j}'s --inner-val run")
            if j == k:
                out.append((dirs, fit, val, "" if offset == 1 else f" (offset {offset})", True))
            else:  # fold j's held-out acquisition in place of fold k's
                val = [f.test[0], *(a for a in val if a != held)]
                out.append((dirs, fit, val, f" (fold {j}'s offset {offset})", False))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--folds", default=None, help="e.g. 13-18")
    ap.add_argument(
        "--recipe",
        nargs=3,
        action="append",
        required=True,
        metavar=("NAME", "INNER", "HELD_OUT"),
        help="a recipe, its --inner-val --runs ({fold} for the fold) and held-out --runs",
    )
    ap.add_argument("--max-macs", type=int, default=None)
    ap.add_argument("--tolerance", type=float, default=0.01)
    ap.add_argument(
        "--score-on",
        choices=("environment", "all"),
        default="environment",
        help="the inner acquisitions of the held-out one's environment (default), or all",
    )
    ap.add_argument(
        "--choose-only",
        action="store_true",
        help="print each fold's choice and the held-out runs it needs; read no held-out data",
    )
    ap.add_argument(
        "--share-inner",
        action="store_true",
        help="also score each fold on the inner runs of the other folds of its environment "
        "that never trained on its held-out acquisition (a run without a and b validates "
        "fold a on b and fold b on a)",
    )
    args = ap.parse_args()
    torch.set_num_threads(1)
    max_macs = args.max_macs or count_macs(build_model("paper", nf=3, nr=1))
    m = Manifest.read(args.data)
    env = {a.id: a.environment for a in m.acquisitions}
    listed = [int(f["fold"]) for f in (m.folds or {}).get("folds", [])]
    by_number = {f.fold: f for f in read_folds(m, args.data)}
    windows = _Windows(args.data)
    macs: dict[str, int] = {}
    seeds_of: dict[str, tuple[int, ...]] = {}  # each recipe's seeds, from its first inner run
    rows = []
    print(f"max MACs {max_macs:,}; within {args.tolerance:.0%} of the lowest, the fewest MACs")
    for k in _folds(args.folds, listed):
        f = get_fold(m, k, args.data)
        test = f.test[0]
        preds: dict[tuple[str, bool], dict[str, np.ndarray]] = {}
        ys: dict[str, np.ndarray] = {}
        same = [j for j in listed if env[by_number[j].test[0]] == env[test]]
        for n, inner, _ in args.recipe:
            preds[(n, False)], preds[(n, True)] = {}, {}
            seen: dict[str, Path] = {}
            for dirs, fit, val, label, own in _inner_runs(
                m, by_number, k, inner, same if args.share_inner else None
            ):
                d = dirs[0]
                seeds = _check_seeds(dirs)
                if seeds_of.setdefault(n, seeds) != seeds:
                    raise SystemExit(f"recipe {n}: {d} has other seeds than its other inner runs")
                if n not in macs:
                    macs[n] = sum(count_macs(load_model(s / "checkpoint.pt")[0]) for s in dirs)
                group = [a for a in val if args.score_on == "all" or env[a] == env[test]]
                mine = [a for a in group if env[a] == env[test]]
                if any(a in seen for a in mine) and not own:
                    continue  # another fold's run, on what the fold's own runs validate
                for a in mine:
                    if a in seen:
                        raise SystemExit(f"fold {k}: {a} is validated by both {seen[a]} and {d}")
                    seen[a] = d
                keys = {a: a + label for a in group}
                before, after = _mean_both(dirs, fit, {a: windows(a).x for a in group}, windows)
                for a, key in keys.items():
                    preds[(n, False)][key], preds[(n, True)][key] = before[a], after[a]
                    ys[key] = windows(a).y
        if not ys:
            raise SystemExit(f"fold {k}: no inner run validates it")
        if len({frozenset(p) for p in preds.values()}) != 1:
            raise SystemExit(
                f"fold {k}: the recipes' inner runs validate on different acquisitions"
            )
        cands = candidates(preds, ys, macs, max_macs)
        pick = choose(cands, args.tolerance)
        print(f"\nfold {k} (held out {test}; scored on {', '.join(ys)}):")
        for c in sorted(cands, key=lambda c: c.score):
            mark = " <- chosen" if c == pick else ""
            print(f"  {c.name:60s} {c.score:.3f}  {c.macs:,} MACs{mark}")
        if args.choose_only:
            needs = sorted({r for r, _ in pick.members})
            print(f"  needs the held-out runs of: {', '.join(needs)}")
            continue
        # only now the held-out acquisition: the chosen candidate from the held-out runs
        every, at, angle = windows.every(test)
        got = {}
        for n, _, held in args.recipe:
            if any(r == n for r, _ in pick.members):
                dirs = _seeds(held, k)
                for d in dirs:
                    _check(d, read_run_info(d) or {}, None, test, f"fold {k}'s held-out run")
                if _check_seeds(dirs) != seeds_of[n]:
                    raise SystemExit(
                        f"recipe {n}: its held-out runs have other seeds than its inner ones"
                    )
                before, after = _mean_both(dirs, list(f.train), {test: every.x}, windows)
                got[(n, False)], got[(n, True)] = before[test], after[test]
        p = np.mean([got[mb] for mb in pick.members], axis=0)
        r, h = _rmse(p[at], windows(test).y), _heading(angle, every.start, p, m.sensor.fps)
        rows.append((k, test, pick, r, h))
        print(f"  held out {test}: RMSE {r:.2f} deg/s, heading error after 60 s {h:.1f} deg")
    if not rows:
        return
    print("\n| fold | held out | chosen | MACs | inner score | held-out RMSE / heading 60 s |")
    print("|---|---|---|---|---|---|")
    for k, test, pick, r, h in rows:
        cells = f"{pick.name} | {pick.macs:,} | {pick.score:.2f} | {r:.2f} / {h:.1f}"
        print(f"| {k} | {test} | {cells} |")
    med_r = statistics.median(r for *_, r, _ in rows)
    med_h = statistics.median(h for *_, h in rows)
    print(f"| median | {len(rows)} folds | | | | {med_r:.2f} / {med_h:.1f} |")


if __name__ == "__main__":
    main()
