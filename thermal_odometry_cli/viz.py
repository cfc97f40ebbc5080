"""Pictures of the data: an animated GIF or a PNG mosaic of an acquisition's frames.

matplotlib is imported here only, and only when a picture is drawn.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from thermal_odometry_cli.dataset.reader import load_frames
from thermal_odometry_cli.dataset.schema import NO_SEGMENT, Manifest
from thermal_odometry_cli.errors import ThermalOdometryError


class ViewError(ThermalOdometryError):
    """The picture cannot be made as asked."""


@dataclass(frozen=True)
class ViewResult:
    out: Path
    frames: int
    first_index: int
    last_index: int
    vmin_c: float
    vmax_c: float


def _label(speed: float, segment: int) -> str:
    where = f"segment {segment}" if segment != NO_SEGMENT else "accelerating / reversing"
    return f"{speed:+6.1f} deg/s, {where}"


def view_acquisition(
    root: Path,
    acquisition_id: str,
    out: Path,
    *,
    start: int = 0,
    frames: int = 160,
    fps: float | None = None,
) -> ViewResult:
    """Draw frames ``start .. start+frames`` of an acquisition to ``out``.

    A ``.gif`` is animated (at the dataset's frame rate unless ``fps``); a
    ``.png`` is a mosaic of up to 48 frames spread over the range. Both share
    one colour scale in degC (1st..99th percentile) and label each frame with
    its speed.

    Raises:
        ViewError: a bad range or file type.
        ManifestError: no such acquisition.
    """
    suffix = out.suffix.lower()
    if suffix not in (".gif", ".png"):
        raise ViewError(f"--out must end in .gif or .png, got {out.name!r}")
    if frames < 1 or start < 0:
        raise ViewError("--frames must be >= 1 and --start >= 0")
    Manifest.read(root).acquisition(acquisition_id)  # a clear error for a wrong id
    data = load_frames(root, acquisitions=[acquisition_id], pixels="celsius")
    assert data.pixels is not None
    if start >= len(data):
        raise ViewError(f"{acquisition_id} has {len(data)} frames; --start {start} is past the end")
    sel = slice(start, min(start + frames, len(data)))
    pix = data.pixels[sel]
    vmin, vmax = (float(v) for v in np.percentile(pix, [1, 99]))

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    idx, speed, seg = data.frame_index[sel], data.speed_dps[sel], data.segment_id[sel]
    if suffix == ".gif":
        from matplotlib.animation import PillowWriter

        fig, ax = plt.subplots(figsize=(4.8, 4.0), dpi=80)
        im = ax.imshow(pix[0], cmap="inferno", vmin=vmin, vmax=vmax, interpolation="nearest")
        fig.colorbar(im, ax=ax, label="degC", fraction=0.035)
        ax.set_axis_off()
        title = ax.set_title("", fontsize=9)
        writer = PillowWriter(fps=max(1, round(fps or data.fps)))
        with writer.saving(fig, str(out), dpi=80):
            for k in range(len(pix)):
                im.set_data(pix[k])
                title.set_text(
                    f"{acquisition_id} #{idx[k]}\n{_label(float(speed[k]), int(seg[k]))}"
                )
                writer.grab_frame()
        plt.close(fig)
    else:
        n = min(48, len(pix))
        pick = np.linspace(0, len(pix) - 1, n).round().astype(int)
        cols = min(8, n)
        rows = int(np.ceil(n / cols))
        fig, axes = plt.subplots(
            rows, cols, figsize=(2.0 * cols + 1, 1.75 * rows + 0.6), dpi=90, squeeze=False
        )
        im = None
        for ax, k in zip(axes.flat, list(pick) + [None] * (rows * cols - n), strict=True):
            ax.set_axis_off()
            if k is None:
                continue
            im = ax.imshow(pix[k], cmap="inferno", vmin=vmin, vmax=vmax, interpolation="nearest")
            ax.set_title(f"#{idx[k]} {float(speed[k]):+.0f} deg/s", fontsize=7)
        fig.suptitle(f"{acquisition_id}: frames {idx[0]}..{idx[-1]}", fontsize=10)
        if im is not None:
            fig.colorbar(im, ax=axes.ravel().tolist(), label="degC", fraction=0.02)
        fig.savefig(out)
        plt.close(fig)
    return ViewResult(out, len(pix), int(idx[0]), int(idx[-1]), vmin, vmax)
