"""Offscreen previews: contact sheets and GIF animations, error colouring, the `vhma preview` command."""

from __future__ import annotations

import numpy as np
import pytest

from vhma.errors import InvalidInputError
from vhma.io.registry import save_sequence
from vhma.sequence import Sequence

PIL = pytest.importorskip("PIL", reason="previews are written with Pillow")
from PIL import Image  # noqa: E402

from vhma.preview import render_animation, render_contact_sheet  # noqa: E402


def _tube(frames=6, bend=1.0):
    """A small bending cylinder (Y up)."""
    rings, seg = 10, 12
    y = np.repeat(np.linspace(0, 2, rings), seg)
    a = np.tile(np.linspace(0, 2 * np.pi, seg, endpoint=False), rings)
    base = np.stack([0.2 * np.cos(a), y, 0.2 * np.sin(a)], 1)
    faces = []
    for r in range(rings - 1):
        for s in range(seg):
            i, j = r * seg + s, r * seg + (s + 1) % seg
            faces += [[i, j, i + seg], [j, j + seg, i + seg]]
    out = []
    for t in np.linspace(0, bend, frames):
        p = base.copy()
        p[:, 0] += t * 0.3 * base[:, 1] ** 2
        out.append(p)
    return Sequence(frames=np.stack(out), faces=np.array(faces), fps=12)


def _content(path):
    im = np.asarray(Image.open(path).convert("RGB")).astype(int)
    return im, (im.sum(2) < 700).mean()  # fraction of non-white pixels


def test_contact_sheet_layout(tmp_path):
    seq = _tube()
    out = render_contact_sheet(seq, tmp_path / "s.png", max_columns=4, panel_inches=1.5, dpi=60)
    im, ink = _content(out)
    assert im.shape[1] == pytest.approx(4 * 1.5 * 60, abs=2)
    assert 0.01 < ink < 0.6


def test_error_colours_only_on_compared_row(tmp_path):
    src = _tube()
    noisy = src.replace(frames=src.frames + np.random.default_rng(0).normal(size=src.frames.shape) * 0.01)
    out = render_contact_sheet(
        [noisy, src], tmp_path / "e.png", frames=[0, 5], labels=["a", "b"], error_reference=1, panel_inches=1.5, dpi=60
    )
    im, _ = _content(out)
    h = im.shape[0]
    top, bottom = im[: h // 2, : im.shape[1] - 60], im[h // 2 :, : im.shape[1] - 60]

    def colourful(block):  # grey-blue shading has little channel spread; inferno colours have a lot
        spread = block.max(2) - block.min(2)
        return (spread > 90).mean()

    assert colourful(top) > 5 * colourful(bottom) and colourful(top) > 0.005


def test_point_cloud_and_array_inputs(tmp_path):
    seq = _tube().replace(faces=None)
    render_contact_sheet(seq.frames, tmp_path / "p.png", max_columns=3, dpi=40)
    assert _content(tmp_path / "p.png")[1] > 0.002


def test_gif(tmp_path):
    out = render_animation([_tube(), _tube(bend=0.5)], tmp_path / "a.gif", max_frames=5, dpi=40, panel_inches=1.5)
    im = Image.open(out)
    assert im.n_frames == 5 and im.info["duration"] > 0


def test_mp4(tmp_path):
    pytest.importorskip("imageio_ffmpeg", reason="MP4 needs imageio-ffmpeg (pip install 'vhma[video]')")
    import imageio.v3 as iio

    out = render_animation(_tube(), tmp_path / "a.mp4", max_frames=4, dpi=40, panel_inches=1.5)
    video = iio.imread(out)
    assert video.shape[0] == 4 and video.shape[1] % 16 == 0 and video.shape[2] % 16 == 0


def test_bad_requests(tmp_path):
    with pytest.raises(InvalidInputError, match="point counts"):
        render_contact_sheet([_tube(), _tube().frames[:, :50]], tmp_path / "x.png", error_reference=0)
    with pytest.raises(InvalidInputError, match="outside"):
        render_contact_sheet(_tube(), tmp_path / "x.png", frames=[99])
    with pytest.raises(InvalidInputError, match=".gif or .mp4"):
        render_animation(_tube(), tmp_path / "x.avi")


def test_cli_preview(tmp_path, capsys):
    from vhma.cli.main import main

    src = _tube()
    save_sequence(src, tmp_path / "src.npz")
    save_sequence(src.replace(frames=src.frames * 1.001), tmp_path / "dec.npz")
    code = main(
        [
            "preview",
            str(tmp_path / "dec.npz"),
            "-o",
            str(tmp_path / "cmp.png"),
            "--compare",
            str(tmp_path / "src.npz"),
            "--frames",
            "0:6:2",
        ]
    )
    assert code == 0 and (tmp_path / "cmp.png").stat().st_size > 1000
    assert main(["preview", str(tmp_path / "src.npz"), "-o", str(tmp_path / "a.gif"), "--max-frames", "3"]) == 0
    assert Image.open(tmp_path / "a.gif").n_frames == 3
    assert main(["preview", str(tmp_path / "src.npz"), "-o", str(tmp_path / "a.txt")]) == 2
    assert main(["preview", str(tmp_path / "src.npz"), "-o", str(tmp_path / "b.png"), "--frames", "x"]) == 2
    capsys.readouterr()


@pytest.mark.slow
def test_preview_of_vhma_file(tmp_path):
    import vhma
    from vhma.preview import preview

    src = _tube()
    vhma.encode(src, tmp_path / "t.vhma")
    out = preview(tmp_path / "t.vhma", tmp_path / "v.png", compare=src_path(tmp_path, src))
    assert _content(out)[1] > 0.01


def src_path(tmp_path, seq):
    save_sequence(seq, tmp_path / "src.npz")
    return tmp_path / "src.npz"
