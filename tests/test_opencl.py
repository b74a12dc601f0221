"""The OpenCL backend against the numpy reference, and the backend policy.

The comparison tests skip (with the reason) where pyopencl or an OpenCL float64 device is missing;
the policy tests run everywhere (they monkeypatch the OpenCL module).
"""

from __future__ import annotations

import functools
import importlib
import json
import os
import subprocess
import sys

import numpy as np
import pytest
from cages import CAGES, exterior_points, interior_points

import vhma
import vhma.basis
from vhma.basis.tables import CageGeometry

# the module (``vhma.basis.backend`` the attribute is the function of the same name)
backend_mod = importlib.import_module("vhma.basis.backend")


@functools.lru_cache(maxsize=1)
def _context():
    """The OpenCL context, or the reason there is none."""
    try:
        from vhma.basis import opencl
    except Exception as exc:
        return None, f"pyopencl unavailable: {type(exc).__name__}: {exc}"
    try:
        return opencl.create_context(), None
    except Exception as exc:
        return None, f"no OpenCL device: {type(exc).__name__}: {exc}"


@pytest.fixture(scope="module")
def cl_context():
    ctx, reason = _context()
    if ctx is None:
        pytest.skip(reason)
    return ctx


@functools.cache
def _cage(name):
    return CAGES[name]()


@functools.cache
def _reference(name):
    cage = _cage(name)
    X = np.vstack([interior_points(cage, 45, min_dist=0.01, seed=4), exterior_points(cage, 12, seed=6)])
    return X, vhma.HarmonicBasis(cage, backend="numpy").evaluate(X, 2)


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a - b).max() / np.abs(b).max())


@pytest.mark.parametrize("schedule", ["blocked", "wide"])
@pytest.mark.parametrize("name", list(CAGES))
def test_matches_numpy(cl_context, name, schedule):
    from vhma.basis.opencl import OpenCLEvaluator

    X, ref = _reference(name)
    ev = OpenCLEvaluator(CageGeometry(_cage(name)), cl_context, schedule=schedule)
    for order in (0, 1, 2):
        out = ev.evaluate(X, order)
        assert out[0].shape == ref[0].shape
        assert _rel(out[0], ref[0]) < 1e-10
        if order >= 1:
            assert out[1].shape == ref[1].shape and _rel(out[1], ref[1]) < 1e-10
        else:
            assert out[1] is None
        if order == 2:
            assert out[2].shape == ref[2].shape and _rel(out[2], ref[2]) < 1e-10
            np.testing.assert_array_equal(out[2], out[2].transpose(0, 1, 3, 2))
        else:
            assert out[2] is None


@pytest.mark.parametrize("schedule", ["blocked", "wide"])
def test_chunks_and_padding(cl_context, monkeypatch, schedule):
    """Many small chunks (and point counts that are not a multiple of the vector width)."""
    from vhma.basis import opencl

    X, ref = _reference("jittered2")
    ev = opencl.OpenCLEvaluator(CageGeometry(_cage("jittered2")), cl_context, schedule=schedule)
    monkeypatch.setattr(opencl, "CHUNK_BYTES", 1)  # one block of 8 points per chunk
    assert ev.chunk_points(2) == opencl.VECTOR_WIDTH
    for n in (0, 1, 9, X.shape[0]):
        out = ev.evaluate(X[:n], 2)
        assert out[0].shape == (n, ref[0].shape[1]) and out[2].shape == (n,) + ref[2].shape[1:]
        if n:
            assert _rel(out[0], ref[0][:n]) < 1e-10
            assert _rel(out[1], ref[1][:n]) < 1e-10
            assert _rel(out[2], ref[2][:n]) < 1e-10


def test_chunk_bound(cl_context):
    """The device buffers of one chunk stay within the byte budget, for a big cage too."""
    import trimesh

    from vhma.basis import opencl

    m = trimesh.creation.icosphere(subdivisions=4)  # a = 7682: Hessians are 553 KB per point
    ev = opencl.OpenCLEvaluator(CageGeometry(vhma.Cage(m.vertices, m.faces)), cl_context)
    g = ev.geometry
    a = g.n_vertices + g.n_faces
    for order in (0, 1, 2):
        c = ev.chunk_points(order)
        assert c % opencl.VECTOR_WIDTH == 0 and c >= opencl.VECTOR_WIDTH
        device = 8 * c * (
            3
            + g.n_edges * opencl._EDGE_COMPONENTS[order]
            + 3 * g.n_faces * opencl._CORNER_COMPONENTS[order]
            + a * opencl._OUTPUT_COMPONENTS[order]
        )
        assert device <= opencl.CHUNK_BYTES
        if ev.schedule == "blocked":  # a CPU's chunks: a few dozen blocks per core, not the whole budget
            units = ev.context.device.max_compute_units
            assert c <= opencl.BLOCKS_PER_COMPUTE_UNIT * opencl.VECTOR_WIDTH * max(1, units)


def test_affine_reproduction_opencl(cl_context, monkeypatch):
    """Through the public API with the OpenCL backend: affine maps exactly, partition of unity."""
    monkeypatch.setattr(backend_mod, "_opencl_context", lambda: (cl_context, None))
    cage = _cage("stellated")
    basis = vhma.HarmonicBasis(cage, backend="opencl")
    assert basis.backend == "opencl"
    X = interior_points(cage, 200, min_dist=0.02, seed=2)
    rng = np.random.default_rng(3)
    A, b = rng.normal(size=(3, 3)), rng.normal(size=3)
    W = basis.affine_coefficients(A, b)
    h, G, H = basis.evaluate(X, 2)
    u = X @ A.T + b
    assert np.abs(h @ W - u).max() / np.abs(u).max() < 1e-12
    assert np.abs(np.einsum("nja,jb->nba", G, W) - A).max() / np.abs(A).max() < 1e-12
    scale = np.einsum("njcd,ja->nacd", np.abs(H), np.abs(W)).max()
    assert np.abs(np.einsum("njcd,ja->nacd", H, W)).max() / scale < 1e-12
    assert np.abs(h[:, : cage.n_vertices].sum(1) - 1).max() < 1e-13


def test_unknown_schedule(cl_context):
    from vhma.basis.opencl import OpenCLEvaluator

    with pytest.raises(vhma.UsageError, match="schedule"):
        OpenCLEvaluator(CageGeometry(_cage("cube")), cl_context, schedule="fast")


def test_program_built_once(cl_context):
    from vhma.basis.opencl import OpenCLEvaluator

    ev1 = OpenCLEvaluator(CageGeometry(_cage("cube")), cl_context)
    ev2 = OpenCLEvaluator(CageGeometry(_cage("l_prism")), cl_context)
    assert ev1.context.program is ev2.context.program
    names = {k.function_name for k in cl_context.program.all_kernels()}
    assert {f"{k}{o}" for k in ("blocked", "edges", "faces", "vertices") for o in (0, 1, 2)} <= names


# --------------------------------------------------------------------------------------------------
# backend policy (runs without any OpenCL device)
@pytest.fixture
def fresh_policy(monkeypatch):
    """Forget the cached OpenCL context and the notices already printed, before and after."""
    cached = backend_mod._opencl_context  # the lru_cache'd original (tests may patch it)
    cached.cache_clear()
    monkeypatch.setattr(backend_mod, "_notified", set())
    yield
    cached.cache_clear()


def test_env_numpy_forces_numpy(monkeypatch, fresh_policy):
    monkeypatch.setenv("VHMA_BACKEND", "numpy")
    calls = []
    monkeypatch.setattr(backend_mod, "_opencl_context", lambda: calls.append(1) or (None, "x"))
    assert vhma.backend() == "numpy"
    assert vhma.HarmonicBasis(_cage("cube")).backend == "numpy"
    assert calls == []  # OpenCL not even probed


def test_bad_backend_name(monkeypatch, fresh_policy):
    monkeypatch.setenv("VHMA_BACKEND", "cuda")
    with pytest.raises(vhma.UsageError, match="VHMA_BACKEND"):
        vhma.backend()


@pytest.mark.parametrize("requested", ["auto", "opencl"])
def test_broken_opencl_falls_back(monkeypatch, capsys, fresh_policy, requested):
    from vhma.basis import opencl

    def broken():
        raise RuntimeError("clGetPlatformIDs failed")

    monkeypatch.setattr(opencl, "create_context", broken)
    monkeypatch.setenv("VHMA_BACKEND", requested)
    basis = vhma.HarmonicBasis(_cage("cube"))
    assert basis.backend == "numpy" and vhma.backend() == "numpy"
    X = interior_points(_cage("cube"), 5)
    assert np.abs(basis.values(X)[:, :8].sum(1) - 1).max() < 1e-13
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1  # one notice, once
    assert err[0].startswith("vhma: ") and "clGetPlatformIDs failed" in err[0] and "numpy" in err[0]


_BUILD_FAILURE = ("clBuildProgram failed: BUILD_PROGRAM_FAILURE - clBuildProgram failed\n\n"
                  "Build on <pyopencl.Device 'pthread-X' at 0x1>:\n\nerror: unknown target CPU 'generic'\n"
                  "Device pthread-X failed to build the program\n\n(options: -cl-mad-enable)")


def test_a_refused_build_is_remembered_and_not_compiled_again(monkeypatch, tmp_path):
    """A compiler that refuses the kernels is asked once per device, driver and source: the error line
    is kept beside the cached binaries and later builds raise at once, without compiling."""
    pytest.importorskip("pyopencl")
    from vhma.basis import kernel_cache

    def refuse(program, options):
        raise RuntimeError(_BUILD_FAILURE)

    monkeypatch.setenv("VHMA_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(kernel_cache, "_key", lambda device, source, options: "k")
    monkeypatch.setattr(kernel_cache.cl, "Program", lambda *args: object())
    monkeypatch.setattr(kernel_cache, "_quiet_build", refuse)
    monkeypatch.setattr(kernel_cache, "STATS", {"hits": 0, "misses": 0, "builds": 0, "known_failures": 0})
    with pytest.raises(kernel_cache.KernelBuildError) as first:
        kernel_cache.build_program(None, None, "source", [])
    assert not first.value.known and str(first.value) == "error: unknown target CPU 'generic'"
    assert (tmp_path / "opencl" / "k.failed").read_text() == "error: unknown target CPU 'generic'"
    with pytest.raises(kernel_cache.KernelBuildError) as second:
        kernel_cache.build_program(None, None, "source", [])
    assert second.value.known and str(second.value) == str(first.value)
    assert kernel_cache.STATS == {"hits": 0, "misses": 1, "builds": 1, "known_failures": 1}


@pytest.mark.parametrize("requested, known, notices", [("auto", False, 1), ("auto", True, 0),
                                                       ("opencl", True, 1)])
def test_refused_kernels_fall_back_with_one_line(monkeypatch, capsys, fresh_policy, requested, known, notices):
    """The process that finds the compiler refusing says so in one line (the error line, not the build
    log); later ones fall back silently unless OpenCL was asked for by name."""
    pytest.importorskip("pyopencl")
    from vhma.basis import opencl
    from vhma.basis.kernel_cache import KernelBuildError

    def refused():
        raise KernelBuildError("error: unknown target CPU 'generic'", known=known)

    monkeypatch.setattr(opencl, "create_context", refused)
    monkeypatch.setenv("VHMA_BACKEND", requested)
    monkeypatch.delenv("VHMA_VERBOSE", raising=False)
    assert vhma.backend() == "numpy" and vhma.HarmonicBasis(_cage("cube")).backend == "numpy"
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == notices
    if notices:
        assert err[0].startswith("vhma: OpenCL kernels do not build") and "unknown target CPU" in err[0]


def test_a_device_whose_compiler_refuses_gives_way_to_the_next(monkeypatch):
    """Two drivers for one processor (a wheel's PoCL that does not know the CPU, the system's that
    does): the context is made on the first device whose compiler builds the program; when every one
    refuses, the first refusal is raised."""
    pytest.importorskip("pyopencl")
    from vhma.basis import opencl
    from vhma.basis.kernel_cache import KernelBuildError

    tried = []

    class Context:
        def __init__(self, device):
            tried.append(device)
            if device != "system":
                raise KernelBuildError(f"error: {device} refuses")
            self.device = device

    monkeypatch.setattr(opencl, "OpenCLContext", Context)
    monkeypatch.setattr(opencl, "_candidate_devices", lambda: ["wheel", "system"])
    assert opencl.create_context().device == "system" and tried == ["wheel", "system"]
    monkeypatch.setattr(opencl, "_candidate_devices", lambda: ["wheel", "other"])
    with pytest.raises(KernelBuildError, match="wheel refuses"):
        opencl.create_context()


def test_build_error_line_is_one_line():
    pytest.importorskip("pyopencl")
    from vhma.basis.notices import error_line

    assert error_line(RuntimeError(_BUILD_FAILURE)) == "error: unknown target CPU 'generic'"
    assert error_line(RuntimeError("clGetPlatformIDs failed\nmore")) == "clGetPlatformIDs failed"
    assert error_line(RuntimeError("a: B - a: B - a: B\n\nlog")) == "a: B"
    assert len(error_line(RuntimeError("x" * 500))) == 200


_RAW_BUILD_FAILURE = ("clBuildProgram failed: BUILD_PROGRAM_FAILURE - clBuildProgram failed: BUILD_PROGRAM_FAILURE\n\n"
                  "Build on <pyopencl.Device 'pthread'>:\n\nerror: unknown target CPU 'generic'\n"
                  "266 warnings generated.")


@pytest.mark.parametrize("verbose", [False, True])
def test_a_failed_build_is_one_line_its_log_only_with_v(monkeypatch, capsys, fresh_policy, verbose):
    from vhma.basis import opencl

    def broken():
        raise RuntimeError(_RAW_BUILD_FAILURE)

    monkeypatch.setattr(opencl, "create_context", broken)
    monkeypatch.setenv("VHMA_BACKEND", "auto")
    if verbose:
        monkeypatch.setenv("VHMA_VERBOSE", "1")
    else:
        monkeypatch.delenv("VHMA_VERBOSE", raising=False)
    assert vhma.backend() == "numpy"
    err = capsys.readouterr().err.strip().splitlines()
    assert err[0] == "vhma: no OpenCL device (RuntimeError: error: unknown target CPU 'generic'); using numpy"
    assert (len(err) > 1 and "unknown target CPU" in err[-2]) if verbose else len(err) == 1


def test_the_notice_is_not_printed_under_quiet(monkeypatch, capsys, fresh_policy):
    from vhma.basis import opencl

    def broken():
        raise RuntimeError("clGetPlatformIDs failed")

    monkeypatch.setattr(opencl, "create_context", broken)
    monkeypatch.setenv("VHMA_BACKEND", "auto")
    monkeypatch.setenv("VHMA_QUIET", "1")  # what ``vhma -q`` sets for the command
    assert vhma.backend() == "numpy"
    assert capsys.readouterr().err == ""


def test_missing_pyopencl_falls_back(monkeypatch, capsys, fresh_policy):
    monkeypatch.setitem(sys.modules, "vhma.basis.opencl", None)  # import vhma.basis.opencl -> ImportError
    monkeypatch.delattr(vhma.basis, "opencl", raising=False)
    monkeypatch.delenv("VHMA_BACKEND", raising=False)
    assert vhma.backend() == "numpy"
    assert vhma.HarmonicBasis(_cage("cube")).backend == "numpy"
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unavailable" in err[0]


def test_auto_uses_opencl_when_present(cl_context, monkeypatch, fresh_policy):
    monkeypatch.delenv("VHMA_BACKEND", raising=False)
    monkeypatch.setattr(backend_mod, "_opencl_context", lambda: (cl_context, None))
    assert vhma.backend() == "opencl"
    assert vhma.HarmonicBasis(_cage("cube")).backend == "opencl"


def test_concurrent_evaluations(cl_context):
    """Two threads evaluating two cages on one context get their own results."""
    from concurrent.futures import ThreadPoolExecutor

    from vhma.basis.opencl import OpenCLEvaluator

    names = ["stellated", "jittered2"]
    evs = [OpenCLEvaluator(CageGeometry(_cage(n)), cl_context) for n in names]
    with ThreadPoolExecutor(2) as pool:
        outs = list(pool.map(lambda i: [evs[i].evaluate(_reference(names[i])[0], 1) for _ in range(3)], [0, 1]))
    for name, runs in zip(names, outs):
        ref = _reference(name)[1]
        for v, g, _ in runs:
            assert _rel(v, ref[0]) < 1e-10 and _rel(g, ref[1]) < 1e-10


def test_bench_basis_cli(capsys):
    """`vhma bench basis --json`: one JSON object with a rate per backend and order."""
    import json

    from vhma.cli.main import main

    code = main(["bench", "basis", "--cages", "icosphere-2", "--min-time", "0.01", "--repeat", "1", "--json"])
    assert code == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["kind"] == "bench.basis" and doc["machine"]["cpu_count"] >= 1
    rows = doc["results"]
    backends = {r["backend"] for r in rows}
    assert "numpy" in backends
    for b in backends:
        assert sorted(r["order"] for r in rows if r["backend"] == b) == [0, 1, 2]
    assert all(r["a"] == 482 and r["rate"] > 0 for r in rows)
    if "opencl" in backends:
        assert set(doc["speedup"]["icosphere-2"]["opencl"]) == {"values", "+gradients", "+hessians"}
    else:
        assert doc["notes"]


def test_bench_usage(capsys):
    from vhma.cli.main import main

    assert main(["bench", "basis", "--backends", "cuda"]) == 2
    assert "unknown backend 'cuda'" in capsys.readouterr().err
    assert main(["bench", "basis", "--cages", "teapot"]) == 2


def test_second_run_compiles_no_kernel(tmp_path):
    """The compiled program is cached on disk per device and source: a second process loads it."""
    pytest.importorskip("pyopencl")
    from vhma.basis.backend import backend

    if backend("opencl") != "opencl":
        pytest.skip("no OpenCL device")
    code = ("import json; from vhma.basis.backend import resolve_backend; from vhma.basis import kernel_cache\n"
            "from vhma.basis.backend import _opencl_context; _opencl_context()\n"
            "print(json.dumps(kernel_cache.STATS))")
    env = {**os.environ, "VHMA_CACHE_DIR": str(tmp_path), "VHMA_BACKEND": "opencl"}
    runs = [json.loads(subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                                      check=True).stdout.strip().splitlines()[-1]) for _ in range(2)]
    assert runs[0] == {"hits": 0, "misses": 1, "builds": 1, "known_failures": 0}
    assert runs[1] == {"hits": 1, "misses": 0, "builds": 0, "known_failures": 0}
    assert len(list((tmp_path / "opencl").glob("*.bin"))) == 1


def test_the_kernels_atan2_and_log1p_agree_with_the_library(cl_context):
    """The kernels' own atan2 (every quadrant, signed zeros, x = y = 0) and log1p (z >= 0, from below
    the rounding of 1 + z to beyond 2^52) against numpy, to a few ulps."""
    import pyopencl as cl

    from vhma.basis import opencl

    body = opencl.kernel_source().split("#undef ORDER\n#define ORDER 1\n")[0]
    source = body + """
__kernel void functions(__global const double *y, __global const double *x, __global const double *z,
                        __global double *angle, __global double *log)
{
    const int i = get_global_id(0);
    vstore8(atan2_closed(vload8(i, y), vload8(i, x)), i, angle);
    vstore8(log1p_nonnegative(vload8(i, z)), i, log);
}
"""
    program = cl.Program(cl_context.context, source).build()
    rng = np.random.default_rng(3)
    special = [(0.0, 0.0), (-0.0, 0.0), (0.0, -0.0), (-0.0, -0.0), (0.0, -1.0), (-0.0, -1.0), (0.0, 1.0),
               (-0.0, 1.0), (1.0, 0.0), (-1.0, -0.0), (1.0, 1.0), (-1.0, -1.0), (1e-300, -1.0), (1.0, 1e-300),
               (0.41421356237309503, 1.0), (0.41421356237309515, 1.0), (1.0, 0.41421356237309503)]
    y = np.concatenate([[s[0] for s in special], rng.standard_normal(4000) * 10.0 ** rng.uniform(-8, 8, 4000)])
    x = np.concatenate([[s[1] for s in special], rng.standard_normal(4000) * 10.0 ** rng.uniform(-8, 8, 4000)])
    z = np.concatenate([[0.0, 5e-324, 1e-300, 1e-17, 2.0**-53, 1e-8, 0.5, 1.0, 2.0**52, 1e300],
                        10.0 ** rng.uniform(-20, 20, y.size - 10)])
    n = -(-y.size // 8) * 8  # whole blocks of 8 lanes, padded with ones
    y, x, z = (np.ascontiguousarray(np.concatenate([v, np.ones(n - v.size)])) for v in (y, x, z))
    mf = cl.mem_flags
    bufs = [cl.Buffer(cl_context.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=v) for v in (y, x, z)]
    angle_d, log_d = (cl.Buffer(cl_context.context, mf.WRITE_ONLY, 8 * n) for _ in range(2))
    program.functions(cl_context.queue, (n // 8,), None, *bufs, angle_d, log_d)
    angle, log = np.empty(n), np.empty(n)
    cl.enqueue_copy(cl_context.queue, angle, angle_d)
    cl.enqueue_copy(cl_context.queue, log, log_d)
    eps = np.finfo(float).eps
    want_angle, want_log = np.arctan2(y, x), np.log1p(z)
    assert np.all(np.abs(angle - want_angle) <= 4 * eps * np.abs(want_angle))
    assert np.array_equal(np.signbit(angle), np.signbit(want_angle))  # +-0 and +-pi as the library's
    assert np.all(np.abs(log - want_log) <= 4 * eps * np.abs(want_log))
