"""The ``.vhma`` decoder: strict parsing, random access by frame group, harmonic coefficients.

``vhma.open(path)`` parses and checks the whole container up front (signature, version, chunk
order, CRCs, every declared size) but decodes nothing heavy; the basis matrix is evaluated on first
use (optionally cached on disk, keyed by the content hash of reference and cage) and each frame
group is decoded on demand.

Frames decode at one of three levels (:data:`vhma.reconstruct.LEVELS`): ``harmonic`` (the harmonic
map of the stored coefficients), ``model`` (plus the residual model, ``RBAS``) and ``full`` (plus the
lattice residuals: the file's error bound; the default). A level whose part the file lacks decodes
to the level before it.
"""

from __future__ import annotations

import atexit
import hashlib
import json
import math
import os
import struct
import threading
import warnings
from collections.abc import Iterator
from os import PathLike
from pathlib import Path

import numpy as np

from vhma.basis.harmonic import HarmonicBasis
from vhma.basis.projection import Projector
from vhma.cage.cage import Cage
from vhma.errors import CorruptDataError, InvalidInputError, TruncatedError
from vhma.format.cage_chunk import unpack_cage
from vhma.format.coefficients import LowRankModel, coefficient_steps, unpack_qpar
from vhma.format.container import CHUNK_OVERHEAD, FORMAT_MAJOR, FORMAT_MINOR, Reader, read_container_prefix
from vhma.format.groups import (
    FRES_PREFIX,
    fgrp_block_sizes,
    unpack_fgrp_prefix,
    unpack_fres_prefix,
    unpack_gidx,
    unpack_level_gidx,
)
from vhma.format.head import FLAG_BCC_RESIDUALS, FLAG_LEVEL_ORDER, RESIDUALS_DELTA, RESIDUALS_NONE, Header, peek_flags
from vhma.format.integers import decode_ints
from vhma.format.integrity import CHECK_SIZE, GROUP_CHECK_VERSION, model_check, residual_model_check, verify_group
from vhma.format.layout import check_order
from vhma.format.limits import MAX_MAGNITUDE, Limits, check_low_rank_work, check_work, critical_size
from vhma.format.reference import METHOD_NAMES, Connectivity, decode_connectivity, decode_reference
from vhma.format.residual_model import HARMONIC_BIT, ResidualModel, coding_of
from vhma.format.residuals import earlier_neighbours
from vhma.format.sums import running_sum
from vhma.io.atomic import atomic_write
from vhma.io.registry import load_sequence
from vhma.reconstruct import DEFAULT_LEVEL, LEVELS, PointChunks, Reconstructor, check_level
from vhma.sequence import Sequence
from vhma.sizes import default_memory_budget, parse_memory

__all__ = ["open", "VhmaFile", "MAX_FILE_BYTES", "resolve_limits", "LEVELS"]

#: files larger than this are refused (they would not fit the decoder's memory model)
MAX_FILE_BYTES = 1 << 34
_BASIS_CACHE_VERSION = b"vhma-basis-1"
#: with the default cache setting, bases of at least this many closed-form terms (points x cage
#: edges and faces) are cached on disk: evaluating them costs seconds, reading them milliseconds
CACHE_MIN_WORK = 1 << 22
#: the cache folder is trimmed to this many bytes (least recently written first); ``VHMA_CACHE_MAX_BYTES``
CACHE_MAX_BYTES = 2 << 30


#: cache writes still running (:func:`wait_for_cache_writes`)
_PENDING_WRITES: list[threading.Thread] = []
#: cache writes waiting for the frames that asked for them (:func:`_start_cache_writes`)
_QUEUED_WRITES: list[tuple[Path, np.ndarray]] = []
#: guards both lists (files may be decoded from several threads)
_WRITES_LOCK = threading.Lock()


def _store_basis_later(path: Path, phi: np.ndarray, defer: bool = False) -> None:
    """Write a cached basis in a thread of its own, so that the first frame does not wait for it.

    With ``defer`` the thread starts only at :func:`_start_cache_writes` (a decoder calls it once the
    frames that needed the basis are made, so the write's work does not compete with them), or at
    interpreter exit. The thread is not a daemon: the interpreter finishes the write before it exits
    (and the write is atomic, so an interrupted one leaves no partial entry).
    """
    with _WRITES_LOCK:
        _QUEUED_WRITES.append((path, phi))
    if not defer:
        _start_cache_writes()


def _start_cache_writes() -> None:
    """Start every queued basis-cache write (each in its own thread)."""
    with _WRITES_LOCK:
        _PENDING_WRITES[:] = [t for t in _PENDING_WRITES if t.is_alive()]
        while _QUEUED_WRITES:
            path, phi = _QUEUED_WRITES.pop(0)
            writer = threading.Thread(target=_store_basis, args=(path, phi), name="vhma-basis-cache")
            writer.start()
            _PENDING_WRITES.append(writer)


def wait_for_cache_writes() -> None:
    """Wait until every basis-cache write asked for by this process is on disk."""
    _start_cache_writes()
    with _WRITES_LOCK:
        writers = list(_PENDING_WRITES)
        _PENDING_WRITES.clear()
    for writer in writers:
        writer.join()


@atexit.register
def _write_queued_at_exit() -> None:
    """Queued writes whose frames never came (the interpreter waits for started threads before its
    exit handlers run, so these are written here, in this thread)."""
    with _WRITES_LOCK:
        queued = list(_QUEUED_WRITES)
        _QUEUED_WRITES.clear()
    for path, phi in queued:
        _store_basis(path, phi)


def _store_basis(path: Path, phi: np.ndarray) -> None:
    """Write a cached basis atomically and trim the folder to ``VHMA_CACHE_MAX_BYTES``."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_write(path) as fh:
            np.save(fh, phi, allow_pickle=False)
        limit = int(os.environ.get("VHMA_CACHE_MAX_BYTES") or CACHE_MAX_BYTES)
        entries = sorted(((e.stat().st_mtime, e.stat().st_size, e) for e in path.parent.glob("basis-*.npy")),
                         key=lambda item: item[0])
        total = sum(size for _, size, _ in entries)
        for _, size, entry in entries:
            if total <= limit or entry == path:
                break
            entry.unlink(missing_ok=True)
            total -= size
    except (OSError, ValueError):
        pass  # a cache that cannot be written costs an evaluation next time, nothing else


def _refuse_constant(name: str):
    raise ValueError(f"{name} is not JSON")


def resolve_limits(limits: Limits | dict | None) -> Limits:
    """The decoder limits for ``limits``: a :class:`Limits`, overrides of the environment's (a dict of
    field names, e.g. ``{"max_points": 1 << 24}``; 0 or None lifts one), or None (the environment's).

    Raises
    ------
    InvalidInputError
        An unknown limit, a value that is not a non-negative integer, or a bad ``VHMA_MAX_*`` setting.
    """
    if isinstance(limits, Limits):
        return limits
    try:
        base = Limits.from_env()
        return base if limits is None else base.updated(**dict(limits))
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"decoder limits: {exc}") from None


#: the share of the memory budget the basis matrix may take; beyond it, the basis is evaluated and
#: applied in chunks of points (never held whole), each chunk and its product within that share
BASIS_MEMORY_SHARE = 0.25


def open(path: str | PathLike, reference=None, cache: bool | str | None = None,  # noqa: A001
         deep: bool = True, limits: Limits | dict | None = None, memory: int | str | None = None) -> VhmaFile:
    """Open a ``.vhma`` file for decoding.

    Parameters
    ----------
    path : str or path-like
    reference : array_like (m, 3) or path, optional
        The reference shape, required for files written with an external reference.
    cache : bool or str, optional
        Cache the basis matrix on disk (a folder, or True for ``$VHMA_CACHE_DIR`` /
        ``~/.cache/vhma``). Default: on when ``VHMA_CACHE_DIR`` is set.
    deep : bool, default True
        Decode and check every payload (reference, connectivity, cage, models) now. With False only
        the container, its CRCs, ``HEAD`` and ``GIDX`` are read; payloads are decoded on first use
        (``vhma info`` without ``--deep``).
    limits : Limits or dict, optional
        What the decoder may spend on this file (points, frames, basis terms, memory): a
        :class:`vhma.format.limits.Limits`, or overrides of the defaults and ``VHMA_MAX_*`` settings
        (see :func:`resolve_limits`). A file beyond them is refused before anything is decoded.
    memory : int or str, optional
        The memory budget (bytes, or ``"2G"``); default :func:`default_memory_budget`. A basis matrix
        beyond :data:`BASIS_MEMORY_SHARE` of it is evaluated and applied in chunks of points, never
        held whole (slower: each group evaluates the basis again).
    """
    limits = resolve_limits(limits)
    path = Path(path)
    if not path.is_file():
        raise InvalidInputError(f"file not found: {path}")
    size = path.stat().st_size
    if size > MAX_FILE_BYTES:
        raise CorruptDataError(f"{path.name} is {size} bytes, larger than this decoder accepts")
    data = path.read_bytes()
    if isinstance(reference, str | PathLike):

        reference = load_sequence(reference).reference
    return VhmaFile(data, name=path.name, reference=reference, cache=cache, deep=deep, limits=limits,
                    memory=memory)


def _level(level: str) -> str:
    """``level`` checked against :data:`LEVELS` (an :class:`InvalidInputError` otherwise)."""
    try:
        return check_level(level)
    except ValueError as exc:
        raise InvalidInputError(str(exc)) from None


def _in_range(residuals: np.ndarray, g: int) -> np.ndarray:
    """Absolute residuals, refused where one is beyond the format's range of +-2^52."""
    return running_sum(residuals.reshape(1, -1), 0, f"FGRP {g} residuals").reshape(residuals.shape)


def _may_be_level_prefix(critical: list) -> bool:
    """Whether data that ends before ``IEND`` starts with a ``HEAD`` of a level-ordered file (format
    1.4), so that it may be a level prefix (its ``GIDX`` decides); any other such data is truncated."""
    if not critical or critical[0].type != "HEAD" or not any(c.type == "GIDX" for c in critical):
        return False  # a level prefix holds at least the index
    flags = peek_flags(critical[0].payload)
    return flags is not None and bool(flags & FLAG_LEVEL_ORDER)


class VhmaFile:
    """A parsed ``.vhma`` file.

    Attributes
    ----------
    header : Header
    cage : Cage
    reference : ndarray (m, 3)
        The decoded reference shape (the points the basis is evaluated at).
    faces, tets, polygons, components
        Connectivity, or None.
    fps : float
    n_frames, n_points : int
    sha256 : str
        Hex digest of the file's bytes.
    """

    #: attributes decoded from payloads, on first use unless the file was opened ``deep``
    _PAYLOAD_ATTRIBUTES = frozenset({"reference", "reference_method", "faces", "tets", "polygons", "components",
                                     "cage", "_exponents", "_steps", "_low_rank", "_residual_model"})

    def __init__(self, data: bytes, name: str = "<bytes>", reference=None, cache: bool | str | None = None,
                 deep: bool = True, limits: Limits | dict | None = None, memory: int | str | None = None) -> None:
        limits = resolve_limits(limits)
        self.memory = default_memory_budget() if memory is None else parse_memory(memory)
        self.name = name
        self.size = len(data)
        self.sha256 = hashlib.sha256(data).hexdigest()
        self.version, chunks, complete = read_container_prefix(data)
        #: every chunk but IEND, in file order, as read (CRCs checked)
        self.chunks = chunks
        self._chunk_sizes: dict[str, int] = {}
        self.ancillary: dict[str, bytes] = {}
        critical = []
        for c in chunks:
            self._chunk_sizes[c.type] = self._chunk_sizes.get(c.type, 0) + len(c.payload) + 12
            if c.ancillary:
                if not critical:
                    raise CorruptDataError(f"ancillary chunk {c.type} before HEAD")
                if c.type in self.ancillary:
                    raise CorruptDataError(f"ancillary chunk {c.type} repeated")
                self.ancillary[c.type] = c.payload
            else:
                critical.append(c)
        if not complete and not _may_be_level_prefix(critical):
            raise TruncatedError(f"file is truncated: no IEND chunk after {len(chunks)} chunks")
        if not critical or critical[0].type != "HEAD":
            check_order(critical)  # refuses it
        self.header = Header.unpack(critical[0].payload)
        h = self.header
        h.check_version(self.version)
        check_order(critical, h.level_ordered)
        by_type: dict[str, list] = {}
        for c in critical:
            by_type.setdefault(c.type, []).append(c)
        # before anything proportional to the declared counts is decoded; ancillary bytes buy no work
        self._payload_size = critical_size(chunks)
        check_work(h, self._payload_size)
        limits.check(h)
        self._checked = self.version >= GROUP_CHECK_VERSION
        self._model_check = model_check(critical) if self._checked else 0
        #: the finest decoding level the bytes hold: "full" for a whole file, the level of a level prefix
        self.held_level = "full"
        #: a level-ordered file's (harmonic end, model end) from GIDX, else None
        self.level_ends: tuple[int, int] | None = None
        self._residual_chunks: list[bytes] = []
        if h.level_ordered:
            entries, self.held_level = self._check_levels(by_type, h, complete)
            self._residual_check = residual_model_check(
                self._model_check, by_type["RBAS"][0].payload if "RBAS" in by_type else None)
        else:
            entries = unpack_gidx(by_type["GIDX"][0].payload, h)
        groups = by_type.get("FGRP", [])
        if len(groups) != h.n_groups:
            raise CorruptDataError(f"file holds {len(groups)} frame groups; HEAD declares {h.n_groups}")
        for g, (entry, chunk) in enumerate(zip(entries, groups)):
            if entry[2] != chunk.offset or entry[3] != len(chunk.payload):
                raise CorruptDataError(f"GIDX entry {g} does not point at frame group {g}")
        self._groups = [c.payload for c in groups]
        self._entries = entries
        self.meta = self._json("meta")
        self.provenance = self._json("prov")
        self._check_meta()
        self._basis: HarmonicBasis | None = None
        self._phi: np.ndarray | None = None
        self._w_id: np.ndarray | None = None
        self._lr_positions: tuple[np.ndarray, np.ndarray] | None = None
        self._recon: Reconstructor | None = None
        self._cache = cache
        self._by_type = by_type
        self._external = reference
        if deep:
            self._decode_payloads()

    def _check_levels(self, by_type: dict, h: Header, complete: bool) -> tuple[list, str]:
        """The ``FGRP`` entries of a level-ordered file's ``GIDX`` (format 1.4), its level ends and
        ``FRES`` chunks checked against the chunks; returns them with the level the bytes hold."""
        harmonic_end, model_end, entries, residual_entries = unpack_level_gidx(by_type["GIDX"][0].payload, h)
        groups, residuals = by_type.get("FGRP", []), by_type.get("FRES", [])
        rbas = by_type.get("RBAS")
        held = "full"
        if not complete:  # a level prefix (spec 9.3) ends exactly at a level's end, or is truncated
            if self.size == model_end and len(groups) == h.n_groups and not residuals:
                held = "model"
            elif self.size == harmonic_end and len(groups) == h.n_groups and rbas is None:
                held = "harmonic"  # (where the two ends coincide the branch above holds the model level)
            else:
                chunks = sum(len(v) for v in by_type.values())
                raise TruncatedError(f"file is truncated: no IEND chunk after {chunks} critical chunks, and "
                                     f"not at a level's end (the harmonic level ends at byte {harmonic_end}, "
                                     f"the model level at {model_end})")
        elif h.has_residuals and len(residuals) != h.n_groups:
            raise CorruptDataError(f"file holds {len(residuals)} FRES chunks; HEAD declares {h.n_groups} groups")
        end_of = lambda c: c.offset + CHUNK_OVERHEAD + len(c.payload)  # noqa: E731
        if groups and harmonic_end != end_of(groups[-1]):
            raise CorruptDataError(f"GIDX: the harmonic level ends at {harmonic_end}, not after the last FGRP "
                                   f"({end_of(groups[-1])})")
        if rbas is not None and model_end != end_of(rbas[0]):
            raise CorruptDataError(f"GIDX: the model level ends at {model_end}, not after RBAS ({end_of(rbas[0])})")
        if rbas is None and model_end != harmonic_end and held != "harmonic":  # the ends of a file, or a
            # prefix cut at its model end, that holds no RBAS
            raise CorruptDataError(f"GIDX: the model level ends at {model_end}; without RBAS it ends with the "
                                   f"harmonic level ({harmonic_end})")
        if residuals and not h.has_residuals:
            raise CorruptDataError("FRES chunks in a file without residuals (HEAD flags bit 0 clear)")
        for g, (entry, chunk) in enumerate(zip(residual_entries, residuals)):
            if entry[2] != chunk.offset or entry[3] != len(chunk.payload):
                raise CorruptDataError(f"GIDX FRES entry {g} does not point at the residuals of group {g}")
        self.level_ends = (harmonic_end, model_end)
        self._residual_chunks = [c.payload for c in residuals]
        return entries, held

    def _require(self, level: str) -> str:
        """``level`` checked against :data:`LEVELS` and against the level the bytes hold (a level
        prefix of a level-ordered file holds only the coarser ones: :class:`TruncatedError`)."""
        level = _level(level)
        if LEVELS.index(level) > LEVELS.index(self.held_level):
            raise TruncatedError(f"{self.name} is a level prefix holding the {self.held_level} level only "
                                 f"(its first {self.size} bytes): decode it at level {self.held_level}; "
                                 f"the {level} level needs the rest of the file")
        return level

    def __getattr__(self, name: str):
        # payload attributes of a file opened without ``deep``: decode them all on first use
        if name in VhmaFile._PAYLOAD_ATTRIBUTES and "_by_type" in self.__dict__ and "cage" not in self.__dict__:
            self._decode_payloads()
            return self.__dict__[name]
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def _decode_payloads(self) -> None:
        """Decode and check REFS, CONN, CAGE, QPAR, CBAS and RBAS."""
        by_type, h, reference = self._by_type, self.header, self._external
        self.reference, draco_faces, self.reference_method = decode_reference(
            by_type["REFS"][0].payload, h.n_points, external=reference)
        if (self.reference_method == "external") != bool(h.flags & 2):
            raise CorruptDataError("REFS coding method disagrees with the HEAD external-reference flag")
        conn = Connectivity()
        if "CONN" in by_type:
            conn = decode_connectivity(by_type["CONN"][0].payload, h.n_points)
        if draco_faces is not None and conn.faces is not None:
            raise CorruptDataError("faces stored twice (REFS Draco mesh and CONN)")
        self.faces = draco_faces if draco_faces is not None else conn.faces
        self.tets, self.polygons, self.components = conn.tets, conn.polygons, conn.components
        verts, cfaces = unpack_cage(by_type["CAGE"][0].payload, h)
        try:
            with warnings.catch_warnings(), np.errstate(all="ignore"):
                warnings.simplefilter("ignore")  # an inward cage is refused below, not flipped with a warning
                self.cage = Cage(verts, cfaces)
        except InvalidInputError as exc:
            raise CorruptDataError(f"CAGE: {exc}") from None
        if not np.array_equal(self.cage.faces, cfaces):
            raise CorruptDataError("CAGE: stored faces are not outward-oriented")
        self._exponents = unpack_qpar(by_type["QPAR"][0].payload, h)
        if np.abs(self._exponents).max(initial=0) > 100:
            raise CorruptDataError("QPAR: step exponent out of range")
        self._steps = coefficient_steps(h.coefficient_step, self._exponents)[:, None]
        self._low_rank = self._unpack_cbas()
        self._residual_model = None
        if "RBAS" in by_type:
            self._residual_model = ResidualModel.unpack(by_type["RBAS"][0].payload, h.n_points, h.n_frames,
                                                        earlier_neighbours(h.n_points, self.faces, self.tets,
                                                                           self.reference), self.version[1],
                                                        h.n_functions)
            if self._residual_model.harmonic is not None and h.flags & FLAG_LEVEL_ORDER:
                raise CorruptDataError("RBAS: harmonic weights (coding bit 3) in a level-ordered file")
            check_low_rank_work(h, self._residual_model.rank, self._payload_size, "RBAS")
            if not all(np.all(np.isfinite(p)) for p in self._residual_model.parts()):
                raise CorruptDataError("RBAS: the residual model's positions are not finite")

    def _unpack_cbas(self) -> LowRankModel | None:
        """The low-rank coefficient model (``CBAS``), checked against the work limits, or None."""
        if "CBAS" not in self._by_type:
            return None
        model = LowRankModel.unpack(self._by_type["CBAS"][0].payload, self.header.n_functions)
        check_low_rank_work(self.header, model.rank, self._payload_size)
        return model

    def check_groups(self) -> None:
        """Decode every group's integers and compare their checks (format 1.3 on), without the basis,
        the reference or the other payloads: what :mod:`vhma.remux` verifies before it moves blocks.

        Raises
        ------
        CorruptDataError
            A block that does not decode, a running sum out of range or a check that does not match.
        """
        if "_low_rank" not in self.__dict__:
            self._low_rank = self._unpack_cbas()
        for g in range(self.header.n_groups):
            self._decode_group_ints(g, want_residuals=self.held_level == "full")

    # -- structure ----------------------------------------------------------------------------------
    def _json(self, kind: str):
        raw = self.ancillary.get(kind)
        if raw is None:
            return None
        try:
            value = json.loads(raw.decode("utf-8"), parse_constant=_refuse_constant)
        except (UnicodeDecodeError, ValueError, RecursionError):
            raise CorruptDataError(f"ancillary chunk {kind} is not valid JSON") from None
        if not isinstance(value, dict):
            raise CorruptDataError(f"ancillary chunk {kind} must hold a JSON object")
        return value

    def _check_meta(self) -> None:
        """The ``meta`` fields this decoder reads must have their documented types."""
        meta = self.meta or {}
        if meta.get("encoder") is not None and not isinstance(meta["encoder"], str):
            raise CorruptDataError("meta: 'encoder' must be a string")
        jac = meta.get("jacobian_error")
        if jac is not None and (isinstance(jac, bool) or not isinstance(jac, int | float) or not math.isfinite(jac)):
            raise CorruptDataError("meta: 'jacobian_error' must be a finite number")
        effort = meta.get("effort", 9)
        if isinstance(effort, bool) or not isinstance(effort, int) or not 1 <= effort <= 9:
            raise CorruptDataError("meta: 'effort' must be an integer in 1..9")
        if not isinstance(meta.get("metadata", {}), dict):
            raise CorruptDataError("meta: 'metadata' must be an object")

    # -- properties ---------------------------------------------------------------------------------
    @property
    def n_frames(self) -> int:
        return self.header.n_frames

    @property
    def n_points(self) -> int:
        return self.header.n_points

    @property
    def fps(self) -> float:
        return self.header.fps

    @property
    def basis(self) -> HarmonicBasis:
        """The harmonic basis of the file's cage (built on first use)."""
        if self._basis is None:
            self._basis = HarmonicBasis(self.cage)
        return self._basis

    def _cache_path(self) -> Path | None:
        """Where this file's basis matrix is cached, or None (see :func:`open`'s ``cache``)."""
        cache = self._cache
        if cache is None:  # the default: on for bases costly enough to be worth it, unless VHMA_CACHE=0
            work = self.n_points * (self.cage.n_vertices + 2 * self.cage.n_faces)  # ~ edges + faces
            cache = os.environ.get("VHMA_CACHE", "1") != "0" and work >= CACHE_MIN_WORK
        if not cache:
            return None
        folder = Path(cache) if isinstance(cache, str | PathLike) else Path(
            os.environ.get("VHMA_CACHE_DIR") or Path.home() / ".cache" / "vhma")
        key = hashlib.sha256(_BASIS_CACHE_VERSION)
        key.update(np.ascontiguousarray(self.reference, "<f8").tobytes())
        key.update(np.ascontiguousarray(self.cage.vertices, "<f8").tobytes())
        key.update(np.ascontiguousarray(self.cage.faces, "<i8").tobytes())
        return folder / f"basis-{key.hexdigest()[:32]}.npy"

    @property
    def basis_matrix(self) -> np.ndarray:
        """``Phi`` (m, a): the basis at the reference points (evaluated once, optionally cached)."""
        return self._basis_matrix(defer_cache=False)

    def _basis_matrix(self, defer_cache: bool) -> np.ndarray:
        """:attr:`basis_matrix`; with ``defer_cache`` its cache write waits for
        :func:`_start_cache_writes` (the frames being decoded come first)."""
        if self._phi is None:
            cache = self._cache_path()
            phi = None
            if cache is not None and cache.is_file():
                try:
                    phi = np.load(cache, allow_pickle=False)
                    if phi.shape != (self.n_points, self.header.n_functions):
                        phi = None
                except (OSError, ValueError):
                    phi = None
            if phi is None:
                with np.errstate(all="ignore"):
                    phi = self.basis.values(self.reference)
                # one sum instead of a mask of the whole matrix: a NaN or an infinity makes it non-finite
                # (and so, rarely, does overflow of finite values: then every value is looked at)
                if not np.isfinite(phi.sum()) and not np.all(np.isfinite(phi)):
                    raise CorruptDataError("the basis is not finite at the reference points "
                                           "(reference points on the cage?)")
                if cache is not None:
                    _store_basis_later(cache, phi, defer=defer_cache)
            self._phi = np.ascontiguousarray(phi)
        return self._phi

    def _identity(self) -> np.ndarray:
        if self._w_id is None:
            self._w_id = self.basis.affine_coefficients(np.eye(3), np.zeros(3))
        return self._w_id

    # -- decoding -----------------------------------------------------------------------------------
    def _group_of(self, frame: int) -> int:
        return frame // self.header.frames_per_group

    def _decode_group_ints(self, g: int, want_residuals: bool = True):
        """``(coefficient integers, residual integers (n, m, 3) or None)`` of group g.

        Coefficient integers are ``k`` (n, a, 3) in direct mode, weights ``c`` (n, r) in low-rank mode.
        """
        h = self.header
        n = self._entries[g][1]
        a, m = h.n_functions, h.n_points
        payload = self._groups[g]
        if self._checked:  # format 1.3: the group check follows the last block
            if len(payload) < CHECK_SIZE:
                raise CorruptDataError(f"FGRP {g}: no room for its group check")
            payload, stored = payload[:-CHECK_SIZE], payload[-CHECK_SIZE:]
        r = Reader(payload, f"FGRP {g}")
        _, mode = unpack_fgrp_prefix(r, g, h, self._low_rank is not None)
        prefix = payload[:r.pos]
        shape = (n, self._low_rank.rank) if self._low_rank is not None else (n, a, 3)
        dk, used = decode_ints(r.data[r.pos :], int(np.prod(shape)), f"FGRP {g} coefficients")
        r.take(used)
        blocks = [dk]
        k = running_sum(dk.reshape(shape), 0, f"FGRP {g} coefficients")
        res = None
        if self.header.level_ordered:
            r.done()
            verify_group(self._model_check, prefix, blocks, stored, g)
            return k, (self._decode_residuals(g, n) if want_residuals and self.header.has_residuals else None)
        if mode != RESIDUALS_NONE:
            if want_residuals or self._checked:  # a 1.3 group is checked whole
                rv, used = decode_ints(r.data[r.pos :], n * m * 3, f"FGRP {g} residuals")
                r.take(used)
                blocks.append(rv)
                res = rv.reshape(n, m, 3)
                if mode == RESIDUALS_DELTA:
                    res = running_sum(res, 0, f"FGRP {g} residuals")
                else:
                    res = _in_range(res, g)
                if not want_residuals:
                    res = None
            else:
                r.pos = len(r.data)
        r.done()
        if self._checked:
            verify_group(self._model_check, prefix, blocks, stored, g)
        return k, res

    def _decode_residuals(self, g: int, n: int) -> np.ndarray:
        """The residual integers (n, m, 3) of group g of a level-ordered file, from its ``FRES`` chunk."""
        payload = self._residual_chunks[g]
        if len(payload) < CHECK_SIZE:
            raise CorruptDataError(f"FRES {g}: no room for its residual check")
        payload, stored = payload[:-CHECK_SIZE], payload[-CHECK_SIZE:]
        r = Reader(payload, f"FRES {g}")
        mode = unpack_fres_prefix(r, g)
        rv, used = decode_ints(r.data[r.pos:], n * self.header.n_points * 3, f"FRES {g} residuals")
        r.take(used)
        r.done()
        verify_group(self._residual_check, payload[:FRES_PREFIX], [rv], stored, g, "FRES", "residual check")
        res = rv.reshape(n, self.header.n_points, 3)
        return running_sum(res, 0, f"FRES {g} residuals") if mode == RESIDUALS_DELTA else _in_range(res, g)

    def _coefficients_of(self, k: np.ndarray) -> np.ndarray:
        with np.errstate(all="ignore"):  # hostile integers may overflow: refused just below
            if self._low_rank is not None:
                W = self._identity() + self._low_rank.reconstruct(k) * self._steps
            else:
                W = self._identity() + k * self._steps
        if not np.all(np.abs(W) <= MAX_MAGNITUDE):
            raise CorruptDataError(f"coefficients beyond +-{MAX_MAGNITUDE:g} (or not finite)")
        return W

    def _decode_group(self, g: int, want_residuals: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """``(coefficients (n, a, 3), residual integers (n, m, 3) or None)`` of group g: ``W``, or
        ``W_h`` where the residual model has harmonic weights (format 1.6, spec section 7.2)."""
        k, res = self._decode_group_ints(g, want_residuals)
        return self._harmonic_of(self._coefficients_of(k), g), res

    def _harmonic_of(self, W: np.ndarray, g: int) -> np.ndarray:
        """Group g's harmonic coefficients ``W_h`` from its coefficients ``W`` where the residual model
        has harmonic weights (checked against the format's magnitudes, spec section 7.2), else ``W``."""
        model = self._residual_model
        if model is None or model.harmonic is None:
            return W
        f0 = g * self.header.frames_per_group
        W = W + model.harmonic_coefficients(np.arange(f0, f0 + W.shape[0]), self.header.n_cage_vertices)
        if not np.all(np.abs(W) <= MAX_MAGNITUDE):
            raise CorruptDataError(f"RBAS: harmonic coefficients beyond +-{MAX_MAGNITUDE:g} (or not finite)")
        return W

    def _reconstructor(self) -> Reconstructor:
        """The one reconstruction routine (:mod:`vhma.reconstruct`), shared with the encoder's closed loop."""
        if self._recon is None:
            h = self.header
            self._recon = Reconstructor(self._basis_for_decoding(), self._identity(), self._steps, self._low_rank,
                                        self._residual_model, h.residual_step, bool(h.flags & FLAG_BCC_RESIDUALS),
                                        h.n_cage_vertices)
        return self._recon

    def _basis_for_decoding(self) -> np.ndarray | PointChunks:
        """The basis matrix, or its point chunks when the whole matrix is beyond the memory budget's share."""
        m, a = self.n_points, self.header.n_functions
        share = BASIS_MEMORY_SHARE * self.memory
        if self._phi is not None or 8 * m * a <= share:
            return self._basis_matrix(defer_cache=True)
        # a chunk of the basis plus the product it makes with one group's coefficients, within the share
        n = min(self.header.frames_per_group, self.n_frames)
        chunk = int(share // (8 * (a + 3 * n)))
        return PointChunks(self._basis_rows, (m, a), max(1, chunk))

    def _basis_rows(self, lo: int, hi: int) -> np.ndarray:
        """The basis at reference points ``lo:hi`` (the rows of :attr:`basis_matrix`)."""
        with np.errstate(all="ignore"):
            rows = self.basis.values(self.reference[lo:hi])
        if not np.all(np.isfinite(rows)):
            raise CorruptDataError("the basis is not finite at the reference points (reference points on the cage?)")
        return rows

    def _low_rank_positions(self) -> tuple[np.ndarray, np.ndarray]:
        """``Phi`` applied to the low-rank model once: base (m, 3) and components (r, m*3)."""
        if self._lr_positions is None:
            base, comps = self._reconstructor().factored()  # a hostile CBAS may overflow: refused here
            if not (np.all(np.isfinite(base)) and np.all(np.isfinite(comps))):
                raise CorruptDataError("CBAS: the low-rank model's positions are not finite")
            self._lr_positions = (base, comps)
        return self._lr_positions

    def _frames_of_group(self, g: int, level: str = DEFAULT_LEVEL) -> np.ndarray:
        k, res = self._decode_group_ints(g, want_residuals=level == "full")
        recon = self._reconstructor()
        W = None
        if self._low_rank is not None:
            self._low_rank_positions()  # checked once
        else:
            W = self._coefficients_of(k)  # refuses coefficients beyond the format's magnitudes
        if self._residual_model is not None and self._residual_model.harmonic is not None:
            # W_h is checked at every level (section 7.2)
            self._harmonic_of(self._coefficients_of(k) if W is None else W, g)
        out = recon.frames(k, res, g * self.header.frames_per_group, level)
        _start_cache_writes()  # the basis this group needed is written once its frames are made
        if not np.all(np.isfinite(out)):  # hostile coefficients or residuals overflowed
            raise CorruptDataError(f"FGRP {g}: decoded positions are not finite")
        return out

    def frame(self, i: int, level: str = DEFAULT_LEVEL) -> np.ndarray:
        """Decoded frame ``i`` (m, 3) at decoding ``level`` (see :meth:`frames`); decodes only its group."""
        level = self._require(level)
        i = self._check_frame(i)
        g = self._group_of(i)
        return self._frames_of_group(g, level)[i - g * self.header.frames_per_group]

    def frames(self, start: int = 0, stop: int | None = None, level: str = DEFAULT_LEVEL) -> np.ndarray:
        """Decoded frames ``start:stop`` as (n, m, 3) float64.

        Parameters
        ----------
        start, stop : int
            The frame range (``stop`` None: to the last frame).
        level : {"harmonic", "model", "full"}
            ``harmonic``: the harmonic map of the stored coefficients alone; ``model``: plus the
            residual model (``RBAS``); ``full`` (default): plus the lattice residuals, every point
            within the file's error bound. A level whose part the file lacks equals the level before.

        Raises
        ------
        InvalidInputError
            A frame range outside the file or an unknown level.
        TruncatedError
            A level beyond the one a level prefix holds (:attr:`held_level`).
        """
        level = self._require(level)
        start, stop = self._check_range(start, stop)
        if start == stop:
            return np.zeros((0, self.n_points, 3))
        return np.concatenate(list(self.iter_frames(start, stop, level)), axis=0)

    def iter_frames(self, start: int = 0, stop: int | None = None, level: str = DEFAULT_LEVEL) -> Iterator[np.ndarray]:
        """Decoded frames ``start:stop`` at decoding ``level``, one frame group at a time: (n, m, 3)
        float64 blocks in order.

        The iterator keeps no reference to a block once it has yielded it, so a consumer that writes
        each block and drops it holds at most one group of frames (``vhma decode`` does so). The
        blocks concatenated equal :meth:`frames`.

        Parameters
        ----------
        start, stop : int
            The frame range (``stop`` None: the last frame).
        level : {"harmonic", "model", "full"}
            As for :meth:`frames`.

        Yields
        ------
        ndarray (n, m, 3)
            The range's frames within one group (the first and last blocks may be partial).

        Raises
        ------
        InvalidInputError
            A range outside ``0:n_frames`` or an unknown level (on the first ``next``).
        TruncatedError
            A level beyond the one a level prefix holds (:attr:`held_level`), on the first ``next``.
        """
        level = self._require(level)
        start, stop = self._check_range(start, stop)
        G = self.header.frames_per_group
        for g in range(start // G, (stop - 1) // G + 1) if stop > start else ():
            lo = max(start - g * G, 0)
            hi = min(stop - g * G, G)
            # no local name holds the group across the yield: the consumer's drop frees it
            yield self._frames_of_group(g, level)[lo:hi]

    def _check_range(self, start: int, stop: int | None) -> tuple[int, int]:
        F = self.n_frames
        stop = F if stop is None else stop
        if not (0 <= start <= stop <= F):
            raise InvalidInputError(f"frame range {start}:{stop} outside 0:{F}")
        return int(start), int(stop)

    def coefficients(self) -> np.ndarray:
        """Harmonic coefficients ``w`` of every frame, (F, a, 3): the map is ``x -> W^T h(x)``."""
        return np.concatenate([self._decode_group(g, want_residuals=False)[0]
                               for g in range(self.header.n_groups)], axis=0)

    def motion_coefficients(self) -> np.ndarray:
        """Harmonic coefficients of the file's whole modelled motion, (F, a, 3): what transfer carries.

        The same as :meth:`coefficients` unless the file has a residual model (``RBAS``): the ``model``
        level's frames (the stored coefficients' map plus the motion the model holds; a rest-pose file
        keeps all of its motion there) are then projected onto the cage basis (regularised least
        squares by the normal equations, as the encoder's default level fits frames), so that a
        transfer carries that motion too. (Harmonic weights, format 1.6, give :meth:`coefficients` the
        model's leading components already; the projection carries all of it.) A level prefix must
        hold the ``model`` level (:class:`TruncatedError` otherwise).
        """
        self._require("model")
        if self._residual_model is None:
            return self.coefficients()

        Phi = self.basis_matrix
        projector = Projector(Phi, self.reference, self.basis.affine_coefficients, solver="gram")
        G = self.header.frames_per_group
        out = np.empty((self.n_frames, self.header.n_functions, 3))
        for g, f0 in enumerate(range(0, self.n_frames, G)):
            # the model level (the stored coefficients W plus the model), never the harmonic
            # coefficients W_h of harmonic weights, which hold part of the same model
            out[f0:f0 + G] = projector.solve_frames(self._frames_of_group(g, "model"))
        return out

    def _check_frame(self, i) -> int:
        if isinstance(i, bool) or not isinstance(i, int | np.integer):
            raise InvalidInputError(f"frame index must be an integer, got {i!r}")
        i = int(i)
        if i < 0:
            i += self.n_frames
        if not 0 <= i < self.n_frames:
            raise InvalidInputError(f"frame {i} outside 0..{self.n_frames - 1}")
        return i

    def to_sequence(self, start: int = 0, stop: int | None = None, level: str = DEFAULT_LEVEL) -> Sequence:
        """The decoded frames (at decoding ``level``, see :meth:`frames`) as a :class:`Sequence` with the
        file's connectivity."""
        return self.template().replace(frames=self.frames(start, stop, level))

    def template(self) -> Sequence:
        """A one-frame :class:`Sequence` (the reference) with the file's connectivity, rate and metadata:
        what a frame-by-frame writer needs besides the frames (:func:`vhma.io.registry.save_frames`)."""
        return Sequence(self.reference[None], reference=self.reference, faces=self.faces,
                        tets=self.tets, polygons=self.polygons, components=self.components, fps=self.fps,
                        metadata=dict((self.meta or {}).get("metadata", {})))

    # -- reporting ----------------------------------------------------------------------------------
    def chunk_sizes(self) -> dict:
        """Bytes per chunk type (payload + 12 bytes framing each), plus the 16-byte header."""
        return {"header": 16, **self._chunk_sizes, "IEND": 12}

    def levels(self) -> dict:
        """What each decoding level reads, from the chunks and the block headers alone (no value decoded).

        Returns
        -------
        dict
            For each level of :data:`LEVELS`, in order: ``bytes`` (of the file: every byte except the
            residual model's chunk ``RBAS`` and the groups' residual blocks for ``harmonic``, except the
            residual blocks for ``model``, the whole file for ``full``; ancillary chunks, which no level
            needs, are counted in each), ``bpvf`` (those bytes in bits per vertex per frame),
            ``same_as`` (the coarser level it decodes equal to, where the file lacks its part, else None)
            and ``reads`` (the critical chunks it reads, in file order, with ``FGRP`` split into its
            ``FGRP coefficients`` and ``FGRP residuals`` blocks).
        """
        h = self.header
        models = [t for t in ("HEAD", "REFS", "CONN", "CAGE", "QPAR", "CBAS") if t in self._by_type]
        if self.level_ends is not None:  # level order: each level is the prefix up to its end
            harmonic_end, model_end = self.level_ends
            full = self.size if self.held_level == "full" else None
            sizes = {"harmonic": harmonic_end, "model": model_end, "full": full}
            has_rbas = model_end > harmonic_end
            reads = {"harmonic": [*models, "GIDX", "FGRP"]}
            reads["model"] = reads["harmonic"] + (["RBAS"] if has_rbas else [])
            reads["full"] = reads["model"] + (["FRES"] if h.has_residuals else []) + ["IEND"]
        else:
            rank = struct.unpack_from("<I", self._by_type["CBAS"][0].payload)[0] if "CBAS" in self._by_type else None
            residual_bytes = 0
            for g, payload in enumerate(self._groups):
                n = self._entries[g][1]
                count = n * rank if rank is not None else n * h.n_functions * 3
                residual_bytes += fgrp_block_sizes(payload, g, h, count, self._checked)[1]
            rbas = self._chunk_sizes.get("RBAS", 0)
            has_rbas = "RBAS" in self._by_type
            # harmonic weights (RBAS coding bit 3, format 1.6): the harmonic level reads RBAS too
            harmonic_rbas = has_rbas and bool(coding_of(self._by_type["RBAS"][0].payload) & HARMONIC_BIT)
            sizes = {"harmonic": self.size - (0 if harmonic_rbas else rbas) - residual_bytes,
                     "model": self.size - residual_bytes, "full": self.size}
            reads = {"harmonic": [*models, *(["RBAS"] if harmonic_rbas else []), "GIDX", "FGRP coefficients", "IEND"]}
            reads["model"] = [*models, *(["RBAS"] if has_rbas else []), "GIDX", "FGRP coefficients", "IEND"]
            reads["full"] = reads["model"][:-1] + (["FGRP residuals"] if h.has_residuals else []) + ["IEND"]
        same = {"harmonic": None, "model": "harmonic" if not has_rbas else None,
                "full": None if h.has_residuals else "model"}
        if same["full"] == "model" and same["model"] is not None:
            same["full"] = same["model"]
        F, m = h.n_frames, h.n_points
        return {level: {"bytes": sizes[level], "bpvf": None if sizes[level] is None else 8.0 * sizes[level] / (F * m),
                        "same_as": same[level], "reads": reads[level],
                        "held": LEVELS.index(level) <= LEVELS.index(self.held_level)} for level in LEVELS}

    @property
    def payloads_decoded(self) -> bool:
        """Whether the payloads (reference, connectivity, cage, models) have been decoded and checked."""
        return "cage" in self.__dict__

    def _model_summary(self) -> tuple[int | None, dict | None]:
        """``(coefficient rank, residual model description)`` from the chunks' fixed prefixes alone."""
        rank = None
        if "CBAS" in self._by_type:
            rank = struct.unpack_from("<I", self._by_type["CBAS"][0].payload)[0]
        model = None
        if "RBAS" in self._by_type:
            r_rank, space, coding = struct.unpack_from("<IBB", self._by_type["RBAS"][0].payload)
            model = {"space": "shape" if space == 0 else "trajectory", "rank": r_rank,
                     "mesh_prediction": bool(coding & 1), "context_coded": bool(coding >> 1 & 1),
                     "geometric_prediction": bool(coding >> 2 & 1), "harmonic_weights": bool(coding & HARMONIC_BIT)}
        return rank, model

    def info(self) -> dict:
        """A summary of the file: counts, sizes, bounds, cage and basis.

        Reads no payload that the file was not opened to decode: the bounding box and the
        connectivity counts are reported (not None) once the payloads are decoded (``deep``).
        """
        h = self.header
        F, m = h.n_frames, h.n_points
        rank, model = self._model_summary()
        deep = self.payloads_decoded
        refs = self._by_type["REFS"][0].payload
        method = METHOD_NAMES.get(refs[0]) if refs else None
        info = {
            "format_version": f"{self.version[0]}.{self.version[1]}",
            "decoder_format_version": f"{FORMAT_MAJOR}.{FORMAT_MINOR}",
            "encoder": (self.meta or {}).get("encoder"),
            # levels below 9 are recorded; files without one were written by the exhaustive search
            "effort": (self.meta or {}).get("effort", 9) if self.meta is not None else None,
            "frames": F,
            "points": m,
            "payloads_decoded": deep,
            "fps": h.fps,
            "duration_seconds": F / h.fps,
            "diagonal": h.diagonal,
            "cage_vertices": h.n_cage_vertices,
            "cage_faces": h.n_cage_faces,
            "basis_functions": h.n_functions,
            "frames_per_group": h.frames_per_group,
            "groups": h.n_groups,
            "residuals": h.has_residuals,
            "layout": "level-ordered" if h.level_ordered else "group-ordered",
            "level_ends": None if self.level_ends is None else dict(zip(("harmonic", "model"), self.level_ends)),
            "held_level": self.held_level,
            "max_error": h.max_error if h.has_residuals else None,
            "max_error_percent": 100 * h.max_error / h.diagonal if h.has_residuals else None,
            "residual_step": h.residual_step if h.has_residuals else None,
            "coefficient_step": h.coefficient_step,
            # "rest" (as the encoder's metadata records it): direct coefficients of the rest pose alone
            "coefficient_model": ("low-rank" if rank is not None else
                                  "rest" if (self.meta or {}).get("coefficient_model") == "rest" else "direct"),
            "coefficient_rank": rank,
            "residual_model": model,
            "jacobian_error": (self.meta or {}).get("jacobian_error"),
            "reference_coding": method,
            "bytes": self.size,
            "chunk_bytes": self.chunk_sizes(),
            "bpvf": 8.0 * self.size / (F * m),
            "ratio_float32": 12.0 * F * m / self.size,
            "crc": "ok",
            "sha256": self.sha256,
            "transferred": self.provenance is not None,
        }
        if deep:
            lo, hi = self.reference.min(0), self.reference.max(0)
            info.update({
                "faces": None if self.faces is None else int(self.faces.shape[0]),
                "tets": None if self.tets is None else int(self.tets.shape[0]),
                "polygons": None if self.polygons is None else int(self.polygons[1].size - 1),
                "components": None if self.components is None else int(self.components.size - 1),
                "reference_bounding_box": [lo.tolist(), hi.tolist()],
            })
        return info
