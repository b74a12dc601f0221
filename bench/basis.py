"""``vhma bench basis``: throughput of the harmonic basis, per backend and derivative order.

Throughput is counted in point x function evaluations per second (``N * a / seconds``) for values
(order 0), values + gradients (order 1) and values + gradients + Hessians (order 2), on icosphere
cages with ``a`` of about 500 (subdivision 2, a = 482) and 2000 (subdivision 3, a = 1922), at random
points inside the cage. For each cage and order the backends run alternately in the same process (the
machine may be shared: compare the ratios, which the table reports as ``opencl / numpy``). Each
timing is the best of ``--repeat`` runs of at least ``--min-time`` seconds, each run repeating
calls on a fixed set of points (1024, 512 and 128 points for orders 0, 1, 2).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import vhma
from vhma.basis.backend import BACKENDS, _opencl_context
from vhma.cli.output import print_json
from vhma.errors import UsageError

__all__ = ["add_arguments", "run", "benchmark", "machine_info"]

#: cages measured: name -> icosphere subdivision level
CAGES = {"icosphere-2": 2, "icosphere-3": 3}
ORDERS = (0, 1, 2)
ORDER_NAMES = ("values", "+gradients", "+hessians")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``vhma bench basis``."""
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    parser.add_argument(
        "--backends", default="numpy,opencl", help="comma-separated backends (default: numpy,opencl)"
    )
    parser.add_argument(
        "--cages", default=",".join(CAGES), help=f"comma-separated cages (default: {','.join(CAGES)})"
    )
    parser.add_argument("--min-time", type=float, default=0.4, help="seconds per timed run (default 0.4)")
    parser.add_argument("--repeat", type=int, default=3, help="timed runs, best kept (default 3)")


def _cpu_model() -> str | None:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return None


def _sys_setting(path: str) -> str | None:
    """The selected value of a kernel setting file (``always [madvise] never`` -> ``madvise``)."""
    try:
        text = open(path, encoding="ascii").read()
    except OSError:
        return None
    start, end = text.find("["), text.find("]")
    return text[start + 1:end] if 0 <= start < end else text.strip() or None


def machine_info() -> dict:
    """CPU count, platform, library versions and the OpenCL device (if any)."""
    import numpy as np

    info = {
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "processor": _cpu_model() or platform.processor() or platform.machine(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "pyopencl": None,
        "opencl_device": None,
        # what shapes large-array and BLAS timings: NumPy's huge-page requests, OpenBLAS's spin time
        "environment": {k: os.environ.get(k) for k in ("NUMPY_MADVISE_HUGEPAGE", "OPENBLAS_THREAD_TIMEOUT",
                                                        "VHMA_BLAS_THREADS")},
        "transparent_hugepage": _sys_setting("/sys/kernel/mm/transparent_hugepage/enabled"),
        "transparent_hugepage_defrag": _sys_setting("/sys/kernel/mm/transparent_hugepage/defrag"),
    }
    try:
        import pyopencl

        info["pyopencl"] = pyopencl.VERSION_TEXT
    except Exception:  # pyopencl is optional
        return info

    ctx, _ = _opencl_context()
    if ctx is not None:
        info["opencl_device"] = ctx.device_name
    return info


def _cage(subdivisions: int):
    import trimesh


    mesh = trimesh.creation.icosphere(subdivisions=subdivisions)
    return vhma.Cage(mesh.vertices, mesh.faces)


def _points(n: int, seed: int = 0):
    import numpy as np

    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return d * (0.9 * rng.uniform(size=(n, 1)) ** (1.0 / 3.0))


#: points per call, by order (calls repeat until a run lasts ``min_time``)
POINTS = (1024, 512, 128)


def _time(bases: dict, order: int, min_time: float, repeat: int) -> dict[str, tuple[int, float]]:
    """Per backend, (points evaluated, seconds) of its fastest run of repeated ``evaluate`` calls.

    The backends alternate run by run, so a change in the machine's load hits them alike.
    """
    X = _points(POINTS[order])
    best: dict[str, tuple[int, float]] = {}
    for _ in range(repeat):
        for name, basis in bases.items():
            calls, t0 = 0, time.perf_counter()
            while True:
                basis.evaluate(X, order)
                calls += 1
                dt = time.perf_counter() - t0
                if dt >= min_time:
                    break
            if name not in best or calls / dt > best[name][0] / best[name][1] / X.shape[0]:
                best[name] = (calls * X.shape[0], dt)
    return best


def benchmark(
    backends: list[str], cages: list[str], min_time: float = 0.4, repeat: int = 3, log=None
) -> tuple[list[dict], list[str]]:
    """Measure every (cage, order, backend); returns (result rows, notes).

    A backend that is not available (OpenCL without a device) is skipped with a note.
    """

    rows: list[dict] = []
    notes: list[str] = []
    for name in cages:
        if name not in CAGES:
            raise vhma.UsageError(f"unknown cage '{name}' (choose from {', '.join(CAGES)})")
        cage = _cage(CAGES[name])
        bases = {}
        for b in backends:
            basis = vhma.HarmonicBasis(cage, backend=b)
            if basis.backend != b:
                note = f"backend {b} unavailable (fell back to {basis.backend}); skipped"
                if note not in notes:
                    notes.append(note)
                continue
            for order in ORDERS:  # warm up: kernel compilation, caches
                basis.evaluate(_points(16), order)
            bases[b] = basis
        for order in ORDERS:
            timings = _time(bases, order, min_time, repeat)
            for b in bases:
                n, sec = timings[b]
                row = {
                    "cage": name,
                    "a": cage.n_functions,
                    "backend": b,
                    "order": order,
                    "measure": ORDER_NAMES[order],
                    "points": n,
                    "seconds": sec,
                    "rate": n * cage.n_functions / sec,
                }
                rows.append(row)
                if log is not None:
                    log(f"{name} a={row['a']} {b:6s} {ORDER_NAMES[order]:11s} {row['rate']:.3g} point*fn/s")
    return rows, notes


def _table(rows: list[dict], backends: list[str]) -> str:
    lines = [
        "| cage | a | backend | values | +gradients | +hessians |",
        "|---|---|---|---|---|---|",
    ]
    keys = sorted({(r["cage"], r["a"]) for r in rows}, key=lambda k: k[1])
    rate = {(r["cage"], r["backend"], r["order"]): r["rate"] for r in rows}
    for cage, a in keys:
        present = [b for b in backends if (cage, b, 0) in rate]
        for b in present:
            cells = [f"{rate[(cage, b, o)]:.3g}" if (cage, b, o) in rate else "-" for o in ORDERS]
            lines.append(f"| {cage} | {a} | {b} | " + " | ".join(cells) + " |")
        if "numpy" in present:
            for b in present:
                if b == "numpy":
                    continue
                cells = [
                    f"{rate[(cage, b, o)] / rate[(cage, 'numpy', o)]:.1f}x"
                    if (cage, b, o) in rate and (cage, "numpy", o) in rate
                    else "-"
                    for o in ORDERS
                ]
                lines.append(f"| {cage} | {a} | {b} / numpy | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Run the suite; prints a Markdown table (or ``--json``); returns the exit code."""

    backends = [b.strip().lower() for b in args.backends.split(",") if b.strip()]
    for b in backends:
        if b not in BACKENDS or b == "auto":
            raise UsageError(f"unknown backend '{b}' (use numpy and/or opencl)")
    cages = [c.strip() for c in args.cages.split(",") if c.strip()]
    if args.min_time <= 0 or args.repeat < 1:
        raise UsageError("--min-time must be positive and --repeat at least 1")
    log = None if args.json or not sys.stderr.isatty() else (lambda m: print(m, file=sys.stderr))
    rows, notes = benchmark(backends, cages, args.min_time, args.repeat, log=log)
    machine = machine_info()
    if args.json:

        speedup = {}
        rate = {(r["cage"], r["backend"], r["order"]): r["rate"] for r in rows}
        for (cage, b, o), v in rate.items():
            if b != "numpy" and (cage, "numpy", o) in rate:
                speedup.setdefault(cage, {}).setdefault(b, {})[ORDER_NAMES[o]] = v / rate[(cage, "numpy", o)]
        print_json(
            "bench.basis",
            {
                "unit": "point*function/s",
                "machine": machine,
                "results": rows,
                "speedup": speedup,
                "notes": notes,
            },
        )
        return 0
    print("## vhma bench basis: point x function evaluations per second\n")
    print(_table(rows, backends))
    print()
    print(
        f"machine: {machine['cpu_count']} CPUs ({machine['processor']}), {machine['platform']}, "
        f"numpy {machine['numpy']}, "
        f"pyopencl {machine['pyopencl'] or '-'}, OpenCL device: {machine['opencl_device'] or 'none'}"
    )
    for note in notes:
        print(f"note: {note}")
    return 0
