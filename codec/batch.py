"""Batch encoding: many animations through a process pool or a dask.distributed cluster.

A batch is a list of :class:`EncodeTask` (an input path, an output path and the encoder's options,
plain data only). :func:`encode_task` is pure: it reads the input, encodes it and returns the file's
bytes in a :class:`TaskResult`; it writes nothing, so any engine can run it (a local process pool, a
dask cluster) and nothing unpicklable crosses processes. The parent writes each output atomically
(:mod:`vhma.io.atomic`) as its bytes arrive: a batch killed outright leaves every finished file
complete and no partial file under an output name, and a re-run with ``skip_existing`` redoes only
the missing ones.

Every task runs with one BLAS thread (threadpoolctl), whatever the engine: the bytes of a file then
do not depend on how many files run at once, nor on the machine's core count. Pool workers run on
one thread altogether (BLAS, OpenMP and the CPU OpenCL device's threads), so N workers use N cores;
``jobs=1`` runs in the calling process with the OpenCL device's own threads. On a dask cluster the
same limits are set in every worker process before the tasks are sent (``Client.run``). On a dask cluster,
start workers with one thread each (``dask worker ADDRESS --nthreads 1 --nworkers N``): the BLAS
limit is per process, so tasks running side by side in threads of one worker would share it.

Running on a real cluster::

    dask scheduler                                   # on one machine: prints tcp://HOST:8786
    dask worker tcp://HOST:8786 --nthreads 1 --nworkers 8   # on each worker machine (vhma installed)
    vhma encode /shared/anims/ -o /shared/out/ --scheduler tcp://HOST:8786 --skip-existing

Inputs and outputs must be reachable under the same paths from the workers and the submitting
machine (a shared file system); the bytes come back to the submitting process, which writes them.
"""

from __future__ import annotations

import glob
import os
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

from vhma.encoder.pipeline import DEFAULT_MAX_ERROR, encode_bytes
from vhma.errors import UnsupportedFeatureError, UsageError, VhmaError
from vhma.geometry import bounding_box_diagonal
from vhma.io.atomic import atomic_write
from vhma.io.registry import formats, load_sequence

__all__ = [
    "EncodeTask",
    "TaskResult",
    "BatchReport",
    "coarse_bound_warning",
    "encode_task",
    "expand_inputs",
    "output_names",
    "portable_metadata",
    "run_batch",
    "ANONYMOUS_METADATA",
    "BATCH_BLAS_THREADS",
]

#: BLAS threads per task (the bytes of a file depend on it; one keeps them independent of the engine)
BATCH_BLAS_THREADS = 1
#: metadata keys ``no_meta`` keeps (nothing that names the source, its clips or parts)
ANONYMOUS_METADATA = ("duration", "start_time", "up_axis", "frame_times")
#: a bound above this fraction of the bounding-box diagonal is reported as coarse
COARSE_BOUND_FRACTION = 0.05


@dataclass(frozen=True)
class EncodeTask:
    """One file of a batch: plain, picklable data.

    Attributes
    ----------
    input : str
        The animation's path (any readable sequence format).
    output : str
        Where the parent writes the ``.vhma`` (the task itself writes nothing).
    load_options : dict
        Keyword arguments of :func:`vhma.load_sequence` (``format``, ``fps`` ...).
    encode_options : dict
        Keyword arguments of :func:`vhma.encoder.pipeline.encode_bytes` (``max_error``, ``cage`` as a
        path, ``cage_faces``, ``effort`` ...).
    no_meta : bool
        Store no names of the source in the file's metadata.
    """

    input: str
    output: str
    load_options: dict = field(default_factory=dict)
    encode_options: dict = field(default_factory=dict)
    no_meta: bool = False


@dataclass(frozen=True)
class TaskResult:
    """What a task returns: the file's bytes and its report, or the error that stopped it.

    Attributes
    ----------
    input, output : str
        As in the task.
    data : bytes
        The ``.vhma`` file (empty on error).
    report : dict
        :meth:`EncodeReport.to_dict` (``path`` set to ``output``); empty on error.
    warnings : tuple of str
        One line each (a coarse bound ...).
    error : str
        The error's one line (empty on success).
    exit_code : int
        The error class's exit code (0 on success).
    """

    input: str
    output: str
    data: bytes = b""
    report: dict = field(default_factory=dict)
    warnings: tuple[str, ...] = ()
    error: str = ""
    exit_code: int = 0


@dataclass
class BatchReport:
    """What :func:`run_batch` did, in task order.

    Attributes
    ----------
    results : list of TaskResult
        The tasks that ran (their ``data`` emptied once written).
    skipped : list of str
        Outputs that existed and were left alone (``skip_existing``).
    """

    results: list[TaskResult] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)

    @property
    def failed(self) -> list[TaskResult]:
        """The results that carry an error."""
        return [r for r in self.results if r.error]

    def to_dict(self) -> dict:
        """JSON-ready summary (no bytes)."""
        return {
            "files": [{"input": r.input, "output": r.output, **({"error": r.error} if r.error else r.report),
                       **({"warnings": list(r.warnings)} if r.warnings else {})} for r in self.results],
            "skipped": list(self.skipped),
            "encoded": len(self.results) - len(self.failed),
            "failed": len(self.failed),
        }


def portable_metadata(seq, anonymous: bool):
    """``seq`` with no folder names in its metadata; with ``anonymous`` nothing that names the source.

    Parameters
    ----------
    seq : Sequence
        The loaded animation.
    anonymous : bool
        Keep only :data:`ANONYMOUS_METADATA` keys.

    Returns
    -------
    Sequence
    """
    meta = {}
    for key, value in seq.metadata.items():
        if anonymous and key not in ANONYMOUS_METADATA:
            continue
        if key.endswith("source") and isinstance(value, str) and value not in ("", "none"):
            value = Path(value).name
        meta[key] = value
    return seq.replace(metadata=meta)


def coarse_bound_warning(max_error, diagonal: float) -> str | None:
    """The warning for a bound above :data:`COARSE_BOUND_FRACTION` of the diagonal, else None.

    Parameters
    ----------
    max_error : float or str or None
        The bound as given (``0.001`` or ``"0.02%"``).
    diagonal : float
        The frames' bounding-box diagonal.

    Returns
    -------
    str or None
    """
    if max_error is None:
        return None
    text = str(max_error).strip()
    value = float(text[:-1]) / 100.0 * diagonal if text.endswith("%") else float(text)
    if diagonal > 0 and value > COARSE_BOUND_FRACTION * diagonal:
        return (f"--max-error {text} is {100.0 * value / diagonal:.3g}% of the bounding-box diagonal "
                f"({diagonal:.4g}); points may move that far (give a percentage such as 0.02% for a relative bound)")
    return None


def _blas_limit():
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - a declared dependency
        import contextlib

        return contextlib.nullcontext()
    return threadpool_limits(BATCH_BLAS_THREADS, user_api="blas")


def encode_task(task: EncodeTask) -> TaskResult:
    """Encode one task's input to bytes (pure: reads the input, writes nothing).

    Parameters
    ----------
    task : EncodeTask

    Returns
    -------
    TaskResult
        The bytes and report, or the :class:`~vhma.errors.VhmaError` that stopped it as one line
        (other exceptions are bugs and propagate).
    """

    cpu0 = time.process_time()
    try:
        options = dict(task.load_options)
        seq = load_sequence(task.input, **options)
        seq = portable_metadata(seq, task.no_meta)
        encode_options = dict(task.encode_options)
        max_error = encode_options.pop("max_error", None)
        warnings = []
        if max_error is not None and encode_options.get("residuals", True):
            note = coarse_bound_warning(max_error, bounding_box_diagonal(seq.frames))
            if note:
                warnings.append(note)
        with _blas_limit():
            data, report = encode_bytes(seq, max_error if max_error is not None else DEFAULT_MAX_ERROR,
                                        progress=False, **encode_options)
    except VhmaError as exc:
        return TaskResult(task.input, task.output, error=str(exc), exit_code=exc.exit_code)
    report.path = task.output
    summary = report.to_dict()
    summary.pop("timings", None)
    summary["cpu_seconds"] = time.process_time() - cpu0  # the task's process runs one task at a time
    return TaskResult(task.input, task.output, data=data, report=summary, warnings=tuple(warnings))


# ---- inputs and outputs ---------------------------------------------------------------------------


def _readable_extensions() -> tuple[str, ...]:
    return tuple(sorted({e for f in formats().values() if f.reader is not None for e in f.extensions
                         if e != "/" and e != ".vhma"}, key=len, reverse=True))


def _stem(path: Path, extensions: tuple[str, ...]) -> str:
    """The file name without its format's extension (``walk.tar.xz`` -> ``walk``)."""
    name = path.name.rstrip("/")
    lower = name.lower()
    for ext in extensions:
        if lower.endswith(ext) and len(name) > len(ext):
            return name[: -len(ext)]
    return path.stem or name


def expand_inputs(items: Iterable[str]) -> list[str]:
    """The animations a batch names: files as given, folders and glob patterns expanded.

    A folder stands for the animation files in it (not recursive, hidden files left out); a folder
    holding OBJ files and no other animation is one animation (OBJ frames), as for a single encode.
    A glob pattern stands for every path it matches, sorted.

    Parameters
    ----------
    items : iterable of str
        Paths, folders and patterns.

    Returns
    -------
    list of str
        Input paths, duplicates dropped, in the order given.

    Raises
    ------
    UsageError
        A path that does not exist, a pattern that matches nothing, or a folder with no animation.
    """
    extensions = _readable_extensions()
    out: list[str] = []
    for item in items:
        if any(ch in item for ch in "*?[") and not os.path.exists(item):
            matches = sorted(glob.glob(item))
            if not matches:
                raise UsageError(f"{item}: the pattern matches no file")
            out += matches
            continue
        path = Path(item)
        if path.is_dir():
            entries = sorted(p for p in path.iterdir() if not p.name.startswith("."))
            anims = [str(p) for p in entries if p.is_file() and p.name.lower().endswith(extensions)
                     and not p.name.lower().endswith(".obj")]
            if anims:
                out += anims
            elif any(p.name.lower().endswith(".obj") for p in entries):
                out.append(str(path))
            else:
                raise UsageError(f"{item}: the folder holds no animation file")
        elif path.exists():
            out.append(str(path))
        else:
            raise UsageError(f"input not found: {item}")
    return list(dict.fromkeys(out))


def output_names(inputs: list[str], folder: str | os.PathLike) -> list[Path]:
    """``FOLDER/STEM.vhma`` for each input; two inputs with the same stem are refused.

    Raises
    ------
    UsageError
        Two inputs would write the same output.
    """
    extensions = _readable_extensions()
    outputs = [Path(folder) / f"{_stem(Path(i), extensions)}.vhma" for i in inputs]
    seen: dict[Path, str] = {}
    for inp, out in zip(inputs, outputs):
        if out in seen:
            raise UsageError(f"{seen[out]} and {inp} would both write {out}; encode them into different folders")
        seen[out] = inp
    return outputs


# ---- running a batch ------------------------------------------------------------------------------


def _write(result: TaskResult) -> TaskResult:
    """Write a finished task's bytes atomically; the result without its bytes."""
    if not result.error:
        with atomic_write(result.output) as fh:
            fh.write(result.data)
    return TaskResult(result.input, result.output, report=result.report, warnings=result.warnings,
                      error=result.error, exit_code=result.exit_code)


#: thread counts a pool worker sets to one unless given (PoCL's CPU device: newer and older names)
WORKER_THREAD_VARIABLES = ("POCL_CPU_MAX_CU_NUM", "POCL_MAX_PTHREAD_COUNT", "OMP_NUM_THREADS")
#: seconds between a pool worker's checks that the batch that started it is still alive
PARENT_CHECK_SECONDS = 0.5


def _worker_init(parent: int) -> None:
    """A pool worker: one thread for its whole life (BLAS and OpenMP pools, and the CPU OpenCL
    device's, set before its first use; the task's own BLAS limit then changes nothing), and an end
    when the batch's process ends (killed outright, nothing would take its results)."""
    import threading

    threading.Thread(target=_watch_parent, args=(parent,), daemon=True, name="vhma-batch-parent").start()
    _one_thread()


def _one_thread() -> None:
    """This process on one thread: BLAS and OpenMP pools now, the CPU OpenCL device's on first use."""
    for name in WORKER_THREAD_VARIABLES:
        os.environ.setdefault(name, "1")
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover
        return
    threadpool_limits(BATCH_BLAS_THREADS)


def _watch_parent(parent: int) -> None:
    while True:
        time.sleep(PARENT_CHECK_SECONDS)
        try:
            os.kill(parent, 0)
        except ProcessLookupError:
            os._exit(1)
        except PermissionError:  # the pid now belongs to someone else's process: ours is gone
            os._exit(1)


def _input_bytes(task: EncodeTask) -> int:
    """The input's size on disk (a folder's files summed; 0 where it cannot be read)."""
    path = Path(task.input)
    try:
        if path.is_dir():
            return sum(p.stat().st_size for p in path.iterdir() if p.is_file())
        return path.stat().st_size
    except OSError:
        return 0


def _pool_results(tasks: list[EncodeTask], jobs: int):
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    # forkserver: workers start from a clean process that has imported the encoder, not from a parent
    # whose BLAS threads are running
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(["vhma.batch", "vhma.encoder.pipeline"])
    with ProcessPoolExecutor(max_workers=jobs, mp_context=context, initializer=_worker_init,
                             initargs=(os.getpid(),)) as pool:
        # the largest inputs first (their size stands for their work): the last file to finish is then
        # a small one, so no worker idles long at the end of the batch
        futures = [pool.submit(encode_task, t) for t in sorted(tasks, key=_input_bytes, reverse=True)]
        try:
            for future in as_completed(futures):
                yield future.result()
        except BaseException:
            for future in futures:
                future.cancel()
            raise


def _dask_results(tasks: list[EncodeTask], scheduler):
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise UnsupportedFeatureError(
            "--scheduler needs dask.distributed: pip install 'vhma[batch]'") from None
    own = not hasattr(scheduler, "submit")
    client = Client(scheduler) if own else scheduler
    try:
        client.run(_one_thread)  # as pool workers: one core per worker process
        futures = client.map(encode_task, tasks, pure=False)
        for future in as_completed(futures):
            yield future.result()
            future.release()
    finally:
        if own:
            client.close()


def run_batch(
    tasks: Iterable[EncodeTask],
    jobs: int = 1,
    scheduler=None,
    skip_existing: bool = False,
    on_result: Callable[[TaskResult], None] | None = None,
) -> BatchReport:
    """Run a batch and write each output atomically as it finishes.

    Parameters
    ----------
    tasks : iterable of EncodeTask
        The files to encode (outputs distinct).
    jobs : int
        Processes of the local pool (1: in this process, one after the other).
    scheduler : str or distributed.Client, optional
        A dask.distributed scheduler address (or a client) to run the tasks on instead.
    skip_existing : bool
        Leave tasks whose output exists alone (re-running a batch redoes only the missing ones).
    on_result : callable, optional
        Called with each result once its file is written (or its error known), in finishing order.

    Returns
    -------
    BatchReport
        Results in task order. The bytes of every file do not depend on ``jobs`` or the engine.
    """
    tasks = list(tasks)
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise UsageError(f"jobs must be a positive whole number, got {jobs!r}")
    report = BatchReport()
    todo = []
    for task in tasks:
        if skip_existing and os.path.lexists(task.output):
            report.skipped.append(task.output)
        else:
            todo.append(task)
    if scheduler is not None:
        stream = _dask_results(todo, scheduler)
    elif jobs == 1 or len(todo) <= 1:
        stream = (encode_task(t) for t in todo)
    else:
        stream = _pool_results(todo, min(jobs, len(todo)))
    done: dict[str, TaskResult] = {}
    for result in stream:
        written = _write(result)
        done[written.output] = written
        if on_result is not None:
            on_result(written)
    report.results = [done[t.output] for t in todo if t.output in done]
    return report
