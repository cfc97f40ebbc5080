"""The nested choice end to end (``tests.benchmarks.nested_choice``): inner runs choose,
and only then is the held-out acquisition read."""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from thermal_odometry_cli.training.fit import TrainConfig, train


@pytest.fixture(scope="module")
def recipes(tiny_with_folds: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two ``shift`` recipes on the tiny preset (1 epoch each), each trained on fold 1
    with ``--inner-val`` into ``iv-NAME`` and on every training acquisition into
    ``ho-NAME``, and with ``--inner-val`` on fold 2 (garden-02; it validates on garden-01,
    fold 1's held-out one); recipe ``a`` also on fold 3 (garden-03, which trains on
    garden-01 and validates on garden-02), on fold 1 with ``--inner-val-offset 2``
    into ``iv2-a`` (it validates on garden-02), and on fold 1 with ``--seed 1`` into
    ``iv-a-s1`` and ``ho-a-s1``."""
    root = tmp_path_factory.mktemp("nested")
    options = {"a": {}, "b": {"warp": 2}}
    for name, opts in options.items():
        jobs = [("iv", True, 1, 1, 0), ("ho", False, 1, 1, 0), ("iv", True, 2, 1, 0)]
        if name == "a":
            jobs += [("iv", True, 3, 1, 0), ("iv2", True, 1, 2, 0)]
            jobs += [("iv", True, 1, 1, 1), ("ho", False, 1, 1, 1)]
        for kind, inner, k, offset, seed in jobs:
            train(
                TrainConfig(
                    data=tiny_with_folds,
                    runs=root / f"{kind}-{name}{f'-s{seed}' if seed else ''}",
                    fold=k,
                    epochs=1,
                    threads=1,
                    seed=seed,
                    model="shift",
                    model_options=opts,
                    inner_val=inner,
                    inner_val_offset=offset,
                )
            )
    return root


@pytest.fixture
def choice(
    tiny_with_folds: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> Callable[..., str]:
    """A function that runs the nested choice on the tiny preset with these arguments and
    returns what it printed."""
    from tests.benchmarks import nested_choice

    def run(*args: str) -> str:
        argv = ["nested_choice", "--data", str(tiny_with_folds), *args]
        monkeypatch.setattr(sys, "argv", argv)
        nested_choice.main()
        return capsys.readouterr().out

    return run


@pytest.fixture
def read(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """Every acquisition the nested choice loads windows of, in order."""
    from tests.benchmarks.flat_gain import _Windows

    got: list[str] = []

    def recording(real: Any) -> Any:  # the method, noting each acquisition it loads
        def method(self: _Windows, acquisition: str) -> object:
            got.append(acquisition)
            return real(self, acquisition)

        return method

    for name in ("__call__", "every"):
        monkeypatch.setattr(_Windows, name, recording(getattr(_Windows, name)))
    return got


@pytest.fixture
def fits(monkeypatch: pytest.MonkeyPatch) -> dict[tuple[str, str], list[str]]:
    """What each inner run's refitted members are refitted on, by (``--runs``, fold)."""
    from tests.benchmarks import nested_choice
    from tests.benchmarks.flat_gain import _both as real

    got: dict[tuple[str, str], list[str]] = {}

    def both(d: Path, fit: list[str], *args: Any) -> Any:
        got[(d.parts[-4], d.name)] = list(fit)
        return real(d, fit, *args)

    monkeypatch.setattr(nested_choice, "_both", both)
    return got


def _recipes(root: Path, inner_of_b: str = "iv-b") -> list[str]:
    out = []
    for name, inner in (("a", "iv-a"), ("b", inner_of_b)):
        out += ["--recipe", name, str(root / inner), str(root / f"ho-{name}")]
    return out


def test_choose_only_reads_no_held_out_acquisition_and_names_the_runs_it_needs(
    tiny_with_folds: Path, recipes: Path, read: list[str], choice: Callable[..., str]
) -> None:
    from thermal_odometry_cli.dataset.schema import Manifest
    from thermal_odometry_cli.dataset.split import fold

    test = fold(Manifest.read(tiny_with_folds), 1, tiny_with_folds).test[0]
    out = choice("--folds", "1", "--choose-only", *_recipes(recipes))
    assert test not in read and read  # the inner acquisitions only
    assert "garden-03" in read  # the fold's inner garden acquisition
    # 2 recipes: each alone and their mean, each member as trained or refitted: 8
    lines = [ln for ln in out.splitlines() if "MACs" in ln and ln.startswith("  ")]
    assert len(lines) == 8 and sum("<- chosen" in ln for ln in lines) == 1
    chosen = next(ln for ln in lines if "<- chosen" in ln)
    needs = next(ln for ln in out.splitlines() if "needs the held-out runs of" in ln)
    name = chosen.strip().split("  ")[0]  # the candidate's name, padded before its score
    members = name.removeprefix("mean of ").split(" + ")
    assert needs.split(": ")[1].split(", ") == sorted({m.split()[0] for m in members})
    assert "held out" in out and "RMSE" not in out  # no held-out number printed

    # without --choose-only the held-out acquisition is read, after the choice
    read.clear()
    out = choice("--folds", "1", *_recipes(recipes))
    assert test in read and read.index(test) > read.index("garden-03")
    assert f"held out {test}: RMSE" in out and "| median | 1 folds |" in out


def test_a_held_out_run_given_as_an_inner_one_is_refused(
    recipes: Path, choice: Callable[..., str]
) -> None:
    with pytest.raises(SystemExit, match="is not fold 1's --inner-val run"):
        choice("--folds", "1", *_recipes(recipes, "ho-b"))


def test_share_inner_takes_the_other_folds_runs_that_never_trained_on_the_held_out_one(
    recipes: Path,
    read: list[str],
    fits: dict[tuple[str, str], list[str]],
    choice: Callable[..., str],
) -> None:
    args = ("--folds", "1", "--choose-only", "--share-inner")
    out = choice(*args, *_recipes(recipes))
    scored = next(ln for ln in out.splitlines() if ln.startswith("fold 1 "))
    # fold 2's run never trained on garden-01 and validates fold 1 on garden-02; fold 3's
    # run of recipe a trained on garden-01, so it is not taken (nor would b's keys match)
    assert scored.endswith("scored on garden-03, garden-02 (fold 2's offset 1)):")
    assert "garden-01" not in read  # nor its refitted members' fit acquisitions
    # fold 2's run is refitted on its own fit acquisitions, not on fold 1's
    assert not {"garden-01", "garden-02"} & set(fits[("iv-a", "fold-2")])
    assert "garden-02" in fits[("iv-a", "fold-1")]
    # without --share-inner, fold 1's own run alone
    assert "(held out garden-01; scored on garden-03):" in choice(*args[:3], *_recipes(recipes))
    # with it a fold's own run may be missing: fold 3 has no run of b, fold 1's validates it
    b = ("--recipe", "b", str(recipes / "iv-b"), str(recipes / "ho-b"))
    out = choice("--folds", "3", "--choose-only", "--share-inner", *b)
    assert "(held out garden-03; scored on garden-01 (fold 1's offset 1)):" in out
    assert "fold 3: no run " in out and "other folds' runs stand in" in out
    # one acquisition validated by two runs is refused
    twice = f"{recipes / 'iv-a'},{recipes / 'iv-a'}"
    with pytest.raises(SystemExit, match="fold 1: garden-03 is validated by both"):
        choice(*args, "--recipe", "a", twice, str(recipes / "ho-a"))


def test_share_inner_takes_the_folds_own_run_first(
    recipes: Path, fits: dict[tuple[str, str], list[str]], choice: Callable[..., str]
) -> None:
    # fold 1's offset-2 run validates garden-02, which fold 2's run would validate too:
    # fold 1's own is taken and fold 2's left out
    inner = f"{recipes / 'iv-a'},{recipes / 'iv2-a'}"
    args = ("--folds", "1", "--choose-only", "--share-inner")
    out = choice(*args, "--recipe", "a", inner, str(recipes / "ho-a"))
    assert "(held out garden-01; scored on garden-03, garden-02 (offset 2)):" in out
    assert ("iv-a", "fold-2") not in fits and ("iv2-a", "fold-1") in fits


def _scores(out: str) -> dict[str, tuple[float, int]]:
    """Each candidate's inner score and MACs, by name, from the nested choice's output."""
    rows = [ln[2:].rsplit(" MACs", 1)[0] for ln in out.splitlines() if ln.startswith("  ")]
    return {
        r[:60].strip(): (float(r[60:].split()[0]), int(r[60:].split()[1].replace(",", "")))
        for r in rows
        if r[60:].split()
    }


def test_seeds_joined_by_plus_are_one_member_the_mean_of_their_speeds(
    tiny_with_folds: Path, recipes: Path, choice: Callable[..., str]
) -> None:
    from tests.benchmarks.flat_gain import _both, _rmse, _Windows
    from thermal_odometry_cli.dataset.schema import Manifest
    from thermal_odometry_cli.dataset.split import fold
    from thermal_odometry_cli.training.fit import inner_validation_split

    def join(*runs: str) -> str:
        return "+".join(str(recipes / r) for r in runs)

    def mean(runs: tuple[str, str], fit: list[str], a: str, x: Any) -> list[Any]:
        """The two seeds' mean speed on ``x``: as trained, and each refitted on ``fit``."""
        got = [
            _both(recipes / r / "shift" / "nf3-nr1" / "fold-1", fit, {a: x}, windows) for r in runs
        ]
        return [(got[0][i][a] + got[1][i][a]) / 2 for i in (0, 1)]

    windows = _Windows(tiny_with_folds)
    f = fold(Manifest.read(tiny_with_folds), 1, tiny_with_folds)
    one = ("--recipe", "a", str(recipes / "iv-a"), str(recipes / "ho-a"))
    two = ("--recipe", "a2", join("iv-a", "iv-a-s1"), join("ho-a", "ho-a-s1"))
    scores = _scores(choice("--folds", "1", "--choose-only", "--max-macs", "9999999", *one, *two))
    # fold 1 scores on garden-03: the mean of the two seeds' speeds there
    inner = windows("garden-03")
    fit, _ = inner_validation_split(Manifest.read(tiny_with_folds), list(f.train), f.test)
    as_trained, refitted = mean(("iv-a", "iv-a-s1"), fit, "garden-03", inner.x)
    assert scores["a2"][0] == pytest.approx(_rmse(as_trained, inner.y), abs=1e-3)
    assert scores["a2 refitted"][0] == pytest.approx(_rmse(refitted, inner.y), abs=1e-3)
    assert abs(scores["a2"][0] - scores["a"][0]) > 1e-2  # the second seed counts
    assert scores["a2"][1] == 2 * scores["a"][1]  # the seeds' MACs add up
    assert "mean of a + a2 refitted" in scores  # and it combines like any recipe
    # the held-out member is the mean of the held-out seeds, each refitted on its own
    out = choice("--folds", "1", *two)
    chosen = next(ln for ln in out.splitlines() if "<- chosen" in ln)
    every, at, _ = windows.every(f.test[0])
    speeds = mean(("ho-a", "ho-a-s1"), list(f.train), f.test[0], every.x)["refitted" in chosen]
    want = _rmse(speeds[at], windows(f.test[0]).y)
    got = float(out.split(f"held out {f.test[0]}: RMSE ")[1].split()[0])
    assert got == pytest.approx(want, abs=0.006)
    # two runs of one seed, or of two recipes (seeds 1 and 0), are refused
    for pair in (("iv-a", "iv-a"), ("iv-a-s1", "iv-b")):
        with pytest.raises(SystemExit, match="are not seeds of one recipe"):
            choice("--folds", "1", "--choose-only", "--recipe", "x", join(*pair), "unused")
    # held-out runs of other seeds than the inner ones are refused
    with pytest.raises(SystemExit, match="held-out runs have other seeds than its inner ones"):
        choice("--folds", "1", "--recipe", "a2", join("iv-a", "iv-a-s1"), str(recipes / "ho-a"))
