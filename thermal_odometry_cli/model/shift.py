"""``shift``: a learned least-squares measurement of image motion.

``corr`` reads its correlation surfaces with an MLP. Trained on the paper's
constant-speed segments, that MLP learns what the surfaces of those segments
look like, and reads a window it never saw (an acceleration, a reversal, a
scene of more contrast than the training scenes) by interpolating between
them: measured, its heading drifted 4x the calibrated baseline's, from the
transitions between segments, whose errors did not cancel (docs/results.md).
This model measures instead. It is the classical baseline's least-squares
matching (``evaluation/baseline.py``) with its choices learned, and nothing
in it can learn a scene:

1. **Subpage against subpage.** At Nr=1 each frame is split into its two
   subpages (measured 1/16 s apart), each completed from its horizontal
   neighbours in chess readout (its own rows alone in interleaved). Each
   subpage is compared with itself in the next frame; with ``subpage_pairs``,
   with the next subpage measured instead (the other one, 1/16 s later, each
   image less its mean): half a frame's motion, so at 200 deg/s a pair shares
   25 of the 32 columns rather than 18.
2. **A learned prefilter**: a symmetric 5-tap filter along the rows (it
   starts as the identity), shared by every pixel.
3. **A learned weight per pixel** in the squared differences (it starts at 1):
   the sensor's noise rises towards the corners, and a lens moves the image
   by different amounts in different parts of it.
4. **Each region's displacement.** For every whole-pixel shift
   ``-max_shift..max_shift``, the weighted mean squared difference between the
   earlier frame's region and the later frame moved back by it, over where
   they overlap (at least half the region; with ``zero_mean``, less the square
   of the difference's mean there, so an offset between the two costs nothing);
   its minimum, refined by a parabola through its neighbours (differentiable:
   the gradient reaches the filter and the weights). A region is a band of
   rows, a band of columns and a subpage of a pair of consecutive frames.
5. **How far to trust it.** A confidence per region from what its minimum
   looks like, not from the scene: the best cost against the typical one,
   the parabola's curvature against the typical cost (neither changes with
   the contrast), ``|d| / max_shift`` and the fraction of the region still in
   the image after moving ``d``, through a small MLP, plus a learned bias per
   region; a softmax over every region and pair makes them weights.
6. **Speed.** ``sum(w * g * c(|d|) * d)``, ``g`` a learned gain per region
   (starting at the nominal degrees per pixel of the 55 deg lens at 8 fps)
   and ``c`` a learned quadratic in ``|d|`` that starts at 1: a lens's pitch
   is not uniform, so pixels per degree change with how far the image moved.

The speed is linear in the regions' displacements: a window whose pairs
moved by different amounts reads as their weighted mean, as a measurement
does. It is odd under the mirror exactly, as ``corr`` is: ``(f(window) -
f(mirrored window)) / 2``, where the mirrored window's displacements are the
window's, negated, in the mirrored regions (the filter and the weights are
kept symmetric, so every step before the fusion commutes with the mirror).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn
from torch.nn import functional

from thermal_odometry_cli.mlx90640 import mirror_dims, subpage_mask
from thermal_odometry_cli.model.cnn import input_shape
from thermal_odometry_cli.model.corr import DEFAULT_SHIFT_PX, _bands

NOMINAL_DEG_PER_PX = 55.0 / 32  # the MLX90640's 55 deg lens, 32 columns
NOMINAL_FPS = 8.0
OUTPUT_SCALE_DPS = 200.0  # the models' output is speed / 200 (training/fit.py)
TAPS = 5  # the prefilter's length (odd)
WARP_TERMS = 2  # the learned lens's even powers of the column's distance from the middle
# warp=2 adds the row's: a column term in s^2, and the rows' own warp, in t^2 and s^2
WARP_2D_TERMS = 3
LOCKING_TERMS = 2  # sines of the parabola's sub-pixel offset that undo its pull to whole pixels
# subpage_pairs=1 compares subpages 1/16 s apart: half a frame's motion, searched to 5/8 of
# the frames' range (the lens's edges move faster than its middle)
HALF_PAIR_RANGE = 0.625


class MotionShiftNet(nn.Module):
    """The measuring model for ``nf`` frames at resolution factor ``nr``.

    Args:
        nf, nr: As the paper's CNN.
        reading_pattern: ``chess`` or ``interleaved``: which pixels form each subpage,
            and which mirror keeps them in place.
        max_shift: Largest horizontal shift measured, in pixels at this Nr (default:
            16 px at full resolution).
        bands: Row bands and column bands (each region has its own displacement).
        hidden: Width of the small MLP that rates each region's minimum.
        warp: The learned lens: 0 none, 1 the columns', 2 the columns' and the rows'.
        pair_mean: Every pair of frames weighs alike.
        subpage_pairs: Compare each subpage with the next one measured (the other
            subpage, 1/16 s later: half a frame's motion, so more of a region overlaps
            at high speeds), each image less its mean (the residual chess pattern, one
            offset per subpage, cancels); otherwise each subpage with itself in the next
            frame. Needs the subpages apart (Nr=1); at Nr>1 frames are compared.
        zero_mean: Each shift's cost is the weighted variance of the difference over
            where the two images overlap (its mean taken out there): an offset between
            the two images of a pair costs nothing, and no image's mean is taken out
            first (with ``subpage_pairs``, taking out each whole image's mean leaves the
            overlap an offset that grows with the motion, since what enters the image is
            not what leaves it, and reads the fastest windows short).
    """

    sub_masks: torch.Tensor
    band_masks: torch.Tensor
    band_lo: torch.Tensor
    region_of_mirror: torch.Tensor
    shift_cols: torch.Tensor
    seen: torch.Tensor

    def __init__(
        self,
        nf: int = 3,
        nr: int = 1,
        reading_pattern: str = "chess",
        *,
        max_shift: int | None = None,
        bands: tuple[int, int] = (1, 1),
        hidden: int = 8,
        warp: int = 0,
        pair_mean: bool = False,
        subpage_pairs: bool = False,
        zero_mean: bool = False,
    ) -> None:
        super().__init__()
        self.nf, self.nr, self.reading_pattern = nf, nr, reading_pattern
        h, w = input_shape(nr)
        self.h, self.w = h, w
        self.max_shift = min(max_shift or int(np.ceil(DEFAULT_SHIFT_PX / nr)), w - 1)
        self.n_shifts = 2 * self.max_shift + 1
        self.mirror = mirror_dims(reading_pattern)
        self.subpages = nr == 1  # averaged blocks mix the subpages
        self.chess = self.subpages and reading_pattern == "chess"
        # subpage_pairs: the 2 nf subpage images in the order measured, each against the next
        self.sub_pairs = bool(subpage_pairs) and self.subpages
        self.zero_mean = bool(zero_mean)
        if self.sub_pairs:
            self.max_shift = min(int(np.ceil(self.max_shift * HALF_PAIR_RANGE)), w - 1)
            self.n_shifts = 2 * self.max_shift + 1
        self.n_images = nf * (2 if self.subpages else 1)
        self.n_pairs = self.n_images - 1 if self.sub_pairs else nf - 1
        self.row_bands, self.col_bands = _bands(h, bands[0]), _bands(w, bands[1])
        self.n_sub = 2 if self.subpages and not self.sub_pairs else 1  # regions' subpages
        self.n_regions = self.col_bands * self.n_sub * self.row_bands
        sub = subpage_mask(reading_pattern)[:h, :w] if self.subpages else np.ones((h, w), bool)
        self.register_buffer(
            "sub_masks", _f32(np.stack([~sub, sub]) if self.subpages else sub[None]), False
        )
        width = w // self.col_bands
        masks = np.zeros((self.col_bands, w))
        for j in range(self.col_bands):
            masks[j, j * width : (j + 1) * width] = 1
        self.register_buffer("band_masks", _f32(masks), persistent=False)
        self.band_width = float(width)
        lo = [j * width for j in range(self.col_bands) for _ in range(self.n_sub * self.row_bands)]
        self.register_buffer("band_lo", _f32(np.array(lo)), persistent=False)
        self.register_buffer("region_of_mirror", self._mirror_regions(), persistent=False)
        # shift index k pairs column x with column x + k of the later frame padded by
        # max_shift either side, which holds a pixel where 0 <= x + k - max_shift < W
        cols = np.arange(w)[None, :] + np.arange(self.n_shifts)[:, None]  # (shifts, W)
        self.register_buffer("shift_cols", torch.from_numpy(cols), persistent=False)
        seen = (cols >= self.max_shift) & (cols < self.max_shift + w)
        self.register_buffer("seen", _f32(seen), persistent=False)
        taps = torch.zeros(TAPS // 2 + 1)
        taps[0] = 1.0  # the centre tap, then the pairs either side: the identity
        self.taps = nn.Parameter(taps)
        self.log_weight = nn.Parameter(torch.zeros(h, w))
        self.locking = nn.Parameter(torch.zeros(LOCKING_TERMS))
        self.confidence = nn.Sequential(nn.Linear(4, hidden), nn.Tanh(), nn.Linear(hidden, 1))
        self.region_bias = nn.Parameter(torch.zeros(self.n_regions))
        self.log_gain = nn.Parameter(torch.zeros(self.n_regions))
        self.gain_curve = nn.Parameter(torch.zeros(2))  # the gain's change with |d|
        # the learned lens: column j is read at c + (j - c)(1 + a1 (t^2 - 1) + a2 (t^4 - 1))
        # and, with warp=2, row i's terms too (:meth:`resample`)
        if int(warp) not in (0, 1, 2):
            raise ValueError(f"warp must be 0, 1 or 2, got {warp!r}")
        self.warp = nn.Parameter(torch.zeros(WARP_TERMS)) if warp else None
        self.warp_rows = nn.Parameter(torch.zeros(WARP_2D_TERMS)) if int(warp) == 2 else None
        # each pair weighs 1 / pairs (nf - 1 pairs of frames; 2 nf - 1 with subpage_pairs):
        # summed over the windows that share it, a pair's displacement then counts once in
        # the heading, whatever the confidences
        self.pair_mean = pair_mean
        pairs_per_s = NOMINAL_FPS * (2 if self.sub_pairs else 1)
        self.gain0 = NOMINAL_DEG_PER_PX * nr * pairs_per_s / OUTPUT_SCALE_DPS
        self.real_arithmetic = False  # True: the search's costs without FFTs (for export)

    def _region(self, j: int, s: int, r: int) -> int:
        return (j * self.n_sub + s) * self.row_bands + r

    def _mirror_regions(self) -> torch.Tensor:
        """Region i of the mirrored window is region ``out[i]`` of the window: the column
        bands reversed, the subpages kept (the mirror keeps them in place) and, for the
        180-degree turn, the row bands reversed."""
        flip_rows = self.mirror != (-1,)
        out = [0] * self.n_regions
        for j in range(self.col_bands):
            for s in range(self.n_sub):
                for r in range(self.row_bands):
                    rr = self.row_bands - 1 - r if flip_rows else r
                    out[self._region(j, s, r)] = self._region(self.col_bands - 1 - j, s, rr)
        return torch.tensor(out, dtype=torch.long)

    def subpage_images(self, x: torch.Tensor) -> torch.Tensor:
        """(B, nf, H, W) -> (B, nf, subpages, H, W): each subpage alone, completed from its
        horizontal neighbours in chess readout (its own rows alone otherwise; with
        ``subpage_pairs``, completed from the rows either side, as the subpages are then
        compared with each other)."""
        if not self.subpages:
            return x[:, :, None]
        if not self.chess and self.sub_pairs:
            rows = _from_neighbours(x, -2)[:, :, None]
            return x[:, :, None] * self.sub_masks + rows * (1 - self.sub_masks)
        if not self.chess:
            return x[:, :, None] * self.sub_masks
        fill = _from_neighbours(x, -1)  # as the baseline's _subpage_images
        m = self.sub_masks
        return x[:, :, None] * m + fill[:, :, None] * (1 - m)

    def resample(self, img: torch.Tensor) -> torch.Tensor:
        """The learned lens (``warp``): each row read at the columns ``u_j = c + (j - c)(1 +
        a1 (t^2 - 1) + a2 (t^4 - 1))``, ``c`` the middle column and ``t = (j - c) / c``, by
        linear interpolation (the gradient reaches ``a`` through the interpolation's
        weights). A lens whose pitch changes across the image moves its edges by more
        pixels than its middle; read through the right warp, every column moves alike.
        The edge columns stay where they are (``t = +-1``), so the warp only
        redistributes the field of view; even in ``j - c``, it commutes with the mirror.
        Without ``warp``: the image as it is.

        With ``warp=2``, a lens in both directions: a radial distortion moves a
        column by more towards the top and bottom rows, and a rotation then moves the
        image along curves, not rows. Pixel ``(i, j)`` is read, bilinearly, at column
        ``c + (j - c)(1 + a1 (t^2 - 1) + a2 (t^4 - 1) + a3 s^2)`` and row ``r + (i -
        r)(1 + b1 t^2 + b2 s^2)``, ``r`` the middle row and ``s = (i - r) / r``: the
        lowest even terms of both coordinates, so it still commutes with the mirror
        (either flip). Fitted by least squares to the realistic physics' drawn lens
        (a rectilinear projection, ``k1 = -0.068``), these five terms reproduce its
        remap to within 0.17 px (docs/training.md)."""
        if self.warp is None:
            return img
        h, w = self.h, self.w
        c = (w - 1) / 2
        j = torch.arange(w, dtype=img.dtype, device=img.device) - c
        t2 = (j / c) ** 2
        powers = torch.stack([t2 ** (i + 1) - 1 for i in range(WARP_TERMS)], -1)  # (W, terms)
        if self.warp_rows is None:
            u = (c + j * (1 + powers @ self.warp)).clamp(0, w - 1)
            lo = u.detach().floor().clamp(max=w - 2)
            frac = u - lo
            i0 = lo.long()
            return img[..., i0] * (1 - frac) + img[..., i0 + 1] * frac
        interleaved = self.subpages and not self.chess and not self.sub_pairs
        if interleaved:  # a subpage's rows alone: its missing rows from the rows either side
            fill = _from_neighbours(img, -2)
            img = img * self.sub_masks + fill * (1 - self.sub_masks)
        r = (h - 1) / 2
        i = torch.arange(h, dtype=img.dtype, device=img.device)[:, None] - r
        s2 = (i / r) ** 2  # (H, 1)
        a3, b1, b2 = self.warp_rows.unbind()
        u = (c + j * (1 + powers @ self.warp + a3 * s2)).clamp(0, w - 1)  # (H, W)
        v = (r + i * (1 + b1 * t2 + b2 * s2)).clamp(0, h - 1)
        ulo = u.detach().floor().clamp(max=w - 2)
        vlo = v.detach().floor().clamp(max=h - 2)
        fu, fv = u - ulo, v - vlo
        at = (vlo * w + ulo).long().reshape(-1)  # each pixel's upper left source
        # the four sources in one gather along the flattened image
        four = img.reshape(*img.shape[:-2], h * w)[..., torch.cat([at, at + 1, at + w, at + w + 1])]
        p00, p01, p10, p11 = four.reshape(*img.shape[:-2], 4, h, w).unbind(-3)
        top = p00 + fu * (p01 - p00)
        out = top + fv * (p10 + fu * (p11 - p10) - top)
        return out * self.sub_masks if interleaved else out

    def prefilter(self, img: torch.Tensor) -> torch.Tensor:
        """The learned symmetric filter along the rows (zero beyond the image's edges)."""
        t, half, w = self.taps, TAPS // 2, self.w
        # symmetric (each tap pair shares a weight): the mirror commutes with it. As sums
        # of shifted copies: a 1-channel conv1d is 30x slower on a CPU at these sizes
        padded = functional.pad(img, (half, half))
        out = t[0] * img
        for i in range(1, half + 1):
            out = out + t[i] * (
                padded[..., half - i : half - i + w] + padded[..., half + i : half + i + w]
            )
        return out

    def pixel_weights(self) -> torch.Tensor:
        """(H, W) the learned weights of the squared differences, symmetric under the
        mirror."""
        v = self.log_weight
        return torch.exp((v + v.flip(self.mirror)) / 2)

    def costs(self, img: torch.Tensor) -> torch.Tensor:
        """(B, nf, subpages, H, W) filtered subpage images -> (B, nf - 1, regions,
        shifts) (``subpage_pairs``: (B, 2 nf, 1, H, W) -> (B, 2 nf - 1, regions, shifts)):
        each region's weighted mean squared difference between the earlier frame and the
        later frame moved back by each whole-pixel shift, over where they overlap;
        infinite where less than half the region overlaps (a mean over a few columns is
        low by chance).

        Shift index k pairs the earlier frame's column x with the later frame's column
        ``x + k - max_shift``. With the later frame padded by zeros to ``L``, the sum is
        ``sum w e^2 [seen] - 2 sum w e L(x + k) + sum w L(x + k)^2``: the last two are
        correlations along the rows, computed, summed over each band's rows, through
        FFTs of ``W + 2 max_shift`` points (no wrap-around), the same numbers as the
        squares of every difference at every shift (what :meth:`extra_macs` counts, the
        direct way a micro-controller would do it) in a tenth of the time on a CPU."""
        ms, w, k = self.max_shift, self.w, self.n_shifts
        earlier, later = img[:, :-1], img[:, 1:]
        b, p, s, h = earlier.shape[:4]
        r, hb, n = self.row_bands, h // self.row_bands, w + 2 * ms
        bands = self.band_masks  # (J, W)
        banded = self.pixel_weights()[:, None, :] * bands  # (H, J, W): weight x band
        padded = functional.pad(later, (ms, ms))  # (B, P, S, H, N)
        seen = self.seen  # (shifts, W)
        if self.real_arithmetic:  # the squares themselves (ONNX has no real FFT)
            moved = padded[..., self.shift_cols]  # (B, P, S, H, shifts, W): padded[x + k]
            diff = earlier[..., None, :] - moved
            sq = diff**2 * seen
            per_row = sq @ banded.transpose(-1, -2)  # (B, P, S, H, shifts, J)
            sums = per_row.reshape(b, p, s, r, hb, k, -1).sum(4).transpose(-1, -2)
            if self.zero_mean:  # and the differences themselves
                lin = (diff * seen) @ banded.transpose(-1, -2)
                diffs = lin.reshape(b, p, s, r, hb, k, -1).sum(4).transpose(-1, -2)
        else:
            spec = torch.fft.rfft(padded, n=n)[..., None, :]  # (B, P, S, H, 1, F)
            spec2 = torch.fft.rfft(padded * padded, n=n)[..., None, :]
            we = earlier[..., None, :] * banded  # (B, P, S, H, J, W)
            q = torch.fft.rfft(we, n=n)  # (B, P, S, H, J, F)
            wq = torch.fft.rfft(banded, n=n)  # (H, J, F)
            both = spec2 * wq.conj() - 2 * spec * q.conj()
            both = both.reshape(b, p, s, r, hb, -1, n // 2 + 1).sum(4)
            corr = torch.fft.irfft(both, n=n)[..., :k]  # (B, P, S, R, J, shifts)
            # and sum w e^2 over the columns each shift sees
            e2 = (earlier[..., None, :] * we).reshape(b, p, s, r, hb, -1, w).sum(4)
            sums = corr + e2 @ seen.T  # (B, P, S, R, J, shifts)
            if self.zero_mean:  # sum w (e - L(x + k)): the same way, one power lower
                wl = (spec * wq.conj()).reshape(b, p, s, r, hb, -1, n // 2 + 1).sum(4)
                e1 = we.reshape(b, p, s, r, hb, -1, w).sum(4) @ seen.T
                diffs = e1 - torch.fft.irfft(wl, n=n)[..., :k]
        wsum = banded.reshape(r, hb, -1, w).sum(1)  # (R, J, W)
        count = wsum @ seen.T  # (R, J, shifts)
        full = wsum.sum(-1, keepdim=True)  # (R, J, 1)
        safe = count.clamp(min=1e-12)
        mean = sums / safe
        if self.zero_mean:  # the variance of the difference: its mean's square out
            mean = (mean - (diffs / safe) ** 2).clamp(min=0)
        # half, less a rounding's worth: the mirror's half must pass as the window's does
        enough = count >= full * (0.5 - 1e-4)
        mean = torch.where(enough, mean, torch.inf)
        # regions are ordered (column band, subpage, row band)
        return mean.permute(0, 1, 4, 2, 3, 5).reshape(b, p, self.n_regions, k)

    def chosen_costs(self, img: torch.Tensor, at: torch.Tensor) -> torch.Tensor:
        """:meth:`costs` at shift indices ``at - 1, at, at + 1`` alone (``at``: (B, P,
        regions)), as (B, P, regions, 3): the numbers the parabola reads, computed again
        with their gradient (the search over every shift needs none)."""
        ms, w = self.max_shift, self.w
        earlier, later = img[:, :-1], img[:, 1:]
        b, p, s, h, _ = later.shape
        r, j, hb = self.row_bands, self.col_bands, h // self.row_bands
        # regions are ordered (column band, subpage, row band): as (B, P, S, R, J)
        k = at.reshape(b, p, j, s, r).permute(0, 1, 3, 4, 2)[..., None]
        k = (k + torch.arange(-1, 2, device=at.device)).reshape(b, p, s, r, 1, j * 3, 1)
        # shift index k reads later[x + k - ms]: column x + k of the padded frame
        src = k + torch.arange(w, device=at.device)  # (B, P, S, R, 1, J * 3, W)
        pad = functional.pad(later, (ms, ms)).reshape(b, p, s, r, hb, 1, w + 2 * ms)
        picked = pad.expand(-1, -1, -1, -1, -1, j * 3, -1).gather(
            -1, src.expand(-1, -1, -1, -1, hb, -1, -1)
        )
        valid = ((src >= ms) & (src < ms + w)).to(img.dtype)
        band = self.band_masks.repeat_interleave(3, 0)  # (J * 3, W)
        wt = valid * band * self.pixel_weights().reshape(r, hb, 1, w)  # (B, P, S, R, hb, J*3, W)
        e = earlier.reshape(b, p, s, r, hb, 1, w)
        diff = e - picked
        sums = (diff**2 * wt).sum((4, 6))  # (B, P, S, R, J * 3)
        count = wt.sum((4, 6)).clamp(min=1e-12)
        mean = sums / count
        if self.zero_mean:
            mean = (mean - ((diff * wt).sum((4, 6)) / count) ** 2).clamp(min=0)
        mean = mean.reshape(b, p, s, r, j, 3).permute(0, 1, 4, 2, 3, 5)
        return mean.reshape(b, p, self.n_regions, 3)

    def displacements(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, nf, H, W) -> each region's displacement (px, positive: the scene moved
        right) and the features of its minimum (best cost / typical cost, curvature /
        typical cost, ``|d| / max_shift``, the fraction of its band still in the image
        after moving ``d``), as (B, pairs, regions) and (B, pairs, regions, 4)."""
        img = self.prefilter(self.resample(self.subpage_images(x.float())))
        if self.sub_pairs:  # (B, 2 nf, 1, H, W): the subpages in the order measured
            img = img.reshape(img.shape[0], -1, 1, self.h, self.w)
            if not self.zero_mean:  # (zero_mean: each overlap's own mean, in the costs)
                img = img - img.mean((-2, -1), keepdim=True)
        ms = self.max_shift
        with torch.no_grad():  # the search: no gradient through the choice
            cost = self.costs(img)
            finite = torch.isfinite(cost)
            typical = torch.where(finite, cost, 0.0).sum(-1) / finite.sum(-1).clamp(min=1)
            typical = typical.clamp(min=1e-12)
            at = cost.argmin(-1).clamp(1, self.n_shifts - 2)
            edge = cost.gather(-1, torch.stack([at - 1, at + 1], -1))
        chosen = self.chosen_costs(img, at)
        # a neighbour with less than half the region overlapping stays out of the parabola
        y0 = torch.where(torch.isfinite(edge[..., 0]), chosen[..., 0], torch.inf)
        y1 = chosen[..., 1]
        y2 = torch.where(torch.isfinite(edge[..., 1]), chosen[..., 2], torch.inf)
        bend = y0 - 2 * y1 + y2
        ok = torch.isfinite(bend) & (bend > 1e-12 * typical)
        safe = torch.where(ok, bend, torch.ones_like(bend))
        frac = torch.where(ok, 0.5 * (torch.where(ok, y0 - y2, 0.0)) / safe, 0.0)
        frac = frac.clamp(-0.5, 0.5)
        k = torch.arange(1, LOCKING_TERMS + 1, device=frac.device, dtype=frac.dtype)
        frac = frac + (self.locking * torch.sin(2 * torch.pi * k * frac[..., None])).sum(-1)
        d = (at - ms).to(frac.dtype) + frac
        lo = self.band_lo + d
        inside = torch.clamp(lo + self.band_width, max=float(self.w)) - lo.clamp(min=0)
        seen = inside.clamp(0, self.band_width) / self.band_width
        curvature = torch.where(ok, bend, 0.0) / typical
        feats = torch.stack([y1 / typical, curvature, d.abs() / ms, seen], -1)
        return d, feats

    def fuse(self, d: torch.Tensor, feats: torch.Tensor) -> torch.Tensor:
        """Speed / 200 from displacements (B, P, R) and their features (B, P, R, 4)."""
        logits = self.confidence(feats).squeeze(-1) + self.region_bias
        if self.pair_mean:  # each pair's regions weighted among themselves; pairs alike
            w = torch.softmax(logits, -1) / d.shape[1]
        else:
            w = torch.softmax(logits.reshape(d.shape[0], -1), -1).reshape(d.shape)
        u = d.abs() / self.max_shift
        curve = 1 + self.gain_curve[0] * u + self.gain_curve[1] * u * u  # even in d
        return (w * self.gain0 * self.log_gain.exp() * curve * d).sum((-1, -2))

    def flatten_gain(self, gain: float) -> None:
        """The learned gain curve set flat (``c = 1`` at every ``|d|``) and every region's
        gain multiplied by ``gain``: the speed is then ``gain`` times the confidence-weighted
        mean displacement at the regions' own gains, a line through zero in it
        (:func:`~thermal_odometry_cli.training.gain.refit_gain` fits ``gain``)."""
        if not gain > 0:
            raise ValueError(f"the gain must be positive, got {gain!r}")
        with torch.no_grad():
            self.gain_curve.zero_()
            self.log_gain.add_(float(np.log(gain)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, nf, H, W) -> (B,) predicted speed / 200 (odd under the mirror, exactly)."""
        d, feats = self.displacements(x)
        m = self.region_of_mirror  # the mirrored window's region i is the window's m[i]
        return (self.fuse(d, feats) - self.fuse(-d[..., m], feats[..., m, :])) / 2

    def extra_macs(self) -> int:
        """Multiply-accumulates per estimate outside ``nn.Linear`` layers (the rating
        MLP's, run for the window and its mirror, are counted by hooks): the learned
        lens's interpolation (2 per pixel of every subpage image with ``warp=1``, 6 with
        ``warp=2``: three linear interpolations of two), the
        prefilter (one per tap pair and the centre, per pixel of every subpage image),
        the squared differences (a difference's square and its weight: 2 per pixel and
        shift, every pair and subpage) and their sums by band (with ``zero_mean``, the
        weighted differences' sums by band too, and per region and shift the square of
        their mean, taken out: 2), the parabolas (4 per region) and the fusion (3 per
        region, twice)."""
        pixels = self.h * self.w
        prefilter = self.n_images * pixels * (TAPS // 2 + 1)
        sums = self.col_bands * (2 if self.zero_mean else 1)
        squares = self.n_pairs * self.n_sub * pixels * self.n_shifts * (2 + sums)
        regions = self.n_pairs * self.n_regions
        if self.zero_mean:
            squares += regions * self.n_shifts * 2
        per_pixel = 0 if self.warp is None else 2 if self.warp_rows is None else 6
        lens = self.n_images * pixels * per_pixel
        return lens + prefilter + squares + regions * 4 + 2 * regions * 3


def _from_neighbours(x: torch.Tensor, dim: int) -> torch.Tensor:
    """Each element replaced by the mean of its two neighbours along ``dim``; at the
    edges, by the one neighbour there is."""
    n = x.shape[dim]
    mid = (x.narrow(dim, 0, n - 2) + x.narrow(dim, 2, n - 2)) / 2
    return torch.cat([x.narrow(dim, 1, 1), mid, x.narrow(dim, n - 2, 1)], dim)


def _f32(a: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.asarray(a, dtype=np.float32))
