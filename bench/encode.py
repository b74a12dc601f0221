"""``vhma bench encode``: encoder time per stage, throughput and size, per effort level and bound.

For every corpus sequence, effort level and error bound: the time of each stage (reading the input,
reference coding, cage, basis, analysis, quantization, stream search and coding, container, write),
the total (wall and CPU seconds, both with reading the input), the throughput in vertex-frames per
second (overall, and once the input is read and the cage is made), the bits per vertex per frame,
and whether every decoded point meets the bound (checked by decoding the file). Then the cost
against the number of points ``m`` and of frames ``F`` on synthetic tubes at one effort level, with
the log-log slopes and PNG plots, and the machine and library versions.

``--quick`` runs small synthetic sequences only (for the tests).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import vhma
from vhma.cage.boxes import box_cage
from vhma.encoder.options import DEFAULT_EFFORT
from vhma.errors import UsageError
from vhma.io.corpus import corpus_dir, load_corpus_sequence
from vhma.synthetic import bending_tube

#: the sequences the issue's targets name
DEFAULT_SEQUENCES = ("horse-gallop", "chicken-crossing", "cow-elastic-pcow", "dance-pdance", "face-poses")
DEFAULT_BOUNDS = ("0.1%", "0.05%", "0.02%")
#: points of the synthetic tubes of the m sweep (about), and frames of the F sweep
SWEEP_POINTS = (1000, 3000, 10000, 30000, 100000)
SWEEP_FRAMES = (16, 64, 256, 1024)


def _log(message: str) -> None:
    print(f"vhma bench encode: {message}", file=sys.stderr, flush=True)


def measure(seq, bound: str, effort: int, workdir: Path, cage=None, load_seconds: float = 0.0,
            load_cpu_seconds: float = 0.0) -> dict:
    """Encode ``seq`` once at ``effort`` and ``bound``; the record of one row (bound checked by decoding).

    ``load_seconds`` and ``load_cpu_seconds`` (the wall and CPU time of reading the input) are added
    to the row's totals, so ``seconds`` and ``cpu_seconds`` include reading the input.
    """

    path = workdir / "bench.vhma"
    t0 = time.perf_counter()
    cpu0 = time.process_time()
    report = vhma.encode(seq, path, max_error=bound, cage=cage, effort=effort)
    wall = time.perf_counter() - t0 + load_seconds
    cpu = time.process_time() - cpu0 + load_cpu_seconds
    f = vhma.open(path, cache=False)
    t1 = time.perf_counter()
    frames = f.frames()
    decode_seconds = time.perf_counter() - t1
    points = report.point_order if report.point_order is not None else slice(None)
    err = float(np.linalg.norm(frames - seq.frames[:, points], axis=2).max())
    timings = dict(report.timings)
    timings["input"] = timings.get("input", 0.0) + load_seconds
    vf = seq.n_frames * seq.n_points
    after_cage = max(wall - timings.get("input", 0.0) - timings.get("cage", 0.0), 1e-9)
    return {
        "effort": effort, "bound": bound, "frames": seq.n_frames, "points": seq.n_points,
        "bytes": report.bytes, "bpvf": report.bpvf, "seconds": wall, "cpu_seconds": cpu, "timings": timings,
        "vertex_frames_per_second": vf / wall, "vertex_frames_per_second_after_cage": vf / after_cage,
        "max_error": err, "max_error_bound": f.header.max_error, "within_bound": err <= f.header.max_error,
        "cage_faces": report.cage_faces, "decode_frames_per_second": seq.n_frames / max(decode_seconds, 1e-9),
        "residual_model": f.info()["residual_model"], "coefficient_model": f.info()["coefficient_model"],
    }


def _slope(xs, ys) -> float:
    """Least-squares slope of log y against log x."""
    lx, ly = np.log(np.asarray(xs, float)), np.log(np.asarray(ys, float))
    return float(np.polyfit(lx, ly, 1)[0]) if len(xs) >= 2 else math.nan


def scaling(effort: int, workdir: Path, points=SWEEP_POINTS, frames=SWEEP_FRAMES, bound: str = "0.1%",
            frames_at: int = 32, points_at: int = 2000) -> dict:
    """Encode time against m (at ``frames_at`` frames) and F (at about ``points_at`` points) on tubes.

    The cage is a fixed box (the same basis size throughout), so the sweep measures the encoder's
    cost per point and per frame, not the cage generator's.
    """

    cage = box_cage([-1.0, -0.5, -0.3], [1.0, 0.5, 2.4], 2)

    def tube(n_points: int, n_frames: int):
        segments = max(8, int(round(math.sqrt(n_points / 2))))
        rings = max(4, int(round(n_points / segments)))
        return bending_tube(n_frames=n_frames, rings=rings, segments=segments)

    rows_m = []
    for m in points:
        rows_m.append(measure(tube(m, frames_at), bound, effort, workdir, cage))
        _log(f"m sweep: {rows_m[-1]['points']} points x {frames_at} frames: {rows_m[-1]['seconds']:.2f} s")
    rows_f = []
    for F in frames:
        rows_f.append(measure(tube(points_at, F), bound, effort, workdir, cage))
        _log(f"F sweep: {points_at} points x {F} frames: {rows_f[-1]['seconds']:.2f} s")
    return {
        "effort": effort, "bound": bound, "cage": "box, 2 divisions",
        "points": rows_m, "frames": rows_f,
        "slope_points": _slope([r["points"] for r in rows_m], [r["seconds"] for r in rows_m]),
        "slope_frames": _slope([r["frames"] for r in rows_f], [r["seconds"] for r in rows_f]),
    }


def plot(sweep: dict, out_dir: Path) -> list[str]:
    """Log-log plots of the sweeps (PNG); the paths written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    for key, label in (("points", "points m"), ("frames", "frames F")):
        rows = sweep[key]
        fig, ax = plt.subplots(figsize=(5, 4))
        x = [r[key] for r in rows]
        ax.loglog(x, [r["seconds"] for r in rows], "o-", label=f"effort {sweep['effort']}")
        ax.loglog(x, [rows[0]["seconds"] * v / x[0] for v in x], "--", color="grey", label="linear")
        ax.set_xlabel(label)
        ax.set_ylabel("encode seconds")
        ax.set_title(f"slope {sweep['slope_' + key]:.2f}")
        ax.legend()
        path = out_dir / f"encode-cost-vs-{key}.png"
        fig.tight_layout()
        fig.savefig(path, dpi=100)
        plt.close(fig)
        written.append(str(path))
    return written


def markdown(rows: list[dict]) -> str:
    """The per-sequence table: one row per sequence, bound and effort."""
    stages = ("input", "reference", "cage", "basis", "analysis", "quantize", "search", "streams", "container", "write")
    head = ("| sequence | bound | effort | bpvf | vs 9 | total s | CPU s | " + " | ".join(stages)
            + " | vf/s | vf/s after cage | bound met |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    thorough = {(r["sequence"], r["bound"]): r["bpvf"] for r in rows if r["effort"] == 9}
    for r in rows:
        ref = thorough.get((r["sequence"], r["bound"]))
        rel = f"{r['bpvf'] / ref:.3f}" if ref else "-"
        lines.append(f"| {r['sequence']} | {r['bound']} | {r['effort']} | {r['bpvf']:.3f} | {rel} | "
                     f"{r['seconds']:.2f} | {r.get('cpu_seconds', 0.0):.2f} | "
                     + " | ".join(f"{r['timings'].get(s, 0.0):.2f}" for s in stages)
                     + f" | {r['vertex_frames_per_second']:.3g} | {r['vertex_frames_per_second_after_cage']:.3g}"
                     f" | {'yes' if r['within_bound'] else 'NO'} |")
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--corpus", metavar="DIR", help="corpus folder (default: ../shared/corpus)")
    parser.add_argument("--sequences", default=",".join(DEFAULT_SEQUENCES),
                        help="comma-separated corpus sequence names")
    parser.add_argument("--efforts", default="1,5,9", help="comma-separated effort levels (default 1,5,9)")
    parser.add_argument("--bounds", default=",".join(DEFAULT_BOUNDS), help="comma-separated error bounds")
    parser.add_argument("--scaling-effort", type=int, default=None,
                        help="effort level of the m and F sweeps (default: the encoder's default)")
    parser.add_argument("--no-scaling", action="store_true", help="skip the m and F sweeps")
    parser.add_argument("--no-corpus", action="store_true", help="skip the corpus sequences")
    parser.add_argument("--quick", action="store_true", help="small synthetic sequences only (seconds)")
    parser.add_argument("--out", default="bench_results/encode", help="output folder (JSON, markdown, PNG)")


def run(args: argparse.Namespace) -> int:

    from vhma.bench.rd import library_versions, machine_info

    try:
        efforts = [int(e) for e in args.efforts.split(",") if e]
    except ValueError:
        raise UsageError(f"--efforts takes comma-separated integers, got {args.efforts!r}") from None
    if not efforts or not all(1 <= e <= 9 for e in efforts):
        raise UsageError(f"--efforts must be within 1..9, got {args.efforts!r}")
    bounds = [b for b in args.bounds.split(",") if b]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results: dict = {"machine": machine_info(), "versions": library_versions(), "rows": []}
    scaling_effort = args.scaling_effort or DEFAULT_EFFORT
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        if args.quick:

            cage = box_cage([-1.0, -0.5, -0.3], [1.0, 0.5, 2.4], 1)
            seq = bending_tube(n_frames=20, rings=8, segments=8)
            for bound in bounds[:1]:
                for effort in efforts:
                    results["rows"].append({"sequence": "tube-20x66", **measure(seq, bound, effort, work, cage)})
            if not args.no_scaling:
                results["scaling"] = scaling(scaling_effort, work, points=(200, 800), frames=(8, 32),
                                             frames_at=8, points_at=200)
        else:
            if not args.no_corpus:

                root = Path(args.corpus) if args.corpus else corpus_dir()
                for name in [s for s in args.sequences.split(",") if s]:
                    if root is None:
                        _log(f"skipping {name}: corpus not found")
                        continue
                    t, c = time.perf_counter(), time.process_time()
                    seq = load_corpus_sequence(name, corpus_dir=root)
                    load, load_cpu = time.perf_counter() - t, time.process_time() - c
                    for bound in bounds:
                        for effort in efforts:
                            row = {"sequence": name, **measure(seq, bound, effort, work, load_seconds=load,
                                                                   load_cpu_seconds=load_cpu)}
                            results["rows"].append(row)
                            _log(f"{name} {bound} effort {effort}: {row['bpvf']:.3f} bpvf, {row['seconds']:.1f} s")
                            (out / "encode.json").write_text(json.dumps(results, indent=1, default=str))
            if not args.no_scaling:
                results["scaling"] = scaling(scaling_effort, work)
    if "scaling" in results:
        results["plots"] = plot(results["scaling"], out)
    (out / "encode.json").write_text(json.dumps(results, indent=1, default=str))
    table = markdown(results["rows"])
    (out / "encode.md").write_text(table + "\n")
    print(table)
    if "scaling" in results:
        s = results["scaling"]
        print(f"\nscaling at effort {s['effort']}: log-log slope {s['slope_points']:.2f} against m, "
              f"{s['slope_frames']:.2f} against F (plots: {', '.join(results['plots'])})")
    ok = all(r["within_bound"] for r in results["rows"])
    return 0 if ok else 1
