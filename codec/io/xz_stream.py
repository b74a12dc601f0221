"""An ``.xz`` file decompressed ahead in a worker thread, read as a sequential file object.

:mod:`lzma` releases the GIL while it decompresses, so a thread that decompresses the next part of an
archive runs on another core while the caller parses the part it already has. That only pays when each
call does a lot of work: a call that returns to Python every few kilobytes (as :class:`lzma.LZMAFile`
does) waits for the GIL behind the caller's long parsing calls each time. The worker here feeds the
decompressor large pieces of input and takes large pieces of output (:data:`OUTPUT_PIECE`), and hands
them over through a bounded queue, so at most a few pieces are held at once.

The stream is read like :class:`lzma.LZMAFile` reads it: concatenated ``.xz`` streams are read one
after the other, and data after the last stream that is not another stream (stream padding, trailing
bytes) is ignored. A decompression error is raised by :meth:`XzReader.read` when the caller reaches the
data it spoils, not before, so data the caller never reads (what follows the end of a tar archive) does
not fail the read. Closing the reader stops the worker; the worker never blocks for long on a full
queue, so a caller that stops early (or fails) does not leave it running.

::

    with XzReader(path) as fh:
        with tarfile.open(fileobj=fh, mode="r|") as tf:
            ...
"""

from __future__ import annotations

import io
import lzma
import queue
import threading
from os import PathLike

__all__ = ["XZ_MAGIC", "XzReader", "is_xz"]

#: the first bytes of an ``.xz`` stream
XZ_MAGIC = b"\xfd7zXZ\x00"
#: bytes of compressed input read from the file at a time
INPUT_PIECE = 1 << 20
#: the most decompressed bytes one call of the decompressor returns (one queue item)
OUTPUT_PIECE = 8 << 20
#: queue items decompressed ahead of the reader at most
AHEAD = 2
#: seconds between the worker's (and the reader's) checks that the other side is still there
_POLL_S = 0.1


def is_xz(path: str | PathLike) -> bool:
    """Whether the file starts with the ``.xz`` magic bytes."""
    with open(path, "rb") as fh:
        return fh.read(len(XZ_MAGIC)) == XZ_MAGIC


class _End:
    """The queue item after the last piece: ``error`` is None at a clean end, else what stopped the worker."""

    __slots__ = ("error",)

    def __init__(self, error: BaseException | None) -> None:
        self.error = error


class XzReader(io.RawIOBase):
    """A readable, non-seekable file object over the decompressed contents of an ``.xz`` file.

    Parameters
    ----------
    path : str or path-like
        The ``.xz`` file. It is opened (and a missing file reported) here; decompression starts at once
        in a daemon thread.

    Notes
    -----
    :meth:`read` raises :class:`lzma.LZMAError` for corrupt data and :class:`EOFError` for a stream that
    ends early, as :class:`lzma.LZMAFile` does, and :class:`OSError` for a failure reading the file.
    """

    def __init__(self, path: str | PathLike) -> None:
        super().__init__()
        self._file = open(path, "rb")  # noqa: SIM115 (closed by the worker)
        self._queue: queue.Queue = queue.Queue(maxsize=AHEAD)
        self._stop = threading.Event()
        self._piece = memoryview(b"")
        self._pos = 0
        self._end: _End | None = None
        self._worker = threading.Thread(target=self._run, name="vhma-xz-reader", daemon=True)
        self._worker.start()

    # ---- the worker -------------------------------------------------------------------------------

    def _run(self) -> None:
        error: BaseException | None = None
        try:
            with self._file:
                self._decompress_all()
        except BaseException as exc:  # handed to the reader, raised where it reads
            error = exc
        self._put(_End(error))

    def _decompress_all(self) -> None:
        decomp = lzma.LZMADecompressor()
        next_stream_start = False  # the first call of a stream after the first one
        pending = b""
        while not self._stop.is_set():
            if decomp.eof:
                pending = decomp.unused_data or self._file.read(INPUT_PIECE)
                if not pending:
                    return
                decomp, next_stream_start = lzma.LZMADecompressor(), True
            if decomp.needs_input and not pending:
                pending = self._file.read(INPUT_PIECE)
                if not pending:
                    raise EOFError("Compressed file ended before the end-of-stream marker was reached")
            try:
                out = decomp.decompress(pending, max_length=OUTPUT_PIECE)
            except lzma.LZMAError:
                if next_stream_start:
                    return  # what follows a stream is not another stream: ignored, as LZMAFile does
                raise
            next_stream_start, pending = False, b""
            if out:
                self._put(out)

    def _put(self, item) -> None:
        while not self._stop.is_set():
            try:
                self._queue.put(item, timeout=_POLL_S)
                return
            except queue.Full:
                continue

    # ---- the reader -------------------------------------------------------------------------------

    def readable(self) -> bool:
        return True

    def _next_piece(self) -> bool:
        """Take the next piece from the worker; False at the end (raising what stopped the worker)."""
        if self._end is not None:
            if self._end.error is not None:
                raise self._end.error
            return False
        while True:
            try:
                item = self._queue.get(timeout=_POLL_S)
                break
            except queue.Empty:
                if not self._worker.is_alive() and self._queue.empty():
                    item = _End(OSError("the decompression thread stopped without a result"))
                    break
        if isinstance(item, _End):
            self._end = item
            return self._next_piece()
        self._piece, self._pos = memoryview(item), 0
        return True

    def readinto(self, buffer) -> int:
        """Fill ``buffer`` with the next bytes (fewer at the end; 0 after it)."""
        if self.closed:
            raise ValueError("read from a closed XzReader")
        want = len(buffer)
        if want == 0:
            return 0
        while self._pos >= len(self._piece):
            if not self._next_piece():
                return 0
        n = min(want, len(self._piece) - self._pos)
        buffer[:n] = self._piece[self._pos : self._pos + n]
        self._pos += n
        return n

    def read(self, size: int = -1) -> bytes:
        """The next ``size`` bytes (all that is left for ``size < 0``): fewer only at the end of the data.

        Bytes before a decompression error are returned first; the next call raises the error.
        """
        if self.closed:
            raise ValueError("read from a closed XzReader")
        if size is None or size < 0:
            return self.readall()
        parts, want = [], size
        while want > 0:
            if self._pos >= len(self._piece):
                try:
                    if not self._next_piece():
                        break
                except BaseException:
                    if parts:
                        break  # raised again by the next call
                    raise
            end = min(self._pos + want, len(self._piece))
            parts.append(self._piece[self._pos : end])
            want -= end - self._pos
            self._pos = end
        return parts[0].tobytes() if len(parts) == 1 else b"".join(parts)

    def readall(self) -> bytes:
        parts = []
        while True:
            part = self.read(OUTPUT_PIECE)
            if not part:
                return b"".join(parts)
            parts.append(part)

    def close(self) -> None:
        """Stop the worker and release its pieces (it ends within one decompression call)."""
        if not self.closed:
            self._stop.set()
            while True:  # unblock a worker waiting to put
                try:
                    self._queue.get_nowait()
                except queue.Empty:
                    break
            self._worker.join()
            self._piece = memoryview(b"")
        super().close()
