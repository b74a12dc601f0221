"""`vhma encode INPUT -o OUT.vhma`: compress an animation within an error bound."""

from __future__ import annotations

from vhma.encode_options import DEFAULT_EFFORT, MAX_EFFORT, MIN_EFFORT


def register(sub) -> None:
    p = sub.add_parser("encode", help="compress an animation to .vhma",
                       description="Compress an animation (any supported sequence format) to a .vhma file.")
    p.add_argument("input", help="animation: .npz, OBJ folder/glob/archive, .glb, .pc2, ...")
    p.add_argument("-o", "--output", required=True, help="output .vhma file (written atomically)")
    p.add_argument("--max-error", default=None,
                   help="error bound: absolute (0.001) or percent of the bbox diagonal (0.02%%; default)")
    group = p.add_mutually_exclusive_group()
    group.add_argument("--cage", help="cage mesh file (closed, outward triangle mesh enclosing the shape)")
    group.add_argument("--cage-faces", type=int, default=None, help="face budget of the generated cage")
    p.add_argument("--no-residuals", action="store_true", help="store the harmonic approximation only (no bound)")
    p.add_argument("--group", type=int, default=None, metavar="N", help="frames per independently decodable group")
    p.add_argument("--reference", help="rest-pose mesh (default: the first frame)")
    p.add_argument("--external-reference", action="store_true",
                   help="store only a hash of the reference; decoding needs --reference")
    p.add_argument("--reference-bits", type=int, default=None,
                   help="Draco quantization bits of the reference (default: with residuals, the fewest whose step is "
                        "at most the error bound, 10-16; 16 without)")
    p.add_argument("--reorder", action="store_true",
                   help="store a triangle mesh's points and faces in the coder's (Draco's) order, as Draco and "
                        "glTF compressors do: smaller files; decoded points then come in that order")
    p.add_argument("--exact-cage", action="store_true",
                   help="store the cage's vertices as given (default: a Draco mesh, its vertices rounded to 14-16 "
                        "bits and in Draco's order, where every point stays inside it)")
    p.add_argument("--format", help="input format name (overrides the extension)")
    p.add_argument("--fps", type=float, default=None, help="frames per second (overrides the input's)")
    p.add_argument("-l", "--level", type=int, default=19, help="zstd level (1-22)")
    p.add_argument("-e", "--effort", type=int, default=None, metavar="N",
                   help="search effort, 1 (fastest) .. 9 (most thorough: every candidate coded); default "
                        f"{DEFAULT_EFFORT}")
    p.add_argument("-v", "--verbose", action="store_true", help="also print the time of each stage")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(handler=run)


def run(args) -> int:
    from vhma.encoder import DEFAULT_FRAMES_PER_GROUP, DEFAULT_MAX_ERROR, encode
    from vhma.errors import UsageError
    from vhma.sequence import load_sequence

    if not 1 <= args.level <= 22:
        raise UsageError(f"--level must be within 1..22, got {args.level}")
    effort = DEFAULT_EFFORT if args.effort is None else args.effort
    if not MIN_EFFORT <= effort <= MAX_EFFORT:
        raise UsageError(f"--effort must be within {MIN_EFFORT}..{MAX_EFFORT}, got {effort}")
    options = {}
    if args.reference:
        options["reference"] = args.reference
    if args.fps is not None:
        options["fps"] = args.fps
    seq = load_sequence(args.input, format=args.format, **options)
    if args.no_residuals and args.max_error is not None:
        raise UsageError("--max-error and --no-residuals exclude each other")
    report = encode(
        seq, args.output, max_error=args.max_error or DEFAULT_MAX_ERROR, cage=args.cage,
        cage_faces=args.cage_faces, residuals=not args.no_residuals,
        frames_per_group=args.group or DEFAULT_FRAMES_PER_GROUP, external_reference=args.external_reference,
        reference_bits=args.reference_bits, vertex_order="coder" if args.reorder else "input",
        cage_coding="exact" if args.exact_cage else "auto", level=args.level, effort=effort)
    if args.json:
        from vhma.cli.output import print_json

        print_json("encode", report.to_dict())
    else:
        bound = ("no bound (harmonic approximation only)" if report.max_error_bound is None
                 else f"bound {100 * report.max_error_bound / report.diagonal:.4g}%")
        print(f"{report.path}: {report.n_frames} frames x {report.n_points} points, {report.bytes} bytes, "
              f"{report.bpvf:.3f} bpvf, {report.ratio_float32:.1f}x smaller than float32")
        print(f"  error: max {report.max_error_percent:.4g}% rms {report.rms_error_percent:.4g}% "
              f"of the bbox diagonal ({bound})")
        print(f"  cage {report.cage_faces} faces, {report.basis_functions} basis functions, "
              f"Jacobian error {report.jacobian_error:.2e}, {report.encode_seconds:.2f} s")
        if report.point_order is not None:
            print("  points and faces stored in the coder's order (--reorder)")
        if args.verbose:
            vf = report.n_frames * report.n_points / max(report.encode_seconds, 1e-9)
            print(f"  effort {report.effort}: " + ", ".join(f"{k} {v:.2f} s" for k, v in report.timings.items())
                  + f"; {vf:.3g} vertex-frames/s")
    return 0
