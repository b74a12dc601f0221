"""`vhma landmarks SHAPE -o candidates.json`: propose interior landmarks on the medial axis."""

from __future__ import annotations

from vhma.cli.checks import add_overwrite_flags, check_output
from vhma.cli.output import print_json
from vhma.errors import UsageError
from vhma.io.atomic import atomic_write


def register(sub) -> None:
    p = sub.add_parser(
        "landmarks", help="propose interior medial-axis landmarks of a shape",
        description="Voxelise the shape, skeletonize it (scikit-image) and write farthest-point samples of the "
                    "skeleton as candidate interior landmarks, for pairing into a transfer landmark file.")
    p.add_argument("shape", help="shape: a mesh file, .npz, tet mesh, point set or .vhma (its reference)")
    p.add_argument("-o", "--output", help="candidates JSON file (default: print to stdout)")
    p.add_argument("-n", "--count", type=int, default=40, help="number of candidates (default 40)")
    p.add_argument("--resolution", type=int, default=96, help="voxels along the longest side (default 96)")
    p.add_argument("--pair", metavar="TARGET",
                   help="instead of candidates, write a landmark file pairing SHAPE (source) with TARGET by the "
                        "quadruped procedure (both standing on +y, facing +z; see vhma.retarget.quadruped_landmarks)")
    p.add_argument("--cages", nargs=2, metavar=("SOURCE_CAGE", "TARGET_CAGE"),
                   help="with --pair: drop pairs not strictly inside these cages")

    add_overwrite_flags(p)
    p.add_argument("--json", action="store_true", help="print a JSON summary")
    p.set_defaults(handler=run)


def run(args) -> int:
    import json
    from pathlib import Path

    from vhma.retarget.landmarks import propose_landmarks

    if args.count < 1:
        raise UsageError("--count must be positive")
    if not 8 <= args.resolution <= 512:
        raise UsageError("--resolution must be within 8..512")
    if args.output:

        if Path(args.output).suffix.lower() != ".json":
            raise UsageError(f"-o must name a .json file, got '{Path(args.output).name}'")
        check_output(args.output, inputs=(args.shape,), overwrite=args.overwrite)
    shape = _load(args.shape)
    if args.pair:
        return _pair(args, shape)
    doc = propose_landmarks(shape, n=args.count, resolution=args.resolution)
    text = json.dumps(doc, indent=1) + "\n"
    if args.output:

        with atomic_write(Path(args.output)) as fh:
            fh.write(text.encode())
    if args.json:

        summary = {"output": args.output, "count": len(doc["candidates"]), "voxel": doc["voxel"]}
        if not args.output:  # one JSON document on stdout: the summary with the candidates in it
            summary["candidates"] = doc["candidates"]
        print_json("landmarks", summary)
    elif not args.output:  # the candidates themselves are the output
        print(text, end="")
    elif args.verbosity >= 0:
        print(f"{args.output}: {len(doc['candidates'])} candidate landmarks (voxel {doc['voxel']:.4g})")
    return 0


def _load(path):
    if str(path).lower().endswith(".vhma"):
        from vhma.decode import open as open_vhma

        return open_vhma(path)
    from vhma.io.registry import load_sequence

    return load_sequence(path)


def _pair(args, source) -> int:
    from vhma.cage.cage import Cage
    from vhma.retarget.quadruped_landmarks import pair_quadrupeds

    target = _load(args.pair)
    cages = [Cage.load(c) for c in args.cages] if args.cages else [None, None]
    lm, dropped = pair_quadrupeds(source, target, cages[0], cages[1])
    if args.output:
        lm.save(args.output)
    elif not args.json:
        import json

        print(json.dumps(lm.to_dict(), indent=1))
    if args.json:
        summary = {"output": args.output, "pairs": lm.n_pairs, "dropped": dropped,
                   "names": [p.name for p in lm.pairs]}
        if not args.output:  # one JSON document on stdout: the summary with the landmark file in it
            summary["landmarks"] = lm.to_dict()
        print_json("landmarks", summary)
    elif args.output and args.verbosity >= 0:
        print(f"{args.output}: {lm.n_pairs} landmark pairs by the quadruped procedure"
              + (f"; dropped: {', '.join(dropped)}" if dropped else ""))
        for p in lm.pairs:
            print(f"  {p.name}: source ({', '.join(f'{x:.4g}' for x in p.source)}) -> "
                  f"target ({', '.join(f'{x:.4g}' for x in p.target)})")
    return 0
