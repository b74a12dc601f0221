"""`vhma demo`: the main job on a built-in synthetic animation, no input files needed.

Synthesizes a bending tube, generates its cage, encodes it within the default error bound, decodes
it, checks the bound on every point of every frame and reports size, bpvf, ratio and errors; then
retargets the animation onto a second built-in shape of another representation (a tetrahedral mesh
of a thicker, shorter solid cylinder) and reports the transferred result.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import vhma
from vhma.cli.output import print_json


def register(sub) -> None:
    p = sub.add_parser("demo", help="encode, decode and retarget a built-in synthetic animation")
    p.add_argument("-o", "--out", default=None, help="folder for the demo's files (default: a temporary one)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.set_defaults(handler=run)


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
    # landmarks along both tubes' axes (their medial axes), paired by relative height
    src_len = float(seq.reference[:, 2].max())
    tgt_len = float(target_points[:, 2].max())
    heights = np.linspace(0.1, 0.9, 5)
    landmarks = Landmarks.from_dict({
        "pairs": [{"source": [0.0, 0.0, h * src_len], "target": [0.0, 0.0, h * tgt_len]} for h in heights],
        "anchor": 0,
    })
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

    t0 = time.perf_counter()
    seq = bending_tube()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(args.out) if args.out else Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / "demo.vhma"
        report = vhma.encode(seq, path, max_error="0.02%", cage_faces=200)
        f = vhma.open(path)
        decoded = f.frames()
        err = np.linalg.norm(decoded - seq.frames, axis=2)
        diag = report.diagonal
        centred = seq.frames - seq.frames.mean(axis=1, keepdims=True)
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
        }
        result["transfer"] = _transfer_part(path, seq, folder)
        result["seconds"] = time.perf_counter() - t0
        if args.out:
            result["files"] = str(folder)
    if args.json:

        print_json("demo", result)
    else:
        print(f"vhma demo: {result['sequence']}, {result['frames']} frames x {result['points']} points "
              f"(backend {result['backend']})")
        print(f"  cage: {result['cage_faces']} faces, {result['basis_functions']} basis functions")
        print(f"  encoded: {result['bytes']} bytes, {result['bpvf']:.3f} bpvf, "
              f"{result['ratio_float32']:.1f}x smaller than float32 ({result['encode_seconds']:.2f} s)")
        print(f"  decoded: max error {result['max_error_percent']:.4f}% (bound "
              f"{result['max_error_bound_percent']:.4f}%), rms {result['rms_error_percent']:.4f}%, "
              f"KG {result['kg_error']:.4f}: {'within the bound' if result['within_bound'] else 'BOUND EXCEEDED'}")
        tr = result["transfer"]
        if tr is not None:
            lo, hi = tr["lateral_extent_range"]
            print(f"  transferred onto a {tr['target']} of {tr['target_points']} points: {tr['frames']} frames, "
                  f"{tr['bytes']} bytes, lateral sway {lo:.3f}..{hi:.3f} ({tr['seconds']:.2f} s)")
        print(f"  took {result['seconds']:.2f} s")
    return 0 if result["within_bound"] else 1
