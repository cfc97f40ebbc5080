"""``todo train --model shift``: the learned least-squares measurement of image motion."""

from __future__ import annotations

import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from thermal_odometry_cli.dataset.schema import Manifest
from thermal_odometry_cli.model.shift import MotionShiftNet
from thermal_odometry_cli.model.zoo import build_model, count_macs
from thermal_odometry_cli.training.fit import TrainConfig, train

from .test_models import PAPER_MACS_NF3_NR1, assert_beats_the_mean_and_mirrors


def _scramble(m: MotionShiftNet, seed: int) -> None:
    """Random values for every learned number, far from the identity it starts as: the
    properties below are by construction, not by the starting values."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in m.parameters():
            p.copy_(0.3 * torch.randn(p.shape, generator=g))
        m.taps[0] += 1.0  # a filter that still passes the image
        if m.warp is not None:
            m.warp.mul_(0.3)  # a lens that keeps the image in the frame
        if m.warp_rows is not None:
            m.warp_rows.mul_(0.3)


def _moving(shift: float, nf: int = 3, seed: int = 3) -> torch.Tensor:
    """A smooth random scene moving ``shift`` px a frame to the right, (1, nf, 24, 32)."""
    return torch.cat([_moving_at(shift, t, seed) for t in range(nf)], 1)


@pytest.mark.parametrize("pattern", ["chess", "interleaved"])
@pytest.mark.parametrize(
    ("nf", "nr", "bands", "warp"),
    [
        (3, 1, (1, 1), 0),
        (3, 1, (1, 1), 1),
        (3, 1, (3, 2), 1),
        (3, 1, (1, 1), 2),
        (3, 1, (3, 2), 2),
        (4, 2, (2, 2), 0),
        (4, 2, (2, 2), 2),
    ],
)
def test_shift_gives_the_negated_speed_for_the_mirrored_window_untrained(
    pattern: str, nf: int, nr: int, bands: tuple[int, int], warp: int
) -> None:
    m = MotionShiftNet(nf, nr, pattern, bands=bands, warp=warp)
    _scramble(m, 5)
    torch.manual_seed(6)
    from thermal_odometry_cli.model.cnn import input_shape

    x = torch.randn(32, nf, *input_shape(nr))
    with torch.no_grad():
        y, mirrored = m(x), m(x.flip(m.mirror))
    assert y.abs().min() > 1e-4  # not trivially zero
    torch.testing.assert_close(mirrored, -y, atol=1e-5, rtol=1e-4)


def test_shift_costs_at_most_the_paper_cnn_and_its_count_is_the_sum_of_its_steps() -> None:
    m = build_model("shift", 3, 1)
    assert isinstance(m, MotionShiftNet)
    pairs, regions, hidden = 2, m.n_regions, 8
    # the rating MLP (4 -> hidden -> 1) for every region of every pair, window and mirror
    mlp = 2 * pairs * regions * (4 * hidden + hidden)
    by_hand = (
        3 * 2 * 24 * 32 * 3  # the prefilter: 3 multiplies a pixel, 2 subpage images a frame
        + pairs * 2 * 24 * 32 * 33 * (2 + 1)  # squared differences, weights, band sums
        + pairs * regions * 4  # the parabolas
        + 2 * pairs * regions * 3  # the fusion, window and mirror
    )
    assert count_macs(m) == mlp + by_hand <= PAPER_MACS_NF3_NR1
    # wider searches and more bands cost more, and the count follows them
    wide = build_model("shift", 3, 1, options={"max_shift": 24, "col_bands": 2})
    assert count_macs(wide) > count_macs(m)
    # the learned lens: 2 per pixel of the 2 subpage images of each of the 3 frames
    lens = build_model("shift", 3, 1, options={"warp": 1})
    assert count_macs(lens) == count_macs(m) + 3 * 2 * 24 * 32 * 2
    # in both directions: three linear interpolations of 2 each, per pixel
    lens2 = build_model("shift", 3, 1, options={"warp": 2})
    assert count_macs(lens2) == count_macs(m) + 3 * 2 * 24 * 32 * 6 <= PAPER_MACS_NF3_NR1


@pytest.mark.parametrize("shift", [-11.0, -4.0, 0.0, 3.0, 13.0])
def test_shift_measures_the_displacement_of_a_pure_shift(shift: float) -> None:
    """Every region of both pairs reads the whole-pixel shift it was given, and the
    untrained model reads its nominal speed: px x 55/32 deg x 8 fps. Within 0.1 px: an
    odd shift matches each subpage against the other's pixels, completed from their
    neighbours, and the completion blurs."""
    m = MotionShiftNet(3, 1)
    with torch.no_grad():
        d, feats = m.displacements(_moving(shift))
        speed = 200 * float(m(_moving(shift)))
    np.testing.assert_allclose(d.numpy(), shift, atol=0.1)
    assert (feats[..., 0] < 0.2).all()  # the minimum is far below the typical cost
    assert speed == pytest.approx(shift * 55 / 32 * 8, abs=0.1 * 55 / 32 * 8)


def test_shift_reads_a_sub_pixel_shift_between_whole_pixels() -> None:
    m = MotionShiftNet(3, 1)
    with torch.no_grad():
        d, _ = m.displacements(_moving(5.4))
    np.testing.assert_allclose(d.numpy(), 5.4, atol=0.2)


def test_the_chosen_costs_are_the_search_costs_at_the_minimum_and_its_neighbours() -> None:
    m = MotionShiftNet(3, 1, bands=(3, 2))
    _scramble(m, 7)
    torch.manual_seed(8)
    img = m.prefilter(m.subpage_images(torch.randn(4, 3, 24, 32)))
    assert _chosen_costs_match(m, img)[..., 1].all()


def _chosen_costs_match(m: MotionShiftNet, img: torch.Tensor) -> torch.Tensor:
    """Asserts :meth:`~MotionShiftNet.chosen_costs` equals the search's costs at the
    minimum and its neighbours; returns where those are finite."""
    with torch.no_grad():
        cost = m.costs(img)
    at = cost.argmin(-1).clamp(1, m.n_shifts - 2)
    want = cost.gather(-1, torch.stack([at - 1, at, at + 1], -1))
    got = m.chosen_costs(img, at)
    finite = torch.isfinite(want)
    torch.testing.assert_close(got[finite], want[finite], rtol=1e-4, atol=1e-6)
    return finite


def test_shift_does_not_change_with_the_scene_contrast_or_temperature() -> None:
    m = MotionShiftNet(3, 1)
    _scramble(m, 9)
    with torch.no_grad():
        m.taps.copy_(torch.tensor([1.0, 0.0, 0.0]))  # an offset passes the identity filter
    x = _moving(6.0)
    with torch.no_grad():
        y = m(x)
        torch.testing.assert_close(m(4.0 * x), y, rtol=1e-4, atol=1e-6)
        torch.testing.assert_close(m(0.2 * x + 30.0), y, rtol=1e-3, atol=1e-5)


@pytest.mark.parametrize("warp", [1, 2])
def test_the_gradient_reaches_the_filter_the_weights_the_lens_and_the_fusion(warp: int) -> None:
    m = MotionShiftNet(3, 1, warp=warp)
    x = torch.cat([_moving(s, seed=i) for i, s in enumerate([2.3, -6.6, 9.5])])
    x = x + torch.linspace(0, 1, 24)[:, None] ** 2  # rows differ: the rows' warp matters
    loss = ((m(x) - torch.tensor([0.1, -0.3, 0.5])) ** 2).sum()
    loss.backward()
    names = ["taps", "log_weight", "log_gain", "gain_curve", "locking", "warp"]
    for name in names + (["warp_rows"] if warp == 2 else []):
        g = getattr(m, name).grad
        assert g is not None and float(g.abs().sum()) > 0, name


@pytest.fixture(scope="module")
def shift_run(tiny_with_folds: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``shift`` trained 3 epochs on fold 1 of the tiny preset, with augmentation."""
    runs = tmp_path_factory.mktemp("shift-runs")
    r = train(
        TrainConfig(data=tiny_with_folds, runs=runs, fold=1, epochs=3, model="shift", augment=True)
    )
    return r.run_dir


def test_shift_trained_on_tiny_beats_the_mean_and_mirrors(
    shift_run: Path, tiny_with_folds: Path
) -> None:
    model = assert_beats_the_mean_and_mirrors(shift_run, tiny_with_folds, "shift")
    assert isinstance(model, MotionShiftNet)


def test_refit_gain_in_training_is_the_trained_run_refitted(
    shift_run: Path, tiny_with_folds: Path, tmp_path: Path
) -> None:
    """``refit_gain``: the run is ``shift_run`` (the same recipe without it) with its gain
    refitted on the fold's training acquisitions, recorded in run.json; it is part of
    the recipe, and a model without a gain curve refuses it."""
    from thermal_odometry_cli.dataset.reader import load_frames
    from thermal_odometry_cli.dataset.split import fold
    from thermal_odometry_cli.dataset.windows import make_windows
    from thermal_odometry_cli.evaluation.estimators import predict
    from thermal_odometry_cli.model.checkpoint import (
        TrainingError,
        load_model,
        read_run_info,
        write_run_info,
    )
    from thermal_odometry_cli.training.gain import refit_gain

    config = TrainConfig(
        data=tiny_with_folds, runs=tmp_path, fold=1, epochs=3, model="shift", augment=True
    )
    r = train(replace(config, refit_gain=True))
    assert r.gain_refit["gain"] > 0 and r.to_dict()["gain_refit"] == r.gain_refit
    info = read_run_info(r.run_dir)
    assert info is not None and info["recipe"]["refit_gain"] is True
    assert "refit_gain" not in config.recipe()  # at its default, runs before it are the same
    train_ids = list(fold(Manifest.read(tiny_with_folds), 1, tiny_with_folds).train)
    assert info["gain_refit"]["acquisitions"] == train_ids
    plain, scale = load_model(shift_run / "checkpoint.pt")
    assert isinstance(plain, MotionShiftNet)
    wins = [
        make_windows(load_frames(tiny_with_folds, acquisitions=[a], pixels="celsius"), 3, 1)
        for a in train_ids
    ]
    fit = refit_gain(plain, scale, ((w.x, w.y) for w in wins))
    assert fit.gain == pytest.approx(r.gain_refit["gain"], rel=1e-6)
    refitted, _ = load_model(r.run_dir / "checkpoint.pt")
    assert bool((refitted.gain_curve == 0).all())
    np.testing.assert_allclose(
        predict(refitted, scale, wins[0].x), predict(plain, scale, wins[0].x), atol=1e-4
    )
    assert train(replace(config, refit_gain=True)).skipped
    # stopped after the last epoch, before the refit: --resume refits, and only then
    info.pop("gain_refit")
    write_run_info(r.run_dir, info)
    shutil.copyfile(shift_run / "checkpoint.pt", r.run_dir / "checkpoint.pt")
    with pytest.raises(TrainingError, match="--resume"):
        train(replace(config, refit_gain=True))
    again = train(replace(config, refit_gain=True, resume=True))
    assert not again.skipped and again.gain_refit["gain"] == pytest.approx(fit.gain, rel=1e-6)
    with pytest.raises(TrainingError, match="has none"):
        TrainConfig(data=tiny_with_folds, model="paper", refit_gain=True)


def test_the_learned_lens_is_the_identity_until_trained_and_undoes_a_lens() -> None:
    """A sensor whose equal-angle column j lies at sensor column ``u_j = c + (j - c)(1 +
    0.1 (t^2 - 1))`` (a rectilinear lens's way: 0.9 px a step in the middle, 1.1 at the
    edges): a turn moves its edge columns more pixels than its middle, so one
    displacement fits none exactly. Read through the warp with ``a1 = 0.1``, every
    column moves alike: the minimum's cost falls and the displacement is the turn's."""
    x = _moving(4.0)
    plain, lens = MotionShiftNet(3, 1), MotionShiftNet(3, 1, warp=True)
    with torch.no_grad():
        torch.testing.assert_close(lens(x), plain(x))  # a = 0: the image as it is
    c, turn = 15.5, 4.0
    j = np.arange(32.0) - c
    u = c + j * (1 + 0.1 * ((j / c) ** 2 - 1))  # the sensor column of equal-angle column j
    angle_of_column = np.interp(np.arange(32.0), u, j)  # what each sensor column sees
    rng = np.random.default_rng(12)
    k = np.exp(-0.5 * (np.arange(-6, 7) / 1.5) ** 2)
    wide = np.stack([np.convolve(r, k / k.sum(), "same") for r in rng.normal(size=(24, 160))])
    cols = np.arange(160.0) - 80
    frames = np.stack(
        [np.stack([np.interp(angle_of_column - t * turn, cols, r) for r in wide]) for t in range(3)]
    )
    seen = torch.from_numpy(frames[None]).float()
    with torch.no_grad():
        _, f0 = plain.displacements(seen)
        lens.warp.copy_(torch.tensor([0.1, 0.0]))
        d1, f1 = lens.displacements(seen)
    np.testing.assert_allclose(d1.numpy(), turn, atol=0.1)
    assert (f1[..., 0] < 0.5 * f0[..., 0]).all(), (f0[..., 0], f1[..., 0])


@pytest.mark.parametrize("zero_mean", [False, True])
@pytest.mark.parametrize("bands", [(1, 1), (3, 2)])
def test_the_search_costs_are_the_same_without_ffts(
    bands: tuple[int, int], zero_mean: bool
) -> None:
    """The exported graph computes every square (ONNX has no real FFT): the same costs."""
    m = MotionShiftNet(3, 1, bands=bands, zero_mean=zero_mean)
    _scramble(m, 10)
    torch.manual_seed(11)
    with torch.no_grad():
        img = m.prefilter(m.subpage_images(torch.randn(4, 3, 24, 32)))
        fft = m.costs(img)
        m.real_arithmetic = True
        direct = m.costs(img)
    # half a 16-column band overlaps at 8 px: the shifts beyond are out, alike in both
    assert bool(torch.isinf(fft).any()) == (bands[1] > 1)
    torch.testing.assert_close(direct, fft, rtol=1e-4, atol=1e-5)


def test_with_pair_mean_a_window_reads_the_mean_of_its_pairs_read_alone() -> None:
    """``pair_mean``: each pair weighs 1 / (nf - 1), so summed over the windows that share
    it a pair counts once in the heading; and the mirror still negates."""
    m = MotionShiftNet(4, 1, pair_mean=True)
    _scramble(m, 13)
    x = torch.cat([_moving(s, nf=4, seed=i) for i, s in enumerate([2.0, -7.0, 11.0])])
    x[0, 3] = _moving(9.0, nf=4, seed=5)[0, 3]  # pairs that moved by different amounts
    with torch.no_grad():
        d, f = m.displacements(x)
        alone = torch.stack([m.fuse(d[:, i : i + 1], f[:, i : i + 1]) for i in range(3)], -1)
        torch.testing.assert_close(m.fuse(d, f), alone.mean(-1))
        torch.testing.assert_close(m(x.flip(m.mirror)), -m(x), atol=1e-5, rtol=1e-4)
    joint = MotionShiftNet(4, 1)
    _scramble(joint, 13)
    with torch.no_grad():
        assert not torch.allclose(joint.fuse(d, f), alone.mean(-1))


def test_the_lens_in_both_directions_reads_each_pixel_where_its_terms_say() -> None:
    """``warp=2`` reads pixel ``(i, j)`` at row ``v`` and column ``u`` (worked out here from
    the formula in :meth:`MotionShiftNet.resample`) by bilinear interpolation, which is
    exact on an image linear in the row and the column; with its row terms at zero it is
    ``warp=1``'s lens to the bit."""
    cols, rows = MotionShiftNet(3, 1, warp=1), MotionShiftNet(3, 1, warp=2)
    torch.manual_seed(14)
    x = torch.randn(2, 3, 2, 24, 32)
    with torch.no_grad():
        cols.warp.copy_(torch.tensor([0.05, -0.02]))
        rows.warp.copy_(cols.warp)
        torch.testing.assert_close(rows.resample(x), cols.resample(x), rtol=0, atol=1e-6)
        rows.warp_rows.copy_(torch.tensor([-0.01, 0.08, -0.005]))
        i, j = np.meshgrid(np.arange(24.0), np.arange(32.0), indexing="ij")
        t, s = (j - 15.5) / 15.5, (i - 11.5) / 11.5
        u = 15.5 + (j - 15.5) * (1 + 0.05 * (t**2 - 1) - 0.02 * (t**4 - 1) - 0.01 * s**2)
        v = 11.5 + (i - 11.5) * (1 + 0.08 * t**2 - 0.005 * s**2)
        inside = (u >= 0) & (u <= 31) & (v >= 0) & (v <= 23)
        assert inside.mean() > 0.9 and not inside.all()  # the corners read past the edge
        plane = torch.from_numpy(3.0 * i - 2.0 * j + 1.0).float()
        got = rows.resample(plane[None, None, None]).squeeze().numpy()
        np.testing.assert_allclose(got[inside], (3.0 * v - 2.0 * u + 1.0)[inside], atol=1e-4)


@pytest.mark.parametrize("pattern", ["chess", "interleaved"])
def test_the_lens_in_both_directions_undoes_a_lens_that_curves_the_motion(pattern: str) -> None:
    """A sensor that sees equal-angle pixel ``(i, j)`` at the ``(v, u)`` of a ``warp=2``
    lens whose row terms bend the rows (a radial distortion's way): a turn moves each
    pixel along a curve, so the columns' warp alone cannot line two frames up. Read
    through the lens's own terms, every pixel moves alike: the displacement is the turn's
    and the minimum's cost falls well below what the columns' warp leaves."""
    a, rows_terms, turn = [0.06, 0.0], [-0.04, 0.2, 0.0], 5.0
    i, j = np.meshgrid(np.arange(24.0), np.arange(32.0), indexing="ij")

    def where(ii: np.ndarray, jj: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t, s = (jj - 15.5) / 15.5, (ii - 11.5) / 11.5
        u = 15.5 + (jj - 15.5) * (1 + a[0] * (t**2 - 1) + rows_terms[0] * s**2)
        v = 11.5 + (ii - 11.5) * (1 + rows_terms[1] * t**2)
        return v, u

    # each sensor pixel's equal-angle position: the lens inverted by fixed-point steps
    ei, ej = i.copy(), j.copy()
    for _ in range(50):
        v, u = where(ei, ej)
        ei, ej = ei + (i - v), ej + (j - u)
    rng = np.random.default_rng(15)
    freq = rng.uniform(-0.2, 0.2, size=(40, 2))
    phase = rng.uniform(0, 2 * np.pi, 40)

    def scene(ii: np.ndarray, jj: np.ndarray) -> np.ndarray:
        return np.cos(ii[..., None] * freq[:, 0] + jj[..., None] * freq[:, 1] + phase).sum(-1)

    seen = np.stack([scene(ei, ej - k * turn) for k in range(3)])
    x = torch.from_numpy(seen[None]).float()
    cols, both = (
        MotionShiftNet(3, 1, pattern, warp=1),
        MotionShiftNet(3, 1, pattern, warp=2),
    )
    with torch.no_grad():
        cols.warp.copy_(torch.tensor(a))
        both.warp.copy_(torch.tensor(a))
        both.warp_rows.copy_(torch.tensor(rows_terms))
        _, f1 = cols.displacements(x)
        d2, f2 = both.displacements(x)
    np.testing.assert_allclose(d2.numpy(), turn, atol=0.1)
    assert (f2[..., 0] < 0.5 * f1[..., 0]).all(), (f1[..., 0], f2[..., 0])


def _subpages_moving(shift: float, offset: float = 0.0, seed: int = 3) -> torch.Tensor:
    """A chess-read scene moving ``shift`` px a frame to the right, its second subpage
    measured half a frame after its first (as the sensor reads them), (1, 3, 24, 32);
    ``offset`` is added to subpage 0 and taken from subpage 1 (a residual chess pattern)."""
    from thermal_odometry_cli.mlx90640 import subpage_mask

    first = _moving(shift, seed=seed)  # each frame where its first subpage saw it
    second = torch.cat([_moving_at(shift, t + 0.5, seed) for t in range(3)], 1)
    m1 = torch.from_numpy(subpage_mask("chess"))
    return torch.where(m1, second - offset, first + offset)


def _moving_at(shift: float, t: float, seed: int) -> torch.Tensor:
    """The scene of :func:`_moving` at time ``t`` frames (any real ``t``), (1, 1, 24, 32)."""
    rng = np.random.default_rng(seed)
    wide = rng.normal(size=(24, 160))
    k = np.exp(-0.5 * (np.arange(-6, 7) / 1.5) ** 2)
    wide = np.apply_along_axis(lambda r: np.convolve(r, k / k.sum(), "same"), 1, wide)
    cols = np.arange(160.0)
    frame = np.stack([np.interp(cols[60:92] - t * shift, cols, row) for row in wide])
    return torch.from_numpy(frame[None, None]).float()


@pytest.mark.parametrize("pattern", ["chess", "interleaved"])
@pytest.mark.parametrize(
    ("bands", "warp", "zero_mean", "seed"),
    # (seed 6 draws, in one window of the last, two shifts 5 px apart whose costs are
    # within 6e-8 of each other: the mirror's rounding picks the other one)
    [((1, 1), 0, False, 6), ((3, 2), 1, False, 6), ((3, 1), 2, False, 6), ((3, 2), 2, True, 8)],
)
def test_subpage_pairs_give_the_negated_speed_for_the_mirrored_window_untrained(
    pattern: str, bands: tuple[int, int], warp: int, zero_mean: bool, seed: int
) -> None:
    m = MotionShiftNet(
        3, 1, pattern, bands=bands, warp=warp, subpage_pairs=True, zero_mean=zero_mean
    )
    _scramble(m, 5)
    torch.manual_seed(seed)
    x = torch.randn(32, 3, 24, 32)
    with torch.no_grad():
        y, mirrored = m(x), m(x.flip(m.mirror))
    assert y.abs().min() > 1e-4
    torch.testing.assert_close(mirrored, -y, atol=1e-5, rtol=1e-4)


@pytest.mark.parametrize("shift", [-13.0, -5.0, 0.0, 4.0, 14.0])
def test_subpage_pairs_measure_half_a_frames_motion_and_read_its_speed(shift: float) -> None:
    """The subpages in the order measured, each against the next: 5 pairs a 3-frame
    window, each moved by half the frame's shift, searched to 10 px (5/8 of 16), and the
    untrained model reads the nominal speed, half the px x 55/32 deg x 16 subpages a
    second, to the 0.15 px of each pair. At 14 px a frame the frame pairs see 18 of 32
    columns; these pairs see 25."""
    m = MotionShiftNet(3, 1, subpage_pairs=True)
    assert (m.n_pairs, m.n_regions, m.max_shift) == (5, 1, 10)
    x = _subpages_moving(shift)
    with torch.no_grad():
        d, _ = m.displacements(x)
        speed = 200 * float(m(x))
    assert d.shape == (1, 5, 1)
    np.testing.assert_allclose(d.numpy(), shift / 2, atol=0.15)
    assert speed == pytest.approx(shift / 2 * 55 / 32 * 16, abs=0.15 * 55 / 32 * 16)


@pytest.mark.parametrize("zero_mean", [False, True])
def test_subpage_pairs_do_not_read_the_residual_chess_pattern(zero_mean: bool) -> None:
    """Subpage 0 reads 0.3 warmer and subpage 1 0.3 cooler (the scene's RMS is about
    0.2): each image less its mean (or, with ``zero_mean``, each overlap's difference
    less its mean), the offset cancels and the speed is the same."""
    m = MotionShiftNet(3, 1, subpage_pairs=True, zero_mean=zero_mean)
    with torch.no_grad():
        clean = m(_subpages_moving(6.0))
        chess = m(_subpages_moving(6.0, offset=0.3))
    torch.testing.assert_close(chess, clean, rtol=1e-4, atol=1e-5)


def test_subpage_pairs_cost_fewer_macs_and_are_counted_step_by_step() -> None:
    m = build_model("shift", 3, 1, options={"subpage_pairs": 1, "warp": 2})
    assert isinstance(m, MotionShiftNet) and m.sub_pairs
    pairs, regions, hidden, shifts = 5, 1, 8, 21
    by_hand = (
        2 * pairs * regions * (4 * hidden + hidden)  # the rating MLP, window and mirror
        + 6 * 24 * 32 * 6  # the lens: 6 subpage images
        + 6 * 24 * 32 * 3  # the prefilter
        + pairs * 24 * 32 * shifts * (2 + 1)  # squared differences, weights, band sums
        + pairs * regions * 4
        + 2 * pairs * regions * 3
    )
    assert count_macs(m) == by_hand
    assert count_macs(m) < 0.85 * count_macs(build_model("shift", 3, 1, options={"warp": 2}))
    # at Nr=2 the subpages are averaged together: frame pairs, as without the option
    at2 = build_model("shift", 3, 2, options={"subpage_pairs": 1})
    assert isinstance(at2, MotionShiftNet) and not at2.sub_pairs
    assert count_macs(at2) == count_macs(build_model("shift", 3, 2))


@pytest.mark.parametrize("zero_mean", [False, True])
def test_subpage_pairs_chosen_costs_and_gradient(zero_mean: bool) -> None:
    m = MotionShiftNet(3, 1, bands=(3, 2), warp=2, subpage_pairs=True, zero_mean=zero_mean)
    _scramble(m, 7)
    x = torch.cat([_subpages_moving(s, seed=i) for i, s in enumerate([2.3, -6.6, 9.5])])
    img = m.prefilter(m.resample(m.subpage_images(x)))
    assert _chosen_costs_match(m, img.reshape(3, 6, 1, 24, 32))[..., 1].all()
    loss = ((m(x) - torch.tensor([0.1, -0.3, 0.5])) ** 2).sum()
    loss.backward()
    for name in ["taps", "log_weight", "log_gain", "warp", "warp_rows"]:
        g = getattr(m, name).grad
        assert g is not None and float(g.abs().sum()) > 0, name


@pytest.mark.parametrize(("sub_pairs", "bands"), [(False, (1, 1)), (False, (3, 2)), (True, (3, 2))])
def test_zero_mean_costs_are_the_weighted_variance_of_the_difference(
    sub_pairs: bool, bands: tuple[int, int]
) -> None:
    """``zero_mean``: each region's cost at each shift, worked out here pixel by pixel, is
    the weighted mean square of the difference over where the images overlap less the
    square of its weighted mean; so an offset added to the later image changes no cost."""
    m = MotionShiftNet(3, 1, bands=bands, subpage_pairs=sub_pairs, zero_mean=True)
    _scramble(m, 21)
    torch.manual_seed(22)
    shape = (2, 6, 1, 24, 32) if sub_pairs else (2, 3, 2, 24, 32)
    img = torch.randn(shape, dtype=torch.float64).float()
    with torch.no_grad():
        got = m.costs(img).numpy()
        shifted = img.clone()
        shifted[:, 1:] += 2.5  # every later image warmer: no cost changes
        moved = m.costs(shifted).numpy()
    w = m.pixel_weights().detach().double().numpy()
    x, ms, hb, wb = img.double().numpy(), m.max_shift, 24 // bands[0], 32 // bands[1]
    want = np.full(got.shape, np.inf)
    for b_, p_, s_ in np.ndindex(x.shape[0], x.shape[1] - 1, x.shape[2]):
        for j, r in np.ndindex(bands[1], bands[0]):
            rows, cols = slice(r * hb, (r + 1) * hb), np.arange(j * wb, (j + 1) * wb)
            for k in range(m.n_shifts):
                src = cols + k - ms  # the later image's column for each earlier one
                keep = (src >= 0) & (src < 32)
                ww = w[rows][:, cols[keep]]
                if ww.sum() < (0.5 - 1e-4) * w[rows][:, cols].sum():  # half the weight
                    continue
                e = x[b_, p_, s_, rows][:, cols[keep]]
                later = x[b_, p_ + 1, s_, rows][:, src[keep]]
                d = e - later
                mean = (ww * d).sum() / ww.sum()
                cost = (ww * d * d).sum() / ww.sum() - mean**2
                want[b_, p_, m._region(j, s_, r), k] = cost
    finite = np.isfinite(want)
    assert (np.isfinite(got) == finite).all() and finite.any()
    np.testing.assert_allclose(got[finite], want[finite], rtol=2e-4, atol=2e-5)
    np.testing.assert_allclose(moved[finite], got[finite], rtol=2e-4, atol=2e-5)


def test_zero_mean_reads_a_warm_object_entering_the_image_at_full_speed() -> None:
    """A hot object enters the image as the scene moves 14 px a frame (7 px a subpage
    pair, about 190 deg/s): each whole image less its mean, every pair's overlap is left
    an offset that changes as the object comes in, and the displacement reads short;
    each overlap's own mean taken out (``zero_mean``), it reads 7 px."""
    shift = 14.0

    def at(t: float) -> torch.Tensor:
        scene = _moving_at(shift, t, seed=4)
        cols = torch.arange(32.0) - (t * shift - 26.0)  # the object's left edge
        return scene + 3.0 * torch.sigmoid(-cols)  # 3 degC warmer left of its edge

    from thermal_odometry_cli.mlx90640 import subpage_mask

    first = torch.cat([at(t) for t in range(3)], 1)
    second = torch.cat([at(t + 0.5) for t in range(3)], 1)
    x = torch.where(torch.from_numpy(subpage_mask("chess")), second, first)
    errors = {}
    for zero_mean in (False, True):
        m = MotionShiftNet(3, 1, subpage_pairs=True, zero_mean=zero_mean)
        with torch.no_grad():
            d, _ = m.displacements(x)
        errors[zero_mean] = float((d - shift / 2).abs().max())
    assert errors[True] < 0.15, errors
    assert errors[False] > 2 * errors[True] + 0.1, errors


def test_zero_mean_macs_are_counted_step_by_step() -> None:
    m = build_model("shift", 3, 1, options={"subpage_pairs": 1, "zero_mean": 1, "warp": 2})
    assert isinstance(m, MotionShiftNet) and m.zero_mean
    pairs, regions, hidden, shifts = 5, 1, 8, 21
    by_hand = (
        2 * pairs * regions * (4 * hidden + hidden)  # the rating MLP, window and mirror
        + 6 * 24 * 32 * 6  # the lens
        + 6 * 24 * 32 * 3  # the prefilter
        + pairs * 24 * 32 * shifts * (2 + 2)  # squares, weights, both sums by band
        + pairs * regions * shifts * 2  # each mean's square, taken out
        + pairs * regions * 4
        + 2 * pairs * regions * 3
    )
    assert count_macs(m) == by_hand <= 0.35 * PAPER_MACS_NF3_NR1


def test_refit_gain_sets_the_curve_flat_and_fits_the_labels_gain() -> None:
    """A model whose learned gain curve bends, refitted on two acquisitions labelled 1.07
    times its flat speeds (and one failed window labelled 0, which the robust fit gives
    no weight): its curve is flat, its gain 1.07 times, it reads the labels, and it is
    still odd under the mirror."""
    import copy

    from thermal_odometry_cli.evaluation.estimators import predict
    from thermal_odometry_cli.training.gain import refit_gain

    m = MotionShiftNet(3, 1)
    _scramble(m, 31)
    with torch.no_grad():
        m.gain_curve.copy_(torch.tensor([0.4, -0.5]))
    shifts = ([2.0, -5.0, 9.0, 3.5], [-11.0, 4.0, 7.0, -1.5])
    xs = [np.concatenate([_moving(s, seed=i).numpy() for i, s in enumerate(a)]) for a in shifts]
    flat = copy.deepcopy(m)
    flat.flatten_gain(1.0)
    bent = predict(m, 1.0, xs[0])
    labels = [1.07 * predict(flat, 1.0, x).astype(np.float64) for x in xs]
    assert np.abs(bent - labels[0] / 1.07).max() > 1.0  # the curve mattered
    labels[1][0] = 0.0  # a window the search failed on
    fit = refit_gain(m, 1.0, zip(xs, labels, strict=True))
    assert fit.gain == pytest.approx(1.07, rel=1e-5) and fit.n_outliers == 1
    assert bool((m.gain_curve == 0).all())
    np.testing.assert_allclose(predict(m, 1.0, xs[0]), labels[0], rtol=1e-4, atol=1e-3)
    with torch.no_grad():
        x = torch.from_numpy(xs[1])
        torch.testing.assert_close(m(x.flip(m.mirror)), -m(x), atol=1e-5, rtol=1e-4)
    with pytest.raises(ValueError, match="positive"):
        m.flatten_gain(0.0)
