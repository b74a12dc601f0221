"""Offscreen previews of animations: contact sheets (PNG) and short animations (GIF, or MP4 with ffmpeg).

Rendering uses matplotlib's Agg backend only (no display, no OpenGL): meshes are projected
orthographically, their triangles depth-sorted (painter's algorithm) and Lambert-shaded from a light
near the camera, and drawn as one 2D polygon collection per panel; bare point clouds are drawn as
depth-sorted dots. The camera is chosen per row from the bounding box of every frame (Y up, looking
across the shape's thinner horizontal side, 30 degrees round and 15 degrees up), and the frames of a
row share one scale, so motion reads across the sheet.

Rows are sequences, columns are frames. With ``error_reference=k``, every other row is coloured by
each point's distance to the same point of row ``k`` (per frame), as a percentage of row ``k``'s
bounding-box diagonal, with a colour bar; rows must then have the same point count.

Functions::

    render_contact_sheet(sequences, "sheet.png", labels=["decoded", "source"], error_reference=1)
    render_animation(sequences, "anim.gif", max_frames=60)
    preview("x.vhma", "sheet.png", compare="source.npz")    # what `vhma preview` runs

Sequences may be :class:`~vhma.sequence.Sequence` objects, opened ``.vhma`` files (frames are decoded
on demand, only those shown), (F, m, 3) arrays, or paths of any readable format.
"""

from __future__ import annotations

from collections.abc import Sequence as SequenceABC
from os import PathLike
from pathlib import Path

import numpy as np

from vhma.errors import InvalidInputError, UnsupportedFeatureError
from vhma.io.atomic import atomic_write
from vhma.io.registry import load_sequence

__all__ = ["render_contact_sheet", "render_animation", "preview", "open_animation"]

#: above this many triangles a panel draws an evenly spaced subset (keeps huge meshes fast)
MAX_DRAWN_FACES = 60_000


class _Animation:
    """Uniform frame access over a Sequence, an opened .vhma file or an array."""

    def __init__(self, obj, label: str | None = None) -> None:
        self.label = label
        self.faces = None
        self.fps = 30.0
        self._frames = None
        self._file = None
        self.reference = None
        if isinstance(obj, str | PathLike):
            obj = open_animation(obj)
        if hasattr(obj, "frame") and hasattr(obj, "n_frames") and not isinstance(obj, np.ndarray):
            self._file = obj  # a decoder handle: decode only what is shown
            self.n_frames, self.n_points = int(obj.n_frames), int(obj.n_points)
            self.faces = getattr(obj, "faces", None)
            self.fps = float(getattr(obj, "fps", 30.0))
            self._cache: dict[int, np.ndarray] = {}
        elif hasattr(obj, "frames"):
            self._frames = np.asarray(obj.frames, dtype=np.float64)
            self.reference = getattr(obj, "reference", None)
            self.faces = obj.faces
            self.fps = float(getattr(obj, "fps", 30.0))
        else:
            arr = np.asarray(obj, dtype=np.float64)
            if arr.ndim == 2:
                arr = arr[None]
            if arr.ndim != 3 or arr.shape[2] != 3:
                raise InvalidInputError(f"cannot preview an array of shape {arr.shape}; need (F, m, 3)")
            self._frames = arr
        if self._frames is not None:
            self.n_frames, self.n_points = self._frames.shape[:2]
        if self.faces is not None:
            self.faces = np.asarray(self.faces, dtype=np.int64)

    def diagonal(self, shown: np.ndarray) -> float:
        """Bounding-box diagonal of the whole animation (as ``vhma info`` reports it) where known."""
        if self._frames is not None:
            pts = self._frames.reshape(-1, 3)
            if self.reference is not None:  # frames and reference, as the encoder measures it
                pts = np.concatenate([pts, self.reference])
            return float(np.linalg.norm(np.ptp(pts, axis=0)))
        header = getattr(self._file, "header", None)
        diag = getattr(header, "diagonal", None)
        if diag:
            return float(diag)
        return float(np.linalg.norm(np.ptp(shown.reshape(-1, 3), axis=0)))

    def frame(self, i: int) -> np.ndarray:
        if self._frames is not None:
            return self._frames[i]
        if i not in self._cache:
            self._cache[i] = np.asarray(self._file.frame(i), dtype=np.float64)
        return self._cache[i]

    def frames(self, indices) -> np.ndarray:
        if self._frames is not None:
            return self._frames[np.asarray(indices)]
        if len(indices) > 16 and hasattr(self._file, "frames"):  # many frames: decode in bulk
            lo, hi = int(min(indices)), int(max(indices)) + 1
            block = np.asarray(self._file.frames(lo, hi), dtype=np.float64)
            return block[np.asarray(indices) - lo]
        return np.stack([self.frame(int(i)) for i in indices])


def open_animation(path: str | PathLike, **options):
    """A ``.vhma`` file opened with :func:`vhma.open` (frames decoded on demand), else any sequence."""
    path = Path(path)
    if path.suffix.lower() == ".vhma":
        try:
            from vhma.decode import open as open_vhma
        except ImportError:  # pragma: no cover - the decoder ships with the package
            raise UnsupportedFeatureError("this build has no .vhma decoder") from None
        return open_vhma(path)

    return load_sequence(path, **options)


# ---- camera and drawing ---------------------------------------------------------------------------


def _camera(points: np.ndarray, azimuth: float | None, elevation: float) -> np.ndarray:
    """Rows: camera right, up, toward-viewer axes (world Y up), for an orthographic view."""
    lo, hi = points.min(0), points.max(0)
    ext = hi - lo
    up = np.array([0.0, 1.0, 0.0])
    # look across the thinner horizontal side: a horse seen from its flank, a face from the front
    a1, a2 = (
        (np.array([1.0, 0, 0]), np.array([0, 0, 1.0]))
        if ext[0] < ext[2]
        else (np.array([0, 0, 1.0]), np.array([1.0, 0, 0]))
    )
    az = np.radians(30.0 if azimuth is None else azimuth)
    el = np.radians(elevation)
    toward = np.cos(el) * (np.cos(az) * a1 + np.sin(az) * a2) + np.sin(el) * up
    right = np.cross(up, toward)
    right /= np.linalg.norm(right)
    cam_up = np.cross(toward, right)
    return np.stack([right, cam_up, toward])


def _face_subset(faces: np.ndarray) -> np.ndarray:
    if faces.shape[0] <= MAX_DRAWN_FACES:
        return faces
    return faces[np.linspace(0, faces.shape[0] - 1, MAX_DRAWN_FACES).astype(np.int64)]


def _draw_panel(ax, points, faces, cam, limits, values=None, norm=None, cmap=None, base_color=(0.62, 0.7, 0.82)):
    """Draw one frame into ``ax``; returns the artist (for animations to update)."""
    from matplotlib.collections import PolyCollection

    proj = points @ cam.T  # (m, 3): x right, y up, z toward the viewer
    ax.set_xlim(*limits[0])
    ax.set_ylim(*limits[1])
    ax.set_aspect("equal")
    ax.set_axis_off()
    if faces is None or faces.size == 0:
        order = np.argsort(proj[:, 2])
        colors = None if values is None else cmap(norm(values[order]))
        size = max(0.5, min(6.0, 4000.0 / max(points.shape[0], 1)))
        return ax.scatter(
            proj[order, 0], proj[order, 1], s=size, c=colors if colors is not None else [base_color], linewidths=0
        )
    tri = proj[faces]  # (k, 3, 3)
    order = np.argsort(tri[:, :, 2].mean(1))
    tri = tri[order]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(normal, axis=1)
    light = np.array([0.3, 0.5, 1.0]) / np.linalg.norm([0.3, 0.5, 1.0])
    shade = np.abs(normal @ light) / np.where(length > 0, length, 1.0)
    shade = 0.35 + 0.65 * shade
    if values is None:
        rgb = np.asarray(base_color)[None] * shade[:, None]
    else:
        face_values = values[faces[order]].mean(1)
        rgb = cmap(norm(face_values))[:, :3] * (0.55 + 0.45 * shade[:, None])
    coll = PolyCollection(
        tri[:, :, :2], facecolors=np.clip(rgb, 0, 1), edgecolors="none", antialiaseds=False, linewidths=0
    )
    ax.add_collection(coll)
    return coll


def _limits(cam, frames: np.ndarray, margin: float = 0.04):
    proj = frames.reshape(-1, 3) @ cam[:2].T
    lo, hi = proj.min(0), proj.max(0)
    span = max(float(np.max(hi - lo)), 1e-12)
    pad = margin * span
    return [(lo[0] - pad, hi[0] + pad), (lo[1] - pad, hi[1] + pad)]


def _pick_frames(n_frames: int, frames, max_columns: int) -> list[int]:
    if frames is None:
        count = min(n_frames, max_columns)
        return sorted({int(round(x)) for x in np.linspace(0, n_frames - 1, count)})
    if isinstance(frames, slice):
        return list(range(n_frames))[frames]
    out = [int(f) for f in frames]
    for f in out:
        if not -n_frames <= f < n_frames:
            raise InvalidInputError(f"frame {f} outside 0..{n_frames - 1}")
    return [f % n_frames for f in out]


def _prepare(sequences, labels, error_reference):
    if not isinstance(sequences, SequenceABC) or isinstance(sequences, str | np.ndarray):
        sequences = [sequences]
    anims = [_Animation(s) for s in sequences]
    if not anims:
        raise InvalidInputError("nothing to preview")
    if labels is not None:
        if len(labels) != len(anims):
            raise InvalidInputError(f"{len(labels)} labels for {len(anims)} sequences")
        for a, lab in zip(anims, labels):
            a.label = lab
    if error_reference is not None:
        if not -len(anims) <= error_reference < len(anims):
            raise InvalidInputError(f"error_reference {error_reference} is not one of the {len(anims)} rows")
        error_reference %= len(anims)
        m = anims[error_reference].n_points
        for a in anims:
            if a.n_points != m:
                raise InvalidInputError(f"error colouring needs equal point counts; rows have {a.n_points} and {m}")
    return anims, error_reference


def _row_data(anims, indices, error_reference, azimuth, elevation):
    """Frames, cameras, limits and per-point errors (percent of diagonal) of each row."""
    data = [a.frames(indices) for a in anims]
    cams, limits = [], []
    for frames in data:
        # rows compared point for point share the compared row's camera, so they line up
        basis = data[error_reference] if error_reference is not None else frames
        cam = _camera(basis.reshape(-1, 3), azimuth, elevation)
        cams.append(cam)
        both = np.concatenate([frames, basis]) if error_reference is not None else frames
        limits.append(_limits(cam, both))
    errors = [None] * len(anims)
    if error_reference is not None:
        ref = data[error_reference]
        # percent of the diagonal a .vhma file states (what `vhma info` reports), else the source's
        files = [a for a in anims if a._file is not None and getattr(getattr(a._file, "header", None), "diagonal", 0)]
        diag = (files[0].diagonal(ref) if files else anims[error_reference].diagonal(ref)) or 1.0
        for i, frames in enumerate(data):
            if i != error_reference:
                errors[i] = 100.0 * np.linalg.norm(frames - ref, axis=2) / diag
    return data, cams, limits, errors


def render_contact_sheet(
    sequences,
    path: str | PathLike,
    frames=None,
    max_columns: int = 8,
    labels: list[str] | None = None,
    error_reference: int | None = None,
    error_max: float | None = None,
    azimuth: float | None = None,
    elevation: float = 15.0,
    panel_inches: float = 2.0,
    dpi: int = 100,
    title: str | None = None,
    cmap: str = "inferno",
) -> Path:
    """Render a grid of frames (rows: sequences, columns: frames) to a PNG (or any Pillow format).

    Parameters
    ----------
    sequences : Sequence, VhmaFile, ndarray, path, or a list of them
        One row each.
    path : str or path-like
        Output image (``.png`` recommended); written atomically.
    frames : list of int or slice, optional
        Frame indices to show (default: ``max_columns`` evenly spaced frames).
    max_columns : int
        Columns when ``frames`` is not given.
    labels : list of str, optional
        Row labels.
    error_reference : int, optional
        Colour the other rows by per-point distance to this row (percent of its bbox diagonal).
    error_max : float, optional
        Top of the colour scale in percent (default: the largest error shown).
    azimuth, elevation : float
        Camera angles in degrees (azimuth default 30 from the automatic side view).
    panel_inches, dpi : float, int
        Size of each panel and resolution.
    title : str, optional
        Figure title.
    cmap : str
        Matplotlib colour map for errors.

    Returns
    -------
    Path
        The written image.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure

    anims, error_reference = _prepare(sequences, labels, error_reference)
    n_frames = min(a.n_frames for a in anims)
    indices = _pick_frames(n_frames, frames, max_columns)
    if not indices:
        raise InvalidInputError("no frames selected")
    data, cams, limits, errors = _row_data(anims, indices, error_reference, azimuth, elevation)
    rows, cols = len(anims), len(indices)
    has_errors = any(e is not None for e in errors)
    top = error_max if error_max is not None else max([float(e.max()) for e in errors if e is not None] or [1.0])
    norm = Normalize(vmin=0.0, vmax=top if top > 0 else 1.0)
    colormap = matplotlib.colormaps[cmap]
    extra_w = 0.9 if has_errors else 0.0
    label_w = 0.35 if any(a.label for a in anims) else 0.0
    gap = 0.2 if has_errors else 0.05  # room for the per-panel error captions
    head = 0.4 if title else 0.15
    width = cols * panel_inches + extra_w + label_w
    height = rows * (panel_inches + gap) + head
    fig = Figure(figsize=(width, height), dpi=dpi)
    FigureCanvasAgg(fig)
    for r, anim in enumerate(anims):
        for c, f in enumerate(indices):
            left = (label_w + c * panel_inches) / width
            bottom = (height - head - (r + 1) * (panel_inches + gap) + gap) / height
            ax = fig.add_axes((left, bottom, panel_inches / width, panel_inches / height))
            _draw_panel(
                ax,
                data[r][c],
                anim.faces if anim.faces is None else _face_subset(anim.faces),
                cams[r],
                limits[r],
                None if errors[r] is None else errors[r][c],
                norm,
                colormap,
            )
            if r == 0:
                ax.text(0.5, 0.98, f"frame {f}", transform=ax.transAxes, ha="center", va="top", fontsize=8)
            if errors[r] is not None:
                ax.text(
                    0.5,
                    -0.01,
                    f"max {errors[r][c].max():.3g}%",
                    transform=ax.transAxes,
                    ha="center",
                    va="top",
                    fontsize=7,
                )
        if anim.label:
            y = (height - head - r * (panel_inches + gap) - 0.5 * panel_inches) / height
            fig.text(0.12 / width, y, anim.label, rotation=90, ha="center", va="center", fontsize=9)
    if has_errors:
        from matplotlib.cm import ScalarMappable

        cax = fig.add_axes(((width - 0.75) / width, 0.15, 0.12 / width, 0.7))
        bar = fig.colorbar(ScalarMappable(norm=norm, cmap=colormap), cax=cax)
        bar.set_label("error, % of bbox diagonal", fontsize=8)
        bar.ax.tick_params(labelsize=7)
    if title:
        fig.suptitle(title, fontsize=10, y=1 - 0.1 / height)
    return _save_figure(fig, Path(path), dpi)


def _save_figure(fig, path: Path, dpi: int) -> Path:
    import io


    fmt = (path.suffix.lstrip(".") or "png").lower()
    buf = io.BytesIO()
    fig.savefig(buf, format=fmt, dpi=dpi, facecolor="white")
    with atomic_write(path) as fh:
        fh.write(buf.getvalue())
    return path


def render_animation(
    sequences,
    path: str | PathLike,
    max_frames: int = 60,
    fps: float | None = None,
    labels: list[str] | None = None,
    error_reference: int | None = None,
    error_max: float | None = None,
    azimuth: float | None = None,
    elevation: float = 15.0,
    panel_inches: float = 3.0,
    dpi: int = 80,
    cmap: str = "inferno",
) -> Path:
    """Render the sequences side by side as an animated GIF (or MP4 where ffmpeg is installed).

    At most ``max_frames`` evenly spaced frames are drawn; playback keeps the animation's duration
    (``fps`` defaults to the first sequence's). Other parameters as in :func:`render_contact_sheet`.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure

    path = Path(path)
    ext = path.suffix.lower()
    if ext not in (".gif", ".mp4"):
        raise InvalidInputError(f"animations are written as .gif or .mp4, not '{ext or path.name}'")
    anims, error_reference = _prepare(sequences, labels, error_reference)
    n_frames = min(a.n_frames for a in anims)
    indices = _pick_frames(n_frames, None, max(1, max_frames))
    data, cams, limits, errors = _row_data(anims, indices, error_reference, azimuth, elevation)
    top = error_max if error_max is not None else max([float(e.max()) for e in errors if e is not None] or [1.0])
    norm = Normalize(vmin=0.0, vmax=top if top > 0 else 1.0)
    colormap = matplotlib.colormaps[cmap]
    play_fps = float(fps if fps is not None else anims[0].fps)
    step = (indices[-1] - indices[0]) / max(len(indices) - 1, 1) if len(indices) > 1 else 1.0
    frame_ms = max(20, int(round(1000.0 * max(step, 1.0) / play_fps)))
    images = []
    for k, f in enumerate(indices):
        fig = Figure(figsize=(len(anims) * panel_inches, panel_inches + 0.25), dpi=dpi)
        canvas = FigureCanvasAgg(fig)
        for r, anim in enumerate(anims):
            ax = fig.add_axes((r / len(anims), 0, 1 / len(anims), panel_inches / (panel_inches + 0.25)))
            _draw_panel(
                ax,
                data[r][k],
                None if anim.faces is None else _face_subset(anim.faces),
                cams[r],
                limits[r],
                None if errors[r] is None else errors[r][k],
                norm,
                colormap,
            )
            caption = f"{anim.label + ': ' if anim.label else ''}frame {f}"
            fig.text(
                (r + 0.5) / len(anims), 1 - 0.12 / (panel_inches + 0.25), caption, ha="center", va="center", fontsize=9
            )
        canvas.draw()
        images.append(np.asarray(canvas.buffer_rgba())[:, :, :3].copy())
    if ext == ".gif":
        _write_gif(images, path, frame_ms)
    else:
        _write_mp4(images, path, 1000.0 / frame_ms)
    return path


def _write_gif(images: list[np.ndarray], path: Path, frame_ms: int) -> None:
    import io

    from PIL import Image


    frames = [Image.fromarray(im).convert("P", palette=Image.Palette.ADAPTIVE, colors=255) for im in images]
    buf = io.BytesIO()
    frames[0].save(buf, format="GIF", save_all=True, append_images=frames[1:], duration=frame_ms, loop=0, disposal=2)
    with atomic_write(path) as fh:
        fh.write(buf.getvalue())


def _write_mp4(images: list[np.ndarray], path: Path, fps: float) -> None:
    try:
        import imageio.v3 as iio
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        raise UnsupportedFeatureError(
            "MP4 needs imageio with ffmpeg: pip install imageio imageio-ffmpeg (or write .gif)"
        ) from None
    import tempfile


    with tempfile.TemporaryDirectory(prefix="vhma-mp4-") as tmp:
        out = Path(tmp) / "anim.mp4"
        # H.264 players want sizes in multiples of 16: pad with white rather than let ffmpeg rescale
        h, w = images[0].shape[:2]
        padded = np.full((len(images), -(-h // 16) * 16, -(-w // 16) * 16, 3), 255, dtype=np.uint8)
        for k, im in enumerate(images):
            padded[k, :h, :w] = im
        iio.imwrite(out, padded, fps=fps, codec="libx264")
        with atomic_write(path) as fh:
            fh.write(out.read_bytes())


def preview(
    input_path: str | PathLike,
    output: str | PathLike,
    compare: str | PathLike | None = None,
    frames=None,
    max_columns: int = 8,
    error_colors: bool = True,
    **options,
) -> Path:
    """Render ``input_path`` (a ``.vhma`` or any sequence) to ``output`` (``.png`` sheet, ``.gif``/``.mp4``).

    With ``compare`` (a source animation), the source is drawn in a second row (sheet) or beside it
    (animation); when both have the same points the input is coloured by its per-point error unless
    ``error_colors`` is False (different shapes, such as a transfer and its source, are drawn side by
    side without colours).
    """
    output = Path(output)
    rows = [open_animation(input_path)]
    labels = [Path(input_path).name]
    if compare is not None:
        rows.append(open_animation(compare))
        labels.append(f"source: {Path(compare).name}")
    error_reference = 1 if compare is not None and error_colors else None
    if error_reference is not None and rows[0].n_points != rows[1].n_points:
        error_reference = None  # different shapes (a transfer and its source): side by side, no colours
    if output.suffix.lower() in (".gif", ".mp4"):
        return render_animation(rows, output, labels=labels, error_reference=error_reference, **options)
    return render_contact_sheet(
        rows, output, frames=frames, max_columns=max_columns, labels=labels, error_reference=error_reference, **options
    )
