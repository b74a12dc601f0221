"""``vhma bench cage``: quality and speed of :func:`vhma.make_cage` on real animations.

For each corpus sequence and face budget, a cage is generated around the reference shape and every
frame is fitted onto the cage's harmonic basis at the reference points by least squares (no
residuals, one QR-grade ``lstsq`` for all frames). The harmonic projection error is the per-point
Euclidean distance between each frame and its fit, reported as mean and max in percent of the
sequence's bounding-box diagonal. The seed paper (Figure 2) reports about 0.1% mean on horse-gallop
for its own cages. Times are those of ``make_cage`` alone, on this machine; the table also says how
many envelope attempts it made and whether it fell back to the padded bounding box. Shapes with thin
or nearly touching parts (``--sequences chicken-crossing,elephant-poses``) exercise the checked
decimation.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings

import vhma
from vhma.bench.basis import machine_info
from vhma.cage.generate import make_cage_with_report
from vhma.cli.output import print_json
from vhma.errors import UsageError
from vhma.io.corpus import load_corpus_sequence

__all__ = ["add_arguments", "run", "projection_error", "benchmark"]

SEQUENCES = ("horse-gallop", "horse-poses", "cat-poses")
BUDGETS = (150, 300, 500)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``vhma bench cage``."""
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    parser.add_argument(
        "--sequences", default=",".join(SEQUENCES), help=f"corpus sequences (default: {','.join(SEQUENCES)})"
    )
    parser.add_argument(
        "--faces", default=",".join(map(str, BUDGETS)), help="comma-separated face budgets (default 150,300,500)"
    )
    parser.add_argument("--corpus", default=None, help="corpus folder (default: ../shared/corpus or $VHMA_CORPUS)")
    parser.add_argument("--save", default=None, metavar="DIR", help="also write each cage as DIR/<seq>-<N>.obj")


def projection_error(cage, reference, frames, backend: str | None = None) -> tuple[float, float]:
    """Mean and max harmonic projection error of ``frames`` (F, m, 3), in % of their bbox diagonal.

    Every frame is fitted as ``Phi W`` with ``Phi = h(reference)`` (m, a), by least squares.
    """
    import numpy as np


    basis = vhma.HarmonicBasis(cage, backend=backend)
    phi = basis.values(reference)
    n_frames, m, _ = frames.shape
    rhs = frames.transpose(1, 0, 2).reshape(m, -1)
    coefficients, *_ = np.linalg.lstsq(phi, rhs, rcond=None)
    fit = (phi @ coefficients).reshape(m, n_frames, 3).transpose(1, 0, 2)
    err = np.linalg.norm(fit - frames, axis=2)
    flat = frames.reshape(-1, 3)
    diag = float(np.linalg.norm(flat.max(0) - flat.min(0)))
    return 100.0 * float(err.mean()) / diag, 100.0 * float(err.max()) / diag


def benchmark(sequences, budgets, corpus=None, save=None, log=None) -> list[dict]:
    """One row per (sequence, budget): cage size, time, mean and max projection error."""
    from pathlib import Path


    rows = []
    for name in sequences:
        seq = load_corpus_sequence(name, corpus)
        for budget in budgets:
            t0 = time.perf_counter()
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                cage, report = make_cage_with_report(seq, max_faces=budget)
            seconds = time.perf_counter() - t0
            fallback = any("bounding box" in str(w.message) for w in caught)
            mean, worst = projection_error(cage, seq.reference, seq.frames)
            row = {
                "sequence": name,
                "frames": seq.n_frames,
                "points": seq.n_points,
                "max_faces": budget,
                "cage_faces": cage.n_faces,
                "cage_vertices": cage.n_vertices,
                "seconds": seconds,
                "attempts": sum(1 for a in report.attempts if "attempt" in a),
                "bounding_box_fallback": fallback,
                "mean_error_percent": mean,
                "max_error_percent": worst,
            }
            rows.append(row)
            if save:
                Path(save).mkdir(parents=True, exist_ok=True)
                cage.save(Path(save) / f"{name}-{budget}.obj")
            if log is not None:
                log(
                    f"{name} {budget}: {cage.n_faces} faces{' (bounding box)' if fallback else ''}, {seconds:.1f} s, "
                    f"mean {mean:.4f}% max {worst:.4f}%"
                )
    return rows


def _table(rows: list[dict]) -> str:
    lines = [
        "| sequence | frames x points | max faces | cage faces | attempts | make_cage s | mean error % | max error % |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        faces = f"{r['cage_faces']} (box)" if r.get("bounding_box_fallback") else f"{r['cage_faces']}"
        lines.append(
            f"| {r['sequence']} | {r['frames']} x {r['points']} | {r['max_faces']} | {faces} | "
            f"{r.get('attempts', '')} | {r['seconds']:.1f} | {r['mean_error_percent']:.4f} | "
            f"{r['max_error_percent']:.3f} |"
        )
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Run the suite; prints a Markdown table (or ``--json``); returns the exit code."""

    sequences = [s.strip() for s in args.sequences.split(",") if s.strip()]
    try:
        budgets = [int(x) for x in args.faces.split(",") if x.strip()]
    except ValueError:
        raise UsageError(f"--faces must be comma-separated integers, got '{args.faces}'") from None
    if not sequences or not budgets or min(budgets) < 4:
        raise UsageError("give at least one sequence and face budgets of at least 4")
    log = None if args.json or not sys.stderr.isatty() else (lambda m: print(m, file=sys.stderr))
    rows = benchmark(sequences, budgets, args.corpus, args.save, log=log)

    machine = machine_info()

    if args.json:

        print_json("bench.cage", {"unit": "percent of bbox diagonal", "machine": machine,
                                  "backend": vhma.backend(), "results": rows})
        return 0
    print("## vhma bench cage: harmonic projection error of make_cage cages (no residuals)\n")
    print(_table(rows))
    print()
    print(
        f"error: per-point distance of the least-squares fit of every frame, % of the sequence's bbox "
        f"diagonal; basis backend {vhma.backend()}; machine: {machine['cpu_count']} CPUs "
        f"({machine['processor']}), numpy {machine['numpy']}"
    )
    return 0
