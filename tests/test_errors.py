"""Every failure a user can cause ends in one ``Error:`` line, never a traceback."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path
from typing import Any

import pytest
import torch
from click.testing import CliRunner

from thermal_odometry_cli.cli import cli
from thermal_odometry_cli.model.checkpoint import (
    CHECKPOINT_FILE,
    RUN_FILE,
    TrainingError,
    load_checkpoint,
)
from thermal_odometry_cli.training.fit import TrainConfig, train

ROOT = Path(__file__).resolve().parent.parent

# what each command must do against read-only folders: exit 0 (it only reads) or
# an Error line (exit 1) that names the read-only place
READS_ONLY = {"info", "validate", "baseline"}


def _read_only_run(ds: Path, ro: Path, rw: Path) -> list[dict[str, Any]]:
    """Run tests/readonly_driver.py with ``ds`` and ``ro`` read-only to the process."""
    driver = [sys.executable, str(ROOT / "tests" / "readonly_driver.py"), str(ds), str(ro), str(rw)]
    env = {**os.environ, "MPLBACKEND": "Agg"}
    if os.geteuid() == 0:  # root ignores permission bits: a read-only bind mount binds root too
        if shutil.which("unshare") is None:
            pytest.skip("running as root without unshare(1): cannot make a folder read-only")
        script = (
            'mount --bind -o ro "$1" "$1" && mount --bind -o ro "$2" "$2" && shift 2 && exec "$@"'
        )
        cmd = ["unshare", "-m", "--propagation", "private", "sh", "-c", script, "sh"]
        probe = subprocess.run([*cmd, str(ds), str(ro), "true"], capture_output=True, text=True)
        if probe.returncode != 0:
            pytest.skip(f"cannot bind-mount read-only here: {probe.stderr.strip()}")
        argv = [*cmd, str(ds), str(ro), *driver]
    else:
        for p in (ds, ro):
            subprocess.run(["chmod", "-R", "a-w", str(p)], check=True)
        argv = driver
    try:
        done = subprocess.run(argv, capture_output=True, text=True, cwd=rw, env=env, timeout=600)
    finally:
        if os.geteuid() != 0:
            for p in (ds, ro):
                subprocess.run(["chmod", "-R", "u+w", str(p)], check=True)
    assert done.returncode == 0, done.stderr
    return [json.loads(line) for line in done.stdout.splitlines() if line.startswith("{")]


@pytest.mark.slow  # opt-in (pytest -m slow); .ci/run runs it
@pytest.mark.filterwarnings("ignore::UserWarning")
def test_every_command_on_read_only_folders_ends_in_one_error_line(
    tiny_with_folds: Path, tmp_path: Path
) -> None:
    ds, ro, rw = tmp_path / "ds", tmp_path / "ro", tmp_path / "rw"
    shutil.copytree(tiny_with_folds, ds)
    ro.mkdir()
    rw.mkdir()
    train(TrainConfig(data=ds, runs=ro / "runs", fold=1, epochs=1, threads=1))
    results = _read_only_run(ds, ro, rw)
    assert len(results) >= 20
    for r in results:
        argv, code, output = r["argv"], r["exit_code"], r["output"]
        name = " ".join(argv)
        assert r["escaped"] is None, f"todo {name} raised:\n{r['escaped']}"
        assert "Traceback" not in output, name
        if argv[0] in READS_ONLY or (argv[0] == "train" and str(rw) in name):
            assert code == 0, f"todo {name}: {output}"
            continue
        if argv[0] == "eval" and "--plots" not in argv:  # a read-only run: metrics, no plots
            assert code == 0, f"todo {name}: {output}"
            assert "warning: no plots: cannot write" in output and "--plots DIR" in output
            continue
        lines = [line for line in output.splitlines() if line.strip()]
        usage = argv[0] == "view" and "nodir" in name  # a missing folder in --out: exit 2
        assert code == (2 if usage else 1), f"todo {name} exited {code}: {output}"
        assert lines[-1].startswith("Error: "), f"todo {name}: {output}"
        # the place it could not write, or (record opens its devices first) the port
        places = (str(ro), str(ds), "nodir", "no-camera")
        assert any(p in lines[-1] for p in places), lines[-1]
    by_name = {" ".join(r["argv"][:2]): r for r in results}
    assert "read-only file system" in by_name["split --data"]["output"]


# --- checkpoints: corrupt, unsafe and wrong-kind told apart ---------------------


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory, tiny_with_folds: Path) -> Path:
    runs = tmp_path_factory.mktemp("runs")
    r = train(TrainConfig(data=tiny_with_folds, runs=runs, fold=1, epochs=1, threads=1))
    return r.run_dir / CHECKPOINT_FILE


def test_a_text_file_is_not_a_checkpoint(tmp_path: Path) -> None:
    passwd = tmp_path / "passwd"
    passwd.write_text("root:x:0:0:root:/root:/bin/bash\n")
    with pytest.raises(TrainingError, match=r"is not a checkpoint \(not a PyTorch file\)"):
        load_checkpoint(passwd)


def test_a_truncated_checkpoint_is_corrupt_not_unsafe(checkpoint: Path, tmp_path: Path) -> None:
    cut = tmp_path / "cut.pt"
    data = checkpoint.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(TrainingError, match="truncated or damaged PyTorch file") as e:
        load_checkpoint(cut)
    assert "run code" not in str(e.value)
    empty = tmp_path / "empty.pt"
    empty.write_bytes(b"")
    with pytest.raises(TrainingError, match=r"is empty \(0 bytes\)"):
        load_checkpoint(empty)


def test_a_checkpoint_with_a_flipped_byte_fails_its_crc(checkpoint: Path, tmp_path: Path) -> None:
    bad = tmp_path / "bad.pt"
    data = bytearray(checkpoint.read_bytes())
    with zipfile.ZipFile(checkpoint) as z:
        info = max(z.infolist(), key=lambda i: i.file_size)  # the biggest tensor's storage
    offset = info.header_offset + 30 + len(info.filename) + len(info.extra) + 10
    data[offset] ^= 0xFF
    bad.write_bytes(bytes(data))
    with pytest.raises(TrainingError, match="damaged PyTorch file"):
        load_checkpoint(bad)


def test_a_torch_file_of_another_kind_is_not_a_todo_checkpoint(tmp_path: Path) -> None:
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(3)}, other)
    with pytest.raises(TrainingError, match="a PyTorch file but not a todo checkpoint"):
        load_checkpoint(other)


def test_eval_on_etc_passwd_is_one_error_line(tiny_with_folds: Path, tmp_path: Path) -> None:
    passwd = tmp_path / "passwd"
    passwd.write_text("root:x:0:0:root:/root:/bin/bash\n")
    argv = ["eval", "--data", str(tiny_with_folds), "--fold", "1", "--checkpoint", str(passwd)]
    r = CliRunner().invoke(cli, argv)
    assert r.exit_code == 1
    assert r.output.strip().splitlines() == [
        f"Error: {passwd} is not a checkpoint (not a PyTorch file); todo's checkpoints are "
        f"RUNS/nfN-nrR/fold-K/{CHECKPOINT_FILE}"
    ]


def test_a_damaged_run_file_is_a_clear_error(checkpoint: Path, tiny_with_folds: Path) -> None:
    run_file = checkpoint.parent / RUN_FILE
    saved = run_file.read_text()
    try:
        run_file.write_text(saved[: len(saved) // 2])
        argv = [
            "eval",
            "--data",
            str(tiny_with_folds),
            "--fold",
            "1",
            "--run",
            str(checkpoint.parent),
        ]
        r = CliRunner().invoke(cli, argv)
        assert r.exit_code == 1
        assert r.output.strip().splitlines()[-1].startswith(f"Error: {run_file} is damaged")
    finally:
        run_file.write_text(saved)


@pytest.mark.slow  # opt-in (pytest -m slow); .ci/run runs it
def test_eval_warns_when_the_run_was_trained_on_other_data(
    checkpoint: Path, tiny_with_folds: Path, tmp_path: Path
) -> None:
    other = tmp_path / "other"
    r = CliRunner().invoke(
        cli, ["simulate", "--preset", "tiny", "--seed", "7", "--data", str(other), "-q"]
    )
    assert r.exit_code == 0, r.output
    assert CliRunner().invoke(cli, ["split", "--data", str(other)]).exit_code == 0
    argv = [
        "eval",
        "--fold",
        "1",
        "--run",
        str(checkpoint.parent),
        "--plots",
        str(tmp_path),
        "--json",
    ]
    same = CliRunner().invoke(cli, [*argv, "--data", str(tiny_with_folds)])
    assert same.exit_code == 0, same.output
    assert json.loads(same.stdout)["trained_on_this_data"] is True
    assert "other data" not in same.stderr
    moved = CliRunner().invoke(cli, [*argv, "--data", str(other)])
    assert moved.exit_code == 0, moved.output
    assert json.loads(moved.stdout)["trained_on_this_data"] is False
    assert "warning: " in moved.stderr and "trained on other data" in moved.stderr


def test_a_checkpoint_that_does_not_fit_the_cnn_is_one_error_line(
    checkpoint: Path, tiny_with_folds: Path, tmp_path: Path
) -> None:
    ckpt = torch.load(checkpoint, weights_only=True)
    cases = {
        "nf5.pt": ({**ckpt, "nf": 5}, "weights do not fit the CNN at Nf=5"),
        "nr0.pt": ({**ckpt, "nr": 0}, "impossible settings (nr 0)"),
        "nf-text.pt": ({**ckpt, "nf": "three"}, "impossible settings (nf 'three')"),
        "v99.pt": ({**ckpt, "version": 99}, "format version 99; this todo reads versions up to 1"),
    }
    weights = dict(ckpt["model"])
    weights.pop(next(iter(weights)))
    cases["missing.pt"] = ({**ckpt, "model": weights}, "weights do not fit the CNN at Nf=3")
    for name, (obj, message) in cases.items():
        torch.save(obj, tmp_path / name)
        argv = ["eval", "--data", str(tiny_with_folds), "--fold", "1"]
        r = CliRunner().invoke(cli, [*argv, "--checkpoint", str(tmp_path / name)])
        assert r.exit_code == 1, (name, r.output)
        assert r.exception is None or isinstance(r.exception, SystemExit), name
        lines = r.output.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("Error: ") and message in lines[0], lines


def test_a_run_missing_its_checkpoint_or_its_run_file_is_not_trained_over(
    tiny_with_folds: Path, tmp_path: Path
) -> None:
    cfg = TrainConfig(data=tiny_with_folds, runs=tmp_path, fold=1, epochs=1, threads=1)
    run = train(cfg).run_dir
    saved = (run / CHECKPOINT_FILE).read_bytes()
    (run / CHECKPOINT_FILE).unlink()
    with pytest.raises(TrainingError, match=r"checkpoint.pt is missing: the run cannot be used"):
        train(cfg)
    (run / CHECKPOINT_FILE).write_bytes(saved)
    (run / RUN_FILE).unlink()
    with pytest.raises(TrainingError, match=r"holds a checkpoint.pt but no run.json"):
        train(cfg)
    assert (run / CHECKPOINT_FILE).read_bytes() == saved


def test_training_that_diverges_stops_with_the_reason(
    tiny_with_folds: Path, tmp_path: Path
) -> None:
    argv = ["train", "--data", str(tiny_with_folds), "--runs", str(tmp_path), "--fold", "1"]
    r = CliRunner().invoke(cli, [*argv, "--epochs", "3", "--lr", "1e30", "--threads", "1", "-q"])
    assert r.exit_code == 1
    assert "the loss became nan in epoch" in r.output and "lower --lr" in r.output


def test_json_output_is_strict_json() -> None:
    from thermal_odometry_cli.cli.common import echo_json

    runner = CliRunner()
    import click

    @click.command()
    def show() -> None:
        echo_json({"rmse": float("nan"), "rows": [1.0, float("inf")], "ok": 2.5})

    out = runner.invoke(show).output
    assert json.loads(out) == {"rmse": None, "rows": [1.0, None], "ok": 2.5}
    assert "NaN" not in out and "Infinity" not in out


def test_eval_fold_all_names_the_folds_without_a_run(
    checkpoint: Path, tiny_with_folds: Path
) -> None:
    runs = checkpoint.parent.parent.parent  # fold 1 only is trained there
    argv = ["eval", "--fold", "all", "--data", str(tiny_with_folds)]
    r = CliRunner().invoke(cli, [*argv, "--runs", str(runs)])
    assert r.exit_code == 1
    assert "no run for fold(s) 2, 3 in" in r.output and "1 of 3 folds have a run" in r.output
    r = CliRunner().invoke(cli, [*argv, "--runs", str(runs / "runz")])
    assert r.exit_code == 1 and "runz does not exist" in r.output


def test_view_out_under_a_file_says_it_is_a_file(tiny_with_folds: Path, tmp_path: Path) -> None:
    f = tmp_path / "notes"
    f.write_text("x")
    argv = ["view", "garden-01", "--data", str(tiny_with_folds), "--out", str(f / "x.gif")]
    r = CliRunner().invoke(cli, argv)
    assert r.exit_code == 2 and "is a file, not a folder" in r.output


def test_ctrl_c_in_train_says_what_is_kept_and_how_to_go_on(
    tiny_with_folds: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import thermal_odometry_cli.training.fit as fit

    def interrupted(*args: Any, **kw: Any) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(fit, "_save", interrupted)
    argv = ["train", "--data", str(tiny_with_folds), "--runs", str(tmp_path), "--fold", "1", "-q"]
    r = CliRunner().invoke(cli, [*argv, "--epochs", "1", "--threads", "1"])
    assert r.exit_code == 130
    assert r.stderr == (
        "Interrupted; each run keeps its last finished epoch: the same command with --resume "
        "continues.\n"
    )
