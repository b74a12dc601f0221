"""`vhma decode IN.vhma -o OUT`: decode frames to any writable sequence format."""

from __future__ import annotations

import vhma
from vhma.cli.checks import add_overwrite_flags, check_output, memory_size, parse_limit_options, writable_format
from vhma.cli.output import plural, print_json, say
from vhma.errors import InvalidInputError, UsageError


def parse_range(text: str | None, n: int) -> tuple[int, int]:
    """``A:B`` (either side optional, negative counts from the end) -> (start, stop)."""

    if text is None:
        return 0, n
    try:
        if ":" in text:
            a, b = text.split(":", 1)
            start = int(a) if a.strip() else 0
            stop = int(b) if b.strip() else n
        else:
            start = int(text)
            stop = start + 1
    except ValueError:
        raise UsageError(f"invalid frame range {text!r} (use A:B)") from None
    start = start + n if start < 0 else start
    stop = stop + n if stop < 0 else stop
    if not 0 <= start < stop <= n:
        raise UsageError(f"frame range {text!r} is empty or outside 0:{n}")
    return start, stop


def register(sub) -> None:

    p = sub.add_parser("decode", help="decode a .vhma to frames",
                       description="Decode a .vhma file to .npz, a folder of OBJ frames, or another format.")
    p.add_argument("input", help=".vhma file")
    p.add_argument("--limit", action="append", metavar="NAME=N",
                   help="decoder limit (max-points, max-frames, max-basis-terms, max-memory in bytes; 0: none)")
    p.add_argument("-o", "--output", required=True, help="output (.npz, folder/ of OBJ, .glb, .pc2, ...)")
    p.add_argument("--frames", default=None, metavar="A:B", help="frame range to decode")
    p.add_argument("--level", choices=("harmonic", "model", "full"), default="full",
                   help="decoding level: harmonic (the harmonic map of the stored coefficients alone), model "
                        "(plus the residual model), full (plus the residuals: within the file's error bound; "
                        "the default)")
    p.add_argument("--memory", type=memory_size, default=None, metavar="SIZE",
                   help="memory budget (2G, 512M; default VHMA_MEMORY or a quarter of the machine's): a basis "
                        "matrix beyond a quarter of it is evaluated and applied in chunks of points")
    p.add_argument("--format", help="output format name (overrides the extension)")
    p.add_argument("--reference", help="the reference shape, for files encoded with --external-reference")
    p.add_argument("--like", metavar="SOURCE",
                   help=".glb output: the glTF the file was encoded from; its normals, texture coordinates, "
                        "colours, materials, textures and names are kept, and the exported frames are checked "
                        "against its own bake (default: the source the file records, when that file is beside "
                        "the input)")
    p.add_argument("--compress", choices=("none", "meshopt"), default="none",
                   help=".glb output: compress morph targets with EXT_meshopt_compression (default none)")
    p.add_argument("--no-weld", action="store_true",
                   help=".glb output with --like: keep every source vertex (by default vertices equal in "
                        "everything the source stores of them are merged, the triangles unchanged)")
    add_overwrite_flags(p)
    p.add_argument("--json", action="store_true", help="print a JSON summary")
    p.set_defaults(handler=run)


def run(args) -> int:
    import time
    from pathlib import Path

    from vhma.io.registry import formats, save_frames

    t0 = time.perf_counter()
    fmt = writable_format(args.output, args.format)
    folder = "/" in formats()[fmt].extensions and not Path(args.output).suffix
    check_output(args.output, inputs=(args.input, args.reference, args.like), overwrite=args.overwrite,
                 folder=folder)
    glb = fmt == "gltf" and str(args.output).lower().endswith(".glb")
    compress = None if args.compress == "none" else args.compress
    if (args.like or compress or args.no_weld) and not glb:
        raise UsageError("--like, --compress and --no-weld apply to .glb output")
    if args.like is not None:
        if not str(args.like).lower().endswith((".glb", ".gltf")):
            raise UsageError(f"--like takes the source glTF (.glb, .gltf), got '{Path(args.like).name}'")
        if not Path(args.like).is_file():
            raise InvalidInputError(f"--like: {args.like} not found")
    from vhma.io.gltf_deliver import check_compress

    check_compress(compress)
    f = vhma.open(args.input, reference=args.reference, limits=parse_limit_options(args.limit), memory=args.memory)
    start, stop = parse_range(args.frames, f.n_frames)
    if args.like and f.reference_method == "draco-reordered":  # before decoding anything
        raise UsageError("--like needs the source's point order; this file was encoded with --reorder")
    from vhma.progress import Progress

    def frames_shown(bar):
        for block in f.iter_frames(start, stop, level=args.level):
            yield block
            bar.update(len(block))

    delivery = None
    if glb:
        import numpy as np

        like = args.like if args.like is not None else recorded_source(args.input, f, args.output)
        with Progress(stop - start, "decode", unit="frame") as bar:
            frames = np.concatenate(list(frames_shown(bar)))  # the same frames as VhmaFile.frames
        delivery = _deliver(args, f, f.template().replace(frames=frames), start, stop, compress, like)
    else:
        options = {}
        if fmt == "gltf" and f.header.has_residuals and args.level == "full":
            # KHR_mesh_quantization adds at most a tenth of the file's bound on top of it (float32 when
            # the file has no bound)
            options["max_error"] = 0.1 * f.header.max_error
        # group by group: formats with a frames writer (PC2, MDD, npz) never hold more than one group
        with Progress(stop - start, "decode", unit="frame") as bar:
            save_frames(f.template(), frames_shown(bar), stop - start, args.output, format=args.format, **options)
    summary = {"input": args.input, "output": args.output, "frames": [start, stop], "points": f.n_points,
               "level": args.level, "seconds": time.perf_counter() - t0}
    if delivery is not None:
        summary["gltf"] = delivery.to_dict()
    if args.json:

        print_json("decode", summary)
    else:

        level = "" if args.level == "full" else f", level {args.level}"
        say(args, f"{args.output}: frames {start}:{stop} of {f.n_frames}, {f.n_points} points{level} "
                  f"({summary['seconds']:.2f} s)")
        if delivery is not None:
            if args.like is None and like is not None:
                say(args, f"  static parts and bake from {Path(like).name}, the source the file records "
                          "(--like names another)")
            diag = f.header.diagonal or 1.0
            weights = (f"over {plural(delivery.meshes_animated, 'mesh', 'meshes')} (each its own targets and "
                       f"weights), {delivery.frames} frames" if delivery.meshes_animated > 1
                       else f"with {delivery.frames} x {delivery.targets} weights")
            say(args, f"  {plural(delivery.targets, 'morph target')} ({delivery.targets_8bit} of them 8-bit) "
                      f"{weights}, {delivery.duration_seconds:.4g} s; every point "
                      f"within {100 * delivery.max_error / diag:.4g}% of the bounding-box diagonal of the "
                      f"{delivery.compared_with}" + (", normals kept" if delivery.normals else "")
                      + (f", {plural(delivery.materials, 'material')}, {plural(delivery.images, 'image')}"
                         if like else ""))
            if delivery.points_written < delivery.points:
                say(args, f"  {delivery.points_written} of {delivery.points} vertices written (identical ones "
                          "merged; --no-weld keeps them all)")
            if delivery.normals:
                say(args, f"  morph normals on {delivery.normal_targets} of the targets, every normal within "
                          f"{delivery.normal_max_degrees:.2g} degrees of the source's")
    return 0


def frame_times(metadata: dict, n_frames: int, fps: float):
    """Times (s) of a file's frames: the source clip's key times when recorded, else ``start + i / fps``."""
    import json

    import numpy as np

    try:
        times = np.asarray(json.loads(metadata["frame_times"]), dtype=np.float64)
        if times.shape == (n_frames,) and np.all(np.diff(times) > 0):
            return times
    except (KeyError, TypeError, ValueError):
        pass
    try:
        start = float(metadata.get("start_time", 0.0))
    except (TypeError, ValueError):
        start = 0.0
    return start + np.arange(n_frames) / fps


def recorded_source(path, f, output):
    """The glTF source a ``.vhma`` file records (``meta`` ``source``, a file name), when that file is
    beside ``path``, is not ``output``, and the file keeps the source's point order; else None."""
    from pathlib import Path

    name = str(dict((f.meta or {}).get("metadata", {}) or {}).get("source") or "")
    if not name.lower().endswith((".glb", ".gltf")) or Path(name).name != name:
        return None
    candidate = Path(path).parent / name
    if not candidate.is_file() or f.reference_method == "draco-reordered":
        return None
    try:
        if candidate.resolve() == Path(output).resolve():
            return None
    except OSError:
        return None
    return str(candidate)


def _deliver(args, f, seq, start: int, stop: int, compress, like):
    """The .glb deliverable: low-rank morph targets, the source's static parts with --like."""
    from vhma.io.gltf_deliver import write_deliverable

    stored = dict((f.meta or {}).get("metadata", {}) or {})
    times = frame_times(stored, f.n_frames, f.header.fps)[start:stop]
    animation = stored.get("animation_index")
    animation = int(animation) if isinstance(animation, str) and animation.isdigit() else None
    if f.header.has_residuals:
        # the file's bound holds for the full level only; a coarser level is exported as decoded
        bound = f.header.max_error if args.level == "full" else None
        tolerance = 0.1 * f.header.max_error  # against the decoded frames, when no source is given
    else:
        bound = None
        tolerance = 1e-6 * (f.header.diagonal or 1.0)
    return write_deliverable(seq, args.output, tolerance, like=like, animation=animation, times=times,
                             bound=bound, compress=compress, weld=not args.no_weld)
