"""What three.js shows: the reader's bake and the glTF deliverable against three.js's own evaluation.

``web/scripts/threejs-bake.mjs`` loads a file with three.js's GLTFLoader and evaluates its vertices
with AnimationMixer and ``Mesh.getVertexPosition`` (morph targets, then skinning), as three.js draws
them. The tests skip with the reason where Node or three.js (``cd web && npm ci``) is absent.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import warnings
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pygltflib", reason="glTF needs pygltflib (pip install 'vhma[gltf]')")

import vhma  # noqa: E402
from vhma.cli.commands.decode import frame_times  # noqa: E402
from vhma.cli.main import main  # noqa: E402
from vhma.io.gltf import read_gltf  # noqa: E402

WEB = Path(__file__).resolve().parents[1] / "web"
SCRIPT = WEB / "scripts" / "threejs-bake.mjs"


def _three_bake(path: Path, times: np.ndarray) -> np.ndarray:
    """Frames (T, m, 3) of ``path``'s first clip at ``times`` as three.js evaluates them."""
    node = shutil.which("node")
    if node is None or not (WEB / "node_modules" / "three").is_dir():
        pytest.skip("three.js is not installed (Node and `cd web && npm ci`)")
    out = subprocess.run([node, str(SCRIPT), str(path), json.dumps([float(t) for t in times])],
                         capture_output=True, text=True, check=True, timeout=120).stdout
    doc = json.loads(out)
    return np.asarray(doc["frames"], dtype=np.float64).reshape(len(times), doc["points"], 3)


def _rounded_quaternion_rig(tmp_path: Path) -> Path:
    """A skinned strip whose tip joint turns by rotation keys rounded to three decimals, as
    SimpleSkin's are (lengths 0.99985 and 1.00023, not 1)."""
    from test_io_gltf import _Builder

    b = _Builder()
    strip = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [0, 2, 0], [1, 2, 0]], np.float32)
    pos = b.accessor(strip, "VEC3")
    idx = b.accessor(np.array([0, 1, 3, 0, 3, 2, 2, 3, 5, 2, 5, 4], np.uint16), "SCALAR", 5123)
    joints = b.accessor(np.array([[0, 1, 0, 0]] * 6, np.uint8), "VEC4", 5121)
    weights = b.accessor(np.array([[1, 0, 0, 0], [1, 0, 0, 0], [0.5, 0.5, 0, 0], [0.5, 0.5, 0, 0],
                                   [0, 1, 0, 0], [0, 1, 0, 0]], np.float32), "VEC4")
    ibm = np.stack([np.eye(4), np.eye(4)])
    ibm[1, 3, 1] = -1.0  # the tip joint sits at y = 1 (column-major: translation in the last row here)
    b.doc["meshes"] = [{"primitives": [{"attributes": {"POSITION": pos, "JOINTS_0": joints, "WEIGHTS_0": weights},
                                        "indices": idx}]}]
    b.doc["nodes"] = [{"mesh": 0, "skin": 0, "children": [1]}, {"children": [2]}, {"translation": [0, 1, 0]}]
    b.doc["skins"] = [{"joints": [1, 2], "inverseBindMatrices": b.accessor(ibm.reshape(2, 16), "MAT4")}]
    keys = b.accessor(np.array([0, 0.5, 1.0, 1.5], np.float32), "SCALAR")
    rot = b.accessor(np.array([[0, 0, 0, 1], [0, 0, 0.383, 0.924], [0, 0, 0.707, 0.707], [0, 0, 0.383, 0.924]],
                              np.float32), "VEC4")
    b.doc["animations"] = [{"samplers": [{"input": keys, "output": rot}],
                            "channels": [{"sampler": 0, "target": {"node": 2, "path": "rotation"}}]}]
    return b.write(tmp_path / "rounded.gltf")


def test_reader_bakes_rounded_rotations_as_three_js_shows_them(tmp_path):
    src = _rounded_quaternion_rig(tmp_path)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        seq = read_gltf(src, fps=8)  # key times and the times between them
    assert any("3 stored rotations are not unit quaternions" in str(w.message) for w in caught)
    times = np.arange(seq.n_frames) / seq.fps
    three = _three_bake(src, times)
    scale = float(np.ptp(three.reshape(-1, 3), axis=0).max())
    np.testing.assert_allclose(seq.frames, three, atol=1e-9 * scale)


def test_simple_skin_deliverable_within_the_bound_as_three_js_shows_it(tmp_path, corpus, capsys):
    src = corpus / "gltf-morph-assimp" / "simple_skin" / "simple_skin.gltf"
    if not src.is_file():
        pytest.skip(f"{src} not in the corpus")
    out, glb = tmp_path / "skin.vhma", tmp_path / "skin.glb"
    assert main(["encode", str(src), "-o", str(out), "-q"]) == 0
    assert main(["decode", str(out), "-o", str(glb), "--like", str(src), "-q"]) == 0
    f = vhma.open(out)
    bound = f.header.max_error
    times = frame_times(dict(f.meta["metadata"]), f.n_frames, f.header.fps)
    shown_source, shown_export = _three_bake(src, times), _three_bake(glb, times)
    ratio_decoded = float(np.linalg.norm(f.frames() - shown_source, axis=2).max()) / bound
    ratio_export = float(np.linalg.norm(shown_export - shown_source, axis=2).max()) / bound
    print(f"SimpleSkin under three.js: decoded frames {ratio_decoded:.4f}x the bound, .glb {ratio_export:.4f}x")
    assert ratio_decoded <= 1.0 and ratio_export <= 1.0
