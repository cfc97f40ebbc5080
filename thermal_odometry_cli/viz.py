"""Pictures of the data: an animated GIF or a PNG mosaic of an acquisition's frames.

matplotlib is imported here only, and only when a picture is drawn.
"""

from __future__ import annotations

import difflib
import shlex
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from thermal_odometry_cli.dataset.reader import load_frames
from thermal_odometry_cli.dataset.schema import NO_SEGMENT, Manifest
from thermal_odometry_cli.errors import ThermalOdometryError, UsageError

if TYPE_CHECKING:
    from matplotlib.figure import Figure
    from matplotlib.image import AxesImage
    from matplotlib.text import Text


class ViewError(ThermalOdometryError):
    """The picture cannot be made as asked."""


class ViewRequestError(ViewError, UsageError):
    """An acquisition id or an ``--out`` that cannot be drawn as asked (exit 2)."""


@dataclass(frozen=True)
class ViewResult:
    out: Path
    frames: int
    first_index: int
    last_index: int
    vmin_c: float
    vmax_c: float


def _check_request(root: Path, acquisition_id: str, out: Path) -> None:
    """Refuse, before reading any frame, what cannot be drawn as asked."""
    info = f"`todo info --data {shlex.quote(str(root))}` lists them"
    if not acquisition_id.strip():
        raise ViewRequestError(f"give an acquisition id, e.g. garden-01; {info}")
    if out.suffix.lower() not in (".gif", ".png"):
        raise ViewRequestError(f"--out must end in .gif or .png, got {out.name!r}")
    folder = out.parent
    if not folder.is_dir():
        what = "is a file, not a folder" if folder.exists() else "does not exist"
        raise ViewRequestError(
            f"cannot write {out}: {shlex.quote(str(folder))} {what}; create the folder or "
            "pick another --out"
        )
    ids = [a.id for a in Manifest.read(root).acquisitions]
    if acquisition_id not in ids:
        close = difflib.get_close_matches(acquisition_id, ids, n=1)
        known = f"it has {', '.join(ids[:6])}" if ids else "it has none yet"
        if len(ids) > 6:
            known += f" and {len(ids) - 6} more"
        if close:
            known = f"did you mean {close[0]}? {known}"
        raise ViewRequestError(f"no acquisition {acquisition_id!r} in {root} ({known}); {info}")


def _gif_figure(first: np.ndarray, vmin: float, vmax: float) -> tuple[Figure, AxesImage, Text]:
    """The GIF's figure laid out for ``first`` frame: (figure, image, title).

    The layout is computed once, with the colour bar and its label inside the
    figure, then frozen: every frame of a GIF has the same size, and nothing
    may move from one frame to the next.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4.8, 3.3), dpi=80, layout="constrained")
    im = ax.imshow(first, cmap="inferno", vmin=vmin, vmax=vmax, interpolation="nearest")
    fig.colorbar(im, ax=ax, label="degC")
    ax.set_axis_off()
    title = ax.set_title(f"#0\n{_label(0.0, 0)}", fontsize=9)  # two lines, as every frame's
    fig.canvas.draw()
    fig.set_layout_engine("none")
    return fig, im, title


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
        ViewError: an empty or unknown acquisition id, a file type other than
            .gif or .png, a folder for ``out`` that does not exist, or a bad range.
        ManifestError: no dataset at ``root``.
    """
    _check_request(root, acquisition_id, out)
    suffix = out.suffix.lower()
    if frames < 1 or start < 0:
        raise ViewRequestError("--frames must be >= 1 and --start >= 0")
    data = load_frames(root, acquisitions=[acquisition_id], pixels="celsius")
    assert data.pixels is not None
    if start >= len(data):
        raise ViewRequestError(
            f"{acquisition_id} has {len(data)} frames; --start {start} is past the end"
        )
    sel = slice(start, min(start + frames, len(data)))
    pix = data.pixels[sel]
    vmin, vmax = (float(v) for v in np.percentile(pix, [1, 99]))

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    idx, speed, seg = data.frame_index[sel], data.speed_dps[sel], data.segment_id[sel]
    if suffix == ".gif":
        from matplotlib.animation import PillowWriter

        fig, im, title = _gif_figure(pix[0], vmin, vmax)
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
