"""`vhma encode INPUT -o OUT.vhma`: compress an animation within an error bound.

Every option and the output path are checked before the input is read (usage errors exit 2); the
input is read and checked (exit 3) before the encoder starts.
"""

from __future__ import annotations

from vhma.cli.checks import add_overwrite_flags, check_output, int_in, max_error_type, positive_float, positive_int
from vhma.cli.output import print_json, say, size_words, warn
from vhma.encoder.options import DEFAULT_EFFORT, MAX_EFFORT, MIN_EFFORT
from vhma.errors import UsageError

#: a bound above this fraction of the bounding-box diagonal is reported as coarse
COARSE_BOUND_FRACTION = 0.05
#: metadata keys ``--no-meta`` keeps (nothing that names the source, its clips or parts)
ANONYMOUS_METADATA = ("duration", "start_time", "up_axis", "frame_times")


def _cage_faces(text: str) -> int:
    import argparse

    value = positive_int(text)
    if value < 4:
        raise argparse.ArgumentTypeError(f"at least 4 faces (a tetrahedron), got {text!r}")
    return value


def register(sub) -> None:
    p = sub.add_parser("encode", help="compress an animation to .vhma",
                       description="Compress an animation (any supported sequence format) to a .vhma file.")
    p.add_argument("input", help="animation: .npz, OBJ folder/glob/archive, .glb, .pc2, ...")
    p.add_argument("-o", "--output", required=True, help="output .vhma file (written atomically)")
    p.add_argument("--max-error", default=None, type=max_error_type,
                   help="error bound: absolute (0.001) or percent of the bbox diagonal (0.02%%; default)")
    group = p.add_mutually_exclusive_group()
    group.add_argument("--cage", help="cage mesh file (closed, outward triangle mesh enclosing the shape)")
    group.add_argument("--cage-faces", type=_cage_faces, default=None, help="face budget of the generated cage")
    p.add_argument("--no-residuals", action="store_true", help="store the harmonic approximation only (no bound)")
    p.add_argument("--group", type=positive_int, default=None, metavar="N",
                   help="frames per independently decodable group (default 32)")
    p.add_argument("--reference", help="rest-pose mesh (default: the first frame)")
    p.add_argument("--external-reference", action="store_true",
                   help="store only a hash of the reference; decoding needs --reference")
    p.add_argument("--reference-bits", type=int_in(1, 30), default=None, metavar="BITS",
                   help="Draco quantization bits of the reference (default: with residuals, the fewest whose step is "
                        "at most the error bound, 10-16; 16 without)")
    p.add_argument("--reorder", action="store_true",
                   help="store a triangle mesh's points and faces in the coder's (Draco's) order, as Draco and "
                        "glTF compressors do: smaller files; decoded points then come in that order")
    p.add_argument("--exact-cage", action="store_true",
                   help="store the cage's vertices as given (default: a Draco mesh, its vertices rounded to 14-16 "
                        "bits and in Draco's order, where every point stays inside it)")
    p.add_argument("--format", help="input format name (overrides the extension)")
    p.add_argument("--animation", metavar="NAME|INDEX|all",
                   help="glTF: the clip to encode, by name or index (default the first; 'all': every clip, "
                        "OUT gets the clip's name: OUT-NAME.vhma; `vhma probe` lists them)")
    p.add_argument("--fps", type=positive_float, default=None,
                   help="resample at this many frames per second (glTF default: the clip's own key times, "
                        "last key included; other formats: overrides the stored rate)")
    p.add_argument("--no-meta", action="store_true",
                   help="store no names of the source (file, clips, parts) in the file's metadata")
    p.add_argument("-l", "--level", type=int_in(1, 22), default=19,
                   help="zstd level (1-22, default 19)")
    add_overwrite_flags(p)
    p.add_argument("-e", "--effort", type=int_in(MIN_EFFORT, MAX_EFFORT), default=DEFAULT_EFFORT, metavar="N",
                   help=f"search effort, {MIN_EFFORT} (fastest) .. {MAX_EFFORT} (most thorough: every candidate "
                        f"coded); default {DEFAULT_EFFORT}")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(handler=run)


def _outputs(args, clips: list[str] | None) -> list:
    """The output path per clip (one, unless --animation all)."""
    from pathlib import Path


    base = Path(args.output)
    if clips is None:
        paths = [base]
    else:
        safe = ["".join(c if c.isalnum() or c in "-_." else "_" for c in name) or f"clip{i}"
                for i, name in enumerate(clips)]
        paths = [base.with_name(f"{base.stem}-{name}{base.suffix}") for name in safe]
        if len(set(paths)) != len(paths):
            paths = [base.with_name(f"{base.stem}-{i}{base.suffix}") for i in range(len(clips))]
    for path in paths:
        check_output(str(path), inputs=(args.input, args.cage, args.reference), overwrite=args.overwrite)
    return paths


def _portable_metadata(seq, anonymous: bool):
    """No folder names in the metadata; with ``--no-meta`` nothing that names the source."""
    from pathlib import Path

    meta = {}
    for key, value in seq.metadata.items():
        if anonymous and key not in ANONYMOUS_METADATA:
            continue
        if key.endswith("source") and isinstance(value, str) and value not in ("", "none"):
            value = Path(value).name
        meta[key] = value
    return seq.replace(metadata=meta)


def run(args) -> int:
    from pathlib import Path

    from vhma.encoder.pipeline import DEFAULT_FRAMES_PER_GROUP, DEFAULT_MAX_ERROR, encode
    from vhma.geometry import bounding_box_diagonal
    from vhma.io.registry import load_sequence

    if args.no_residuals and args.max_error is not None:
        raise UsageError("--max-error and --no-residuals exclude each other")
    if Path(args.output).suffix.lower() != ".vhma" or args.output.endswith(("/", "\\")):
        raise UsageError(f"-o must name a .vhma file, got '{Path(args.output).name}' "
                         "(other formats: vhma decode IN.vhma -o OUT)")
    is_gltf = (args.format or "").lower() == "gltf" or str(args.input).lower().endswith((".glb", ".gltf"))
    if args.animation is not None and not is_gltf:
        raise UsageError("--animation applies to glTF input (.glb, .gltf)")
    clips = None
    if is_gltf and args.animation is not None and args.animation.lower() == "all":
        from vhma.io.gltf_probe import clip_names

        clips = clip_names(args.input)
    outputs = _outputs(args, clips)  # every output refused or accepted before any work
    options = {}
    if args.reference:
        options["reference"] = args.reference
    if args.fps is not None:
        options["fps"] = args.fps
    reports = []
    for k, out in enumerate(outputs):
        if is_gltf and args.animation is not None:
            options["animation"] = k if clips is not None else args.animation
        seq = load_sequence(args.input, format=args.format, **options)
        seq = _portable_metadata(seq, args.no_meta)
        if args.max_error is not None and not args.no_residuals:
            diag = bounding_box_diagonal(seq.frames)
            text = args.max_error
            value = float(text[:-1]) / 100.0 * diag if text.endswith("%") else float(text)
            if diag > 0 and value > COARSE_BOUND_FRACTION * diag:

                warn(args, f"--max-error {text} is {100.0 * value / diag:.3g}% of the bounding-box diagonal "
                           f"({diag:.4g}); points may move that far (give a percentage such as 0.02% for a "
                           "relative bound)")
        report = encode(
            seq, out, max_error=args.max_error or DEFAULT_MAX_ERROR, cage=args.cage,
            cage_faces=args.cage_faces, residuals=not args.no_residuals,
            frames_per_group=args.group or DEFAULT_FRAMES_PER_GROUP, external_reference=args.external_reference,
            reference_bits=args.reference_bits, vertex_order="coder" if args.reorder else "input",
            cage_coding="exact" if args.exact_cage else "auto", level=args.level,
            effort=args.effort)
        reports.append((seq, report))
    if args.json:

        if clips is None:
            print_json("encode", reports[0][1].to_dict())
        else:
            print_json("encode", {"clips": [dict(r.to_dict(), animation=s.metadata.get("animation"))
                                            for s, r in reports]})
        return 0

    for seq, report in reports:
        bound = ("no bound (harmonic approximation only)" if report.max_error_bound is None
                 else f"bound {100 * report.max_error_bound / report.diagonal:.4g}%")
        clip = seq.metadata.get("animation")
        say(args, f"{report.path}: {report.n_frames} frames x {report.n_points} points"
                  + (f" (clip {clip})" if clip else "")
                  + f", {size_words(report.bytes, report.ratio_float32)}, "
                  f"{report.bpvf:.3f} bits per vertex per frame")
        say(args, f"  error: max {report.max_error_percent:.4g}%, rms {report.rms_error_percent:.4g}% "
                  f"of the bounding-box diagonal ({bound})")
        say(args, f"  cage {report.cage_faces} faces, {report.basis_functions} basis functions; "
                  f"{report.encode_seconds:.2f} s")
        if args.verbosity > 0:
            say(args, f"  relative error of the local deformation (Jacobian) from quantizing the coefficients: "
                      f"{report.jacobian_error:.2e}")
        if report.point_order is not None:
            say(args, "  points and faces stored in the coder's order (--reorder)")
        if args.verbosity > 0:
            vf = report.n_frames * report.n_points / max(report.encode_seconds, 1e-9)
            say(args, f"  effort {report.effort}: " + ", ".join(f"{k} {v:.2f} s" for k, v in report.timings.items())
                      + f"; {vf:.3g} vertex-frames per second")
    return 0
