"""`vhma preview FILE -o OUT`: an offscreen contact sheet (PNG) or animation (GIF/MP4) of an animation.

Examples::

    vhma preview x.vhma -o sheet.png                          # 8 frames of a decoded file
    vhma preview x.vhma -o sheet.png --compare horse.tar.xz   # decoded over source, coloured by error
    vhma preview x.vhma -o anim.gif --compare horse.tar.xz --max-frames 48
    vhma preview transferred.vhma -o t.png --frames 0,10,20,30
"""

from __future__ import annotations

from vhma.cli.checks import add_overwrite_flags, check_output
from vhma.cli.output import print_json
from vhma.errors import UsageError


def register(sub) -> None:
    p = sub.add_parser(
        "preview",
        help="render a contact sheet (.png) or animation (.gif/.mp4) of an animation",
        description="Render frames of a .vhma file or any sequence offscreen: a contact sheet (.png) or a "
        "short animation (.gif, or .mp4 where imageio-ffmpeg is installed). With --compare, the "
        "source is drawn beside it and the input coloured by per-point error (percent of the bounding-box "
        "diagonal the .vhma file states, else the source's).",
    )
    p.add_argument("input", help=".vhma file or any sequence (.npz, OBJ folder/archive, .glb, .pc2, ...)")
    p.add_argument("-o", "--output", required=True, help="output image: .png (sheet), .gif or .mp4 (animation)")
    p.add_argument("--compare", metavar="SOURCE", help="source animation with the same points, for error colours")
    p.add_argument("--no-error-colors", action="store_true", help="with --compare: plain shading, no colours")
    p.add_argument("--frames", metavar="LIST|A:B", help="frames to show: '0,10,20' or 'A:B[:STEP]' (sheet only)")
    p.add_argument("--columns", type=int, default=8, help="columns of the sheet when --frames is not given")
    p.add_argument("--max-frames", type=int, default=60, help="frames drawn in an animation (evenly spaced)")
    p.add_argument("--error-max", type=float, default=None, help="top of the error colour scale, in percent")
    p.add_argument("--azimuth", type=float, default=None, help="camera azimuth in degrees (default 30)")
    p.add_argument("--elevation", type=float, default=15.0, help="camera elevation in degrees")
    p.add_argument("--format", help="input format name (overrides the extension)")

    add_overwrite_flags(p)
    p.add_argument("--json", action="store_true", help="print a JSON summary")
    p.set_defaults(handler=run)


def _frames(text: str | None):
    if text is None:
        return None
    try:
        if ":" in text:
            parts = [int(x) if x else None for x in text.split(":")]
            if len(parts) > 3:
                raise ValueError
            return slice(*parts)
        return [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise UsageError(f"--frames must be a list '0,10,20' or a range 'A:B[:STEP]', got {text!r}") from None


def _points(animation) -> int:
    return int(animation.n_points)


def run(args) -> int:
    import sys
    import time
    from pathlib import Path

    from vhma.preview import open_animation, render_animation, render_contact_sheet

    t0 = time.perf_counter()
    out = Path(args.output)
    ext = out.suffix.lower()
    if ext not in (".png", ".jpg", ".jpeg", ".svg", ".pdf", ".gif", ".mp4"):
        raise UsageError(f"-o must end in .png, .gif or .mp4 (or .jpg/.svg/.pdf), got '{out.name}'")

    check_output(args.output, inputs=(args.input, args.compare), overwrite=args.overwrite)
    frames = _frames(args.frames)
    options = {"format": args.format} if args.format and not args.input.lower().endswith(".vhma") else {}
    rows = [open_animation(args.input, **options)]
    labels = [Path(args.input).name]
    if args.compare:
        rows.append(open_animation(args.compare))
        labels.append(f"source: {Path(args.compare).name}")
    error_reference = 1 if args.compare and not args.no_error_colors else None
    if error_reference is not None and _points(rows[0]) != _points(rows[1]):
        # a transferred animation beside its source: different shapes, so side by side without colours
        print(f"vhma preview: {Path(args.input).name} and {Path(args.compare).name} have different point "
              "counts; drawing them side by side without error colours", file=sys.stderr)
        error_reference = None
    common = {
        "labels": labels,
        "error_reference": error_reference,
        "error_max": args.error_max,
        "azimuth": args.azimuth,
        "elevation": args.elevation,
    }
    if ext in (".gif", ".mp4"):
        if args.frames:
            raise UsageError("--frames applies to contact sheets; use --max-frames for animations")
        render_animation(rows, out, max_frames=args.max_frames, **common)
    else:
        render_contact_sheet(rows, out, frames=frames, max_columns=args.columns, **common)
    seconds = time.perf_counter() - t0
    if args.json:

        print_json("preview", {"input": args.input, "compare": args.compare, "output": str(out), "seconds": seconds})
    elif args.verbosity >= 0:
        print(
            f"{out}: preview of {args.input}"
            + (f" against {args.compare}" if args.compare else "")
            + f" ({seconds:.1f} s)"
        )
    return 0
