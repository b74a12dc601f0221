"""`vhma cage INPUT -o CAGE.obj --faces N`: generate a cage that strictly encloses a shape."""

from __future__ import annotations

from vhma.cli.checks import add_overwrite_flags, check_output
from vhma.cli.output import print_json
from vhma.errors import UsageError


def register(sub) -> None:
    p = sub.add_parser(
        "cage",
        help="generate a closed cage that strictly encloses a shape",
        description="Generate a closed, 2-manifold, outward cage with at most N faces around the reference "
        "shape of INPUT (any sequence or mesh file vhma or trimesh reads). Every point is checked to lie "
        "strictly inside with the clearance before the cage is written.",
    )
    p.add_argument("input", help="sequence or mesh file (its reference shape is caged)")
    p.add_argument("-o", "--output", required=True, help="cage file to write (.obj, .ply, .off, .stl)")
    p.add_argument("--faces", type=int, default=500, metavar="N", help="face budget (default 500)")
    p.add_argument(
        "--clearance",
        default=None,
        metavar="D",
        help="smallest point-to-cage distance: absolute, or a percentage of the bounding-box diagonal "
        "such as 0.2%% (default 0.2%%)",
    )
    p.add_argument("--separation", type=float, default=None,
                   help="offset in narrow gaps as a fraction of half the gap (default 0.6; 0: uniform)")
    p.add_argument("--resolution", type=int, default=None, help="envelope grid cells along the diagonal")

    add_overwrite_flags(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(handler=run)


def _clearance(text: str | None, diag: float) -> float | None:

    if text is None:
        return None
    try:
        if text.strip().endswith("%"):
            value = float(text.strip()[:-1]) / 100.0 * diag
        else:
            value = float(text)
    except ValueError:
        raise UsageError(f"--clearance must be a distance or a percentage, got '{text}'") from None
    if not value > 0:
        raise UsageError(f"--clearance must be positive, got '{text}'")
    return value


def run(args) -> int:
    import time
    from pathlib import Path

    import numpy as np

    from vhma.cage.generate import make_cage_with_report, shape_geometry

    if args.faces < 4:
        raise UsageError(f"--faces must be at least 4 (a tetrahedron), got {args.faces}")
    out = Path(args.output)
    if out.suffix.lower() not in (".obj", ".ply", ".off", ".stl"):
        raise UsageError(f"output must end in .obj, .ply, .off or .stl, got '{out.name}'")

    check_output(args.output, inputs=(args.input,), overwrite=args.overwrite)
    if args.clearance is not None:
        _clearance(args.clearance, 1.0)  # the text checked before any work (the diagonal comes later)
    t0 = time.perf_counter()
    points, triangles = shape_geometry(args.input)
    diag = float(np.linalg.norm(points.max(0) - points.min(0)))
    options = {}
    if args.separation is not None:
        options["separation"] = args.separation
    if args.resolution is not None:
        options["resolution"] = args.resolution
    cage, report = make_cage_with_report(
        points,
        args.faces,
        faces=triangles if triangles.size else None,
        clearance=_clearance(args.clearance, diag),
        **options,
    )
    cage.save(out)
    seconds = time.perf_counter() - t0
    result = {
        "input": str(args.input),
        "output": str(out),
        "points": int(points.shape[0]),
        "cage_vertices": cage.n_vertices,
        "cage_faces": cage.n_faces,
        "max_faces": int(args.faces),
        "clearance": report.clearance,
        "min_distance": report.min_distance,
        "min_winding_number": report.min_winding,
        "attempts": len(report.attempts),
        "seconds": seconds,
    }
    if args.json:

        print_json("cage", result)
    elif args.verbosity >= 0:
        print(
            f"vhma cage: {out} ({cage.n_vertices} vertices, {cage.n_faces} faces <= {args.faces}) around "
            f"{points.shape[0]} points"
        )
        print(
            f"  every point inside (winding >= {report.min_winding:.6f}), nearest "
            f"{report.min_distance:.4g} from the cage (clearance {report.clearance:.4g}); "
            f"{len(report.attempts)} attempt(s), {seconds:.2f} s"
        )
    return 0
