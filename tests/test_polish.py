"""`todo release --json` and its warnings, quoted next steps, `todo view`'s mistakes, the
GIF's colour bar, and the eval plots with the baseline beside the CNN."""

from __future__ import annotations

import hashlib
import json
import shlex
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner

from tests.factories import write_dataset
from thermal_odometry_cli.cli import cli
from thermal_odometry_cli.evaluation.result import EvalResult
from thermal_odometry_cli.release.config import ReleaseConfig

# the template's questions, in its order (recorded data: consent is asked)
UNANSWERED_FIELDS = [
    "authors",
    "contact",
    "url",
    "description",
    "purpose",
    "funding",
    "collectors",
    "ethical_review",
    "consent",
    "intended_uses",
    "out_of_scope_uses",
    "limitations",
    "maintenance",
    "other",
]


@pytest.fixture
def runner(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> CliRunner:
    """A runner in a directory holding ./data (lab-01: 40, garden-01: 60, garden-02: 50)."""
    monkeypatch.chdir(tmp_path)
    write_dataset(Path("data"), {"lab": [40], "garden": [60, 50]})
    return CliRunner()


# --- todo release ----------------------------------------------------------


def test_release_init_json_names_the_file_and_its_unanswered_questions(runner: CliRunner) -> None:
    result = runner.invoke(cli, ["release", "init", "--json"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout) == {
        "config": "release.toml",
        "unanswered": UNANSWERED_FIELDS,
    }
    assert Path("release.toml").is_file()


def test_release_json_says_what_was_written(runner: CliRunner) -> None:
    runner.invoke(cli, ["release", "init"])
    result = runner.invoke(cli, ["release", "--version", "1.2.3", "--json"])
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)  # one object: the warnings go to stderr only
    archive = Path("dist/thermal-odometry-1.2.3.tar.gz")
    digest = hashlib.sha256(archive.read_bytes()).hexdigest()
    assert {k: v for k, v in out.items() if k != "warnings"} == {
        "version": "1.2.3",
        "directory": "dist/thermal-odometry-1.2.3",
        "archive": str(archive),
        "sha256": digest,
        "sha256_file": "dist/thermal-odometry-1.2.3.tar.gz.sha256",
        "bytes": archive.stat().st_size,
        "files": len(Path("dist/thermal-odometry-1.2.3/SHA256SUMS").read_text().splitlines()),
    }
    assert Path(out["sha256_file"]).read_text() == f"{digest}  thermal-odometry-1.2.3.tar.gz\n"
    assert len(out["warnings"]) == len(UNANSWERED_FIELDS)

    result = runner.invoke(cli, ["release", "verify", str(archive), "--json"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout) == {
        "path": str(archive),
        "ok": True,
        "files": out["files"],
        "problems": [],
    }


def test_release_verify_json_lists_the_problems_and_exits_1(runner: CliRunner) -> None:
    runner.invoke(cli, ["release", "init"])
    assert runner.invoke(cli, ["release"]).exit_code == 0
    target = Path("dist/thermal-odometry-0.1.0")
    (target / "LICENSE").write_text("changed\n")
    result = runner.invoke(cli, ["release", "verify", str(target), "--json"])
    assert result.exit_code == 1
    assert json.loads(result.stdout) == {
        "path": str(target),
        "ok": False,
        "files": len((target / "SHA256SUMS").read_text().splitlines()),
        "problems": ["LICENSE: sha256 differs from SHA256SUMS"],
    }


def test_release_of_the_untouched_template_warns_about_each_unanswered_field(
    runner: CliRunner,
) -> None:
    runner.invoke(cli, ["release", "init"])
    result = runner.invoke(cli, ["release"])
    assert result.exit_code == 0, result.output
    lines = result.stderr.splitlines()
    assert [line.split()[2] for line in lines] == UNANSWERED_FIELDS
    for field, line in zip(UNANSWERED_FIELDS, lines, strict=True):
        assert line.startswith(f"warning: release.toml: {field} is not answered; write {field} = ")
    assert lines[0] == (
        'warning: release.toml: authors is not answered; write authors = ["Family, Given"], one '
        "entry per person or organisation; until then CITATION.cff and croissant.json name the "
        'author "Unknown"'
    )
    assert result.stdout.startswith("built dist/thermal-odometry-0.1.0\n")  # stdout as before
    # the warning tells the truth: the citation names "Unknown"
    assert '  - name: "Unknown"' in Path("dist/thermal-odometry-0.1.0/CITATION.cff").read_text()


def test_answered_fields_give_no_warning_and_quiet_prints_none(runner: CliRunner) -> None:
    answers = {f: "an answer" for f in UNANSWERED_FIELDS if f != "authors"}
    toml = 'authors = ["Doe, Jane"]\nlicense = "CC-BY-4.0"\n' + "".join(
        f'{k} = "{v}"\n' for k, v in answers.items()
    )
    Path("release.toml").write_text(toml)
    result = runner.invoke(cli, ["release", "--version", "1.0.0"])
    assert (result.exit_code, result.stderr) == (0, "")
    Path("release.toml").write_text('authors = ["Doe, Jane"]\n')
    result = runner.invoke(cli, ["--quiet", "release", "--version", "2.0.0"])
    assert (result.exit_code, result.stderr) == (0, "")


def test_release_warnings_come_from_the_library_and_name_unknown_keys(tmp_path: Path) -> None:
    path = tmp_path / "release.toml"
    path.write_text('auther = ["Doe, Jane"]\ncontact = "  "\n')
    cfg = ReleaseConfig.read(path)
    warnings = cfg.warnings(path)
    assert warnings[-1] == f"{path}: unknown field 'auther' is ignored; did you mean 'authors'?"
    assert [w.split()[1] for w in warnings[:-1]] == UNANSWERED_FIELDS  # blank is unanswered
    # simulated data: nobody was recorded, the release says so, consent is not asked
    assert "consent" not in cfg.unanswered(simulated=True)
    assert cfg.unanswered(simulated=True) == [f for f in UNANSWERED_FIELDS if f != "consent"]


def test_an_empty_release_name_is_refused(runner: CliRunner) -> None:
    Path("release.toml").write_text('name = ""\n')
    result = runner.invoke(cli, ["release"])
    assert (result.exit_code, result.output) == (
        1,
        "Error: release.toml: name must not be empty (the release is NAME-X.Y.Z)\n",
    )


def test_printed_next_steps_quote_paths_with_spaces_and_run_as_printed(
    runner: CliRunner,
) -> None:
    Path("data").rename("my data")
    result = runner.invoke(cli, ["release", "init", "--data", "my data", "--config", "my r.toml"])
    assert result.stdout == (
        "wrote my r.toml: answer its questions, then "
        "`todo release --data 'my data' --config 'my r.toml'`\n"
    )
    suggested = result.stdout.split("`")[1]
    result = runner.invoke(cli, [*shlex.split(suggested)[1:], "--out", "my dist"])
    assert result.exit_code == 0, result.output
    last = result.stdout.splitlines()[-1]
    assert last == "next: todo release verify 'my dist/thermal-odometry-0.1.0.tar.gz'"
    result = runner.invoke(cli, shlex.split(last.removeprefix("next: "))[1:])
    assert result.exit_code == 0, result.output
    n = len(Path("my dist/thermal-odometry-0.1.0/SHA256SUMS").read_text().splitlines())
    assert result.stdout == f"ok: my dist/thermal-odometry-0.1.0.tar.gz verifies ({n} files)\n"


def test_an_invalid_dataset_error_quotes_the_validate_command(runner: CliRunner) -> None:
    Path("data").rename("my data")
    Path("my data/acquisitions/lab-01/shard-0000.parquet").unlink()
    runner.invoke(cli, ["release", "init", "--data", "my data"])
    result = runner.invoke(cli, ["release", "--data", "my data"])
    assert result.exit_code == 1
    assert result.stderr.endswith("; run `todo validate --data 'my data'`\n")


# --- todo view -------------------------------------------------------------


@pytest.mark.parametrize("name", ["", "  "])
def test_view_without_an_acquisition_id_says_what_to_give(runner: CliRunner, name: str) -> None:
    result = runner.invoke(cli, ["view", name])
    assert (result.exit_code, result.output) == (
        2,
        "Error: give an acquisition id, e.g. garden-01; `todo info --data data` lists them\n",
    )


def test_view_of_an_unknown_acquisition_lists_some_and_guesses(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    write_dataset(Path("many"), {"lab": [20], "garden": [20] * 7})
    runner = CliRunner()
    result = runner.invoke(cli, ["view", "kitchen-01", "--data", "many"])
    assert (result.exit_code, result.output) == (
        2,
        "Error: no acquisition 'kitchen-01' in many (it has lab-01, garden-01, garden-02, "
        "garden-03, garden-04, garden-05 and 2 more); `todo info --data many` lists them\n",
    )
    result = runner.invoke(cli, ["view", "garden7", "--data", "many"])
    assert result.output.startswith(
        "Error: no acquisition 'garden7' in many (did you mean garden-07? it has lab-01, "
    )


def test_view_refuses_an_out_in_a_missing_folder_or_of_another_type(runner: CliRunner) -> None:
    result = runner.invoke(cli, ["view", "garden-01", "--out", "no such/g.gif"])
    assert (result.exit_code, result.output) == (
        2,
        "Error: cannot write no such/g.gif: 'no such' does not exist; create the folder or pick "
        "another --out\n",
    )
    assert not Path("no such").exists()
    result = runner.invoke(cli, ["view", "garden-01", "--out", "garden"])
    assert result.output == "Error: --out must end in .gif or .png, got 'garden'\n"
    result = runner.invoke(cli, ["view", "garden-01", "--out", "g.JPG"])
    assert result.output == "Error: --out must end in .gif or .png, got 'g.JPG'\n"
    Path("pics").mkdir()
    result = runner.invoke(cli, ["view", "garden-01", "--out", "pics/g.gif", "--frames", "3"])
    assert result.exit_code == 0, result.output
    assert Path("pics/g.gif").read_bytes()[:4] == b"GIF8"


def test_the_gif_colour_bar_and_its_label_lie_inside_the_frame() -> None:
    import matplotlib.pyplot as plt

    from thermal_odometry_cli.viz import _gif_figure

    fig, image, title = _gif_figure(np.linspace(-30, 30, 768).reshape(24, 32), -30.0, 30.0)
    title.set_text("garden-01 #1234\n-200.0 deg/s, accelerating / reversing")  # the longest
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()  # type: ignore[attr-defined]
    label = image.colorbar.ax.yaxis.label if image.colorbar else None
    assert label is not None and label.get_text() == "degC"
    w, h = fig.get_size_inches() * fig.dpi
    for what, box in (
        ("the label", label.get_window_extent(renderer)),
        ("everything drawn", fig.get_tightbbox(renderer).transformed(fig.dpi_scale_trans)),
    ):
        assert box.x0 >= 0 and box.y0 >= 0 and box.x1 <= w and box.y1 <= h, (what, box, w, h)
    plt.close(fig)


# --- eval plots ------------------------------------------------------------

BLUE, ORANGE = (31, 119, 180), (255, 127, 14)  # matplotlib's tab:blue and tab:orange


def _result(model: str, rmse: float, y: np.ndarray, pred: np.ndarray) -> EvalResult:
    speeds = sorted({abs(float(v)) for v in y})
    return EvalResult(
        fold=2,
        test_acquisitions=("garden-02",),
        nf=3,
        nr=1,
        params=0,
        model=model,
        n_windows=len(y),
        mse=rmse**2,
        rmse=rmse,
        mae=rmse,
        mse_normalized=rmse**2 / 200**2,
        rmse_px=0.0,
        rmse_mean_predictor=0.0,
        per_speed=tuple({"speed": s, "rmse": rmse * s / 100} for s in speeds),
        heading_rmse_deg={},
        y=y,
        pred=pred,
    )


def _colours(png: Path) -> set[tuple[int, int, int]]:
    from PIL import Image

    pixels = np.asarray(Image.open(png).convert("RGB")).reshape(-1, 3)
    return {(int(r), int(g), int(b)) for r, g, b in np.unique(pixels, axis=0)}


def test_eval_plots_show_the_baseline_beside_the_cnn_with_a_legend(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import matplotlib.figure

    from thermal_odometry_cli.evaluation.report import plot_result

    legends: dict[str, list[str]] = {}
    real_savefig = matplotlib.figure.Figure.savefig

    def savefig(self: matplotlib.figure.Figure, fname: Any, *a: Any, **kw: Any) -> None:
        legend = self.axes[0].get_legend()
        legends[Path(fname).name] = [t.get_text() for t in legend.get_texts()] if legend else []
        real_savefig(self, fname, *a, **kw)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", savefig)
    y = np.repeat([-100.0, -20.0, 20.0, 100.0], 5)
    cnn = _result("cnn", 12.34, y, y * 0.8)
    base = _result("phase-correlation", 1.5, y, y + 1.0)
    paths = plot_result(cnn, tmp_path, "eval-fold-2", baseline=base)
    assert [p.name for p in paths] == [
        "eval-fold-2-pred-vs-true.png",
        "eval-fold-2-error-by-speed.png",
    ]
    both = ["CNN (RMSE 12.3 deg/s)", "phase-correlation baseline (RMSE 1.5 deg/s)"]
    assert legends == {
        "eval-fold-2-pred-vs-true.png": [*both, "true speed"],
        "eval-fold-2-error-by-speed.png": both,
    }
    assert {BLUE, ORANGE} <= _colours(paths[1])  # both bars drawn, in their colours
    plot_result(cnn, tmp_path / "alone", "eval-fold-2")  # without a baseline: the CNN alone
    assert legends["eval-fold-2-error-by-speed.png"] == both[:1]
    assert ORANGE not in _colours(tmp_path / "alone" / "eval-fold-2-error-by-speed.png")


@pytest.mark.slow  # opt-in (pytest -m slow); .ci/run runs it
def test_todo_eval_draws_the_baseline_into_its_plots(tiny_with_folds: Path, tmp_path: Path) -> None:
    from thermal_odometry_cli.evaluation.evaluate import evaluate_with_baseline
    from thermal_odometry_cli.model.checkpoint import CHECKPOINT_FILE
    from thermal_odometry_cli.training.fit import TrainConfig, train

    r = train(TrainConfig(data=tiny_with_folds, runs=tmp_path, fold=1, epochs=1, threads=1))
    cnn, base = evaluate_with_baseline(tiny_with_folds, 1, r.run_dir / CHECKPOINT_FILE, tmp_path)
    assert "_plot" not in cnn.to_dict() and "_plot" not in base.to_dict()
    assert {BLUE, ORANGE} <= _colours(tmp_path / "eval-fold-1-error-by-speed.png")
