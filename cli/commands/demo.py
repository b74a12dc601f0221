"""`vhma demo`: the main job on a built-in synthetic animation, no input files needed.

Synthesizes a bending tube, generates its cage, encodes it within the default error bound, decodes
it, checks the bound on every point of every frame and reports size, bits per vertex per frame and
errors; exports the decoded animation as a .glb and a preview PNG; then retargets the animation onto a
second built-in shape of another representation (a tetrahedral mesh of a thicker, shorter solid
cylinder). Each stage is announced on stderr as it starts; the files stay in the folder named at the
end (``vhma-demo`` in the current folder unless ``-o`` names another; the demo replaces its own
earlier files there).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import vhma
from vhma.cli.checks import check_output
from vhma.cli.output import print_json, say, size_words
from vhma.errors import UsageError

#: the demo's tube: small enough for the whole demo to take well under a minute on two cores
DEMO_TUBE = {"n_frames": 24, "rings": 16, "segments": 12}
DEMO_CAGE_FACES = 96
DEFAULT_FOLDER = "vhma-demo"


def register(sub) -> None:
    p = sub.add_parser("demo", help="encode, decode, export and retarget a built-in synthetic animation")
    p.add_argument("-o", "--out", default=DEFAULT_FOLDER,
                   help=f"folder for the demo's files, kept afterwards (default ./{DEFAULT_FOLDER})")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.set_defaults(handler=run)


class _Stages:
    """``[k/n] stage... (elapsed)`` lines on stderr as each stage starts (not with --json or -q)."""

    def __init__(self, args, total: int) -> None:
        self.show = not args.json and int(getattr(args, "verbosity", 0) or 0) >= 0
        self.total, self.done, self.t0 = total, 0, time.perf_counter()

    def __call__(self, text: str) -> None:
        self.done += 1
        if self.show:
            print(f"vhma demo: [{self.done}/{self.total}] {text} ({time.perf_counter() - self.t0:.1f} s)",
                  file=sys.stderr, flush=True)


def _transfer_part(source_path: Path, seq, folder: Path) -> dict | None:
    """Retarget onto a point cloud of a differently proportioned tube, when transfer is available."""
    import numpy as np

    from vhma.sequence import Sequence
    try:
        from vhma.retarget.landmarks import Landmarks
        from vhma.retarget.transfer import transfer
    except ImportError:
        return None
    # a solid cylinder, thicker and shorter than the source tube, as a tetrahedral mesh
    from scipy.spatial import Delaunay

    radius, height = 0.4, 1.5
    z = np.linspace(0.0, height, 13)
    rr = np.linspace(0.0, radius, 4)
    pts = [[0.0, 0.0, zi] for zi in z]
    for r in rr[1:]:
        n_around = max(6, int(round(2 * np.pi * r / 0.12)))
        for k in range(n_around):
            th = 2 * np.pi * k / n_around
            pts += [[r * np.cos(th), r * np.sin(th), zi] for zi in z]
    target_points = np.asarray(pts)
    tets = Delaunay(target_points).simplices
    target = Sequence(target_points[None], reference=target_points, tets=tets)
    # landmarks along both tubes' axes (their medial axes), paired by relative height, and two
    # off the axis at half the radius (so they span the solid: not all on one line)
    src_len = float(seq.reference[:, 2].max())
    tgt_len = float(target_points[:, 2].max())
    src_radius = float(np.hypot(seq.reference[:, 0], seq.reference[:, 1]).max())
    heights = np.linspace(0.1, 0.9, 5)
    pairs = [{"source": [0.0, 0.0, h * src_len], "target": [0.0, 0.0, h * tgt_len]} for h in heights]
    pairs += [{"source": [0.5 * src_radius * dx, 0.5 * src_radius * dy, 0.5 * src_len],
               "target": [0.5 * radius * dx, 0.5 * radius * dy, 0.5 * tgt_len]} for dx, dy in ((1, 0), (0, 1))]
    landmarks = Landmarks.from_dict({"pairs": pairs, "anchor": 0})
    out = folder / "demo-transferred.vhma"
    t0 = time.perf_counter()
    transfer(source_path, target, landmarks, out)
    seconds = time.perf_counter() - t0
    f = vhma.open(out)
    frames = f.frames()
    bend = frames[:, :, 0].max(axis=1) - frames[:, :, 0].min(axis=1)
    return {
        "target": "tetrahedral solid cylinder (thicker, shorter)",
        "target_points": int(target_points.shape[0]),
        "frames": f.n_frames,
        "bytes": f.size,
        "seconds": seconds,
        "lateral_extent_range": [float(bend.min()), float(bend.max())],
        "path": str(out),
    }


def run(args) -> int:
    import numpy as np

    from vhma.synthetic import bending_tube

    folder = Path(args.out)
    if folder.exists() and not folder.is_dir():
        raise UsageError(f"-o {args.out} is not a folder")
    if not folder.parent.is_dir() and str(folder.parent):
        raise UsageError(f"-o {args.out}: folder {folder.parent} does not exist")
    folder.mkdir(exist_ok=True)
    for name in ("demo.vhma", "demo.glb", "demo-preview.png", "demo-transferred.vhma"):
        check_output(str(folder / name))  # regular files or absent: nothing else is replaced
    stage = _Stages(args, 6)
    t0 = time.perf_counter()
    seq = bending_tube(**DEMO_TUBE)
    path = folder / "demo.vhma"
    stage(f"generating a {DEMO_CAGE_FACES}-face cage and encoding {seq.n_frames} frames x {seq.n_points} points")
    report = vhma.encode(seq, path, max_error="0.02%", cage_faces=DEMO_CAGE_FACES)
    stage("decoding and checking every point against the bound")
    f = vhma.open(path)
    decoded = f.frames()
    err = np.linalg.norm(decoded - seq.frames, axis=2)
    diag = report.diagonal
    centred = seq.frames - seq.frames.mean(axis=1, keepdims=True)
    stage("exporting the decoded animation as glTF (demo.glb)")
    from vhma.io.gltf_deliver import write_deliverable

    glb = write_deliverable(f.to_sequence(), folder / "demo.glb", 0.1 * f.header.max_error)
    stage("drawing a preview of decoded frames over the source (demo-preview.png)")
    from vhma.preview import render_contact_sheet

    render_contact_sheet([decoded_sequence(f), seq], folder / "demo-preview.png",
                         frames=list(range(0, seq.n_frames, max(1, seq.n_frames // 6)))[:6],
                         labels=["decoded", "source"], error_reference=1)
    result = {
        "sequence": seq.metadata.get("name"),
        "frames": seq.n_frames,
        "points": seq.n_points,
        "backend": vhma.backend(),
        "cage_faces": report.cage_faces,
        "basis_functions": report.basis_functions,
        "bytes": report.bytes,
        "bpvf": report.bpvf,
        "ratio_float32": report.ratio_float32,
        "max_error_bound_percent": 100 * f.header.max_error / diag,
        "max_error_percent": 100 * float(err.max()) / diag,
        "rms_error_percent": 100 * float(np.sqrt((err**2).mean())) / diag,
        "kg_error": 100 * float(np.linalg.norm(decoded - seq.frames) / np.linalg.norm(centred)),
        "within_bound": bool(err.max() <= f.header.max_error),
        "jacobian_error": report.jacobian_error,
        "encode_seconds": report.encode_seconds,
        "gltf": {"path": str(folder / "demo.glb"), "bytes": glb.bytes, "morph_targets": glb.targets},
        "preview": str(folder / "demo-preview.png"),
    }
    stage("retargeting onto a tetrahedral solid of other proportions (demo-transferred.vhma)")
    result["transfer"] = _transfer_part(path, seq, folder)
    stage("done")
    result["seconds"] = time.perf_counter() - t0
    result["files"] = str(folder)
    if args.json:

        print_json("demo", result)
        return 0 if result["within_bound"] else 1

    say(args, f"vhma demo: {result['sequence']}, {result['frames']} frames x {result['points']} points "
              f"(backend {result['backend']})")
    say(args, f"  cage: {result['cage_faces']} faces, {result['basis_functions']} basis functions")
    say(args, f"  encoded: {size_words(result['bytes'], result['ratio_float32'])}, {result['bpvf']:.3f} bits per "
              f"vertex per frame ({result['encode_seconds']:.2f} s)")
    say(args, f"  decoded: max error {result['max_error_percent']:.4f}% of the bounding-box diagonal (bound "
              f"{result['max_error_bound_percent']:.4f}%), rms {result['rms_error_percent']:.4f}%: "
              f"{'within the bound' if result['within_bound'] else 'BOUND EXCEEDED'}")
    say(args, f"  glTF: {glb.bytes} bytes, {glb.targets} morph targets")
    tr = result["transfer"]
    if tr is not None:
        lo, hi = tr["lateral_extent_range"]
        say(args, f"  transferred onto a {tr['target']} of {tr['target_points']} points: {tr['frames']} frames, "
                  f"{tr['bytes']} bytes, lateral sway {lo:.3f}..{hi:.3f} ({tr['seconds']:.2f} s)")
    say(args, f"  took {result['seconds']:.1f} s; files in {folder}/: demo.vhma, demo.glb, demo-preview.png"
              + (", demo-transferred.vhma" if tr is not None else ""))
    return 0 if result["within_bound"] else 1


def decoded_sequence(f):
    """The decoded frames of an open .vhma file as a Sequence (for the preview)."""
    return f.to_sequence()
