"""`vhma decode IN.vhma -o OUT`: decode frames to any writable sequence format."""

from __future__ import annotations

import vhma
from vhma.cli.output import print_json
from vhma.decode import parse_limit_options
from vhma.errors import UsageError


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
    p.add_argument("--format", help="output format name (overrides the extension)")
    p.add_argument("--reference", help="the reference shape, for files encoded with --external-reference")
    p.add_argument("--json", action="store_true", help="print a JSON summary")
    p.set_defaults(handler=run)


def run(args) -> int:
    import time

    from vhma.io.registry import save_sequence

    t0 = time.perf_counter()
    f = vhma.open(args.input, reference=args.reference, limits=parse_limit_options(args.limit))
    start, stop = parse_range(args.frames, f.n_frames)
    seq = f.to_sequence(start, stop)
    options = {}
    fmt = (args.format or "").lower()
    if fmt in ("gltf", "glb") or str(args.output).lower().endswith((".glb", ".gltf")):
        # KHR_mesh_quantization adds at most a tenth of the file's bound on top of it (float32 when
        # the file has no bound)
        if f.header.has_residuals:
            options["max_error"] = 0.1 * f.header.max_error
    save_sequence(seq, args.output, format=args.format, **options)
    summary = {"input": args.input, "output": args.output, "frames": [start, stop], "points": f.n_points,
               "seconds": time.perf_counter() - t0}
    if args.json:

        print_json("decode", summary)
    else:
        print(f"{args.output}: frames {start}:{stop} of {f.n_frames}, {f.n_points} points "
              f"({summary['seconds']:.2f} s)")
    return 0
