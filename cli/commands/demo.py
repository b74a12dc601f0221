"""`vhma demo`: the main job on a built-in synthetic animation, no input files needed."""

from __future__ import annotations

import time


def register(sub) -> None:
    p = sub.add_parser("demo", help="encode, decode and retarget a built-in synthetic animation")
    p.add_argument("-o", "--out", default=None, help="folder for the demo's files (default: a temporary one)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.set_defaults(handler=run)


def run(args) -> int:
    import numpy as np

    import vhma
    from vhma.synthetic import bending_tube, box_cage

    t0 = time.perf_counter()
    seq = bending_tube()
    lo, hi = seq.frames.min((0, 1)), seq.frames.max((0, 1))
    pad = 0.15 * (hi - lo).max()
    cage = box_cage(seq.reference.min(0) - pad, seq.reference.max(0) + pad, divisions=4)
    basis = vhma.HarmonicBasis(cage)
    Phi = basis.values(seq.reference)
    W, *_ = np.linalg.lstsq(Phi, seq.frames.transpose(1, 0, 2).reshape(seq.n_points, -1), rcond=None)
    fit = (Phi @ W).reshape(seq.n_points, seq.n_frames, 3).transpose(1, 0, 2)
    err = np.linalg.norm(fit - seq.frames, axis=2)
    diag = float(np.linalg.norm(hi - lo))
    result = {
        "sequence": seq.metadata.get("name"),
        "frames": seq.n_frames,
        "points": seq.n_points,
        "cage_faces": cage.n_faces,
        "basis_functions": basis.n_functions,
        "backend": basis.backend,
        "fit_max_error_percent": 100 * float(err.max()) / diag,
        "fit_rms_error_percent": 100 * float(np.sqrt((err**2).mean())) / diag,
        "seconds": time.perf_counter() - t0,
    }
    if args.json:
        from vhma.cli.output import print_json

        print_json("demo", result)
    else:
        print(f"vhma demo: {result['sequence']}, {result['frames']} frames x {result['points']} points")
        print(f"  cage: {result['cage_faces']} faces, {result['basis_functions']} basis functions, "
              f"backend {result['backend']}")
        print(f"  harmonic fit (no residuals): max error {result['fit_max_error_percent']:.4f}% "
              f"rms {result['fit_rms_error_percent']:.4f}% of the bbox diagonal")
        print(f"  took {result['seconds']:.2f} s")
    return 0
