"""The package's shape: the import graph has no cycles, the layering rules of the README's development
section hold, every source module is in the wheel, and start-up loads only what a command uses.

The graph is read from the source with ``ast`` (imports at module level and inside functions alike),
so the rules hold for every code path, not only for the ones a test happens to run.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
import zipfile
from collections import defaultdict
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
FOLDERS = {"codec": "vhma", "cli": "vhma.cli", "bench": "vhma.bench"}
VECTORS = ROOT / "format_spec" / "vectors"


def _modules() -> dict[str, Path]:
    mods = {}
    for folder, package in FOLDERS.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            parts = path.relative_to(ROOT / folder).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            mods[".".join((package, *parts))] = path
    return mods


MODULES = _modules()


def _project_module(name: str) -> str | None:
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def _imports(path: Path) -> tuple[set[str], set[str]]:
    """``(project modules, top-level third-party packages)`` that a file imports anywhere."""
    project, external = set(), set()
    for node in ast.walk(ast.parse(path.read_text())):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0, f"{path}: relative import (the project imports absolutely)"
            names = [f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in MODULES else node.module
                     for a in node.names]
        for name in names:
            if name == "vhma" or name.startswith("vhma."):
                target = _project_module(name)
                if target:
                    project.add(target)
            else:
                external.add(name.split(".")[0])
    return project, external


GRAPH: dict[str, set[str]] = defaultdict(set)
EXTERNAL: dict[str, set[str]] = {}
for _name, _path in MODULES.items():
    _project, EXTERNAL[_name] = _imports(_path)
    GRAPH[_name] = _project - {_name}


def _reachable(start: str) -> set[str]:
    seen, todo = set(), [start]
    while todo:
        m = todo.pop()
        for n in GRAPH[m]:
            if n not in seen:
                seen.add(n)
                todo.append(n)
    return seen


def test_no_import_cycles():
    cycles = sorted(m for m in MODULES if m in _reachable(m))
    assert cycles == [], f"modules on import cycles: {cycles}"


def test_format_imports_only_errors_and_itself():
    """``vhma.format`` is the bitstream: it fits, searches and encodes nothing."""
    for name in MODULES:
        if name.startswith("vhma.format"):
            outside = {m for m in GRAPH[name] if not m.startswith("vhma.format")} - {"vhma", "vhma.errors"}
            assert outside == set(), f"{name} imports {sorted(outside)}"
            third_party = EXTERNAL[name] - set(sys.stdlib_module_names) - {"__future__"}
            assert third_party <= {"numpy", "zstandard", "constriction", "DracoPy"}, f"{name}: {third_party}"


def test_decoder_imports_nothing_of_the_encoder_side():
    reached = _reachable("vhma.decode") | {"vhma.decode"}
    encoder_side = sorted(m for m in reached if m.startswith(("vhma.encoder", "vhma.cage.generate",
                                                              "vhma.cage.decimate", "vhma.cage.envelope",
                                                              "vhma.retarget", "vhma.bench", "vhma.cli")))
    assert encoder_side == []


def test_package_inits_stay_light():
    """``import vhma`` (and of each sub-package) imports no numerical library: names load on first use."""
    for name in MODULES:
        if MODULES[name].name == "__init__.py" and not name.startswith(("vhma.bench", "vhma.cli")):
            assert EXTERNAL[name] <= {"__future__", "importlib"}, f"{name} imports {EXTERNAL[name]}"


def _loaded_after(code: str) -> set[str]:
    script = code + "\nimport sys, json; print(json.dumps(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True,
                         env={"PATH": "/usr/bin:/bin", "VHMA_BACKEND": "numpy"})
    return set(json.loads(out.stdout.strip().splitlines()[-1]))


HEAVY = ("scipy", "trimesh", "matplotlib", "pyopencl", "DracoPy", "pygltflib", "pxr", "meshio", "skimage",
         "fast_simplification", "PIL", "tqdm", "yaml", "rtree")


def _heavy(modules: set[str]) -> set[str]:
    return {m for m in modules if m.split(".")[0] in HEAVY}


def test_import_vhma_loads_no_numerical_library():
    loaded = _loaded_after("import vhma")
    assert _heavy(loaded) == set()
    assert "numpy" not in loaded


def test_help_loads_no_numerical_library():
    loaded = _loaded_after("from vhma.cli.main import main\ntry:\n    main(['--help'])\nexcept SystemExit:\n    pass")
    assert _heavy(loaded) == set()
    assert "numpy" not in loaded


def test_info_loads_only_the_container_reader():
    vector = VECTORS / "sphere-draco-mesh.vhma"
    loaded = _loaded_after(f"from vhma.cli.main import main\nmain(['info', {str(vector)!r}, '--json'])")
    assert _heavy(loaded) == set()
    assert not {m for m in loaded if m.startswith(("vhma.encoder.pipeline", "vhma.encoder.search", "vhma.cage.generate",
                                                   "vhma.retarget"))}


def test_decode_loads_no_encoder_and_no_heavy_library_but_draco():
    vector = VECTORS / "sphere-draco-mesh.vhma"
    loaded = _loaded_after(f"import vhma\nvhma.open({str(vector)!r}).frames()")
    assert _heavy(loaded) <= {"DracoPy"}
    assert not {m for m in loaded if m.startswith(("vhma.encoder.pipeline", "vhma.encoder.search", "vhma.cage.generate",
                                                   "vhma.retarget"))}


@pytest.mark.parametrize("vector", ["sphere-draco-mapped", "sphere-residual-context", "sphere-residual-prediction"])
def test_decode_loads_no_masked_arrays(vector):
    """Decoding loads no ``numpy.ma`` (``numpy.unique`` of a plain array imports it, a cost paid before
    the first frame): the decoder's sets and permutation checks sort or count instead."""
    loaded = _loaded_after(f"import vhma\nvhma.open({str(VECTORS / (vector + '.vhma'))!r}).frames()")
    assert "numpy.ma" not in loaded


def test_cli_decode_to_npz_loads_no_encoder_and_no_heavy_library_but_draco(tmp_path):
    vector = VECTORS / "sphere-draco-mesh.vhma"
    out = tmp_path / "frames.npz"
    loaded = _loaded_after(f"from vhma.cli.main import main\nmain(['decode', {str(vector)!r}, '-o', {str(out)!r}])")
    assert _heavy(loaded) <= {"DracoPy"}
    # (the CLI's encode options, a light dataclass, are loaded to register the sub-command)
    assert not {m for m in loaded if m.startswith(("vhma.encoder.pipeline", "vhma.encoder.search",
                                                   "vhma.encoder.quantize", "vhma.encoder.reference",
                                                   "vhma.cage.generate", "vhma.retarget"))}


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                           "-w", str(out), str(ROOT)], capture_output=True, text=True)
    assert proc.returncode == 0, f"pip wheel failed: {proc.stderr.strip()[-2000:]}"
    return next(out.glob("vhma-*.whl"))


def test_wheel_holds_every_source_module_and_kernel(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    in_wheel = {n[:-3].replace("/", ".").removesuffix(".__init__") for n in names if n.endswith(".py")}
    assert in_wheel == set(MODULES)
    assert "vhma/basis/kernels/basis.cl" in names
    assert "vhma/bench/landmarks/horse-elephant.json" in names
