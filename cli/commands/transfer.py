"""`vhma transfer SOURCE.vhma --target SHAPE -l LANDMARKS -o OUT.vhma`: spatial deformation transfer."""

from __future__ import annotations

from vhma.cli.checks import add_overwrite_flags, check_output, writable_format
from vhma.cli.output import print_json
from vhma.errors import UsageError


def register(sub) -> None:
    p = sub.add_parser(
        "transfer", help="retarget a .vhma animation onto another shape",
        description="Spatial deformation transfer (Ben-Chen, Weber, Gotsman 2009): map the source file's "
                    "coefficient stream onto a target shape's cage through landmark Jacobians, without "
                    "decoding source frames, and write a new .vhma.")
    p.add_argument("source", help="source .vhma file")
    p.add_argument("--target", required=True,
                   help="target shape: a mesh file, one-frame .npz, tet mesh or point set (its reference pose)")
    p.add_argument("-l", "--landmarks", required=True, help="landmark pairs: .json (vhma schema), .cons or .yml")
    p.add_argument("-o", "--output", required=True, help="output .vhma file")
    p.add_argument("--target-cage", help="cage mesh of the target (default: generated)")
    p.add_argument("--target-cage-faces", type=int, default=500, metavar="N",
                   help="face budget of the generated target cage (default 500)")
    p.add_argument("--smoothness", type=float, default=None,
                   help="lambda of the Hessian energy, dimensionless (default 1e-3)")
    p.add_argument("--samples", type=int, default=None, metavar="N",
                   help="regularisation samples inside the target cage (default 1500)")
    p.add_argument("--regularization", choices=("surface", "volume"), default="surface",
                   help="Hessian energy on an inward offset of the cage surface (default) or a volume grid")
    p.add_argument("--anchor-scale", default="auto",
                   help="factor from source to target displacements of the anchor ('auto': landmark spread ratio)")
    p.add_argument("--index-base", type=int, choices=(0, 1), default=None,
                   help="vertex index base of marker files (default 0)")
    p.add_argument("--fix-contacts", action="store_true",
                   help="keep the target's feet on its ground (+y up) in frames where the source's feet touch it")
    p.add_argument("--decode", metavar="OUT", help="also write the transferred frames (any writable format)")

    add_overwrite_flags(p)
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(handler=run)


def run(args) -> int:
    from vhma.retarget.landmarks import load_landmarks
    from vhma.retarget.transfer import DEFAULT_SAMPLES, DEFAULT_SMOOTHNESS, transfer

    if args.anchor_scale == "auto":
        anchor_scale: float | str = "auto"
    else:
        try:
            anchor_scale = float(args.anchor_scale)
        except ValueError:
            raise UsageError(f"--anchor-scale must be a number or 'auto', got {args.anchor_scale!r}") from None
    if args.target_cage_faces < 4:
        raise UsageError("--target-cage-faces must be at least 4")
    from pathlib import Path


    if Path(args.output).suffix.lower() != ".vhma":
        raise UsageError(f"-o must name a .vhma file, got '{Path(args.output).name}'")
    inputs = (args.source, args.target, args.landmarks, args.target_cage)
    check_output(args.output, inputs=inputs, overwrite=args.overwrite)
    if args.decode:
        writable_format(args.decode)
        check_output(args.decode, inputs=inputs + (args.output,), overwrite=args.overwrite, option="--decode",
                     folder=not Path(args.decode).suffix)
    landmarks = load_landmarks(args.landmarks, index_base=args.index_base)
    report = transfer(
        args.source, args.target, landmarks, args.output, target_cage=args.target_cage,
        smoothness=DEFAULT_SMOOTHNESS if args.smoothness is None else args.smoothness,
        n_samples=DEFAULT_SAMPLES if args.samples is None else args.samples,
        anchor_scale=anchor_scale, target_cage_faces=args.target_cage_faces, decode=args.decode,
        regularization=args.regularization, fix_contacts=args.fix_contacts)
    if args.json:

        print_json("transfer", report.to_dict())
    elif args.verbosity >= 0:
        print(f"{report.out_path}: {report.n_frames} frames transferred through {report.n_landmarks} landmarks")
        print(f"  cages: source {report.source_functions} -> target {report.target_functions} basis functions "
              f"(target cage {report.target_cage_faces} faces)")
        print(f"  operator set-up {report.setup_seconds:.2f} s, applied in {1e3 * report.apply_seconds:.2f} ms "
              f"({1e3 * report.apply_seconds / max(report.n_frames, 1):.3f} ms/frame), total "
              f"{report.total_seconds:.2f} s")
        if report.decoded_path:
            print(f"  frames written to {report.decoded_path}")
    return 0
