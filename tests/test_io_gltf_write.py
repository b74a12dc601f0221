"""glTF export: morph-target animation, KHR_mesh_quantization within the error bound, re-import, validity."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest

from vhma.bench.deliver import validate, validator
from vhma.errors import InvalidInputError
from vhma.io.registry import load_sequence, save_sequence
from vhma.sequence import Sequence

pytest.importorskip("pygltflib", reason="reading glTF back needs pygltflib (pip install 'vhma[gltf]')")


def _glb_json(path) -> dict:
    raw = path.read_bytes()
    magic, version, total = struct.unpack_from("<III", raw)
    assert (magic, version, total) == (0x46546C67, 2, len(raw))
    length, kind = struct.unpack_from("<II", raw, 12)
    assert kind == 0x4E4F534A and length % 4 == 0
    blen, bkind = struct.unpack_from("<II", raw, 20 + length)
    assert bkind == 0x004E4942 and 28 + length + blen == len(raw)
    return json.loads(raw[20 : 20 + length])


def _wave(frames=6, far=0.0, scale=1.0, components=True):
    rng = np.random.default_rng(0)
    ref = rng.normal(size=(40, 3)) * scale + far
    t = np.arange(frames)[:, None, None]
    seq_frames = ref[None] + 0.1 * scale * np.sin(t + ref[None, :, :1])
    faces = np.concatenate([rng.integers(0, 20, size=(10, 3)), rng.integers(20, 40, size=(10, 3))])
    return Sequence(
        frames=seq_frames,
        reference=ref,
        faces=faces,
        fps=12.0,
        components=np.array([0, 20, 40]) if components else None,
        metadata={"component_names": json.dumps(["left", "right"])} if components else {},
    )


def _max_err(a, b):
    return float(np.linalg.norm(a - b, axis=-1).max())


@pytest.mark.parametrize("interpolation", ["LINEAR", "STEP"])
def test_float_round_trip(tmp_path, interpolation):
    seq = _wave()
    save_sequence(seq, tmp_path / "a.glb", interpolation=interpolation)
    doc = _glb_json(tmp_path / "a.glb")
    assert "extensionsRequired" not in doc
    prims = doc["meshes"][0]["primitives"]
    assert len(prims) == 2 and all(len(p["targets"]) == 6 for p in prims)
    assert doc["animations"][0]["samplers"][0]["interpolation"] == interpolation
    back = load_sequence(tmp_path / "a.glb", fps=12)
    assert back.n_frames == 6
    assert _max_err(back.frames, seq.frames) < 1e-5  # float32
    assert _max_err(back.reference, seq.reference) < 1e-6
    np.testing.assert_array_equal(back.faces, seq.faces)
    np.testing.assert_array_equal(back.components, seq.components)
    assert json.loads(back.metadata["component_names"]) == ["left", "right"]


@pytest.mark.parametrize(
    "far, scale, bound", [(0.0, 1.0, 1e-3), (1e4, 1.0, 0.05), (0.0, 1e-4, 1e-7), (0.0, 1.0, 0.05)]
)
def test_quantized_within_bound(tmp_path, far, scale, bound):
    seq = _wave(far=far, scale=scale)
    save_sequence(seq, tmp_path / "q.glb", max_error=bound)
    doc = _glb_json(tmp_path / "q.glb")
    assert doc["extensionsRequired"] == ["KHR_mesh_quantization"]
    storage = doc["extras"]["vhma"]["position_storage"]
    assert storage in ("int8", "int16")
    back = load_sequence(tmp_path / "q.glb", fps=12)
    assert _max_err(back.frames, seq.frames) <= bound
    assert _max_err(back.reference, seq.reference) <= bound
    pos = doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"]]
    view = doc["bufferViews"][pos["bufferView"]]
    assert view["byteStride"] % 4 == 0 and view["byteOffset"] % 4 == 0  # vertex attribute alignment


def test_coarse_bound_uses_int8_tight_bound_float(tmp_path):
    seq = _wave()
    save_sequence(seq, tmp_path / "c.glb", max_error=0.5)
    assert _glb_json(tmp_path / "c.glb")["extras"]["vhma"]["position_storage"] == "int8"
    save_sequence(seq, tmp_path / "t.glb", max_error=1e-9)
    assert _glb_json(tmp_path / "t.glb")["extras"]["vhma"]["position_storage"] == "float"


def test_point_cloud_tets_and_gltf_text(tmp_path):
    seq = _wave(components=False).replace(faces=None)
    save_sequence(seq, tmp_path / "p.gltf")
    doc = json.loads((tmp_path / "p.gltf").read_text())
    assert doc["meshes"][0]["primitives"][0]["mode"] == 0
    back = load_sequence(tmp_path / "p.gltf", fps=12)
    assert back.faces is None and _max_err(back.frames, seq.frames) < 1e-5
    tets = Sequence(frames=np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]]), tets=[[0, 1, 2, 3]])
    save_sequence(tets, tmp_path / "t.glb")
    assert load_sequence(tmp_path / "t.glb").faces.shape == (4, 3)  # the tet's boundary


def test_bad_options(tmp_path):
    with pytest.raises(InvalidInputError, match="interpolation"):
        save_sequence(_wave(), tmp_path / "x.glb", interpolation="CUBIC")
    with pytest.raises(InvalidInputError, match="max_error"):
        save_sequence(_wave(), tmp_path / "x.glb", max_error=-1)


def test_khronos_validator(tmp_path):
    command = validator()
    if command is None:
        pytest.skip("the Khronos glTF validator is not installed (npm ci in web/; or set VHMA_GLTF_VALIDATOR "
                    "to its folder)")
    seq = _wave()
    for name, opts in (("f.glb", {}), ("q.glb", {"max_error": 1e-3}), ("s.gltf", {"interpolation": "STEP"})):
        save_sequence(seq, tmp_path / name, **opts)
        report = validate(tmp_path / name, command)
        assert report["errors"] == 0 and report["warnings"] == 0, report


@pytest.mark.corpus
def test_corpus_cesium_man_round_trip(corpus, tmp_path):
    seq = load_sequence(corpus / "gltf-skinned" / "CesiumMan.glb", time_range=(0, 0.5))
    diag = float(np.linalg.norm(np.ptp(seq.frames.reshape(-1, 3), axis=0)))
    bound = 2e-4 * diag
    save_sequence(seq, tmp_path / "cm.glb", max_error=bound)
    back = load_sequence(tmp_path / "cm.glb", fps=seq.fps)
    assert back.n_frames == seq.n_frames
    assert _max_err(back.frames, seq.frames) <= bound
    np.testing.assert_array_equal(back.faces, seq.faces)
