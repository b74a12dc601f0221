"""``vhma bench scale``: peak resident memory and time of encode and decode against m and F, and the
``--jobs`` speed-up of a batch.

Every point of the sweeps runs in a child process of its own (``python -m vhma.bench.scale --child``):
its peak resident memory is the child's own high-water mark since its ``exec`` (``VmHWM``: everything
it held, the interpreter and libraries included; the ``ru_maxrss`` that ``os.wait4`` returns is kept
too, but Linux folds the forking parent's size into it), and the child reports the memory it held
before the work began (``baseline``) and the wall and CPU time of the work itself (not the
interpreter's start); ``wait4`` gives its total CPU time. Inputs are
synthetic bending tubes (:func:`vhma.synthetic.bending_tube`) in a fixed box cage (the same basis size
throughout), written as an uncompressed ``.npz`` read as ``vhma encode`` reads it. The decode child
writes a PC2 group by group (``vhma decode``'s path) and checks every decoded point of every group
against the source frames, read group by group from a raw ``.npy`` beside the input.

The m sweep holds F fixed, the F sweep holds m fixed; the log-log slopes of time and of the memory
above the baseline are fitted over each sweep. The batch part encodes up to eight corpus sequences
(their first frames, saved as ``.npz``) with ``vhma encode DIR -o OUT/ --jobs 1`` and ``--jobs N``,
compares the outputs byte for byte, and, when dask.distributed is installed, runs the same tasks on a
``LocalCluster`` and compares those bytes too. Without the corpus that part is skipped with a reason.

Results: ``scale.json`` (with the machine and library versions), ``scale.md`` and log-log PNG plots in
``--out``. ``--quick`` runs two small points per sweep and a synthetic batch (for the tests).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import vhma
import vhma.decode  # noqa: F401  (what the children use, loaded before their baseline)
import vhma.io.npz  # noqa: F401
import vhma.io.pointcache  # noqa: F401
from vhma.batch import EncodeTask, run_batch
from vhma.cage.boxes import box_cage
from vhma.encoder.pipeline import DEFAULT_MAX_ERROR
from vhma.errors import UsageError
from vhma.io.corpus import corpus_dir, load_corpus_sequence
from vhma.io.registry import save_frames, save_sequence
from vhma.synthetic import bending_tube, bending_tube_frames

#: points of the m sweep (about; tubes have rings x segments + 2 points) at :data:`FRAMES_AT` frames
SWEEP_POINTS = (1000, 3000, 10000, 30000, 100000, 300000, 1000000)
#: frames of the F sweep at :data:`POINTS_AT` points
SWEEP_FRAMES = (16, 64, 256, 1024, 10000)
FRAMES_AT, POINTS_AT = 64, 2000
QUICK_POINTS, QUICK_FRAMES, QUICK_FRAMES_AT, QUICK_POINTS_AT = (150, 600), (6, 24), 6, 150
#: corpus sequences of the batch part (first :data:`BATCH_FRAMES` frames of each)
BATCH_SEQUENCES = ("lion-poses", "cat-poses", "horse-poses", "chicken-crossing", "cow-elastic-pcow",
                   "dance-pdance", "elephant-lbs", "cesium-man")
BATCH_FRAMES = 400
#: the box cage of the sweeps (every tube frame stays inside it), as ``box_cage(lo, hi, divisions)``
CAGE_BOX = ([-1.0, -0.5, -0.3], [1.0, 0.5, 2.4], 2)


def _log(message: str) -> None:
    print(f"vhma bench scale: {message}", file=sys.stderr, flush=True)


def _tube_size(n_points: int) -> tuple[int, int]:
    """``(rings, segments)`` of the tube of about ``n_points`` points."""
    segments = max(8, int(round(math.sqrt(n_points / 2))))
    return max(4, int(round(n_points / segments))), segments


def _tube(n_points: int, n_frames: int):
    rings, segments = _tube_size(n_points)
    return bending_tube(n_frames=n_frames, rings=rings, segments=segments)


def write_tube(n_points: int, n_frames: int, npz: Path, raw: Path) -> tuple[int, int]:
    """Write the tube of :func:`_tube` frame by frame (never held whole) as an ``.npz`` whose frames
    are stored uncompressed (``np.savez``'s layout) and as a raw ``(F, m, 3)`` float64 ``.npy``;
    ``(points, frames)``."""
    import zipfile

    from numpy.lib import format as npy

    rings, segments = _tube_size(n_points)
    V, faces, frames = bending_tube_frames(n_frames, rings, segments)
    header = {"descr": npy.dtype_to_descr(np.dtype("<f8")), "fortran_order": False,
              "shape": (int(n_frames), int(V.shape[0]), 3)}
    with zipfile.ZipFile(npz, "w", compression=zipfile.ZIP_STORED) as archive, open(raw, "wb") as out:
        npy.write_array_header_2_0(out, header)
        with archive.open("frames.npy", "w", force_zip64=True) as member:
            npy.write_array_header_2_0(member, header)
            for frame in frames:
                data = np.ascontiguousarray(frame, dtype="<f8").tobytes()
                member.write(data)
                out.write(data)
        for name, value in (("reference", V), ("faces", faces), ("fps", np.float64(24.0))):
            with archive.open(f"{name}.npy", "w", force_zip64=True) as member:
                npy.write_array(member, np.asanyarray(value), allow_pickle=False)
    return int(V.shape[0]), int(n_frames)


def _rss_now() -> int:
    """Resident bytes of this process now (``/proc``; the peak so far where that is missing)."""
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        import resource

        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


# ---- the child: one measurement -------------------------------------------------------------------


def _npy_blocks(path: Path, n_points: int, sizes):
    """Frames of a raw (F, m, 3) float64 ``.npy`` read block by block (no mapping: bounded memory)."""
    from numpy.lib import format as npy

    with open(path, "rb") as fh:
        version = npy.read_magic(fh)
        read_header = npy.read_array_header_1_0 if version == (1, 0) else npy.read_array_header_2_0
        shape, _, _ = read_header(fh)
        assert shape[1:] == (n_points, 3)
        for n in sizes:
            yield np.frombuffer(fh.read(n * n_points * 24), dtype="<f8").reshape(n, n_points, 3)


def _child_encode(spec: dict) -> dict:
    baseline = _rss_now()
    t0, c0 = time.perf_counter(), time.process_time()
    # the path itself: the encoder reads it whole, or group by group beyond its memory budget
    report = vhma.encode(spec["input"], spec["output"], max_error=spec["bound"], cage=box_cage(*CAGE_BOX),
                         effort=spec["effort"], frames_per_group=spec["group"], memory=spec.get("memory"),
                         bounded=spec.get("bounded"))
    out = {"seconds": time.perf_counter() - t0, "cpu_seconds": time.process_time() - c0, "baseline": baseline,
           "bytes": report.bytes, "bpvf": report.bpvf, "max_error": report.max_error, "timings": report.timings}
    written = vhma.open(spec["output"], deep=False, cache=False)  # (after the work: what the file says)
    out["memory_bounded"] = written.meta.get("memory_bounded") is not None
    out["frames_per_group"] = written.header.frames_per_group
    return out


def _child_decode(spec: dict) -> dict:
    baseline = _rss_now()
    t0, c0 = time.perf_counter(), time.process_time()
    f = vhma.open(spec["input"], cache=False, memory=spec.get("memory"))
    sizes = [min(f.header.frames_per_group, f.n_frames - g) for g in range(0, f.n_frames, f.header.frames_per_group)]
    sources = _npy_blocks(Path(spec["source"]), f.n_points, sizes)
    worst = [0.0]

    def checked():
        for block in f.iter_frames():  # each group against the source's same frames
            source = next(sources)
            worst[0] = max(worst[0], float(np.sqrt(((block - source) ** 2).sum(axis=2)).max()))
            yield block
            del block, source

    save_frames(f.template(), checked(), f.n_frames, spec["output"])
    return {"seconds": time.perf_counter() - t0, "cpu_seconds": time.process_time() - c0, "baseline": baseline,
            "max_error": worst[0], "bound": f.header.max_error, "within_bound": worst[0] <= f.header.max_error}


def _peak_rss() -> int | None:
    """This process's peak resident bytes since its ``exec`` (``VmHWM``), or None without ``/proc``.

    Not ``ru_maxrss``: Linux carries the high-water mark of the address space a process replaced
    by ``exec`` into it, which for a child started by ``fork``/``vfork`` is its parent's.
    """
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def _child(text: str) -> int:
    spec = json.loads(text)
    out = _child_encode(spec) if spec["kind"] == "encode" else _child_decode(spec)
    out["peak_rss"] = _peak_rss()
    print(json.dumps(out))
    return 0


def run_child(spec: dict, timeout: float | None = None) -> dict:
    """Run one measurement in a child process; its report plus ``peak_rss`` (bytes, from ``wait4``)."""
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        proc = subprocess.Popen([sys.executable, "-m", "vhma.bench.scale", "--child", json.dumps(spec)],
                                stdout=out, stderr=err)
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:  # wait4 itself (not Popen.wait): it returns the child's own resource usage
            pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                break
            if deadline is not None and time.monotonic() > deadline:
                proc.kill()
            time.sleep(0.05)
        proc.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0)
        err.seek(0)
        text, errors = out.read().decode(errors="replace"), err.read().decode(errors="replace")
    peak = usage.ru_maxrss * 1024  # kilobytes on Linux
    if proc.returncode != 0 or not text.strip():
        last = errors.strip().splitlines()[-1:] or [f"exit status {proc.returncode}"]
        return {"error": last[0], "peak_rss": peak}
    record = json.loads(text.strip().splitlines()[-1])
    record["ru_maxrss"] = peak  # at least the parent's resident size at the fork: see _peak_rss
    if record.get("peak_rss") is None:
        record["peak_rss"] = peak
    record["peak_rss_above_baseline"] = max(record["peak_rss"] - record["baseline"], 1)
    record["child_cpu_seconds"] = usage.ru_utime + usage.ru_stime
    return record


# ---- the sweeps -----------------------------------------------------------------------------------


def measure(m: int, F: int, work: Path, bound: str, effort: int, group: int, memory: str | None = None,
            bounded: bool | None = None) -> dict:
    """Encode and decode one tube of about ``m`` points and ``F`` frames, each in its own child
    (``memory``: the budget both are given, None: their default; ``bounded``: the encoder's choice
    of its memory-bounded path, None: by the budget)."""
    npz, raw = work / f"in-{m}-{F}.npz", work / f"in-{m}-{F}.npy"
    points, frames = write_tube(m, F, npz, raw)
    row = {"points": points, "frames": frames}
    vh, pc2 = work / "out.vhma", work / "out.pc2"
    row["encode"] = run_child({"kind": "encode", "input": str(npz), "output": str(vh), "bound": bound,
                               "effort": effort, "group": group, "memory": memory,
                               "bounded": bounded})
    if "error" not in row["encode"]:
        row["decode"] = run_child({"kind": "decode", "input": str(vh), "source": str(raw), "output": str(pc2),
                                   "memory": memory})
    for p in (npz, raw, vh, pc2):
        p.unlink(missing_ok=True)
    return row


def _slope(xs, ys) -> float:
    """Least-squares slope of log y against log x (nan with fewer than two points)."""
    pairs = [(x, y) for x, y in zip(xs, ys) if x > 0 and y is not None and y > 0]
    if len(pairs) < 2:
        return math.nan
    lx, ly = np.log([p[0] for p in pairs]), np.log([p[1] for p in pairs])
    return float(np.polyfit(lx, ly, 1)[0])


def slopes(rows: list[dict], key: str) -> dict:
    """Log-log slopes of time and memory against ``key`` (``points`` or ``frames``) for encode and decode."""
    out = {}
    for kind in ("encode", "decode"):
        ok = [r for r in rows if kind in r and "error" not in r[kind]]
        x = [r[key] for r in ok]
        out[kind] = {"seconds": _slope(x, [r[kind]["seconds"] for r in ok]),
                     "cpu_seconds": _slope(x, [r[kind]["cpu_seconds"] for r in ok]),
                     "peak_rss": _slope(x, [r[kind]["peak_rss"] for r in ok]),
                     "peak_rss_above_baseline": _slope(x, [r[kind]["peak_rss_above_baseline"] for r in ok])}
    return out


def sweep(points, frames, frames_at: int, points_at: int, work: Path, bound: str, effort: int,
          group: int, memory: str | None = None, bounded: bool | None = None) -> dict:
    """The m sweep (at ``frames_at`` frames) and the F sweep (at ``points_at`` points)."""
    done: dict[tuple[int, int], dict] = {}  # a point both sweeps share is measured once

    def point(m: int, F: int, name: str) -> dict:
        if (m, F) not in done:
            done[m, F] = measure(m, F, work, bound, effort, group, memory, bounded)
            _log(f"{name} sweep: {_line(done[m, F])}")
        return done[m, F]

    rows_m = [point(m, frames_at, "m") for m in points]
    rows_f = [point(points_at, F, "F") for F in frames]
    return {"bound": bound, "effort": effort, "frames_per_group": group, "cage": "box, 2 divisions", "memory": memory,
            "bounded": bounded,
            "points": rows_m, "frames": rows_f, "slopes_points": slopes(rows_m, "points"),
            "slopes_frames": slopes(rows_f, "frames")}


def _mb(n: float) -> str:
    return f"{n / 2**20:.0f}"


def _line(row: dict) -> str:
    parts = [f"{row['points']} points x {row['frames']} frames"]
    for kind in ("encode", "decode"):
        r = row.get(kind)
        if r is None:
            continue
        if "error" in r:
            parts.append(f"{kind} failed: {r['error']}")
        else:
            parts.append(f"{kind} {r['seconds']:.2f} s, peak {_mb(r['peak_rss'])} MB")
    return "; ".join(parts)


# ---- the batch ------------------------------------------------------------------------------------


def _batch_inputs(folder: Path, corpus: Path | None, quick: bool,
                  frames: int = BATCH_FRAMES) -> tuple[list[str], str | None]:
    """Write the batch's inputs; their names, or a reason the batch part is skipped."""
    folder.mkdir(parents=True, exist_ok=True)
    names = []
    if quick:
        for i in range(4):
            seq = _tube(150, 6).replace(frames=_tube(150, 6 + i).frames[:6])
            save_sequence(seq, folder / f"tube{i}.npz")
            names.append(f"tube{i}")
        return names, None
    if corpus is None:
        return [], "corpus not found (../shared/corpus or $VHMA_CORPUS): third-party data, not in the repo"
    for name in BATCH_SEQUENCES:
        try:
            seq = load_corpus_sequence(name, corpus_dir=corpus)
        except Exception as exc:  # a missing archive: leave that sequence out, say why
            _log(f"batch: {name} left out ({exc})")
            continue
        save_sequence(seq.replace(frames=seq.frames[:frames]), folder / f"{name}.npz")
        names.append(name)
    return names, None if names else "no corpus sequence of the batch could be read"


def _timed_cli(args: list[str]) -> dict:
    """Wall and CPU seconds (the command and every process under it) of one ``vhma`` run, and the
    machine's load average around it (other users' work shows there)."""
    import resource

    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "vhma.cli", *args, "--json"], check=True, capture_output=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    # the command's own CPU (pool workers are reaped by the pool's server, not counted here) and its
    # tasks' CPU as they report it
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    tasks = sum(f.get("cpu_seconds", 0.0) for f in json.loads(done.stdout)["files"])
    return {"seconds": wall, "command_cpu_seconds": cpu, "cpu_seconds": tasks, "load_before": load0,
            "load_after": os.getloadavg()[0]}


def batch(work: Path, corpus: Path | None, jobs: int, effort: int, quick: bool,
          frames: int = BATCH_FRAMES) -> dict:
    """``--jobs 1`` against ``--jobs N`` (and a dask LocalCluster) on the same inputs: times and bytes."""
    inputs = work / "batch-in"
    names, reason = _batch_inputs(inputs, corpus, quick, frames)
    if reason:
        return {"skipped": reason}
    outs = {}
    runs: dict[int, dict] = {}
    common = ["--effort", str(effort)]
    cage = None
    if quick:  # a given cage: the quick batch measures the pool, not the cage generator
        cage = work / "batch-cage.obj"
        box_cage(*CAGE_BOX).save(cage)
        common += ["--cage", str(cage)]
    for n in (1, jobs):
        out = work / f"batch-out-{n}"
        out.mkdir()
        runs[n] = _timed_cli(["encode", str(inputs), "-o", str(out), "--jobs", str(n), *common])
        outs[n] = {p.name: p.read_bytes() for p in sorted(out.iterdir())}
        _log(f"batch: {len(names)} files with --jobs {n}: {runs[n]['seconds']:.1f} s, "
             f"tasks' CPU {runs[n]['cpu_seconds']:.1f} s, load average {runs[n]['load_before']:.1f}")
    result = {"files": names, "frames_each": frames if not quick else 6, "effort": effort,
              "jobs": jobs, "seconds_jobs_1": runs[1]["seconds"], "seconds_jobs_n": runs[jobs]["seconds"],
              "runs": {str(k): v for k, v in runs.items()}, "cpu_count": os.cpu_count(),
              "speedup": runs[1]["seconds"] / runs[jobs]["seconds"], "identical": outs[1] == outs[jobs],
              "bytes": sum(len(b) for b in outs[1].values())}
    try:
        import distributed
    except ImportError:
        result["dask"] = "skipped: dask.distributed not installed (pip install 'vhma[batch]')"
        return result
    out = work / "batch-out-dask"
    out.mkdir()
    options = {"max_error": DEFAULT_MAX_ERROR, "effort": effort, **({"cage": str(cage)} if cage else {})}
    tasks = [EncodeTask(str(inputs / f"{n}.npz"), str(out / f"{n}.vhma"), {}, options) for n in names]
    t0 = time.perf_counter()
    with distributed.LocalCluster(n_workers=jobs, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as client:
        t1 = time.perf_counter()
        report = run_batch(tasks, scheduler=client)
        t2 = time.perf_counter()
    dask_bytes = {p.name: p.read_bytes() for p in sorted(out.iterdir())}
    result["dask"] = {"workers": jobs, "seconds": t2 - t1, "cluster_start_seconds": t1 - t0,
                      "failed": len(report.failed), "identical": dask_bytes == outs[1]}
    _log(f"batch: LocalCluster of {jobs} workers: {t2 - t1:.1f} s, same bytes: {dask_bytes == outs[1]}")
    return result


# ---- output ---------------------------------------------------------------------------------------


def plot(result: dict, out_dir: Path) -> list[str]:
    """Log-log plots (PNG) of peak memory and time against m and F; the paths written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    for key, label in (("points", "points m"), ("frames", "frames F")):
        rows = result[key]
        fig, axes = plt.subplots(1, 2, figsize=(10, 4))
        for kind, style in (("encode", "o-"), ("decode", "s-")):
            ok = [r for r in rows if kind in r and "error" not in r[kind]]
            if not ok:
                continue
            x = [r[key] for r in ok]
            axes[0].loglog(x, [r[kind]["peak_rss"] / 2**20 for r in ok], style, label=f"{kind} peak")
            axes[0].loglog(x, [r[kind]["peak_rss_above_baseline"] / 2**20 for r in ok], style, alpha=0.5,
                           label=f"{kind} above baseline")
            axes[1].loglog(x, [r[kind]["seconds"] for r in ok], style, label=f"{kind} wall")
            axes[1].loglog(x, [r[kind]["cpu_seconds"] for r in ok], style, alpha=0.5, label=f"{kind} CPU")
        axes[0].set_ylabel("resident memory (MiB)")
        axes[1].set_ylabel("seconds")
        for ax in axes:
            ax.set_xlabel(label)
            ax.legend(fontsize=7)
        s = result["slopes_" + key]
        fig.suptitle(f"against {label}: encode slopes time {s['encode']['seconds']:.2f}, memory "
                     f"{s['encode']['peak_rss_above_baseline']:.2f}; decode time {s['decode']['seconds']:.2f}, "
                     f"memory {s['decode']['peak_rss_above_baseline']:.2f}", fontsize=9)
        fig.tight_layout()
        path = out_dir / f"scale-vs-{key}.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        written.append(str(path))
    return written


def markdown(result: dict) -> str:
    """One table row per sweep point, then the slopes and the batch."""
    lines = ["| m | F | encode s | encode CPU s | encode peak MiB | above baseline | decode s | decode peak MiB "
             "| above baseline | bound met | encoder | frames per group |", "|" + "---|" * 12]
    for key in ("points", "frames"):
        for r in result["sweep"][key]:
            e, d = r.get("encode", {}), r.get("decode", {})
            if "error" in e or "error" in d or not d:
                lines.append(f"| {r['points']} | {r['frames']} | failed: {e.get('error') or d.get('error')} |"
                             + " |" * 9)
                continue
            lines.append(f"| {r['points']} | {r['frames']} | {e['seconds']:.2f} | {e['cpu_seconds']:.2f} | "
                         f"{_mb(e['peak_rss'])} | {_mb(e['peak_rss_above_baseline'])} | {d['seconds']:.2f} | "
                         f"{_mb(d['peak_rss'])} | {_mb(d['peak_rss_above_baseline'])} | "
                         f"{'yes' if d['within_bound'] else 'NO'} | "
                         f"{'bounded' if e.get('memory_bounded') else 'in memory'} | {e.get('frames_per_group', '')} |")
    if len(lines) == 2:  # no sweep (--no-sweep)
        lines = []
    lines.append("")
    for key, name in (("points", "m"), ("frames", "F")):
        if not result["sweep"][key]:
            continue
        s = result["sweep"]["slopes_" + key]
        e, d = s["encode"], s["decode"]
        lines.append(f"log-log slopes against {name}: encode time {e['seconds']:.2f}, memory above baseline "
                     f"{e['peak_rss_above_baseline']:.2f}; decode time {d['seconds']:.2f}, memory above baseline "
                     f"{d['peak_rss_above_baseline']:.2f}")
    b = result.get("batch", {})
    if "skipped" in b:
        lines.append(f"batch: skipped ({b['skipped']})")
    elif b:
        r1, rn = b["runs"]["1"], b["runs"][str(b["jobs"])]
        lines.append(f"batch of {len(b['files'])} files: --jobs 1 {b['seconds_jobs_1']:.1f} s (tasks' CPU "
                     f"{r1['cpu_seconds']:.1f} s, load average {r1['load_before']:.1f}), --jobs {b['jobs']} "
                     f"{b['seconds_jobs_n']:.1f} s (tasks' CPU {rn['cpu_seconds']:.1f} s, load average "
                     f"{rn['load_before']:.1f}): {b['speedup']:.2f}x on {b['cpu_count']} cores, identical bytes: "
                     f"{'yes' if b['identical'] else 'NO'}")
        d = b.get("dask")
        if isinstance(d, dict):
            lines.append(f"dask LocalCluster ({d['workers']} workers): {d['seconds']:.1f} s, identical bytes: "
                         f"{'yes' if d['identical'] else 'NO'}")
        elif d:
            lines.append(f"dask: {d}")
    return "\n".join(lines)


def _sizes(text: str | None, default) -> tuple[int, ...]:
    if text is None:
        return tuple(default)
    try:
        values = tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise UsageError(f"expected comma-separated whole numbers, got {text!r}") from None
    if not values or min(values) < 1:
        raise UsageError(f"expected comma-separated positive whole numbers, got {text!r}")
    return values


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--points", metavar="M,M,...", help=f"points of the m sweep (default "
                        f"{','.join(map(str, SWEEP_POINTS))}, at --frames-at frames)")
    parser.add_argument("--frames", metavar="F,F,...", help=f"frames of the F sweep (default "
                        f"{','.join(map(str, SWEEP_FRAMES))}, at --points-at points)")
    parser.add_argument("--frames-at", type=int, default=None, help=f"frames of the m sweep (default {FRAMES_AT})")
    parser.add_argument("--points-at", type=int, default=None, help=f"points of the F sweep (default {POINTS_AT})")
    parser.add_argument("--bound", default="0.02%", help="error bound of the sweeps (default 0.02%%, the encoder's)")
    parser.add_argument("--effort", type=int, default=1, help="encoder effort of the sweeps and batch (default 1)")
    parser.add_argument("--group", type=int, default=32, help="frames per group (default 32)")
    parser.add_argument("--memory", metavar="SIZE", default=None,
                        help="memory budget of the sweeps' encoder and decoder (e.g. 4G; default theirs)")
    parser.add_argument("--bounded", action="store_true",
                        help="the encoder's memory-bounded path at every sweep point (default: where the budget "
                             "requires it)")
    parser.add_argument("--jobs", type=int, default=2, help="processes of the batch part (default 2)")
    parser.add_argument("--batch-frames", type=int, default=BATCH_FRAMES, metavar="F",
                        help=f"first frames of each corpus sequence in the batch part (default {BATCH_FRAMES})")
    parser.add_argument("--no-batch", action="store_true", help="skip the --jobs part")
    parser.add_argument("--no-sweep", action="store_true", help="skip the m and F sweeps")
    parser.add_argument("--corpus", metavar="DIR", help="corpus folder (default: ../shared/corpus)")
    parser.add_argument("--quick", action="store_true", help="two small points per sweep, a synthetic batch")
    parser.add_argument("--out", default="bench_results/scale", help="output folder (JSON, markdown, PNG)")


def run(args: argparse.Namespace) -> int:
    from vhma.bench.rd import library_versions, machine_info

    if not 1 <= args.effort <= 9:
        raise UsageError(f"--effort must be within 1..9, got {args.effort}")
    if args.jobs < 1 or args.group < 1:
        raise UsageError("--jobs and --group must be positive")
    if args.quick:
        points, frames = _sizes(args.points, QUICK_POINTS), _sizes(args.frames, QUICK_FRAMES)
        frames_at, points_at = args.frames_at or QUICK_FRAMES_AT, args.points_at or QUICK_POINTS_AT
    else:
        points, frames = _sizes(args.points, SWEEP_POINTS), _sizes(args.frames, SWEEP_FRAMES)
        frames_at, points_at = args.frames_at or FRAMES_AT, args.points_at or POINTS_AT
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    result: dict = {"machine": machine_info(), "versions": library_versions()}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        if not args.no_sweep:
            result["sweep"] = sweep(points, frames, frames_at, points_at, work, args.bound, args.effort, args.group,
                                    args.memory, True if args.bounded else None)
            (out / "scale.json").write_text(json.dumps(result, indent=1, default=str))
        if not args.no_batch:
            corpus = Path(args.corpus) if args.corpus else corpus_dir()
            result["batch"] = batch(work, corpus, args.jobs, args.effort, args.quick, args.batch_frames)
    if "sweep" in result:
        result["plots"] = plot(result["sweep"], out)
    else:
        result["sweep"] = {"points": [], "frames": [], "slopes_points": slopes([], "points"),
                           "slopes_frames": slopes([], "frames")}
    (out / "scale.json").write_text(json.dumps(result, indent=1, default=str, allow_nan=True))
    table = markdown(result)
    (out / "scale.md").write_text(table + "\n")
    print(table)
    rows = result["sweep"]["points"] + result["sweep"]["frames"]
    ok = all("error" not in r.get("encode", {}) and r.get("decode", {}).get("within_bound", False) for r in rows)
    b = result.get("batch", {})
    ok = ok and b.get("identical", True) and (not isinstance(b.get("dask"), dict) or b["dask"]["identical"])
    return 0 if ok else 1


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--child":
        sys.exit(_child(sys.argv[2]))
    sys.exit("usage: vhma bench scale [--quick] (the --child form is internal)")
