"""OpenCL backend of the harmonic basis (pyopencl; float64 through ``cl_khr_fp64``).

The kernels (``kernels/basis.cl``) evaluate the same closed forms and stable forms as the numpy
reference :func:`vhma.basis.harmonic.evaluate_numpy` (relative vectors, atan2 solid angle, the log1p edge
form with the E switch, the compact Biot-Savart form), on blocks of 8 points held in double8 lanes.
Per block: edge terms (I and 1/E per undirected edge), then face terms (solid angle, single layer,
the three linear double layers and their derivatives, rebuilding grad I, K and Hess I of the face's
edges from its corner vectors), then the vertex functions as sums of their faces' corner terms.
Two schedules of the same code:

* ``blocked`` (CPU devices, the default there): one work item per block walks the whole cage with
  its own scratch and adds corner terms straight into its own per-vertex accumulators;
* ``wide`` (GPUs): three 2D passes over (cage element, block) with a per-vertex gather through a CSR
  list of (face, corner) pairs.

Every output entry and accumulator has exactly one writer, so there are no atomics. Points are
processed in chunks sized so that the buffers of one chunk stay below :data:`CHUNK_BYTES` whatever
``N`` and ``a`` are; the program is built once per context and the cage constants are uploaded once
per evaluator.

:func:`create_context` picks a device (``VHMA_OPENCL_DEVICE=<substring>`` selects by name; otherwise
a GPU with float64 if there is one, else the first float64 device, going on to the next one whose
compiler builds the program when a device's compiler refuses it); the backend policy in
:mod:`vhma.basis.backend` caches the context for the process. ``VHMA_OPENCL_SCHEDULE=blocked|wide``
overrides the schedule.
"""

from __future__ import annotations

import os
from importlib import resources

import numpy as np
import pyopencl as cl

from vhma.basis.kernel_cache import KernelBuildError, build_program
from vhma.basis.tables import CageGeometry
from vhma.errors import UsageError

__all__ = ["OpenCLContext", "OpenCLEvaluator", "create_context", "CHUNK_BYTES"]

#: upper bound on the device (and temporary host) bytes one chunk of points uses
CHUNK_BYTES = 96 * 1024 * 1024
#: on CPU devices (the blocked schedule), at most this many blocks of points per compute unit in
#: one chunk: enough work items to keep every core busy, and scratch buffers small enough to be
#: reused from cache chunk after chunk rather than faulted in fresh
BLOCKS_PER_COMPUTE_UNIT = 32
#: points per work item (the double8 lanes of the kernels); chunks are padded to a multiple
VECTOR_WIDTH = 8
#: work-group size along the cage-element dimension of the wide (GPU) schedule
LOCAL_ELEMENTS = 64
#: kernel schedules: "blocked" (one work item per block of points, for CPUs), "wide" (for GPUs)
SCHEDULES = ("blocked", "wide")
#: components per edge, per corner and per output entry, by order
_EDGE_COMPONENTS = (1, 2, 2)
_CORNER_COMPONENTS = (1, 4, 10)
_OUTPUT_COMPONENTS = (1, 4, 10)
#: expansion of the stored symmetric entries (xx xy xz yy yz zz) to a full 3x3
_SYM_TO_FULL = np.array([0, 1, 2, 1, 3, 4, 2, 4, 5])


def kernel_source() -> str:
    """OpenCL C source of the program: the kernel body once per derivative order."""
    body = resources.files("vhma.basis").joinpath("kernels/basis.cl").read_text(encoding="utf-8")
    parts = []
    for order in (0, 1, 2):
        parts.append(f"#undef ORDER\n#define ORDER {order}\n{body}\n")
    return "".join(parts)


def _candidate_devices() -> list[cl.Device]:
    """The float64 devices in the order they are tried: GPUs first, then the others, each in platform
    order (``VHMA_OPENCL_DEVICE`` keeps only those whose device or platform name contains it)."""
    wanted = os.environ.get("VHMA_OPENCL_DEVICE", "").strip().lower()
    candidates = []
    for platform in cl.get_platforms():
        try:
            devices = platform.get_devices()
        except cl.Error:
            continue
        for dev in devices:
            if "cl_khr_fp64" not in dev.extensions.split():
                continue
            if wanted and wanted not in dev.name.lower() and wanted not in platform.name.lower():
                continue
            candidates.append(dev)
    if not candidates:
        extra = f" matching VHMA_OPENCL_DEVICE={wanted!r}" if wanted else ""
        raise RuntimeError(f"no OpenCL device with float64 (cl_khr_fp64){extra}")
    return sorted(candidates, key=lambda d: not d.type & cl.device_type.GPU)


class OpenCLContext:
    """An OpenCL context, its in-order queue and the compiled basis program.

    Parameters
    ----------
    device : pyopencl.Device
        Device to use (:func:`create_context` tries them in its order).
    """

    def __init__(self, device: cl.Device) -> None:
        self.device = device
        self.context = cl.Context([self.device])
        self.queue = cl.CommandQueue(self.context)
        self.program = build_program(self.context, self.device, kernel_source(), ["-cl-mad-enable"])

    @property
    def device_name(self) -> str:
        """Human-readable device and platform name."""
        return f"{self.device.name.strip()} ({self.device.platform.name.strip()})"

    def kernel(self, name: str) -> cl.Kernel:
        """A new kernel object for ``name`` (kernel arguments are per object: one per call keeps
        concurrent evaluations from different threads apart; the program is built once)."""
        return cl.Kernel(self.program, name)


def create_context() -> OpenCLContext:
    """Create an OpenCL context with the compiled basis program, on the first device whose compiler
    builds it (two OpenCL drivers may offer the same processor, one whose compiler refuses it).

    Raises
    ------
    KernelBuildError
        If every float64 device refuses the program (the first device's reason).
    RuntimeError
        If no OpenCL platform offers a float64 device.
    """
    first = None
    for device in _candidate_devices():
        try:
            return OpenCLContext(device)
        except KernelBuildError as exc:
            first = first or exc
    raise first


class OpenCLEvaluator:
    """Evaluates the basis of one cage on an OpenCL device.

    Parameters
    ----------
    geometry : CageGeometry
        The cage constants (uploaded once, here).
    context : OpenCLContext
        From :func:`create_context`.
    schedule : {"blocked", "wide"}, optional
        Kernel schedule; default ``VHMA_OPENCL_SCHEDULE``, else "blocked" on CPU devices and "wide"
        on others.
    """

    def __init__(self, geometry: CageGeometry, context: OpenCLContext, schedule: str | None = None) -> None:
        self.geometry = geometry
        self.context = context
        if schedule is None:
            schedule = os.environ.get("VHMA_OPENCL_SCHEDULE", "").strip().lower() or (
                "blocked" if context.device.type & cl.device_type.CPU else "wide"
            )
        if schedule not in SCHEDULES:
            raise UsageError(f"unknown OpenCL schedule '{schedule}' (use one of {', '.join(SCHEDULES)})")
        self.schedule = schedule
        g = geometry
        corner_vertex = g.faces.reshape(-1)
        order = np.argsort(corner_vertex, kind="stable")
        ptr = np.zeros(g.n_vertices + 1, np.int64)
        np.cumsum(np.bincount(corner_vertex, minlength=g.n_vertices), out=ptr[1:])
        arrays = {
            "V": g.vertices,
            "EV": g.edges.astype(np.int32),
            "EL": g.edge_length,
            "FV": g.faces.astype(np.int32),
            "FE": g.face_edges.astype(np.int32),
            "FN": g.normal,
            "FM": g.edge_normal,
            "FG": g.bary_gradient,
            "FC": g.corner_edge,
            "VP": ptr.astype(np.int32),
            "VC": order.astype(np.int32),
        }
        flags = cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR
        self._const = {
            k: cl.Buffer(context.context, flags, hostbuf=np.ascontiguousarray(v)) for k, v in arrays.items()
        }

    def chunk_points(self, order: int) -> int:
        """Points per chunk for ``order``: a multiple of 8 within :data:`CHUNK_BYTES` (at least 8)."""
        g = self.geometry
        a = g.n_vertices + g.n_faces
        per_point = 8 * (
            3
            + g.n_edges * _EDGE_COMPONENTS[order]
            + 3 * g.n_faces * _CORNER_COMPONENTS[order]
            + 2 * a * _OUTPUT_COMPONENTS[order]  # device outputs + the host copy they land in
        )
        n = max(1, CHUNK_BYTES // per_point)
        if self.schedule == "blocked":
            n = min(n, BLOCKS_PER_COMPUTE_UNIT * VECTOR_WIDTH * max(1, self.context.device.max_compute_units))
        n = max(VECTOR_WIDTH, n // VECTOR_WIDTH * VECTOR_WIDTH)
        return int(min(n, 1 << 16))

    def evaluate(self, X: np.ndarray, order: int):
        """Values and, up to ``order``, gradients and Hessians at points ``X`` (N, 3).

        Returns
        -------
        tuple
            ``(values (N, a), gradients (N, a, 3) or None, hessians (N, a, 3, 3) or None)``, the
            same layout and column order as :func:`vhma.basis.harmonic.evaluate_numpy`.
        """
        X = np.ascontiguousarray(X, dtype=np.float64)
        g = self.geometry
        nv, nf, ne = g.n_vertices, g.n_faces, g.n_edges
        a = nv + nf
        N = X.shape[0]
        values = np.empty((N, a))
        grads = np.empty((N, a, 3)) if order >= 1 else None
        hess = np.empty((N, a, 3, 3)) if order >= 2 else None
        if N == 0:
            return values, grads, hess
        ctx, queue = self.context.context, self.context.queue
        chunk = min(self.chunk_points(order), -(-N // VECTOR_WIDTH) * VECTOR_WIDTH)
        blocks = chunk // VECTOR_WIDTH
        mf = cl.mem_flags
        d_x = cl.Buffer(ctx, mf.READ_ONLY, 3 * chunk * 8)
        d_es = cl.Buffer(ctx, mf.READ_WRITE, ne * _EDGE_COMPONENTS[order] * chunk * 8)
        corners = nv if self.schedule == "blocked" else 3 * nf  # vertex accumulators or corner terms
        d_cb = cl.Buffer(ctx, mf.READ_WRITE, corners * _CORNER_COMPONENTS[order] * chunk * 8)
        d_v = cl.Buffer(ctx, mf.WRITE_ONLY, chunk * a * 8)
        d_g = cl.Buffer(ctx, mf.WRITE_ONLY, chunk * a * 3 * 8 if order >= 1 else 8)
        d_h = cl.Buffer(ctx, mf.WRITE_ONLY, chunk * a * 6 * 8 if order >= 2 else 8)
        h6 = np.empty((chunk, a, 6)) if order >= 2 else None
        c = self._const
        C, i32 = np.int32(chunk), np.int32
        if self.schedule == "blocked":
            k = self.context.kernel(f"blocked{order}")
            k.set_args(
                d_x, c["V"], c["EV"], c["EL"], c["FV"], c["FE"], c["FN"], c["FM"], c["FG"],
                c["FC"], c["VP"], c["VC"], C, i32(nv), i32(ne), i32(nf), d_es, d_cb, d_v, d_g, d_h,
            )  # fmt: skip
            launches = [(k, (blocks,), (1,))]
        else:
            lw = LOCAL_ELEMENTS
            k_e = self.context.kernel(f"edges{order}")
            k_f = self.context.kernel(f"faces{order}")
            k_v = self.context.kernel(f"vertices{order}")
            k_e.set_args(d_x, c["V"], c["EV"], c["EL"], C, i32(ne), d_es)
            k_f.set_args(
                d_x, c["V"], c["FV"], c["FE"], c["EL"], c["FN"], c["FM"], c["FG"], c["FC"],
                C, i32(nv), i32(a), i32(nf), d_es, d_cb, d_v, d_g, d_h,
            )  # fmt: skip
            k_v.set_args(c["VP"], c["VC"], C, i32(a), i32(nv), d_cb, d_v, d_g, d_h)
            launches = [
                (kern, (-(-count // lw) * lw, blocks), (lw, 1))
                for kern, count in ((k_e, ne), (k_f, nf), (k_v, nv))
            ]
        xbuf = np.empty((3, chunk))  # transposed: one block of points is one vector load
        for start in range(0, N, chunk):
            stop = min(N, start + chunk)
            n = stop - start
            xbuf[:, :n] = X[start:stop].T
            xbuf[:, n:] = X[start][:, None]  # padding lanes repeat a real point; results dropped
            cl.enqueue_copy(queue, d_x, xbuf)
            for kern, glob, local in launches:
                cl.enqueue_nd_range_kernel(queue, kern, glob, local)
            cl.enqueue_copy(queue, values[start:stop], d_v)
            if grads is not None:
                cl.enqueue_copy(queue, grads[start:stop], d_g)
            if hess is not None:
                cl.enqueue_copy(queue, h6[:n], d_h)
            queue.finish()
            if hess is not None:
                np.take(h6[:n], _SYM_TO_FULL, axis=2, out=hess[start:stop].reshape(n, a, 9))
        return values, grads, hess
