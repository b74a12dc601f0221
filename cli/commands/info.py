"""`vhma info IN.vhma`: what a user asks of a compressed file."""

from __future__ import annotations

import vhma
from vhma.cli.checks import parse_limit_options
from vhma.cli.output import plural, print_json, say, size_words
from vhma.errors import InvalidInputError

#: what a file lacks when a level decodes equal to the one before it
_LACKS = {"model": "residual model", "full": "residuals"}


def register(sub) -> None:
    p = sub.add_parser("info", help="describe a .vhma file", description="Describe a .vhma file.")
    p.add_argument("input", help=".vhma file")
    p.add_argument("--limit", action="append", metavar="NAME=N",
                   help="decoder limit (max-points, max-frames, max-basis-terms, max-memory in bytes; 0: none)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--verify", metavar="SOURCE", help="decode and measure the error against a source animation")
    p.add_argument("--levels", metavar="SOURCE",
                   help="per decoding level (harmonic, model, full): the bytes it reads and its error against a "
                        "source animation")
    p.add_argument("--reference", help="the reference shape, for files encoded with --external-reference")
    p.add_argument("--deep", action="store_true",
                   help="also decode and check every payload (reference, connectivity, cage, models): "
                        "adds the bounding box and connectivity counts")
    p.set_defaults(handler=run)


#: Draco quantization bits tried, nearest the encoder's default for the file's bound first, to
#: re-derive a reordered file's point order from its source
ORDER_BITS_TRIED = 6


def _coder_order(f, source):
    """A reordered file's point order (the source index of each stored point), exactly: Draco's
    edgebreaker order of the source mesh at the file's reference bits, as the encoder made it, found
    where its decoded points are the file's reference bit for bit; None where no tried bits give it
    (another Draco, or a source that is not the file's)."""
    import numpy as np

    from vhma.encoder.reference import draco_reordered
    from vhma.encoder.stages import reference_bits_for

    if source.faces is None or len(source.faces) == 0:
        return None
    points = np.ascontiguousarray(source.reference, dtype=np.float64)
    bound = f.header.max_error if f.header.has_residuals else None
    first = reference_bits_for(points, bound) if bound else 16
    for bits in sorted(range(4, 31), key=lambda b: (abs(b - first), b))[:ORDER_BITS_TRIED]:
        got = draco_reordered(points, source.faces, bits)
        if got is not None and got[1].shape == f.reference.shape and np.array_equal(got[1], f.reference):
            return got[2]
    return None


def _nearest_order(stored, source_reference):
    """Source index of each stored point of a reordered file, where :func:`_coder_order` finds none:
    the nearest unclaimed source point (coincident source points were stored a few quantization steps
    apart; a point whose nearest are claimed looks further). At a coarse bound points of one
    quantization cell can be taken for each other."""
    import numpy as np
    from scipy.spatial import cKDTree

    n = len(source_reference)
    if len(stored) != n:
        raise InvalidInputError("cannot match the file's points to the source's (is it the same shape?)")
    tree = cKDTree(source_reference)
    order = np.full(n, -1)
    taken = np.zeros(n, dtype=bool)
    left = np.arange(n)
    k = min(8, n)
    while left.size:
        dist, idx = tree.query(stored[left], k=k)
        dist, idx = dist.reshape(left.size, k), idx.reshape(left.size, k)
        missed = []
        for row in np.argsort(dist[:, 0], kind="stable"):
            free = [j for j in idx[row] if not taken[j]]
            if free:
                order[left[row]] = free[0]
                taken[free[0]] = True
            else:
                missed.append(left[row])
        if missed and k == n:
            raise InvalidInputError("cannot match the file's points to the source's (is it the same shape?)")
        left, k = np.asarray(missed, dtype=np.int64), min(4 * k, n)
    return order


def source_frames(f, source_path: str):
    """The frames of ``source_path`` (F, m, 3) in the file's point order, checked against its counts."""
    from vhma.io.registry import load_sequence

    source = load_sequence(source_path)
    src = source.frames
    if src.shape != (f.n_frames, f.n_points, 3):
        raise InvalidInputError(f"source has shape {src.shape}; the file decodes to "
                                f"({f.n_frames}, {f.n_points}, 3)")
    if f.reference_method == "draco-reordered":  # the file keeps Draco's point order: match points
        order = _coder_order(f, source)
        src = src[:, _nearest_order(f.reference, source.reference) if order is None else order]
    return src


def verify(f, source_path: str, src=None) -> dict:
    """Decode every frame and compare with ``source_path``: max / RMS / KG error.

    ``src``: the source's frames as :func:`source_frames` returns them, when already loaded.
    """
    from vhma.bench.metrics import distortion

    src = source_frames(f, source_path) if src is None else src
    d = distortion(src, f.frames())
    bound = f.header.max_error if f.header.has_residuals else None
    return {
        "max_error": d.max_abs, "rms_error": d.rms_percent * d.diagonal / 100.0,
        "max_error_percent": d.max_percent, "rms_error_percent": d.rms_percent, "kg_error": d.kg,
        "within_bound": None if bound is None else bool(d.max_abs <= bound),
    }


def levels(f, source_path: str, src=None) -> dict:
    """Per decoding level: what it reads (:meth:`vhma.decode.VhmaFile.levels`) and its error against the source.

    Parameters
    ----------
    f : VhmaFile
    source_path : str
        The animation the file was encoded from.
    src : ndarray (F, m, 3), optional
        Its frames as :func:`source_frames` returns them, when already loaded.

    Returns
    -------
    dict
        For each level, in order (``harmonic``, ``model``, ``full``): ``bytes``, ``bpvf``, ``same_as`` and
        ``reads`` as :meth:`VhmaFile.levels` gives them, plus ``max_error_percent``,
        ``mean_error_percent`` and ``rms_error_percent`` (Euclidean point errors in % of the source's
        bounding-box diagonal), ``kg_error`` (Karni-Gotsman, %) and ``max_error`` (absolute); the
        errors are None for a level that a level prefix does not hold.
    """
    from vhma.bench.metrics import distortion, point_errors

    src = source_frames(f, source_path) if src is None else src
    out = {}
    for level, entry in f.levels().items():
        if not entry["held"]:
            out[level] = {**entry, "max_error": None, "max_error_percent": None, "mean_error_percent": None,
                          "rms_error_percent": None, "kg_error": None}
            continue
        decoded = f.frames(level=level)
        d = distortion(src, decoded)
        mean = float(point_errors(src, decoded).mean())
        out[level] = {**entry, "max_error": d.max_abs, "max_error_percent": d.max_percent,
                      "mean_error_percent": 100.0 * mean / d.diagonal if d.diagonal > 0 else float("inf"),
                      "rms_error_percent": d.rms_percent, "kg_error": d.kg}
    return out


def _models_line(info: dict) -> str:
    """Where the file keeps its motion: the coefficient model and the residual model."""
    coefficients = {"direct": "direct coefficients per frame",
                    "low-rank": f"low-rank coefficients (rank {info['coefficient_rank']})",
                    "rest": "the rest pose's coefficients in every frame (no harmonic motion)"}
    model = info["residual_model"]
    harmonic = model is not None and model.get("harmonic_weights")
    if harmonic:  # format 1.6: the residual model's leading components carried by the cage basis too
        coefficients["rest"] = ("the rest pose's coefficients in every frame, the residual model's motion "
                                "carried by the cage basis through its harmonic weights")
    residual = ("no residual model" if model is None
                else f"a residual model ({model['space']} space, rank {model['rank']}"
                + (", geometric prediction" if model.get("geometric_prediction") else "")
                + (", harmonic weights" if harmonic else "") + ")")
    return f"motion: {coefficients[info['coefficient_model']]}, {residual}"


def clip_duration(metadata: dict, n_frames: int, fps: float) -> float:
    """Seconds from the first to the last frame: the source clip's when recorded, else (F - 1) / fps."""
    import json

    try:
        times = json.loads(metadata["frame_times"])
        if isinstance(times, list) and len(times) == n_frames and n_frames:
            return float(times[-1]) - float(times[0])
    except (KeyError, TypeError, ValueError):
        pass
    try:
        duration = float(metadata["duration"]) - float(metadata.get("start_time", 0.0))
        if duration >= 0 and abs(duration * fps - (n_frames - 1)) <= 1.0:
            return duration
    except (KeyError, TypeError, ValueError):
        pass
    return (n_frames - 1) / fps if fps > 0 else 0.0


def run(args) -> int:

    deep = bool(args.deep or args.verify or args.levels)
    f = vhma.open(args.input, reference=args.reference, deep=deep, limits=parse_limit_options(args.limit))
    info = f.info()
    info["file"] = args.input
    if deep:
        info["backend"] = vhma.backend()
    stored = dict((f.meta or {}).get("metadata", {}) or {})
    info["animation"] = stored.get("animation") or None
    info["animation_index"] = stored.get("animation_index") or None
    info["clip_duration_seconds"] = clip_duration(stored, info["frames"], info["fps"])
    loaded: dict = {}  # a source given to both --verify and --levels is read once

    def frames_of(path):
        if path not in loaded:
            loaded[path] = source_frames(f, path)
        return loaded[path]

    if args.verify:
        info["verify"] = verify(f, args.verify, frames_of(args.verify))
    if args.levels:
        info["levels"] = levels(f, args.levels, frames_of(args.levels))
    if args.json:

        print_json("info", info)
        return 0 if not args.verify or info["verify"]["within_bound"] is not False else 1

    def pct(v):
        return "none" if v is None else f"{v:.4g}%"

    effort = f", effort {info['effort']}" if info.get("effort") is not None else ""
    say(args, f"{args.input}: vhma format {info['format_version']} ({info['encoder']}{effort})")
    if info.get("animation"):
        name = info["animation"]
        index = info.get("animation_index")
        if name.startswith("#"):
            say(args, f"  clip {name[1:]} (unnamed)")
        else:
            say(args, f"  clip {name!r}" + (f" (index {index})" if index not in (None, "") else ""))
    conn = [plural(info[k], k[:-1]) for k in ("faces", "tets", "polygons", "components") if info.get(k)]
    say(args, f"  {plural(info['frames'], 'frame')} x {plural(info['points'], 'point')}"
              + (f", {', '.join(conn)}" if conn else "")
              + f", {info['fps']:g} {'frame' if info['fps'] == 1 else 'frames'} per second, "
              f"{info['clip_duration_seconds']:.4g} s")
    if "reference_bounding_box" in info:
        lo, hi = info["reference_bounding_box"]
        say(args, f"  bounding box {[round(v, 6) for v in lo]} .. {[round(v, 6) for v in hi]}, "
                  f"diagonal {info['diagonal']:.6g}")
    else:
        say(args, f"  bounding-box diagonal {info['diagonal']:.6g} (--deep also decodes the reference: "
                  "bounding box, connectivity)")
    say(args, f"  cage {info['cage_vertices']} vertices / {info['cage_faces']} faces, "
              f"{info['basis_functions']} basis functions")
    say(args, f"  error bound {pct(info['max_error_percent'])} of the bounding-box diagonal"
              + (f" ({info['max_error']:.4g} absolute)" if info["max_error"] else " (no residuals: no bound)"))
    if args.verbosity > 0 and info["jacobian_error"] is not None:
        say(args, f"  relative error of the local deformation (Jacobian) from quantizing the coefficients: "
                  f"{info['jacobian_error']:.2e}")
    say(args, f"  {size_words(info['bytes'], info['ratio_float32'])}, {info['bpvf']:.3f} bits per vertex per "
              f"frame; {plural(info['groups'], 'group')} of up to {plural(info['frames_per_group'], 'frame')}; "
              f"CRC {info['crc']}")
    say(args, "  chunks (bytes): " + ", ".join(f"{k} {v}" for k, v in info["chunk_bytes"].items()))
    say(args, "  " + _models_line(info))
    if info["level_ends"] is not None:
        ends = info["level_ends"]
        say(args, f"  level-ordered (format 1.4): the first {ends['harmonic']} bytes decode the harmonic level, "
                  f"the first {ends['model']} the model level"
                  + ("" if info["held_level"] == "full" else f"; this is a level prefix: it holds the "
                     f"{info['held_level']} level"))
    if info["transferred"]:
        say(args, "  transferred animation (provenance chunk present)")
    if args.levels:
        say(args, "  decoding levels (bytes each reads; error against the source in % of the bounding-box diagonal):")
        for level, v in info["levels"].items():
            if not v["held"]:
                say(args, f"    {level:<8} not in this level prefix")
                continue
            same = f" (= {v['same_as']}: the file has no {_LACKS[level]})" if v["same_as"] else ""
            say(args, f"    {level:<8} {v['bytes']:>10} bytes {v['bpvf']:8.4f} bpvf   "
                      f"max {v['max_error_percent']:.4g}%  mean {v['mean_error_percent']:.4g}%  "
                      f"KG {v['kg_error']:.4g}{same}")
    if args.verify:
        v = info["verify"]
        status = {None: "no bound stored", True: "within the bound", False: "EXCEEDS THE BOUND"}[v["within_bound"]]
        say(args, f"  verify: max {pct(v['max_error_percent'])}, rms {pct(v['rms_error_percent'])} of the "
                  f"bounding-box diagonal, relative (Karni-Gotsman) error {v['kg_error']:.4g}%: {status}")
        return 0 if v["within_bound"] is not False else 1
    return 0
