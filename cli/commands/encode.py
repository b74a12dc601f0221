"""`vhma encode INPUT -o OUT.vhma`: compress an animation within an error bound.

Every option and the output path are checked before the input is read (usage errors exit 2); the
input is read and checked (exit 3) before the encoder starts.
"""

from __future__ import annotations

from vhma.cli.checks import (
    add_overwrite_flags,
    check_output,
    int_in,
    max_error_type,
    memory_size,
    positive_float,
    positive_int,
)
from vhma.cli.output import print_json, say, size_words, warn
from vhma.encoder.options import (
    COEFFICIENT_MODELS,
    DEFAULT_EFFORT,
    FORMAT_VERSIONS,
    LATEST_FORMAT_VERSION,
    MAX_EFFORT,
    MIN_EFFORT,
)
from vhma.errors import UsageError


def _cage_faces(text: str) -> int:
    import argparse

    value = positive_int(text)
    if value < 4:
        raise argparse.ArgumentTypeError(f"at least 4 faces (a tetrahedron), got {text!r}")
    return value


def register(sub) -> None:
    p = sub.add_parser("encode", help="compress an animation to .vhma",
                       description="Compress an animation (any supported sequence format) to a .vhma file.")
    p.add_argument("input", nargs="+",
                   help="animation: .npz, OBJ folder/glob/archive, .glb, .pc2, ...; several inputs, a folder of "
                        "animations or a glob (quoted) with -o FOLDER/ encode a batch")
    p.add_argument("-o", "--output", required=True,
                   help="output .vhma file, or for a batch the folder of the outputs (FOLDER/STEM.vhma); "
                        "written atomically")
    p.add_argument("--max-error", default=None, type=max_error_type,
                   help="error bound: absolute (0.001) or percent of the bbox diagonal (0.02%%; default)")
    group = p.add_mutually_exclusive_group()
    group.add_argument("--cage", help="cage mesh file (closed, outward triangle mesh enclosing the shape)")
    group.add_argument("--cage-faces", type=_cage_faces, default=None,
                       help="face budget of the generated cage (default: about one face per ten points, at most 1000; "
                            "fewer above a 0.1%% bound)")
    p.add_argument("--no-residuals", action="store_true", help="store the harmonic approximation only (no bound)")
    p.add_argument("--group", type=positive_int, default=None, metavar="N",
                   help="frames per independently decodable group (default 32)")
    p.add_argument("--reference", help="rest-pose mesh (default: the first frame)")
    p.add_argument("--external-reference", action="store_true",
                   help="store only a hash of the reference; decoding needs --reference")
    p.add_argument("--reference-bits", type=int_in(1, 30), default=None, metavar="BITS",
                   help="Draco quantization bits of the reference (default: with residuals, the fewest whose step is "
                        "at most the error bound, 10-16 (9 at a coarse bound); 16 without)")
    p.add_argument("--reorder", action="store_true",
                   help="store a triangle mesh's points and faces in the coder's (Draco's) order, as Draco and "
                        "glTF compressors do: smaller files; decoded points then come in that order")
    p.add_argument("--exact-cage", action="store_true",
                   help="store the cage's vertices as given (default: a Draco mesh, its vertices rounded to 14-16 "
                        "bits and in Draco's order, where every point stays inside it)")
    p.add_argument("--coefficient-model", choices=COEFFICIENT_MODELS, default="auto",
                   help="how the harmonic coefficients carry the motion: auto (default: the smallest file; from "
                        "32 frames it may be rest), direct (per frame), low-rank (a basis over time), rest (no "
                        "harmonic motion: every motion in the residual model)")
    p.add_argument("--progressive", action="store_true",
                   help="level-ordered file (format 1.4): every frame's harmonic coefficients first, then the "
                        "residual model, then the residuals, so that the first bytes up to a level's end (`vhma "
                        "info` shows them) decode that level alone, as a preview that streams first; a 1.3 "
                        "decoder refuses it")
    p.add_argument("--format-version", choices=FORMAT_VERSIONS, default=LATEST_FORMAT_VERSION,
                   help="the newest .vhma format version the file may use, for older decoders: 1.6 (default), "
                        "1.5 (no harmonic weights of a rest-pose file's residual model), 1.4 (no geometric "
                        "prediction of the residual model either), 1.3 (no level order either); "
                        "a file is written as the oldest version that defines what it uses")
    p.add_argument("--format", help="input format name (overrides the extension)")
    p.add_argument("--animation", metavar="NAME|INDEX|all",
                   help="glTF: the clip to encode, by name or index (default the first; 'all': every clip, "
                        "OUT gets the clip's name: OUT-NAME.vhma; `vhma probe` lists them)")
    p.add_argument("--fps", type=positive_float, default=None,
                   help="resample at this many frames per second (glTF default: the clip's own key times, "
                        "last key included; other formats: overrides the stored rate)")
    p.add_argument("--no-meta", action="store_true",
                   help="store no names of the source (file, clips, parts) in the file's metadata")
    p.add_argument("--memory", type=memory_size, default=None, metavar="SIZE",
                   help="memory budget (4G, 512M; default VHMA_MEMORY or a quarter of the machine's): an input "
                        "whose in-memory encoding would need more is read group by group (.npz, .pc2, .mdd in "
                        "place) with the basis applied in point chunks, a smaller search and, where needed, "
                        "fewer frames per group")
    p.add_argument("-l", "--level", type=int_in(1, 22), default=19,
                   help="zstd level (1-22, default 19)")
    add_overwrite_flags(p)
    p.add_argument("-e", "--effort", type=int_in(MIN_EFFORT, MAX_EFFORT), default=DEFAULT_EFFORT, metavar="N",
                   help=f"search effort, {MIN_EFFORT} (fastest) .. {MAX_EFFORT} (most thorough: every candidate "
                        f"coded); default {DEFAULT_EFFORT}")
    p.add_argument("-j", "--jobs", type=positive_int, default=None, metavar="N",
                   help="batch: encode N files at once, one process and one BLAS thread each (default 1); "
                        "the bytes do not depend on N")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="batch: run on a dask.distributed scheduler (tcp://HOST:8786; workers started with "
                        "--nthreads 1); needs vhma[batch]")
    p.add_argument("--skip-existing", action="store_true",
                   help="leave outputs that exist alone (re-running an interrupted batch redoes the missing ones)")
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


def _encode_options(args) -> dict:
    """The encoder's keyword arguments from the command line (shared by single and batch runs)."""
    from vhma.encoder.pipeline import DEFAULT_FRAMES_PER_GROUP, DEFAULT_MAX_ERROR

    return dict(
        max_error=args.max_error or DEFAULT_MAX_ERROR, cage=args.cage, cage_faces=args.cage_faces,
        residuals=not args.no_residuals, frames_per_group=args.group or DEFAULT_FRAMES_PER_GROUP,
        external_reference=args.external_reference, reference_bits=args.reference_bits,
        vertex_order="coder" if args.reorder else "input", cage_coding="exact" if args.exact_cage else "auto",
        level=args.level, effort=args.effort, memory=args.memory, progressive=args.progressive,
        coefficient_model=args.coefficient_model, format_version=args.format_version)


def _streamed(args, load_options: dict, is_gltf: bool):
    """The input as a :class:`vhma.io.frame_source.FrameSource` where the encoder would exceed its
    memory budget reading it whole and a streaming reader applies; else None (read it whole)."""
    if is_gltf or args.format is not None or set(load_options) - {"fps"}:
        return None
    from vhma.encoder.bounded import over_budget
    from vhma.encoder.options import EncodeOptions
    from vhma.io.frame_source import open_frames

    options = _encode_options(args)
    cage = options.pop("cage")
    if not over_budget(args.input, cage, EncodeOptions(**options)):
        return None
    return open_frames(args.input, **load_options)


def _is_batch(args) -> bool:
    from pathlib import Path

    return (len(args.input) > 1 or args.output.endswith(("/", "\\")) or Path(args.output).is_dir()
            or args.jobs is not None or args.scheduler is not None)


def run(args) -> int:
    from pathlib import Path

    from vhma.batch import coarse_bound_warning, portable_metadata
    from vhma.encoder.pipeline import encode
    from vhma.geometry import bounding_box_diagonal
    from vhma.io.registry import load_sequence

    if args.no_residuals and args.max_error is not None:
        raise UsageError("--max-error and --no-residuals exclude each other")
    if _is_batch(args):
        return _run_batch(args)
    args.input = args.input[0]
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
    if args.skip_existing:
        kept = [out for out in outputs if out.exists()]
        for out in kept:
            say(args, f"{out}: exists, skipped (--skip-existing)")
        if len(kept) == len(outputs):
            if args.json:
                print_json("encode", {"skipped": [str(o) for o in kept]})
            return 0
    options = {}
    if args.reference:
        options["reference"] = args.reference
    if args.fps is not None:
        options["fps"] = args.fps
    reports = []
    for k, out in enumerate(outputs):
        if args.skip_existing and out.exists():
            continue
        if is_gltf and args.animation is not None:
            options["animation"] = k if clips is not None else args.animation
        source = _streamed(args, options, is_gltf)
        if source is not None:  # beyond the memory budget: read group by group by the encoder
            source.template = portable_metadata(source.template, args.no_meta)
            report = encode(source, out, **_encode_options(args))
            if args.max_error is not None and not args.no_residuals:
                note = coarse_bound_warning(args.max_error, report.diagonal)
                if note:
                    warn(args, note)
            reports.append((source.template, report))
            continue
        seq = load_sequence(args.input, format=args.format, **options)
        seq = portable_metadata(seq, args.no_meta)
        if args.max_error is not None and not args.no_residuals:
            note = coarse_bound_warning(args.max_error, bounding_box_diagonal(seq.frames))
            if note:
                warn(args, note)
        report = encode(seq, out, **_encode_options(args))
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
        if report.coefficient_model == "rest":
            say(args, "  coefficients: the rest pose in every frame, all motion in the residual model (the "
                      "smallest file; --coefficient-model low-rank keeps the motion in the harmonic coefficients)")
        if args.verbosity > 0:
            vf = report.n_frames * report.n_points / max(report.encode_seconds, 1e-9)
            say(args, f"  effort {report.effort}: " + ", ".join(f"{k} {v:.2f} s" for k, v in report.timings.items())
                      + f"; {vf:.3g} vertex-frames per second")
    return 0


def _run_batch(args) -> int:
    """Several inputs (a list, a folder, a glob) to ``-o FOLDER/``: a process pool or a dask cluster."""
    import sys
    import time
    from pathlib import Path

    from vhma.batch import EncodeTask, expand_inputs, output_names, run_batch

    if args.animation is not None and args.animation.lower() == "all":
        raise UsageError("--animation all applies to a single input (a batch writes one file per input)")
    if args.reference:
        raise UsageError("--reference applies to a single input")
    if args.jobs is not None and args.scheduler is not None:
        raise UsageError("--jobs and --scheduler exclude each other (the cluster's workers set the parallelism)")
    inputs = expand_inputs(args.input)
    out = args.output
    folder = out.endswith(("/", "\\")) or Path(out).is_dir()
    if folder:
        if not Path(out).is_dir():
            raise UsageError(f"-o {out}: folder does not exist")
        outputs = output_names(inputs, out)
    elif len(inputs) == 1 and Path(out).suffix.lower() == ".vhma":
        outputs = [Path(out)]
    else:
        raise UsageError(f"-o must name an existing folder for {len(inputs)} inputs, got '{out}'")
    for inp, path in zip(inputs, outputs):  # every output refused or accepted before any work
        if args.skip_existing and path.exists():
            continue
        check_output(str(path), inputs=(inp, args.cage), overwrite=args.overwrite)
    load_options = {}
    if args.format:
        load_options["format"] = args.format
    if args.fps is not None:
        load_options["fps"] = args.fps
    if args.animation is not None:
        load_options["animation"] = args.animation
    options = _encode_options(args)
    tasks = [EncodeTask(str(i), str(o), load_options, options, args.no_meta) for i, o in zip(inputs, outputs)]
    from tqdm import tqdm

    t0 = time.perf_counter()
    todo = sum(1 for t in tasks if not (args.skip_existing and Path(t.output).exists()))
    with tqdm(total=todo, desc="encode", unit="file", disable=not sys.stderr.isatty(), leave=False) as bar:
        def done(result) -> None:
            bar.update(1)
            if result.error:
                bar.write(f"vhma encode: error: {result.input}: {result.error}", file=sys.stderr)

        report = run_batch(tasks, jobs=args.jobs or 1, scheduler=args.scheduler,
                           skip_existing=args.skip_existing, on_result=done)
    seconds = time.perf_counter() - t0
    for result in report.results:
        for note in result.warnings:
            warn(args, f"{result.input}: {note}")
    if args.json:
        print_json("encode", dict(report.to_dict(), seconds=seconds, jobs=args.jobs or 1,
                                  scheduler=args.scheduler))
    else:
        for result in report.results:
            if not result.error:
                r = result.report
                say(args, f"{r['path']}: {r['n_frames']} frames x {r['n_points']} points, "
                          f"{size_words(r['bytes'], r['ratio_float32'])}, {r['bpvf']:.3f} bits per vertex per frame, "
                          f"max error {r['max_error_percent']:.4g}%")
        for path in report.skipped:
            say(args, f"{path}: exists, skipped (--skip-existing)")
        engine = f"on {args.scheduler}" if args.scheduler else f"{args.jobs or 1} job(s)"
        say(args, f"{len(report.results) - len(report.failed)} encoded, {len(report.skipped)} skipped, "
                  f"{len(report.failed)} failed; {seconds:.2f} s with {engine}")
    return max((r.exit_code for r in report.failed), default=0)
