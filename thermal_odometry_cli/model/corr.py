"""``corr``: a motion-aware model that measures image motion instead of recognising scenes.

The paper's CNN sees 14 px through its two 5x5 convolutions and one pooling,
less than a frame moves at 200 deg/s, and its fully connected layers are tied
to where things are in the image: it learns its training scenes (docs/results.md).
This model is built the other way round, from what does not depend on the scene.
It is a learned phase correlation:

1. **No learned filters before the correlation.** Whitening (below) divides
   out much of a linear filter's gain at every frequency, and the learned gain
   per frequency does what is left; the frames go in as they are (mean
   removed, scaled).
2. **A whitened cross-correlation per region.** For every pair of consecutive
   frames and every vertical offset -1..1 between their rows, the cross-power
   spectrum of the rows (a real FFT along each row, zero-padded to twice the
   width so that no shift wraps around), summed over the rows of each region,
   then divided by its magnitude to a learned power ``beta`` (1 is phase
   correlation's whitening, 0 plain correlation; it starts half-way),
   weighted by a learned gain per frequency, scaled to unit energy (so the
   surface does not depend on the scene's contrast), and brought back to
   shifts of ``-max_shift..max_shift`` pixels. A region is a band of rows, a
   band of columns and, at Nr=1, one subpage: the subpages were measured half
   a frame apart, so each has its own displacement, and a lens moves the
   image by different amounts in different parts of it (docs/simulator.md).
3. **Reading the speed.** Each region's surface becomes a distribution over
   shifts (a softmax, its sharpness learned); a small MLP ``h`` reads all of
   them. With ``pair_head``, ``h`` reads one pair of consecutive frames at a
   time (the same weights for every pair) and the pairs' speeds are averaged:
   a window whose pairs moved by different amounts (an acceleration, a
   reversal, which the constant-speed training segments never show) then
   reads as the mean of what each pair shows, not as a combination of
   surfaces the MLP never saw. The output is ``(h(p) - h(M p)) / 2``, where
   ``M p`` is the surface of the mirrored window (shifts negated, regions
   mirrored): so the mirrored window gives exactly the negated speed, by
   construction, trained or not.

Its multiply-accumulates per estimate are counted by
:func:`~thermal_odometry_cli.model.zoo.count_macs` (:meth:`MotionCorrNet.extra_macs`
for the FFTs and spectra; a test holds the total at Nf=3, Nr=1 under
the paper's CNN's). Input and output are the paper's: ``(B, nf, H, W)``
normalised windows in, speed / 200 out.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn
from torch.nn import functional

from thermal_odometry_cli.mlx90640 import mirror_dims, subpage_mask
from thermal_odometry_cli.model.cnn import input_shape
from thermal_odometry_cli.model.names import MODEL_OPTIONS

# 16: 200 deg/s at 8 fps is 14.5 px on the 55 deg lens; a margin for the servo's scale
# error (5%) and the clock's (3%)
DEFAULT_SHIFT_PX = MODEL_OPTIONS["corr"]["max_shift"].default
WHITEN_EPS = 1e-2  # of the mean magnitude: a frequency the scene lacks is not amplified to 1


def fft_macs(n: int) -> int:
    """Real multiply-accumulates of one real FFT (or inverse) of ``n`` points, counted as
    a complex FFT of n/2 points (``(n/4) log2(n/2)`` complex multiplies, 4 real each)
    plus the n/2 twiddles that split it: ``n log2(n/2) + 2 n``."""
    return int(n * math.log2(n // 2) + 2 * n)


def _bands(n: int, k: int) -> int:
    """The most bands, at most ``k``, that split ``n`` rows (or columns) into equal
    contiguous blocks (so that a mirror maps bands onto bands)."""
    return max(b for b in range(1, min(k, n) + 1) if n % b == 0)


class MotionCorrNet(nn.Module):
    """The learned phase correlation for ``nf`` frames at resolution factor ``nr``.

    Args:
        nf, nr: As the paper's CNN.
        reading_pattern: ``chess`` or ``interleaved``: which mirror keeps the
            subpages in place, and which pixels form each subpage.
        max_shift: Largest horizontal shift read, in pixels at this Nr (default:
            16 px at full resolution).
        bands: Row bands and column bands (each region's surface is its own).
        hidden: Width of the MLP that reads the surfaces.
        pair_head: The MLP reads each pair of consecutive frames alone, and the
            pairs' speeds are averaged (False: it reads all pairs at once).
    """

    masks: torch.Tensor
    lags: torch.Tensor
    dft_cos: torch.Tensor
    dft_sin: torch.Tensor
    idft_cos: torch.Tensor
    idft_sin: torch.Tensor

    def __init__(
        self,
        nf: int = 3,
        nr: int = 1,
        reading_pattern: str = "chess",
        *,
        max_shift: int | None = None,
        bands: tuple[int, int] = (3, 2),
        hidden: int = 32,
        pair_head: bool = False,
    ) -> None:
        super().__init__()
        self.nf, self.nr, self.reading_pattern = nf, nr, reading_pattern
        h, w = input_shape(nr)
        self.h, self.w = h, w
        self.max_shift = min(max_shift or math.ceil(DEFAULT_SHIFT_PX / nr), w - 1)
        self.n_fft = 2 * w
        self.mirror = mirror_dims(reading_pattern)
        self.subpages = nr == 1  # averaged blocks mix the subpages
        self.row_bands, self.col_bands = _bands(h, bands[0]), _bands(w, bands[1])
        col_band = np.arange(w) // (w // self.col_bands)
        # the masks a frame's rows are split by before their FFT: column band x subpage
        sub = subpage_mask(reading_pattern) if self.subpages else np.zeros((24, 32), bool)
        sub = sub[:h, :w]
        masks = [
            (col_band[None, :] == j) & (sub == s)
            for j in range(self.col_bands)
            for s in ((False, True) if self.subpages else (False,))
        ]
        self.n_masks = len(masks)
        self.register_buffer(
            "masks", torch.from_numpy(np.stack(masks).astype(np.float32)), persistent=False
        )
        lags = np.arange(-self.max_shift, self.max_shift + 1) % self.n_fft
        self.register_buffer("lags", torch.from_numpy(lags), persistent=False)
        self.spectral_gain = nn.Parameter(torch.ones(self.n_fft // 2 + 1))
        self.log_sharpness = nn.Parameter(torch.tensor(math.log(10.0)))
        self.whitening = nn.Parameter(torch.tensor(0.0))  # sigmoid: half-way to phase correlation
        self.real_arithmetic = False  # True: surfaces without complex tensors (for export)
        for name, mat in zip(
            ("dft_cos", "dft_sin", "idft_cos", "idft_sin"), self._dft_matrices(), strict=True
        ):
            self.register_buffer(name, torch.from_numpy(mat.astype(np.float32)), persistent=False)
        self.n_shifts = 3 * (2 * self.max_shift + 1)
        self.n_regions = self.n_masks * self.row_bands
        self.pair_head = pair_head
        self.n_inputs = (1 if pair_head else nf - 1) * self.n_regions * self.n_shifts
        self.head = nn.Sequential(
            nn.Linear(self.n_inputs, hidden),
            nn.ReLU(),
            nn.Linear(hidden, hidden),
            nn.ReLU(),
            nn.Linear(hidden, 1),
        )

    def surfaces(self, x: torch.Tensor) -> torch.Tensor:
        """(B, nf, H, W) -> (B, nf - 1, masks, row bands, 3, S): each region's whitened
        correlation against vertical offset (-1, 0, 1) and horizontal shift."""
        if self.real_arithmetic:
            re, im = self._real_spectra(x)
            out: torch.Tensor = re @ self.idft_cos + im @ self.idft_sin
            return out
        corr = torch.fft.irfft(self._complex_spectra(x), n=self.n_fft)
        return corr[..., self.lags]  # type: ignore[no-any-return]

    def spectra(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, nf, H, W) -> the real and imaginary parts, (B, nf - 1, masks, row bands, 3,
        K), of the whitened cross spectra whose inverse is :meth:`surfaces`."""
        if self.real_arithmetic:
            return self._real_spectra(x)
        white = self._complex_spectra(x)
        return white.real, white.imag

    def _complex_spectra(self, x: torch.Tensor) -> torch.Tensor:
        x = x.float()
        spec = torch.fft.rfft(x[:, 1:], n=self.n_fft)  # (B, P, H, K): each pair's later frame
        masked = torch.fft.rfft(x[:, :-1, None] * self.masks, n=self.n_fft)  # (B, P, M, H, K)
        later = functional.pad(spec, (0, 0, 1, 1))  # rows -1 and H are zero
        # per frequency and row band: (masks, band rows) @ (band rows, 3 offsets), the
        # products summed over the band's rows in one batched matmul
        b, p, m, h, k = masked.shape
        r = self.row_bands
        lhs = masked.reshape(b, p, m, r, h // r, k).permute(0, 1, 5, 3, 2, 4)  # B P K R M h
        rows = torch.stack([later[:, :, 1 + dy : 1 + dy + h] for dy in (-1, 0, 1)], -1)
        # rows: (B, P, H, K, 3), row y + dy of the later frame
        rhs = rows.conj().reshape(b, p, r, h // r, k, 3).permute(0, 1, 4, 2, 3, 5)  # B P K R h 3
        cross = (lhs @ rhs).permute(0, 1, 4, 3, 5, 2)  # (B, P, masks, row bands, 3, K)
        mag = cross.abs()
        floor = WHITEN_EPS * mag.mean(-1, keepdim=True) + 1e-12
        beta = torch.sigmoid(self.whitening)  # 1: phase correlation, 0: plain correlation
        white: torch.Tensor = cross * (mag + floor) ** -beta * self.spectral_gain
        # each region's surfaces (3 offsets) scaled to unit energy over all shifts (Parseval):
        # they do not grow with the scene's contrast, whatever the whitening
        energy = (white.abs() ** 2).sum((-1, -2), keepdim=True)
        return white / torch.sqrt(energy / self.n_fft + 1e-12)  # (B, P, masks, bands, 3, K)

    def _real_spectra(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`spectra` in real arithmetic: the FFTs as products with the DFT's cosine
        and sine matrices, each complex product as four real ones. The same numbers (to
        float32 rounding), in operations that ONNX and its runtimes have (no complex
        tensors, no FFT): the form :mod:`thermal_odometry_cli.export` exports."""
        x = x.float()
        cos, sin = self.dft_cos, self.dft_sin
        later = functional.pad(x[:, 1:], (0, 0, 1, 1))  # rows -1 and H are zero
        lre, lim = later @ cos, later @ sin  # (B, P, H + 2, K)
        masked = x[:, :-1, None] * self.masks  # (B, P, M, H, W)
        mre, mim = masked @ cos, masked @ sin  # (B, P, M, H, K)
        b, p, m, h, k = mre.shape
        r = self.row_bands

        def lhs(t: torch.Tensor) -> torch.Tensor:
            return t.reshape(b, p, m, r, h // r, k).permute(0, 1, 5, 3, 2, 4)  # B P K R M h

        def rhs(t: torch.Tensor) -> torch.Tensor:
            rows = torch.stack([t[:, :, 1 + dy : 1 + dy + h] for dy in (-1, 0, 1)], -1)
            return rows.reshape(b, p, r, h // r, k, 3).permute(0, 1, 4, 2, 3, 5)  # B P K R h 3

        a, bi, c, d = lhs(mre), lhs(mim), rhs(lre), rhs(lim)
        # (a + i b)(c - i d) = (ac + bd) + i(bc - ad), summed over the band's rows
        re = (a @ c + bi @ d).permute(0, 1, 4, 3, 5, 2)  # (B, P, masks, row bands, 3, K)
        im = (bi @ c - a @ d).permute(0, 1, 4, 3, 5, 2)
        power = re * re + im * im
        mag = torch.sqrt(power)
        floor = WHITEN_EPS * mag.mean(-1, keepdim=True) + 1e-12
        gain = (mag + floor) ** -torch.sigmoid(self.whitening) * self.spectral_gain
        energy = (power * gain * gain).sum((-1, -2), keepdim=True)
        norm = gain / torch.sqrt(energy / self.n_fft + 1e-12)
        return re * norm, im * norm  # (B, P, masks, row bands, 3, K)

    def _dft_matrices(self) -> tuple[np.ndarray, ...]:
        """The real FFT of a row zero-padded to ``n_fft`` as (W, K) cosine and sine
        matrices, and the inverse real FFT at the read shifts as (K, S) matrices (the
        bins between 0 and Nyquist counted twice, their imaginary parts ignored at 0
        and Nyquist, as ``torch.fft.irfft`` does)."""
        n, k = self.n_fft, self.n_fft // 2 + 1
        t = np.arange(self.w)[:, None] * np.arange(k)[None, :]
        angle = 2 * np.pi * t / n
        lag = np.arange(-self.max_shift, self.max_shift + 1) % n
        inv = 2 * np.pi * np.arange(k)[:, None] * lag[None, :] / n
        weight = np.full((k, 1), 2.0)
        weight[0] = weight[-1] = 1.0
        return np.cos(angle), -np.sin(angle), weight * np.cos(inv) / n, -weight * np.sin(inv) / n

    def mirror_surfaces(self, c: torch.Tensor) -> torch.Tensor:
        """The surfaces of the mirrored window, from the window's own: shifts negated,
        column bands reversed (the subpages stay: the mirror keeps them in place) and,
        for the 180-degree turn, row bands reversed and vertical offsets negated."""
        b, p, m, r, d, s = c.shape
        per = c.reshape(b, p, self.col_bands, m // self.col_bands, r, d, s).flip(2, -1)
        if self.mirror != (-1,):
            per = per.flip(4, 5)
        return per.reshape(c.shape)

    def read(self, c: torch.Tensor) -> torch.Tensor:
        """(B, P, masks, row bands, 3, S) -> (B,): the head on each region's distribution
        over shifts (each pair's alone, then averaged, with ``pair_head``)."""
        b, p = c.shape[:2]
        logits = c.reshape(b, p, -1, self.n_shifts) * self.log_sharpness.exp()
        dist = torch.softmax(logits, -1)
        if self.pair_head:
            return self.head(dist.reshape(b, p, -1)).squeeze(-1).mean(-1)  # type: ignore[no-any-return]
        return self.head(dist.reshape(b, -1)).squeeze(-1)  # type: ignore[no-any-return]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, nf, H, W) -> (B,) predicted speed / 200 (odd under the mirror, exactly)."""
        c = self.surfaces(x)
        return (self.read(c) - self.read(self.mirror_surfaces(c))) / 2

    def extra_macs(self) -> int:
        """Multiply-accumulates per estimate outside ``nn.Linear`` layers: the FFTs
        (:func:`fft_macs`), the cross spectra (4 per complex product), the whitening
        (magnitude, division, gain: 6 per bin) and the sharpness (the window's and the
        mirror's). The masks (0 or 1) and the sums over rows are additions; the
        head's Linear layers, run for the window and its mirror, are counted by hooks."""
        pairs, k = self.nf - 1, self.n_fft // 2 + 1
        ffts = (pairs + pairs * self.n_masks) * self.h * fft_macs(self.n_fft)
        surfaces = pairs * self.n_masks * self.row_bands * 3
        cross = pairs * self.n_masks * 3 * self.h * k * 4
        whiten = surfaces * k * 6
        inverse = surfaces * fft_macs(self.n_fft)
        sharpness = 2 * surfaces * (2 * self.max_shift + 1)
        return ffts + cross + whiten + inverse + sharpness
