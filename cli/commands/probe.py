"""`vhma probe INPUT`: describe a source file before encoding it, like ffprobe.

glTF: every clip (name, duration, keys, the frames ``vhma encode`` reads), the drawn parts, the static
parts a decoded ``.glb`` keeps, and warnings. Other formats: frames, points, components and rate.
"""

from __future__ import annotations

from vhma.cli.checks import positive_float
from vhma.cli.output import plural, print_json, say
from vhma.errors import InvalidInputError, UsageError


def register(sub) -> None:
    p = sub.add_parser("probe", help="describe a source animation before encoding it",
                       description="Describe a source file: clips (names, durations, key counts), frames, points, "
                                   "components and warnings. Reads the file only; writes nothing.")
    p.add_argument("input", help="animation: .glb/.gltf, .npz, OBJ folder/glob/archive, .pc2, ...")
    p.add_argument("--animation", metavar="NAME|INDEX", help="glTF: the clip whose frames are counted (default first)")
    p.add_argument("--fps", type=positive_float, default=None,
                   help="count frames as encode --fps would (default: the clip's own key times)")
    p.add_argument("--format", help="input format name (overrides the extension)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(handler=run)


def _generic(args) -> dict:
    from pathlib import Path

    from vhma.io.registry import load_sequence

    options = {} if args.fps is None else {"fps": args.fps}
    seq = load_sequence(args.input, format=args.format, **options)
    comps = seq.components
    return {
        "file": Path(args.input).name,
        "clips": [],
        "frames": seq.n_frames,
        "frames_per_second": seq.fps,
        "duration_seconds": (seq.n_frames - 1) / seq.fps if seq.fps else None,
        "points": seq.n_points,
        "triangles": 0 if seq.faces is None else int(seq.faces.shape[0]),
        "tets": 0 if seq.tets is None else int(seq.tets.shape[0]),
        "components": [] if comps is None else [{"points": int(b - a)} for a, b in zip(comps[:-1], comps[1:])],
        "warnings": [],
    }


def run(args) -> int:
    from pathlib import Path


    is_gltf = (args.format or "").lower() == "gltf" or str(args.input).lower().endswith((".glb", ".gltf"))
    if args.animation is not None and not is_gltf:
        raise UsageError("--animation applies to glTF input (.glb, .gltf)")
    if is_gltf:
        if not Path(args.input).is_file():
            raise InvalidInputError(f"input not found: {args.input}")
        from vhma.io.gltf_probe import probe_gltf

        animation = args.animation
        if animation is not None and animation.lstrip("-").isdigit():
            animation = int(animation)
        info = probe_gltf(args.input, animation=animation, fps=args.fps)
    else:
        info = _generic(args)
    if args.json:
        print_json("probe", info)
        return 0
    say(args, f"{args.input}: {plural(info['frames'], 'frame')} x {plural(info['points'], 'point')}"
              + (f", {plural(info['triangles'], 'triangle')}" if info.get("triangles") else "")
              + (f", {info['frames_per_second']:.4g} frames per second" if info.get("frames_per_second") else "")
              + (f", {info['duration_seconds']:.4g} s" if info.get("duration_seconds") is not None else "")
              + (f" (clip {info['clip']!r})" if info.get("clip") else ""))
    for c in info["clips"]:
        rate = (f"keys at {c['frames_per_second']:.4g} per second" if c["uniform_key_times"]
                else "unevenly spaced keys")
        say(args, f"  clip {c['index']} {c['name']!r}: {c['duration_seconds']:.4g} s, {plural(c['keys'], 'key')} "
                  f"({rate}, {'/'.join(c['interpolations']) or 'no channels'}), {plural(c['frames'], 'frame')}")
    comps = info["components"]
    if len(comps) > 1 or (comps and "name" in comps[0]):
        say(args, f"  {plural(len(comps), 'component')}:")
        for c in comps:
            extra = [k for k, on in (("skinned", c.get("skinned")),
                                     (plural(c.get("morph_targets", 0), "morph target"), c.get("morph_targets")))
                     if on]
            say(args, f"    {c.get('name', '')} {plural(c['points'], 'point')}"
                      + (f", {plural(c['triangles'], 'triangle')}" if c.get("triangles") else "")
                      + (f" ({', '.join(extra)})" if extra else ""))
    if is_gltf:
        say(args, f"  {plural(info['nodes'], 'node')}, {plural(info['skins'], 'skin')} "
                  f"({plural(info['joints'], 'joint')}), {plural(info['materials'], 'material')}, "
                  f"{plural(info['textures'], 'texture')}, {plural(info['images'], 'image')}")
        if info["extensions_used"]:
            say(args, f"  extensions: {', '.join(info['extensions_used'])}")
    for w in info["warnings"]:
        say(args, f"  warning: {w}")
    return 0
