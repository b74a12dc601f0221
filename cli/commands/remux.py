"""`vhma remux IN.vhma -o OUT.vhma --progressive | --group-order`: the other chunk layout, not re-encoded."""

from __future__ import annotations

from vhma.cli.checks import add_overwrite_flags, check_output
from vhma.cli.output import print_json, say
from vhma.errors import UsageError


def register(sub) -> None:
    p = sub.add_parser(
        "remux", help="rewrite a .vhma in the level-ordered or group-ordered layout (not re-encoded)",
        description="Rewrite a .vhma file in the other chunk layout without re-encoding it: --progressive "
                    "lays it out by level (format 1.4: every frame's harmonic coefficients, then the residual "
                    "model, then the residuals, so that its first bytes up to a level's end decode that "
                    "level), --group-order by frame group (format 1.3, what a 1.3 decoder reads; 1.5 where the "
                    "residual model is predicted geometrically, 1.6 where it has harmonic weights). The frames "
                    "decode to the same values (--progressive drops a rest-pose file's harmonic weights, "
                    "which a level-ordered file cannot hold: its harmonic level is then the rest pose); "
                    "every group's integers and checks are verified first.")
    p.add_argument("input", help=".vhma file")
    p.add_argument("-o", "--output", required=True, help="output .vhma file (written atomically)")
    layout = p.add_mutually_exclusive_group(required=True)
    layout.add_argument("--progressive", action="store_true", help="level order (format 1.4 or later)")
    layout.add_argument("--group-order", action="store_true", help="group order (format 1.3 or later)")
    add_overwrite_flags(p)
    p.add_argument("--json", action="store_true", help="print a JSON summary")
    p.set_defaults(handler=run)


def run(args) -> int:
    from pathlib import Path

    if not str(args.output).lower().endswith(".vhma"):
        raise UsageError(f"-o {args.output}: remux writes a .vhma file")
    out = check_output(args.output, inputs=(args.input,), overwrite=args.overwrite)
    from vhma.remux import remux_file

    size, (major, minor) = remux_file(args.input, out, level_order=args.progressive)
    before = Path(args.input).stat().st_size
    layout = f"{'level' if args.progressive else 'group'}-ordered (format {major}.{minor})"
    if args.json:
        print_json("remux", {"input": args.input, "output": str(out), "layout": layout.split()[0],
                             "input_bytes": before, "output_bytes": size})
    else:
        say(args, f"{out}: {layout}, {size} bytes ({size - before:+d} against the input)")
    return 0
