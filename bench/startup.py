"""``vhma bench startup``: how quickly the command answers: CPU and wall time of ``import vhma``,
``vhma --help``, ``vhma info`` and ``vhma decode`` on every test vector, and time to first frame and
to all frames for given files (corpus encodes, say): with the caches as they are, with an empty basis
cache (the first decode of a file: the basis is evaluated) and with nothing cached (the first run on a
machine: the OpenCL kernels are compiled too).

Every figure is a fresh process, timed from outside: CPU seconds are the child's user + system time
(its own children included, as the Draco sandbox's), the steadier figure on a shared machine; wall
seconds are reported beside them. Each command runs ``--repeat`` times and the median is kept.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from vhma.bench.basis import machine_info
from vhma.cli.main import OPENBLAS_THREAD_TIMEOUT
from vhma.cli.output import print_json

VECTORS = Path(__file__).resolve().parent.parent / "format_spec" / "vectors"

#: time to first frame and to all frames, measured inside one process (printed as JSON)
_FRAMES_SCRIPT = """
import json, sys, time
t0 = time.process_time(); w0 = time.perf_counter()
import vhma
f = vhma.open(sys.argv[1])
f.frame(0)
t1 = time.process_time(); w1 = time.perf_counter()
f.frames()
t2 = time.process_time(); w2 = time.perf_counter()
print(json.dumps({"first_frame_cpu": t1 - t0, "first_frame_wall": w1 - w0, "all_frames_cpu": t2 - t1,
                  "all_frames_wall": w2 - w1, "frames": f.n_frames, "points": f.n_points,
                  "backend": vhma.backend()}))
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--files", nargs="*", default=[], metavar="FILE.vhma",
                        help="also time first frame and all frames of these files")
    parser.add_argument("--vectors", type=Path, default=VECTORS, help="folder of test vectors")
    parser.add_argument("--repeat", type=int, default=3, help="runs per command (the median is kept)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def _timed(argv: list[str], env: dict) -> tuple[float, float, str]:
    """``(CPU seconds, wall seconds, stdout)`` of one fresh process."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    w = time.perf_counter()
    proc = subprocess.run(argv, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - w
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)} failed: {proc.stderr.strip()[-400:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return cpu, wall, proc.stdout


def _median(argv: list[str], env: dict, repeat: int) -> dict:
    runs = [_timed(argv, env) for _ in range(max(1, repeat))]
    return {"cpu_s": statistics.median(r[0] for r in runs), "wall_s": statistics.median(r[1] for r in runs),
            "command": " ".join(Path(a).name if os.sep in a else a for a in argv)}


def _kernel_cache() -> Path | None:
    """This machine's folder of compiled OpenCL kernels, after one run has filled it (None without
    pyopencl or a cache)."""
    try:
        from vhma.basis.kernel_cache import cache_dir
    except ImportError:
        return None
    folder = cache_dir()
    if folder is None:
        return None
    subprocess.run([sys.executable, "-c", "from vhma.basis.backend import backend; backend()"],
                   capture_output=True, check=False)
    return folder if folder.is_dir() else None


def measure(vectors: Path, files: list[str], repeat: int) -> dict:
    """Every start-up figure, as a JSON-serialisable dict."""
    env = dict(os.environ)
    py, vhma_cmd = sys.executable, [sys.executable, "-m", "vhma.cli"]
    rows = {"import vhma": _median([py, "-c", "import vhma"], env, repeat),
            "vhma --help": _median([*vhma_cmd, "--help"], env, repeat)}
    with tempfile.TemporaryDirectory() as tmp:
        for vector in sorted(vectors.glob("*.vhma")):
            rows[f"info {vector.stem}"] = _median([*vhma_cmd, "info", str(vector)], env, repeat)
            rows[f"decode {vector.stem}"] = _median(
                [*vhma_cmd, "decode", str(vector), "-o", str(Path(tmp) / "out.npz")], env, repeat)
    # the library as a script calls it, with the environment given (OpenBLAS's defaults unless set),
    # and with the OpenBLAS setting the ``vhma`` command makes for its own process
    given = dict(env)
    if sys.modules["vhma.cli.main"].openblas_timeout_set_by_command:  # run by the command: not its setting
        given.pop("OPENBLAS_THREAD_TIMEOUT", None)
    command_env = {"OPENBLAS_THREAD_TIMEOUT": OPENBLAS_THREAD_TIMEOUT, **given}
    # then the first decode of a file, with an empty basis cache (every run its own): on a machine that
    # has run vhma before (its compiled OpenCL kernels kept), and on one that has not (nothing cached)
    settings = {"environment as given": given, "as the vhma command sets OpenBLAS": command_env,
                "as the command sets OpenBLAS, no basis cache yet": "kernels",
                "as the command sets OpenBLAS, nothing cached yet": "empty"}
    kernels = _kernel_cache()
    frames = {}
    for path in files:
        for setting, setting_env in settings.items():
            runs = []
            for _ in range(max(1, repeat)):
                with tempfile.TemporaryDirectory() as cache:
                    used_env = setting_env
                    if isinstance(setting_env, str):
                        used_env = {**command_env, "VHMA_CACHE_DIR": cache}
                        if setting_env == "kernels" and kernels is not None:
                            shutil.copytree(kernels, Path(cache) / kernels.name)
                        else:  # PoCL's own cache of compiled kernels empty too
                            used_env["POCL_CACHE_DIR"] = str(Path(cache) / "pocl")
                    out = _timed([py, "-c", _FRAMES_SCRIPT, path], used_env)[2]
                runs.append(json.loads(out.strip().splitlines()[-1]))
            med = {k: statistics.median(r[k] for r in runs) for k in runs[0] if isinstance(runs[0][k], float)}
            med.update({k: runs[0][k] for k in ("frames", "points", "backend")})
            # wall time is the figure a viewer waits for; CPU time the steadier one on a shared machine
            med["frames_per_second_after_first"] = med["frames"] / max(med["all_frames_wall"], 1e-9)
            med["frames_per_cpu_second_after_first"] = med["frames"] / max(med["all_frames_cpu"], 1e-9)
            med["setting"] = setting
            med["openblas_thread_timeout"] = used_env.get("OPENBLAS_THREAD_TIMEOUT")
            frames[f"{Path(path).name}, {setting}"] = med
        with tempfile.TemporaryDirectory() as tmp:
            rows[f"decode {Path(path).name} --frames 0:1"] = _median(
                [*vhma_cmd, "decode", path, "--frames", "0:1", "-o", str(Path(tmp) / "first.npz"), "-y"], env, repeat)
    return {"machine": machine_info(), "repeat": repeat, "commands": rows, "files": frames,
            "environment": {k: v for k, v in os.environ.items() if k.startswith("VHMA_")}}


def run(args: argparse.Namespace) -> int:
    result = measure(args.vectors, args.files, args.repeat)
    if args.json:
        print_json("bench startup", result)
        return 0
    print(f"## vhma bench startup (median of {result['repeat']} fresh processes; CPU = user + system, "
          "children included)\n")
    print("| command | CPU s | wall s |")
    print("|---|---:|---:|")
    for name, row in result["commands"].items():
        print(f"| {name} | {row['cpu_s']:.3f} | {row['wall_s']:.3f} |")
    if result["files"]:
        print("\n| file | frames x points | backend | first frame CPU s (wall) | all frames CPU s (wall) | "
              "frames/s after the first (per CPU s) |")
        print("|---|---|---|---:|---:|---:|")
        for name, r in result["files"].items():
            print(f"| {name} | {r['frames']} x {r['points']} | {r['backend']} | {r['first_frame_cpu']:.3f} "
                  f"({r['first_frame_wall']:.3f}) | {r['all_frames_cpu']:.3f} ({r['all_frames_wall']:.3f}) | "
                  f"{r['frames_per_second_after_first']:.0f} ({r['frames_per_cpu_second_after_first']:.0f}) |")
    m = result["machine"]
    print(f"\nmachine: {json.dumps(m, sort_keys=True)}")
    return 0
