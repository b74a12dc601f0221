"""The same input gives the same file bytes whatever the CPU's BLAS kernels: a file encoded with
OpenBLAS forced onto two different kernel sets (its ``OPENBLAS_CORETYPE``) is byte for byte the same
(a batch spread over machines of different CPUs writes what one machine writes)."""

from __future__ import annotations

import os
import platform
import subprocess
import sys
from pathlib import Path

import pytest

import vhma
from vhma.encoder.stages import DIAGNOSTIC_DIGITS, diagnostic

_SCRIPT = """
import hashlib, sys
import vhma
from vhma.bench.vectors import _cases
for name, seq, cage, options in _cases():
    if name == sys.argv[1]:
        vhma.encode(seq, sys.argv[2], cage=cage, backend="numpy", effort=9, **options)
print(hashlib.sha256(open(sys.argv[2], "rb").read()).hexdigest())
"""


def _cpu_flags() -> set[str]:
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return set()
    for line in text.splitlines():
        if line.startswith("flags"):
            return set(line.split(":", 1)[1].split())
    return set()


def _uses_openblas() -> bool:
    import numpy as np

    config = np.show_config(mode="dicts")
    blas = (config or {}).get("Build Dependencies", {}).get("blas", {})
    return "openblas" in str(blas.get("name", "")).lower()


@pytest.mark.skipif(platform.machine() not in ("x86_64", "AMD64") or "avx" not in _cpu_flags(),
                    reason="needs an x86-64 CPU with AVX (two OpenBLAS kernel sets to choose from)")
@pytest.mark.parametrize("name", ["tube-no-residuals", "blocks-components"])
def test_bytes_do_not_depend_on_the_blas_kernels(name, tmp_path):
    if not _uses_openblas():
        pytest.skip("numpy is not built with OpenBLAS (OPENBLAS_CORETYPE would change nothing)")
    digests = []
    for core in ("Prescott", "Sandybridge"):  # SSE3 kernels, AVX kernels
        env = {**os.environ, "OPENBLAS_CORETYPE": core, "OPENBLAS_NUM_THREADS": "1"}
        out = subprocess.run([sys.executable, "-c", _SCRIPT, name, str(tmp_path / f"{core}.vhma")],
                             env=env, capture_output=True, text=True, timeout=600, check=True)
        digests.append(out.stdout.strip().splitlines()[-1])
    assert digests[0] == digests[1]
    # and the file records the diagnostics rounded as stated
    meta = vhma.open(tmp_path / "Prescott.vhma").meta
    for key in ("jacobian_error", "condition_number"):
        value = meta.get(key)
        if value is not None:
            assert value == float(f"{value:.{DIAGNOSTIC_DIGITS}g}")


def test_diagnostic_rounding():
    assert diagnostic(None) is None
    assert diagnostic(975.0094689363812) == 975.0
    assert diagnostic(3.777022917563187e-05) == 3.777e-05
    assert diagnostic(3.7770229175633704e-05) == diagnostic(3.777022917563187e-05)
