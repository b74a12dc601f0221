"""Decoding untrusted Draco payloads with bounded memory and time.

Draco (C++, through DracoPy) trusts the counts inside its bitstream: a small hostile payload can
make it allocate gigabytes and run for many seconds before failing. So the ``REFS`` decoder

1. checks the Draco header itself (:func:`check_header`): signature, bitstream version, geometry type
   and method against the ``REFS`` method byte, no metadata, and for the order-preserving
   (sequential) encodings the point count and face count against ``HEAD`` and the payload size;
2. runs ``DracoPy.decode`` in a forked child (:func:`decode`) whose data segment and CPU time are
   capped by ``resource`` limits and whose wall time the parent enforces; a crash, a limit or a
   timeout in the child is a :class:`~vhma.errors.CorruptDataError`, never a dead or stuck caller.

``VHMA_DRACO_SANDBOX=0`` decodes in-process (after the header checks) where ``fork`` is unavailable or
unwanted.
"""

from __future__ import annotations

import os
import select
import signal
import struct
import time
import warnings
from dataclasses import dataclass

import numpy as np

from vhma.errors import CorruptDataError

__all__ = ["DracoHeader", "check_header", "decode"]

DRACO_SIGNATURE = b"DRACO"
POINT_CLOUD, TRIANGULAR_MESH = 0, 1
SEQUENTIAL, EDGEBREAKER = 0, 1
#: bitstream versions this decoder has been checked against (DracoPy 1.x writes 2.2 and 2.3)
KNOWN_VERSIONS = {(2, 0), (2, 1), (2, 2), (2, 3)}
#: faces a sequential Draco mesh can code per payload byte (rANS-coded index deltas), plus 8 per point
MAX_FACES_PER_BYTE = 1024
#: memory the Draco child may use: a floor plus this many bytes per declared point
CHILD_MEMORY_FLOOR = 256 << 20
CHILD_MEMORY_PER_POINT = 512
#: wall time the Draco child may take: a floor plus this many seconds per declared point
CHILD_SECONDS_FLOOR = 10.0
CHILD_SECONDS_PER_POINT = 2e-5


@dataclass(frozen=True)
class DracoHeader:
    """What :func:`check_header` read: version, geometry type, method and (sequential) counts."""

    version: tuple[int, int]
    geometry: int
    method: int
    n_points: int | None
    n_faces: int | None


def _varint(data: bytes, pos: int) -> tuple[int, int]:
    value, shift = 0, 0
    while True:
        if pos >= len(data) or shift > 35:
            raise CorruptDataError("REFS: Draco header is truncated or holds an invalid count")
        byte = data[pos]
        pos += 1
        value |= (byte & 0x7F) << shift
        shift += 7
        if not byte & 0x80:
            return value, pos


def check_header(data: bytes, geometry: int, method: int | tuple[int, ...], n_points: int) -> DracoHeader:
    """Validate a Draco payload's header against what ``REFS`` and ``HEAD`` declare.

    Parameters
    ----------
    data : bytes
        The Draco bitstream.
    geometry : int
        Expected geometry type (``POINT_CLOUD`` / ``TRIANGULAR_MESH``).
    method : int or tuple of int
        Accepted method(s): ``SEQUENTIAL`` (the only order-preserving one) / ``EDGEBREAKER``.
    n_points : int
        The point count ``HEAD`` declares (sequential encodings must hold exactly that many).

    Raises
    ------
    CorruptDataError
        On any mismatch or an impossible count.
    """
    if len(data) < 11 or data[:5] != DRACO_SIGNATURE:
        raise CorruptDataError("REFS: not a Draco bitstream (bad signature)")
    major, minor, got_geometry, got_method = data[5], data[6], data[7], data[8]
    (flags,) = struct.unpack_from("<H", data, 9)
    if (major, minor) not in KNOWN_VERSIONS:
        raise CorruptDataError(f"REFS: unsupported Draco bitstream version {major}.{minor}")
    methods = method if isinstance(method, tuple) else (method,)
    if got_geometry != geometry or got_method not in methods:
        raise CorruptDataError(
            f"REFS: Draco geometry type {got_geometry} / method {got_method} does not match the REFS "
            f"method (expected {geometry} / {method})")
    if flags:
        raise CorruptDataError(f"REFS: unexpected Draco header flags {flags:#x} (metadata is not used)")
    pos = 11
    points = faces = None
    method = got_method
    if method == SEQUENTIAL and geometry == POINT_CLOUD:
        if len(data) < pos + 4:
            raise CorruptDataError("REFS: Draco header is truncated")
        (points,) = struct.unpack_from("<i", data, pos)
    elif method == SEQUENTIAL:
        if (major, minor) >= (2, 2):
            faces, pos = _varint(data, pos)
            points, pos = _varint(data, pos)
        else:
            if len(data) < pos + 8:
                raise CorruptDataError("REFS: Draco header is truncated")
            faces, points = struct.unpack_from("<II", data, pos)
        if faces < 1 or faces > MAX_FACES_PER_BYTE * len(data) + 8 * n_points:
            raise CorruptDataError(f"REFS: Draco mesh declares {faces} faces in {len(data)} bytes")
    if points is not None and points != n_points:
        raise CorruptDataError(f"REFS: Draco data declares {points} points, HEAD declares {n_points}")
    return DracoHeader((major, minor), geometry, method, points, faces)


def _decode_here(data: bytes, want_faces: bool) -> tuple[np.ndarray, np.ndarray | None]:
    import DracoPy

    try:
        decoded = DracoPy.decode(data)
        points = np.asarray(decoded.points, dtype=np.float64)
        faces = None
        if want_faces:
            faces = np.asarray(getattr(decoded, "faces", np.zeros((0, 3))), dtype=np.int64)
    except MemoryError:
        raise CorruptDataError("REFS: Draco data needs more memory than its size justifies") from None
    except Exception as exc:  # DracoPy raises its own types (FileTypeException, ValueError, ...)
        raise CorruptDataError(f"REFS: invalid Draco data ({type(exc).__name__})") from None
    if points.size % 3 or (faces is not None and faces.size % 3):
        raise CorruptDataError("REFS: Draco data does not hold 3D points and triangles")
    return points.reshape(-1, 3), None if faces is None else faces.reshape(-1, 3)


def _data_segment_bytes() -> int | None:
    try:
        with open("/proc/self/status", "rb") as fh:
            for line in fh:
                if line.startswith(b"VmData:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def _child(data: bytes, want_faces: bool, write_fd: int, memory: int, seconds: float) -> None:
    """Runs in the forked child: limits, decode, results on the pipe, ``_exit`` (never returns)."""
    status = 3
    try:
        import faulthandler
        import resource

        # a crash here is reported by the parent in one line: no fault dump, no C++ chatter on the
        # caller's terminal
        faulthandler.disable()
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)

        used = _data_segment_bytes()
        if used is not None:
            _, hard = resource.getrlimit(resource.RLIMIT_DATA)
            limit = used + memory
            if hard != resource.RLIM_INFINITY:
                limit = min(limit, hard)
            resource.setrlimit(resource.RLIMIT_DATA, (limit, hard))
        cpu = int(seconds) + 1
        _, hard = resource.getrlimit(resource.RLIMIT_CPU)
        resource.setrlimit(resource.RLIMIT_CPU, (cpu if hard == resource.RLIM_INFINITY else min(cpu, hard), hard))
        try:
            points, faces = _decode_here(data, want_faces)
            body = [np.ascontiguousarray(points, "<f8").tobytes()]
            nf = -1
            if faces is not None:
                body.append(np.ascontiguousarray(faces, "<i8").tobytes())
                nf = faces.shape[0]
            message = struct.pack("<Bqq", 0, points.shape[0], nf) + b"".join(body)
        except CorruptDataError as exc:
            text = str(exc).encode("utf-8", "replace")[:500]
            message = struct.pack("<Bqq", 1, len(text), 0) + text
        view = memoryview(message)
        while view:
            n = os.write(write_fd, view)
            view = view[n:]
        status = 0
    except BaseException:  # noqa: BLE001 - nothing may escape a forked child
        status = 4
    finally:
        os._exit(status)


def _decode_forked(data: bytes, n_points: int, want_faces: bool) -> tuple[np.ndarray, np.ndarray | None]:
    memory = CHILD_MEMORY_FLOOR + CHILD_MEMORY_PER_POINT * n_points
    seconds = CHILD_SECONDS_FLOOR + CHILD_SECONDS_PER_POINT * n_points
    read_fd, write_fd = os.pipe()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # 3.12+: fork() in a threaded process
        pid = os.fork()
    if pid == 0:  # pragma: no cover - the child
        os.close(read_fd)
        _child(data, want_faces, write_fd, memory, seconds)
    os.close(write_fd)
    chunks = []
    deadline = time.monotonic() + seconds
    expected = None
    received = 0
    timed_out = False
    try:
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                timed_out = True
                break
            ready, _, _ = select.select([read_fd], [], [], left)
            if not ready:
                continue
            block = os.read(read_fd, 1 << 20)
            if not block:
                break
            chunks.append(block)
            received += len(block)
            if expected is None and received >= 17:
                ok, a, b = struct.unpack("<Bqq", b"".join(chunks)[:17])
                if ok == 0 and 0 <= a <= n_points and b <= MAX_FACES_PER_BYTE * len(data) + 8 * n_points:
                    expected = 17 + 24 * a + (24 * b if b > 0 else 0)
                elif ok == 1 and 0 <= a <= 500:
                    expected = 17 + a
                else:
                    expected = -1  # a child that claims impossible sizes: stop reading
                    break
            if expected is not None and received > expected:
                break
    finally:
        os.close(read_fd)
        if timed_out:
            os.kill(pid, signal.SIGKILL)
        _, wait_status = os.waitpid(pid, 0)
    if timed_out:
        raise CorruptDataError(f"REFS: Draco decoding took longer than {seconds:.0f} s (killed)")
    if os.WIFSIGNALED(wait_status):
        try:
            name = signal.Signals(os.WTERMSIG(wait_status)).name
        except ValueError:
            name = str(os.WTERMSIG(wait_status))
        raise CorruptDataError(f"REFS: the Draco decoder crashed or ran out of its budget on this data ({name})")
    message = b"".join(chunks)
    if os.WEXITSTATUS(wait_status) != 0 or len(message) < 17 or len(message) != expected:
        raise CorruptDataError("REFS: the Draco decoder failed on this data (out of its memory budget?)")
    ok, a, b = struct.unpack_from("<Bqq", message, 0)
    if ok != 0:
        raise CorruptDataError(message[17:].decode("utf-8", "replace"))
    points = np.frombuffer(message, dtype="<f8", count=3 * a, offset=17).reshape(a, 3).copy()
    faces = None
    if b >= 0:
        faces = np.frombuffer(message, dtype="<i8", count=3 * b, offset=17 + 24 * a).reshape(b, 3).copy()
    return points, faces


def decode(data: bytes, geometry: int, method: int | tuple[int, ...], n_points: int
           ) -> tuple[np.ndarray, np.ndarray | None]:
    """Decode a Draco payload after :func:`check_header`, in a resource-limited child process.

    Returns ``(points (k, 3) float64, faces (f, 3) int64 or None)``; faces only for meshes. The caller
    still checks the counts and indices.
    """
    check_header(data, geometry, method, n_points)
    want_faces = geometry == TRIANGULAR_MESH
    if os.environ.get("VHMA_DRACO_SANDBOX", "1") == "0" or not hasattr(os, "fork"):
        return _decode_here(data, want_faces)
    return _decode_forked(data, n_points, want_faces)
