"""The comparison of docs/results.md under either physics: CNN, CNN with --augment, baseline
raw and calibrated, on held-out folds of every environment.

Run on demand (not part of the test suite; each CNN fold trains 40 epochs, about 2
minutes on 2 cores):

    python -m tests.benchmarks.physics_results --physics realistic --data paper-real \\
        --runs runs-real --out results-real [--augment] [--model corr] [--folds 13-18] [--no-cnn]
    python -m tests.benchmarks.physics_results --data paper-real --out results-real \\
        --model shift --ensemble runs-a --ensemble runs-b [--folds 13-18]
    python -m tests.benchmarks.physics_results --report results-real results-ideal

Simulates the ``paper`` preset with ``--physics`` into --data if it is not there,
writes the folds of ``--test-env`` (default ``all``: 18 folds, each holding out one
acquisition; folds 13-18 are the garden's), trains Nf=3, Nr=1 for 40 epochs on each
fold asked for (skipping finished runs), and evaluates the CNN and the baseline on
the same windows. The baseline is calibrated on the fold's training acquisitions
(``todo baseline``'s gain), with the lens remap declared as the lens the dataset's
sensor was drawn with (what an engineer who calibrated the lens would declare; the
ideal physics' lens is equal-angle, no remap). One JSON per fold goes to --out (a
finished fold is not evaluated again), and a markdown table is printed. ``--report``
reads such folders (one per physics) and prints docs/results.md's summary tables:
the median RMSE per held-out environment of every estimator under each physics, and
the bias by speed on the garden folds. ``--ensemble RUNS`` (twice or more) trains
nothing: it evaluates, on each fold, the mean of the estimates of that fold's runs in
those directories (each trained by this script first), named by its members' recipes.
The numbers are simulated.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path
from typing import Any

from thermal_odometry_cli.dataset.schema import MANIFEST_FILE, Manifest
from thermal_odometry_cli.dataset.split import write_folds
from thermal_odometry_cli.evaluation.calibration import ShiftCache
from thermal_odometry_cli.evaluation.evaluate import evaluate_baseline, evaluate_with_baseline
from thermal_odometry_cli.evaluation.remap import DeclaredLens
from thermal_odometry_cli.model.checkpoint import CHECKPOINT_FILE, read_run_info, run_dir
from thermal_odometry_cli.model.names import parse_model_options
from thermal_odometry_cli.sim.presets import SimulateConfig, simulate_dataset
from thermal_odometry_cli.training.fit import TrainConfig, train

HORIZONS = ("1s", "10s", "60s")


def _folds(spec: str | None, available: list[int]) -> list[int]:
    if not spec:
        return available
    out: list[int] = []
    for part in spec.split(","):
        lo, _, hi = part.partition("-")
        out += list(range(int(lo), int(hi or lo) + 1))
    return [k for k in out if k in available]


def _kind(
    model: str,
    options: dict[str, Any],
    every_frame: bool,
    inner_val: bool,
    augment: bool,
    seed: int = 0,
) -> str:
    """A recipe's name in the output files: ``shift-warp2-augment``, ``shift-warp2-seed1-augment``
    (the seed where it is not the default 0)."""
    name = "cnn" if model == "paper" else model
    name += "".join(f"-{k}{v}" for k, v in sorted(options.items()))
    name += f"-seed{seed}" if seed else ""
    name += "-every-frame" if every_frame else ""
    name += "-inner-val" if inner_val else ""
    return f"{name}-augment" if augment else name


def _ensemble_kind(paths: list[Path]) -> str:
    """``ensemble-A+B``, A and B its members' recipes (:func:`_kind`, from their runs)."""
    kinds = []
    for p in paths:
        info = read_run_info(p.parent)
        if info is None:
            raise SystemExit(f"{p.parent} has no run.json: not a run of this script")
        r = info["recipe"]
        kinds.append(
            _kind(
                r["model"],
                r.get("model_options") or {},
                bool(r.get("every_frame")),
                bool(r.get("inner_val")),
                bool(r.get("augment")),
                int(r.get("seed", 0)),
            )
        )
    return "ensemble-" + "+".join(kinds)


def _declared_lens(manifest: Manifest) -> DeclaredLens:
    draws = (manifest.simulator or {}).get("draws")
    if not draws:
        return DeclaredLens()
    s = draws["sensor"]
    return DeclaredLens(s["projection"], float(s["k1"]), float(s["k2"]))


def _summary(r: dict[str, Any]) -> dict[str, Any]:
    keep = (
        "rmse",
        "mse_normalized",
        "per_speed",
        "heading_rmse_deg",
        "n_windows",
        "bound_rms",
        "efficiency",
        "params",
        "macs",
        "every_frame",
        "architecture",
    )
    return {k: r[k] for k in keep if k in r}


def _rows(folder: Path) -> dict[str, dict[int, dict[str, Any]]]:
    """kind -> fold -> row, of every JSON in ``folder``."""
    out: dict[str, dict[int, dict[str, Any]]] = {}
    for p in sorted(folder.glob("*-fold-*.json")):
        row = json.loads(p.read_text())
        out.setdefault(row["kind"], {})[row["fold"]] = row
    return out


ESTIMATORS = (
    ("CNN", "cnn", "cnn"),
    ("CNN --augment", "cnn-augment", "cnn"),
    ("corr", "corr", "cnn"),
    ("corr --augment", "corr-augment", "cnn"),
    ("baseline raw", "baseline", "baseline"),
    ("baseline calibrated", "baseline", "calibrated"),
)


def _estimators(
    by_physics: dict[str, dict[str, dict[int, dict[str, Any]]]],
) -> list[tuple[str, str, str]]:
    """:data:`ESTIMATORS`, then every other kind of model run found (a recipe with
    ``--model-option`` or ``--every-frame``), named by its kind."""
    known = {kind for _, kind, _ in ESTIMATORS}
    extra = sorted({k for rows in by_physics.values() for k in rows} - known)
    models = [e for e in ESTIMATORS if e[2] == "cnn"]
    baselines = [e for e in ESTIMATORS if e[2] != "cnn"]
    return models + [(k, k, "cnn") for k in extra] + baselines


def report(folders: list[Path]) -> None:
    """The summary tables of docs/results.md from ``physics_results`` output folders."""
    by_physics: dict[str, dict[str, dict[int, dict[str, Any]]]] = {}
    for folder in folders:
        rows = _rows(folder)
        physics = next(iter(next(iter(rows.values())).values()))["physics"]
        by_physics[physics] = rows
    envs = ("lab", "dining", "kitchen", "garden")
    shown = [
        e for e in _estimators(by_physics) if any(e[1] in rows for rows in by_physics.values())
    ]
    print("| held out | physics | " + " | ".join(name for name, _, _ in shown) + " |")
    print("|---|---|" + "---|" * len(shown))
    for env in envs:
        for physics, rows in by_physics.items():
            cells = [env, physics]
            for _, kind, key in shown:
                vals = [
                    r[key]["rmse"]
                    for r in rows.get(kind, {}).values()
                    if r["held_out"].startswith(env + "-") and r.get(key)
                ]
                cells.append(f"{statistics.median(vals):.2f} ({len(vals)})" if vals else "-")
            print("| " + " | ".join(cells) + " |")
    print()
    print("Bias (deg/s, median over the garden folds) by |speed|:")
    print()
    print("| physics | estimator | " + " | ".join(f"{v}" for v in range(20, 201, 20)) + " |")
    print("|---|---|" + "---|" * 10)
    for physics, rows in by_physics.items():
        for name, kind, key in _estimators(by_physics):
            garden = [r for r in rows.get(kind, {}).values() if r["held_out"].startswith("garden")]
            if not garden or not garden[0].get(key):
                continue
            cells = [physics, name]
            for v in range(20, 201, 20):
                b = [p["bias"] for r in garden for p in r[key]["per_speed"] if p["speed"] == v]
                cells.append(f"{statistics.median(b):+.1f}" if b else "-")
            print("| " + " | ".join(cells) + " |")
    efficiency(by_physics)


def _by_fold(rows: dict[str, dict[int, dict[str, Any]]], key: str) -> dict[int, dict[str, Any]]:
    """One row per fold that carries ``key`` with the bound (any kind's)."""
    out: dict[int, dict[str, Any]] = {}
    for kind_rows in rows.values():
        for k, r in kind_rows.items():
            if r.get(key) and "bound_rms" in r[key]:
                out.setdefault(k, r)
    return out


def efficiency(by_physics: dict[str, dict[str, dict[int, dict[str, Any]]]]) -> None:
    """The median bound and each estimator's median efficiency (RMSE / bound) by |speed| over
    the garden folds and over the indoor ones, where the rows carry the bound; and a plot,
    ``efficiency-by-speed.png``, in the working directory."""
    speeds = list(range(20, 201, 20))
    lines: dict[str, list[float]] = {}

    def garden(held_out: str) -> bool:
        return held_out.startswith("garden")

    for group, test in (("garden", garden), ("indoor", None)):
        rows_out = []
        for physics, rows in by_physics.items():
            for name, kind, key in _estimators(by_physics):
                # the baseline is evaluated beside every model: any row of the fold has it
                pool = rows.get(kind, {}) if key == "cnn" else _by_fold(rows, key)
                sel = [
                    r
                    for r in pool.values()
                    if r.get(key)
                    and "bound_rms" in r[key]
                    and (test(r["held_out"]) if test else not r["held_out"].startswith("garden"))
                ]
                if not sel:
                    continue
                eff = []
                for v in speeds:
                    e = [
                        p["efficiency"] for r in sel for p in r[key]["per_speed"] if p["speed"] == v
                    ]
                    eff.append(statistics.median(e) if e else float("nan"))
                bound = statistics.median(r[key]["bound_rms"] for r in sel)
                overall = statistics.median(r[key]["efficiency"] for r in sel)
                rows_out.append((physics, name, len(sel), bound, overall, eff))
                lines[f"{name} ({physics}, {group})"] = eff
        if not rows_out:
            continue
        print()
        print(f"Efficiency (RMSE / Cramér-Rao bound, median over the {group} folds) by |speed|:")
        print()
        print("| physics | estimator | folds | bound RMS (deg/s) | overall | "
              + " | ".join(map(str, speeds)) + " |")  # fmt: skip
        print("|---|---|---|---|---|" + "---|" * len(speeds))
        for physics, name, n, bound, overall, eff in rows_out:
            cells = [physics, name, str(n), f"{bound:.3f}", f"{overall:.1f}"]
            print("| " + " | ".join(cells + [f"{e:.1f}" for e in eff]) + " |")
    if lines:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(7, 4))
        for label, eff in lines.items():
            ax.plot(speeds, eff, marker="o", label=label)
        ax.set_yscale("log")
        ax.set_xlabel("|speed| (deg/s)")
        ax.set_ylabel("RMSE / Cramér-Rao bound")
        ax.set_title("Efficiency against the bound (simulated; median over folds)")
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig("efficiency-by-speed.png", dpi=120)
        print("\nwrote efficiency-by-speed.png")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    if sys.argv[1:2] == ["--report"]:
        report([Path(p) for p in sys.argv[2:]])
        return
    ap.add_argument("--physics", choices=("realistic", "ideal"), default="realistic")
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--runs", type=Path, help="where the runs go (not with --ensemble)")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--test-env", default="all")
    ap.add_argument("--folds", default=None, help="e.g. 13-18 or 1,5,9")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--epochs", type=int, default=40)
    ap.add_argument("--augment", action="store_true")
    ap.add_argument("--seed", type=int, default=0, help="todo train --seed")
    ap.add_argument("--model", default="paper", help="todo train --model (paper: the CNN)")
    ap.add_argument("--model-option", action="append", default=[], help="todo train's")
    ap.add_argument("--every-frame", action="store_true", help="todo train --every-frame")
    ap.add_argument("--inner-val", action="store_true", help="todo train --inner-val")
    ap.add_argument("--no-cnn", action="store_true", help="the baseline only")
    ap.add_argument(
        "--ensemble",
        type=Path,
        action="append",
        default=[],
        help="a --runs directory already trained; twice or more: their fold's runs' mean",
    )
    args = ap.parse_args()
    if len(args.ensemble) == 1 or (args.ensemble and (args.runs or args.no_cnn)):
        ap.error("--ensemble takes two or more runs directories, without --runs or --no-cnn")
    if not args.ensemble and args.runs is None:
        ap.error("--runs is required (or --ensemble)")
    if not (args.data / MANIFEST_FILE).exists():
        simulate_dataset(SimulateConfig(data=args.data, preset="paper", physics=args.physics))
    manifest = Manifest.read(args.data)
    if manifest.physics != args.physics:
        raise SystemExit(f"{args.data} holds {manifest.physics} data, not {args.physics}")
    folds = {f.fold: f for f in write_folds(args.data, args.test_env)}
    lens = _declared_lens(manifest)
    cache = ShiftCache()
    args.out.mkdir(parents=True, exist_ok=True)
    options = parse_model_options(args.model, args.model_option)
    recipe = _kind(args.model, options, args.every_frame, args.inner_val, args.augment, args.seed)
    kind = "baseline" if args.no_cnn else recipe
    rows = []
    for k in _folds(args.folds, sorted(folds)):
        members = [run_dir(r, 3, 1, k, args.model) / CHECKPOINT_FILE for r in args.ensemble]
        if members:
            kind = _ensemble_kind(members)
        path = args.out / f"{kind}-fold-{k:02d}.json"
        if path.exists():
            rows.append(json.loads(path.read_text()))
            continue
        if members:
            both = evaluate_with_baseline(args.data, k, members, None, lens=lens, cache=cache)
            cnn, base = both.result, both.baseline
        elif args.no_cnn:
            base = evaluate_baseline(args.data, k, 3, 1, lens=lens, cache=cache)
            cnn = None
        else:
            r = train(
                TrainConfig(
                    data=args.data,
                    runs=args.runs,
                    fold=k,
                    epochs=args.epochs,
                    threads=args.threads,
                    augment=args.augment,
                    resume=True,
                    model=args.model,
                    model_options=options,
                    every_frame=args.every_frame,
                    inner_val=args.inner_val,
                    seed=args.seed,
                )
            )
            both = evaluate_with_baseline(
                args.data, k, r.run_dir / CHECKPOINT_FILE, None, lens=lens, cache=cache
            )
            cnn, base = both.result, both.baseline
        assert base.calibrated is not None and base.calibration is not None
        row = {
            "fold": k,
            "held_out": folds[k].test[0],
            "physics": args.physics,
            "kind": kind,
            "cnn": None if cnn is None else _summary(cnn.to_dict()),
            "baseline": _summary(base.to_dict()),
            "calibrated": _summary(base.calibrated.to_dict()),
            "calibration": base.calibration.to_dict(),
            **(
                {
                    "inner_val_rmse": r.inner_val_rmse,
                    "inner_val_rmse_by_environment": r.inner_val_rmse_by_env,
                }
                if not args.no_cnn and not members and args.inner_val
                else {}
            ),
        }
        path.write_text(json.dumps(row, indent=1) + "\n")
        rows.append(row)
        print(f"fold {k} ({row['held_out']}) done", flush=True)
    _print(rows)


def _print(rows: list[dict[str, Any]]) -> None:
    cols = [("cnn", "CNN"), ("baseline", "baseline raw"), ("calibrated", "baseline calibrated")]
    cols = [(key, name) for key, name in cols if rows and rows[0].get(key)]
    head = "| fold | held out | " + " | ".join(
        f"{n} RMSE | {n} nMSE | {n} heading 1/10/60 s" for _, n in cols
    )
    print(head + " |")
    print("|" + "---|" * (2 + 3 * len(cols)))
    for r in rows:
        cells = [str(r["fold"]), r["held_out"]]
        for key, _ in cols:
            m = r[key]
            h = "/".join(f"{m['heading_rmse_deg'].get(x, float('nan')):.1f}" for x in HORIZONS)
            cells += [f"{m['rmse']:.2f}", f"{m['mse_normalized']:.5f}", h]
        print("| " + " | ".join(cells) + " |")
    for env in sorted({r["held_out"].split("-")[0] for r in rows}):
        sub = [r for r in rows if r["held_out"].startswith(env)]
        cells = [f"median {env}", f"{len(sub)} folds"]
        for key, _ in cols:
            cells += [
                f"{statistics.median(r[key]['rmse'] for r in sub):.2f}",
                f"{statistics.median(r[key]['mse_normalized'] for r in sub):.5f}",
                "/".join(
                    f"{statistics.median(r[key]['heading_rmse_deg'][x] for r in sub):.1f}"
                    for x in HORIZONS
                ),
            ]
        print("| " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
