"""``vhma bench rd``: rate-distortion of vhma against every baseline, on the corpus and synthetic data.

For each sequence and each max-error target (% of the sequence's bbox diagonal), every coder finds
the smallest output whose every decoded point lies within the target; the benchmark reports the
bpvf that took (every byte charged, see :mod:`vhma.bench.baselines`), KG, max and RMS error, encode
time, decoder start-up time and decode frames/s. Sweeps add operating points without a target for
the rate-distortion plots (bpvf on a log axis against KG error and against max error).

Output: a Markdown table per sequence on stdout (or one JSON object with ``--json``), and with
``--out DIR`` the JSON, the Markdown and one PNG per sequence. Every result records the machine,
library versions and the checksums of the corpus files it used.

Start-up time means: for a baseline, building its decoder from the bytes (parsing, unpacking
static data) before the first frame; for vhma, ``vhma.open`` plus the first ``frame(0)``, which
includes building the basis. Decode frames/s is frames divided by the time of decoding all of
them after start-up (``.frames()``).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import vhma
import vhma.synthetic as synthetic
from vhma.bench.baselines import BaselineResult, BenchSequence, all_baselines, gltfpack_version
from vhma.bench.metrics import distortion
from vhma.cage.boxes import box_cage
from vhma.encoder.pipeline import _resolve_cage
from vhma.encoder.stages import default_cage_faces
from vhma.errors import UsageError
from vhma.io.corpus import corpus_dir

__all__ = ["add_arguments", "run", "main", "run_benchmark", "CORPUS_SEQUENCES", "SYNTHETIC_SEQUENCES"]

SCHEMA = "vhma.bench.rd/1"
CORPUS_SEQUENCES = (
    "horse-gallop", "horse-collapse", "chicken-crossing", "cow-elastic-pcow", "dance-pdance", "face-poses",
)
SYNTHETIC_SEQUENCES = ("bending-tube", "twisting-blocks")
DEFAULT_TARGETS = (0.1, 0.05, 0.02)
VHMA = "vhma"


def _log(message: str) -> None:
    print(f"vhma bench: {message}", file=sys.stderr, flush=True)


# --------------------------------------------------------------------------------------------------
# provenance


def machine_info() -> dict:
    """Machine the benchmark ran on: OS, CPU, core count, Python."""
    cpu = platform.processor() or ""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {
        "platform": platform.platform(),
        "machine": platform.machine(),
        "cpu": cpu,
        "cpu_count": os.cpu_count(),
        "affinity": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "python": platform.python_version(),
    }


def library_versions() -> dict:
    """Versions of vhma and every library a coder uses (None where absent)."""
    from importlib import metadata

    out = {}
    for dist in ("vhma", "numpy", "scipy", "zstandard", "DracoPy", "matplotlib", "trimesh"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = None
    try:
        import vhma

        out["vhma_backend"] = vhma.backend()
    except Exception as exc:  # the backend policy is informative only here
        out["vhma_backend"] = f"unavailable ({type(exc).__name__})"

    out["gltfpack"] = gltfpack_version()
    return out


def _corpus_checksums(corpus: Path, relative: str) -> dict:
    """The SHA256SUMS entry of a corpus file, and whether the file on disk matches it."""
    listed = None
    sums = corpus / "SHA256SUMS"
    if sums.is_file():
        for line in sums.read_text(encoding="utf-8").splitlines():
            parts = line.split(None, 1)
            if len(parts) == 2 and parts[1].strip().removeprefix("./") == relative:
                listed = parts[0]
                break
    digest = hashlib.sha256()
    with open(corpus / relative, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    actual = digest.hexdigest()
    return {"path": relative, "sha256": listed, "sha256_actual": actual, "verified": listed == actual}


# --------------------------------------------------------------------------------------------------
# sequences


def _default_corpus() -> Path:
    """The corpus folder :mod:`vhma.io.corpus` finds (``$VHMA_CORPUS``, else ``../shared/corpus``)."""
    return corpus_dir() or Path("../shared/corpus")


def load_sequences(names, corpus: Path, quick: bool) -> list[tuple[object, dict]]:
    """(vhma Sequence, source record) for each name; corpus ones skipped with a notice if absent."""

    out = []
    for name in names:
        if name == "bending-tube":
            seq = synthetic.bending_tube(n_frames=12 if quick else 24)
            out.append((seq, {"name": name, "kind": "synthetic", "call": "vhma.synthetic.bending_tube()"}))
            continue
        if name == "twisting-blocks":
            out.append((synthetic.twisting_blocks(), {"name": name, "kind": "synthetic",
                                                       "call": "vhma.synthetic.twisting_blocks()"}))
            continue
        try:
            from vhma.io.corpus import corpus_sequences, load_corpus_sequence
        except ImportError:
            _log(f"skipping {name}: the corpus loader (vhma.io.corpus) is not available")
            continue
        entry = corpus_sequences().get(name)
        if entry is None:
            _log(f"skipping {name}: not a known corpus sequence")
            continue
        if not (corpus / entry.archive).is_file():
            _log(f"skipping {name}: {corpus / entry.archive} not found")
            continue
        t0 = time.perf_counter()
        seq = load_corpus_sequence(name, corpus_dir=corpus)
        _log(f"loaded {name}: {seq.frames.shape[0]} frames x {seq.frames.shape[1]} points "
             f"({time.perf_counter() - t0:.1f} s)")
        source = {"name": name, "kind": "corpus", "files": [_corpus_checksums(corpus, entry.archive)]}
        out.append((seq, source))
    return out


# --------------------------------------------------------------------------------------------------
# vhma itself


def vhma_available() -> str | None:
    """None when ``vhma.encode`` and ``vhma.open`` can be imported, else why not."""

    try:
        vhma.encode  # noqa: B018  (lazy import of the encoder)
        vhma.open  # noqa: B018
    except (ImportError, AttributeError) as exc:
        return f"vhma encoder/decoder not available yet ({type(exc).__name__}: {exc})"
    return None


def run_vhma(seq, bench: BenchSequence, max_error_abs: float | None, workdir: Path,
             **encode_options) -> BaselineResult:
    """Encode with ``vhma.encode`` to a file, decode with ``vhma.open``; charge the whole file.

    vhma stores a mesh's points in Draco's order (``vertex_order="coder"``), the rule every baseline
    plays by (see :mod:`vhma.bench.baselines`); the decoded frames are mapped back to the input's
    order with the encoder's ``point_order`` only to measure them.
    """

    path = workdir / f"{bench.name}.vhma"
    encode_options = {"vertex_order": "coder", **encode_options}
    if max_error_abs is not None:
        encode_options = {"max_error": max_error_abs, **encode_options}
    t0 = time.perf_counter()
    report = vhma.encode(seq, path, **encode_options)
    encode_s = time.perf_counter() - t0
    n_bytes = path.stat().st_size
    t0 = time.perf_counter()
    f = vhma.open(path)
    f.frame(0)
    startup = time.perf_counter() - t0
    t0 = time.perf_counter()
    decoded = np.asarray(f.frames(), dtype=np.float64)
    decode = time.perf_counter() - t0
    order = getattr(report, "point_order", None)

    def in_input_order(frames: np.ndarray) -> np.ndarray:
        if order is None:
            return frames
        restored = np.empty_like(frames)
        restored[:, order] = frames
        return restored

    decoded = in_input_order(decoded)
    params = {k: (v if isinstance(v, (int, float, str, bool)) else type(v).__name__)
              for k, v in encode_options.items()}
    params["coefficient_model"] = getattr(report, "coefficient_model", None)
    # the coarser decoding levels (spec 10.2): the bytes each reads and its error against the input
    params["levels"] = {}
    for level, entry in f.levels().items():
        if level == "full":
            continue
        d = distortion(bench.frames, in_input_order(f.frames(level=level)), bench.diagonal)
        params["levels"][level] = {"bytes": entry["bytes"], "bpvf": entry["bpvf"], "kg": d.kg,
                                   "max_percent": d.max_percent}
    to_dict = getattr(report, "to_dict", None)
    if callable(to_dict):
        info = to_dict()
        for key in ("cage_faces", "basis_functions", "condition_number", "jacobian_error", "chunk_bytes"):
            if key in info:
                params[key] = info[key]
    res = BaselineResult(
        method=VHMA, params=params, n_bytes=n_bytes, bytes_breakdown={"file": n_bytes},
        decoded=decoded, encode_s=encode_s, startup_s=startup, decode_s=decode, bound_abs=max_error_abs,
    )
    if max_error_abs is not None:
        res.met = bool(np.linalg.norm(decoded - bench.frames, axis=-1).max() <= max_error_abs)
    return res


# --------------------------------------------------------------------------------------------------
# the benchmark


def quick_cage(seq):
    """A box cage around the reference, 10% of its diagonal away: ``--quick`` gives vhma this cage
    so the smoke run skips cage generation (the full benchmark always uses vhma's own cage)."""

    ref = np.asarray(seq.reference, dtype=np.float64)
    lo, hi = ref.min(axis=0), ref.max(axis=0)
    pad = 0.1 * float(np.linalg.norm(hi - lo)) + 1e-9
    return box_cage(lo - pad, hi + pad, divisions=2)


def vhma_cage(seq, max_faces: int | None = None):
    """The cage ``vhma.encode`` would generate for this sequence (its own policy; its own face budget
    without a bound, or ``max_faces``)."""

    return _resolve_cage(None, seq, np.asarray(seq.reference, dtype=np.float64), max_faces)


class _CagesByBudget:
    """vhma's cages for one sequence, one per face budget (the budget depends on the bound), each
    generated once and shared by every run with that budget."""

    def __init__(self, seq, max_faces: int | None, quick: bool) -> None:
        self.seq, self.max_faces, self.quick = seq, max_faces, quick
        self.cages: dict = {}
        self.seconds = 0.0

    def __call__(self, relative_bound: float | None):
        if self.quick:
            key = "quick"
        else:
            key = self.max_faces or default_cage_faces(self.seq.n_points, relative_bound)
        if key not in self.cages:
            t0 = time.perf_counter()
            self.cages[key] = quick_cage(self.seq) if self.quick else vhma_cage(self.seq, key)
            self.seconds += time.perf_counter() - t0
        return self.cages[key]


def run_benchmark(sequences, targets=DEFAULT_TARGETS, methods=None, sweep: bool = True,
                  include_vhma: bool = True, quick: bool = False, on_sequence=None,
                  vhma_cage_faces: int | None = None, vhma_reference_bits: int | None = None) -> dict:
    """Run every coder on every sequence at every target.

    Parameters
    ----------
    sequences : list of (Sequence, dict)
        As :func:`load_sequences` returns.
    targets : sequence of float
        Max-error targets, % of each sequence's bbox diagonal.
    methods : set of str, optional
        Names of the coders to run (all when None); ``"vhma"`` names vhma itself.
    sweep : bool
        Also run each coder's rate sweep for the plots.
    include_vhma : bool
    quick : bool
        Give vhma a box cage (:func:`quick_cage`) instead of generating one.
    on_sequence : callable, optional
        Called with the results so far after each sequence (to save partial results).
    vhma_cage_faces, vhma_reference_bits : int, optional
        vhma's cage face budget and reference bits (``vhma encode --cage-faces``,
        ``--reference-bits``) instead of the encoder's defaults.

    Returns
    -------
    dict
        JSON-ready results (schema :data:`SCHEMA`).
    """
    coders = [c for c in all_baselines() if methods is None or c.name in methods]
    notices = {}
    for c in coders:
        reason = c.available()
        if reason:
            notices[c.name] = reason
            _log(f"skipping {c.name}: {reason}")
    coders = [c for c in coders if c.name not in notices]
    use_vhma = include_vhma and (methods is None or VHMA in methods)
    if use_vhma:
        reason = vhma_available()
        if reason:
            notices[VHMA] = reason
            _log(f"skipping {VHMA}: {reason}")
            use_vhma = False

    results = {
        "schema": SCHEMA,
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]) if sys.argv else None,
        "machine": machine_info(),
        "versions": library_versions(),
        "targets_percent": list(targets),
        "notices": notices,
        "quick": bool(quick),
        "sequences": [],
    }
    with tempfile.TemporaryDirectory(prefix="vhma-bench-") as tmp:
        for seq, source in sequences:
            name = source["name"]
            bench = BenchSequence.from_sequence(name, seq)
            entry = {
                "name": name,
                "frames": bench.n_frames,
                "points": bench.n_points,
                "faces": 0 if bench.faces is None else int(len(bench.faces)),
                "diagonal": bench.diagonal,
                "connectivity_bytes": bench.connectivity,
                "source": source,
                "results": [],
                "sweep": [],
                "errors": {},
            }
            vhma_options: dict = {}
            # vhma's cages, made by the encoder's own policy: one per face budget, shared by the runs
            cages = _CagesByBudget(seq, vhma_cage_faces, quick)
            for coder in coders + ([VHMA] if use_vhma else []):
                label = coder if isinstance(coder, str) else coder.name
                try:
                    if label == VHMA and vhma_reference_bits is not None:
                        vhma_options["reference_bits"] = int(vhma_reference_bits)
                    for pct in targets:
                        bound = pct / 100.0 * bench.diagonal
                        t0 = time.perf_counter()
                        if label == VHMA:
                            r = run_vhma(seq, bench, bound, Path(tmp), cage=cages(pct / 100.0), **vhma_options)
                        else:
                            r = coder.encode(bench, bound)
                        row = r.summary(bench)
                        entry["results"].append(row)
                        _log(f"{name} {label} @ {pct:g}%: {row['bpvf']:.2f} bpvf, max {row['max_percent']:.4f}%"
                             f"{'' if row['met'] else ' (target not met)'} ({time.perf_counter() - t0:.1f} s)")
                    if sweep:
                        points = (_vhma_sweep(seq, bench, Path(tmp), cages, **vhma_options) if label == VHMA
                                  else coder.sweep(bench))
                        entry["sweep"].extend(p.summary(bench) for p in points)
                except Exception as exc:  # one coder failing must not lose the others' results
                    entry["errors"][label] = f"{type(exc).__name__}: {exc}"
                    _log(f"{name} {label} failed: {type(exc).__name__}: {exc}")
            if cages.cages:
                entry["vhma_cage_seconds"] = cages.seconds
                entry["vhma_cage_faces"] = sorted({int(c.n_faces) for c in cages.cages.values()})
            results["sequences"].append(entry)
            if on_sequence is not None:
                on_sequence(results)
    return results


def json_ready(value):
    """``value`` with non-finite floats as None, so the output is strict JSON."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_ready(v) for v in value]
    if isinstance(value, np.generic):
        return json_ready(value.item())
    return value


#: looser max-error bounds (% of the diagonal) of vhma's rate sweep, for the low-rate end of the plots
SWEEP_BOUNDS = (2.0, 1.0, 0.5, 0.3)


def _vhma_sweep(seq, bench: BenchSequence, workdir: Path, cages, **options) -> list[BaselineResult]:
    """vhma at looser bounds and without residuals (the low-rate end); ``cages(relative_bound)`` gives
    the cage of each."""
    points = [run_vhma(seq, bench, pct / 100.0 * bench.diagonal, workdir, cage=cages(pct / 100.0), **options)
              for pct in SWEEP_BOUNDS]
    points.append(run_vhma(seq, bench, None, workdir, residuals=False, cage=cages(None), **options))
    return points


# --------------------------------------------------------------------------------------------------
# reports


def _fmt(x, spec: str) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return format(x, spec)


def markdown(results: dict) -> str:
    """A Markdown table per sequence, then a summary of the bpvf each coder needs."""
    lines = []
    for seq in results["sequences"]:
        lines.append(f"### {seq['name']} ({seq['frames']} frames x {seq['points']} points, "
                     f"connectivity {seq['connectivity_bytes']} bytes)")
        lines.append("")
        lines.append("| method | target max % | bpvf | KG | max % | RMS % | encode s | start-up ms | decode fps |")
        lines.append("|---|---|---|---|---|---|---|---|---|")
        for r in seq["results"]:
            flag = "" if r["met"] else " (not met)"
            lines.append(
                f"| {r['method']} | {_fmt(r['target_percent'], '.3g')} | {_fmt(r['bpvf'], '.2f')}{flag} | "
                f"{_fmt(r['kg'], '.3f')} | {_fmt(r['max_percent'], '.4f')} | {_fmt(r['rms_percent'], '.4f')} | "
                f"{_fmt(r['encode_s'] + r['search_s'], '.2f')} | {_fmt(1000 * r['startup_s'], '.1f')} | "
                f"{_fmt(r['decode_fps'], '.0f')} |"
            )
        for label, err in seq["errors"].items():
            lines.append(f"| {label} | failed: {err} | | | | | | | |")
        lines.append("")
        levels = [r for r in seq["results"] if r["method"] == VHMA and r["params"].get("levels")]
        if levels:
            lines.append("vhma's decoding levels (bytes each reads; KG and max error of each alone):")
            lines.append("")
            lines.append("| target max % | cage faces | coefficients | harmonic bpvf | harmonic KG | model bpvf | "
                         "model KG | full bpvf | full KG |")
            lines.append("|---|---|---|---|---|---|---|---|---|")
            for r in levels:
                h, m = r["params"]["levels"]["harmonic"], r["params"]["levels"]["model"]
                lines.append(f"| {_fmt(r['target_percent'], '.3g')} | {_fmt(r['params'].get('cage_faces'), 'd')} | "
                             f"{r['params'].get('coefficient_model')} | "
                             f"{_fmt(h['bpvf'], '.3f')} | {_fmt(h['kg'], '.3g')} | {_fmt(m['bpvf'], '.3f')} | "
                             f"{_fmt(m['kg'], '.3g')} | {_fmt(r['bpvf'], '.3f')} | {_fmt(r['kg'], '.3g')} |")
            lines.append("")
    lines.extend(summary_table(results))
    if results["notices"]:
        lines.append("")
        lines.extend(f"- skipped {k}: {v}" for k, v in results["notices"].items())
    return "\n".join(lines) + "\n"


def _best_baseline(rows: list[dict]) -> dict | None:
    rows = [r for r in rows if r["met"] and r["method"] != VHMA]
    return min(rows, key=lambda r: r["bpvf"]) if rows else None


def summary_table(results: dict) -> list[str]:
    """bpvf needed at each target: one row per sequence, one column per method (best PCA folded)."""
    targets = results["targets_percent"]
    methods = []
    for seq in results["sequences"]:
        for r in seq["results"]:
            if r["method"] not in methods:
                methods.append(r["method"])
    if not methods:
        return []
    head = " / ".join(f"{t:g}%" for t in targets)
    lines = [f"#### bpvf needed at max error {head}", "",
             "| sequence | " + " | ".join(methods) + " | best baseline | vhma / best |",
             "|---|" + "---|" * (len(methods) + 2)]
    for seq in results["sequences"]:
        cells, best_cells, ratio_cells = [], [], []
        for m in methods:
            vals = []
            for t in targets:
                row = next((r for r in seq["results"] if r["method"] == m and r["target_percent"] is not None
                            and math.isclose(r["target_percent"], t, rel_tol=1e-9)), None)
                vals.append("-" if row is None else (f"{row['bpvf']:.2f}" + ("" if row["met"] else "*")))
            cells.append(" / ".join(vals))
        for t in targets:
            at = [r for r in seq["results"] if r["target_percent"] is not None
                  and math.isclose(r["target_percent"], t, rel_tol=1e-9)]
            best = _best_baseline(at)
            best_cells.append("-" if best is None else f"{best['bpvf']:.2f} ({best['method']})")
            mine = next((r for r in at if r["method"] == VHMA and r["met"]), None)
            ratio_cells.append("-" if mine is None or best is None else f"{mine['bpvf'] / best['bpvf']:.2f}")
        lines.append(f"| {seq['name']} | " + " | ".join(cells) + " | " + " / ".join(best_cells) + " | "
                     + " / ".join(ratio_cells) + " |")
    lines.append("")
    lines.append("(* target not met by that method's most accurate setting)")
    return lines


def plot(results: dict, out_dir: Path) -> list[str]:
    """One PNG per sequence: bpvf (log) against KG error and against max error, every method
    (solid: the runs at the max-error targets; dotted: each coder's rate sweep)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    for seq in results["sequences"]:
        methods = []
        for r in seq["results"] + seq["sweep"]:
            if r["method"] not in methods:
                methods.append(r["method"])
        fig, axes = plt.subplots(1, 2, figsize=(12, 4.8))
        colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
        for n, m in enumerate(methods):
            targeted = sorted((r for r in seq["results"] if r["method"] == m), key=lambda r: r["bpvf"])
            swept = sorted((r for r in seq["sweep"] if r["method"] == m), key=lambda r: r["bpvf"])
            if m == "raw-float32":  # error ~1e-6 %: a reference line, not a curve
                for ax in axes:
                    ax.axvline((targeted or swept)[0]["bpvf"], color="grey", linestyle="--", linewidth=0.8,
                               label=m)
                continue
            colour = "black" if m == VHMA else colours[n % len(colours)]
            # solid: the runs at each max-error target; dotted: the coder's own rate sweep
            for pts, line, label in ((targeted, "-", m), (swept, ":", None if targeted else m)):
                if not pts:
                    continue
                style = dict(marker="o", markersize=4 if line == "-" else 2.5, linestyle=line, color=colour,
                             linewidth=2.2 if m == VHMA else 1.2, label=label)
                x = [r["bpvf"] for r in pts]
                axes[0].plot(x, [max(r["kg"], 1e-6) for r in pts], **style)
                axes[1].plot(x, [max(r["max_percent"], 1e-6) for r in pts], **style)
        for ax, ylabel in zip(axes, ("KG error", "max error (% of bbox diagonal)")):
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_xlabel("bits per vertex per frame")
            ax.set_ylabel(ylabel)
            ax.grid(True, which="both", alpha=0.3)
        for t in results["targets_percent"]:
            axes[1].axhline(t, color="grey", linewidth=0.6, linestyle=":")
        axes[1].legend(fontsize=7, loc="best")
        fig.suptitle(f"{seq['name']}: {seq['frames']} frames x {seq['points']} points")
        fig.tight_layout()
        path = out_dir / f"rd-{seq['name']}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(str(path))
    return written


# --------------------------------------------------------------------------------------------------
# command line


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``vhma bench rd`` (also those of a bare ``vhma bench``)."""
    parser.add_argument("--corpus", metavar="DIR", help="corpus folder (default: ../shared/corpus)")
    parser.add_argument("--out", metavar="DIR", help="write results.json, results.md and PNG plots here")
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    parser.add_argument("--quick", action="store_true",
                        help="synthetic sequences only, no sweeps, vhma on a box cage: a smoke run")
    parser.add_argument("--sequences", metavar="NAMES",
                        help="comma-separated sequence names (default: the corpus six and the synthetic set)")
    parser.add_argument("--targets", metavar="PCTS", default=",".join(f"{t:g}" for t in DEFAULT_TARGETS),
                        help="comma-separated max errors, %% of the bbox diagonal (default: 0.1,0.05,0.02)")
    parser.add_argument("--methods", metavar="NAMES", help="comma-separated coders (default: all)")
    parser.add_argument("--no-sweep", action="store_true", help="targets only, no rate sweeps for the plots")
    parser.add_argument("--vhma-cage-faces", type=int, metavar="N",
                        help="vhma's cage face budget (vhma encode --cage-faces; default: the encoder's)")
    parser.add_argument("--vhma-reference-bits", type=int, metavar="BITS",
                        help="vhma's reference quantization bits (vhma encode --reference-bits; default: the "
                             "encoder's)")


def run(args: argparse.Namespace) -> int:
    """Run the benchmark for parsed arguments; returns the exit code."""

    try:
        targets = [float(t.strip().rstrip("%")) for t in str(args.targets).split(",") if t.strip()]
    except ValueError as exc:
        raise UsageError(f"--targets must be comma-separated numbers: {exc}") from None
    if not targets or any(t <= 0 for t in targets):
        raise UsageError("--targets needs positive percentages")
    if getattr(args, "sequences", None):
        names = [n.strip() for n in args.sequences.split(",") if n.strip()]
    elif args.quick:
        names = list(SYNTHETIC_SEQUENCES)
    else:
        names = list(CORPUS_SEQUENCES + SYNTHETIC_SEQUENCES)
    methods = set(n.strip() for n in args.methods.split(",")) if getattr(args, "methods", None) else None
    corpus = Path(args.corpus) if getattr(args, "corpus", None) else _default_corpus()
    sequences = load_sequences(names, corpus, args.quick)
    out = Path(args.out) if getattr(args, "out", None) else None

    def save_partial(partial: dict) -> None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "results.partial.json").write_text(json.dumps(json_ready(partial), indent=1) + "\n", encoding="utf-8")

    faces, bits = getattr(args, "vhma_cage_faces", None), getattr(args, "vhma_reference_bits", None)
    if faces is not None and faces < 4:
        raise UsageError(f"--vhma-cage-faces must be at least 4, got {faces}")
    if bits is not None and not 1 <= bits <= 30:
        raise UsageError(f"--vhma-reference-bits must be in 1..30, got {bits}")
    results = run_benchmark(sequences, targets, methods, sweep=not (args.quick or args.no_sweep),
                            quick=args.quick, on_sequence=save_partial if out else None,
                            vhma_cage_faces=faces, vhma_reference_bits=bits)
    results["corpus"] = str(corpus)
    text = markdown(results)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        results["plots"] = plot(results, out)
        (out / "results.json").write_text(json.dumps(json_ready(results), indent=1) + "\n", encoding="utf-8")
        (out / "results.md").write_text(text, encoding="utf-8")
        _log(f"wrote {out / 'results.json'}, {out / 'results.md'} and {len(results['plots'])} plots")
    if args.json:
        print(json.dumps(json_ready(results), allow_nan=False))
    else:
        print(text, end="")
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m vhma.bench.rd``: the same as ``vhma bench rd``."""
    parser = argparse.ArgumentParser(prog="vhma bench rd", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
