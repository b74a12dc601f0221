"""glTF 2.0 import: samplers (STEP, LINEAR/slerp, CUBICSPLINE), skinning, morphs, components, corpus."""

from __future__ import annotations

import base64
import json
import struct

import numpy as np
import pytest

from vhma.errors import InvalidInputError, UnsupportedFeatureError
from vhma.io.registry import load_sequence

pygltflib = pytest.importorskip("pygltflib", reason="glTF needs pygltflib (pip install 'vhma[gltf]')")

from vhma.io.gltf import quaternion_matrices, read_gltf, sample_channel  # noqa: E402

TRI = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], dtype=np.float32)


class _Builder:
    """A tiny glTF writer for tests: one buffer as a data URI, accessors appended as needed."""

    def __init__(self):
        self.blob = bytearray()
        self.doc = {
            "asset": {"version": "2.0"},
            "buffers": [],
            "bufferViews": [],
            "accessors": [],
            "nodes": [],
            "meshes": [],
            "scenes": [{"nodes": [0]}],
            "scene": 0,
        }

    def accessor(self, array, kind, component=5126):
        arr = np.ascontiguousarray(array, dtype={5126: "<f4", 5125: "<u4", 5123: "<u2", 5121: "u1"}[component])
        while len(self.blob) % 4:
            self.blob.append(0)
        self.doc["bufferViews"].append({"buffer": 0, "byteOffset": len(self.blob), "byteLength": arr.nbytes})
        self.blob += arr.tobytes()
        count = arr.shape[0] if kind != "SCALAR" else arr.size
        acc = {
            "bufferView": len(self.doc["bufferViews"]) - 1,
            "componentType": component,
            "count": count,
            "type": kind,
        }
        if kind == "VEC3" and component == 5126:
            acc["min"], acc["max"] = arr.min(0).tolist(), arr.max(0).tolist()
        self.doc["accessors"].append(acc)
        return len(self.doc["accessors"]) - 1

    def write(self, path):
        self.doc["buffers"] = [
            {
                "byteLength": len(self.blob),
                "uri": "data:application/octet-stream;base64," + base64.b64encode(self.blob).decode(),
            }
        ]
        path.write_text(json.dumps(self.doc))
        return path


def _animated_triangle(tmp_path, path, keys, values, interpolation, extra_node=None):
    b = _Builder()
    pos = b.accessor(TRI, "VEC3")
    b.doc["meshes"].append({"primitives": [{"attributes": {"POSITION": pos}}]})
    b.doc["nodes"].append({"mesh": 0, **(extra_node or {})})
    inp = b.accessor(np.asarray(keys, np.float32), "SCALAR")
    out = b.accessor(np.asarray(values, np.float32), "VEC4" if path == "rotation" else "VEC3")
    b.doc["animations"] = [
        {
            "name": "clip",
            "samplers": [{"input": inp, "output": out, "interpolation": interpolation}],
            "channels": [{"sampler": 0, "target": {"node": 0, "path": path}}],
        }
    ]
    return b.write(tmp_path / "anim.gltf")


def test_step_sampler(tmp_path):
    f = _animated_triangle(tmp_path, "translation", [0, 1, 2], [[0, 0, 0], [10, 0, 0], [20, 0, 0]], "STEP")
    seq = load_sequence(f, fps=4)
    assert seq.n_frames == 9 and seq.metadata["duration"] == "2.0"
    shift = seq.frames[:, 0, 0]
    np.testing.assert_allclose(shift, [0, 0, 0, 0, 10, 10, 10, 10, 20])


def test_linear_translation_and_clamping(tmp_path):
    f = _animated_triangle(tmp_path, "translation", [0.5, 1.5], [[0, 0, 0], [0, 4, 0]], "LINEAR")
    seq = load_sequence(f, fps=4)  # times 0, .25, ... 1.5; before the first key the first value holds
    np.testing.assert_allclose(seq.frames[:, 0, 1], [0, 0, 0, 1, 2, 3, 4], atol=1e-6)


def test_linear_rotation_is_slerp(tmp_path):
    q90 = [0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)]  # 90 degrees about z
    f = _animated_triangle(tmp_path, "rotation", [0, 1], [[0, 0, 0, 1], q90], "LINEAR")
    seq = load_sequence(f, fps=3)
    angles = np.degrees(np.arctan2(seq.frames[:, 1, 1], seq.frames[:, 1, 0]))
    np.testing.assert_allclose(angles, [0, 30, 60, 90], atol=1e-4)  # uniform angular speed, unlike nlerp
    np.testing.assert_allclose(np.linalg.norm(seq.frames[:, 1], axis=1), 1, atol=1e-6)


def test_cubicspline_hermite(tmp_path):
    # per key: in-tangent, value, out-tangent; p(t) on [0, 2] with v0=0, v1=1, b0=3, a1=-1
    values = [[0, 0, 0], [0, 0, 0], [3, 0, 0], [-1, 0, 0], [1, 0, 0], [0, 0, 0]]
    f = _animated_triangle(tmp_path, "translation", [0, 2], values, "CUBICSPLINE")
    seq = load_sequence(f, fps=4)
    s = np.arange(9) / 8.0
    h = (
        (2 * s**3 - 3 * s**2 + 1) * 0
        + (s**3 - 2 * s**2 + s) * 2 * 3
        + (-2 * s**3 + 3 * s**2) * 1
        + (s**3 - s**2) * 2 * -1
    )
    np.testing.assert_allclose(seq.frames[:, 0, 0], h, atol=1e-6)


def test_sample_channel_cubicspline_rotation_normalized():
    keys = np.array([0.0, 1.0])
    q = np.array([[0, 0, 0, 0], [0, 0, 0, 1], [0, 0, 1, 0], [0, 0, 0, 0], [0, 0, 0.7071, 0.7071], [0, 0, 0, 0]])
    out = sample_channel(np.linspace(0, 1, 5), keys, q, "CUBICSPLINE", rotation=True)
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), 1)


def test_quaternion_matrices_match_scipy():
    from scipy.spatial.transform import Rotation

    q = np.random.default_rng(0).normal(size=(10, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    np.testing.assert_allclose(quaternion_matrices(q), Rotation.from_quat(q).as_matrix(), atol=1e-12)


def _skinned_and_morphed(tmp_path):
    """Two primitives: a skinned strip with two joints (one rotating) and a morphing triangle."""
    b = _Builder()
    strip = np.array([[0, 0, 0], [1, 0, 0], [0, 2, 0], [1, 2, 0]], np.float32)
    pos = b.accessor(strip, "VEC3")
    idx = b.accessor(np.array([0, 1, 2, 1, 3, 2], np.uint16), "SCALAR", 5123)
    joints = b.accessor(np.array([[0, 1, 0, 0]] * 4, np.uint8), "VEC4", 5121)
    weights = b.accessor(np.array([[1, 0, 0, 0], [1, 0, 0, 0], [0.5, 0.5, 0, 0], [0, 1, 0, 0]], np.float32), "VEC4")
    ibm = np.stack([np.eye(4), np.eye(4)])
    ibm[1, 3, 1] = -2.0  # joint 1 sits at y = 2 (column-major: translation in the last row here)
    ibm_acc = b.accessor(ibm.reshape(2, 16), "MAT4")
    tri = b.accessor(TRI, "VEC3")
    target = b.accessor(np.array([[0, 0, 1], [0, 0, 1], [0, 0, 1]], np.float32), "VEC3")
    b.doc["meshes"] = [
        {
            "name": "strip",
            "primitives": [{"attributes": {"POSITION": pos, "JOINTS_0": joints, "WEIGHTS_0": weights}, "indices": idx}],
        },
        {
            "name": "tri",
            "primitives": [{"attributes": {"POSITION": tri}, "targets": [{"POSITION": target}]}],
            "weights": [0.0],
        },
    ]
    b.doc["nodes"] = [
        {"children": [1, 2, 3]},
        {"name": "skinned", "mesh": 0, "skin": 0, "translation": [100, 0, 0]},  # ignored per the spec
        {"name": "root_joint", "children": [4]},
        {"name": "morph", "mesh": 1, "translation": [5, 0, 0]},
        {"name": "tip_joint", "translation": [0, 2, 0]},
    ]
    b.doc["skins"] = [{"joints": [2, 4], "inverseBindMatrices": ibm_acc}]
    q90 = [0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)]
    keys = b.accessor(np.array([0, 1], np.float32), "SCALAR")
    rot = b.accessor(np.array([[0, 0, 0, 1], q90], np.float32), "VEC4")
    w = b.accessor(np.array([0, 2], np.float32), "SCALAR")
    b.doc["animations"] = [
        {
            "name": "bend",
            "samplers": [{"input": keys, "output": rot}, {"input": keys, "output": w}],
            "channels": [
                {"sampler": 0, "target": {"node": 4, "path": "rotation"}},
                {"sampler": 1, "target": {"node": 3, "path": "weights"}},
            ],
        }
    ]
    return b.write(tmp_path / "rig.gltf")


def test_skin_and_morph_components(tmp_path):
    seq = read_gltf(_skinned_and_morphed(tmp_path), fps=1)
    assert seq.n_frames == 2 and seq.n_points == 7
    assert seq.components.tolist() == [0, 4, 7]
    assert json.loads(seq.metadata["component_names"]) == ["skinned/strip/0", "morph/tri/0"]
    assert seq.faces.tolist() == [[0, 1, 2], [1, 3, 2], [4, 5, 6]]
    end = seq.frames[1]
    # tip joint rotated 90 degrees about z at its head (0, 2): (1, 2) -> (0, 3); the skinned node's
    # translation (100, 0, 0) is ignored
    np.testing.assert_allclose(end[3], [0, 3, 0], atol=1e-6)
    np.testing.assert_allclose(end[0], [0, 0, 0], atol=1e-6)
    np.testing.assert_allclose(end[2], [0, 2, 0], atol=1e-6)  # both joints leave (0, 2) in place
    # morph weight 2 lifts z by 2, then the node's translation (5, 0, 0)
    np.testing.assert_allclose(end[4:], TRI + [5, 0, 2], atol=1e-6)
    np.testing.assert_allclose(seq.reference[4:], TRI + [5, 0, 0], atol=1e-6)


def test_choose_animation_and_errors(tmp_path):
    f = _skinned_and_morphed(tmp_path)
    assert read_gltf(f, animation="bend").metadata["animation"] == "bend"
    assert read_gltf(f, animation=0).n_frames == 2  # the clip's own keys, 0 and 1 s
    assert read_gltf(f, animation=0, fps=30).n_frames == 31
    with pytest.raises(InvalidInputError, match="no animation named 'walk'.*'bend'"):
        read_gltf(f, animation="walk")
    with pytest.raises(InvalidInputError, match="index 3"):
        read_gltf(f, animation=3)
    doc = json.loads(f.read_text())
    doc["extensionsRequired"] = ["EXT_example_geometry_codec"]
    (tmp_path / "ext.gltf").write_text(json.dumps(doc))
    with pytest.raises(UnsupportedFeatureError, match="EXT_example_geometry_codec"):
        read_gltf(tmp_path / "ext.gltf")
    doc = json.loads(f.read_text())
    doc["accessors"][0]["count"] = 400
    (tmp_path / "bad.gltf").write_text(json.dumps(doc))
    with pytest.raises(InvalidInputError, match="runs past"):
        read_gltf(tmp_path / "bad.gltf")
    (tmp_path / "junk.glb").write_bytes(b"glTF" + struct.pack("<II", 2, 99) + b"\0" * 40)
    with pytest.raises(InvalidInputError):
        read_gltf(tmp_path / "junk.glb")


def test_sparse_morph_target_and_normalized_short_positions(tmp_path):
    b = _Builder()
    q = np.array([[0, 0, 0], [32767, 0, 0], [0, -32767, 0]], np.int16)
    raw = np.zeros((3, 4), np.int16)  # 8-byte stride, as vertex attributes need
    raw[:, :3] = q
    b.doc["bufferViews"].append({"buffer": 0, "byteOffset": len(b.blob), "byteLength": raw.nbytes, "byteStride": 8})
    b.blob += raw.tobytes()
    b.doc["accessors"].append(
        {
            "bufferView": len(b.doc["bufferViews"]) - 1,
            "componentType": 5122,
            "normalized": True,
            "count": 3,
            "type": "VEC3",
            "min": [0, -32767, 0],
            "max": [32767, 0, 0],
        }
    )
    pos = len(b.doc["accessors"]) - 1
    ids = b.accessor(np.array([2], np.uint16), "SCALAR", 5123)
    vals = b.accessor(np.array([[0, 0, 5]], np.float32), "VEC3")
    b.doc["accessors"].append(
        {
            "componentType": 5126,
            "count": 3,
            "type": "VEC3",
            "min": [0, 0, 0],
            "max": [0, 0, 5],
            "sparse": {
                "count": 1,
                "indices": {"bufferView": b.doc["accessors"][ids]["bufferView"], "componentType": 5123},
                "values": {"bufferView": b.doc["accessors"][vals]["bufferView"]},
            },
        }
    )
    target = len(b.doc["accessors"]) - 1
    b.doc["meshes"] = [
        {"primitives": [{"attributes": {"POSITION": pos}, "targets": [{"POSITION": target}]}], "weights": [0.5]}
    ]
    b.doc["nodes"] = [{"mesh": 0, "scale": [2, 2, 2]}]
    b.doc["extensionsUsed"] = b.doc["extensionsRequired"] = ["KHR_mesh_quantization"]
    seq = read_gltf(b.write(tmp_path / "q.gltf"))
    np.testing.assert_allclose(seq.frames[0], [[0, 0, 0], [2, 0, 0], [0, -2, 5]], atol=1e-12)


# ---- corpus ---------------------------------------------------------------------------------------


def _hand_skinned_vertex(path, vertex: int, key: int) -> np.ndarray:
    """CesiumMan vertex ``vertex`` at keyframe ``key``, from raw accessors with scipy rotations."""
    from scipy.spatial.transform import Rotation

    g = pygltflib.GLTF2().load(str(path))
    blob = g.binary_blob()

    def acc(i):
        a = g.accessors[i]
        v = g.bufferViews[a.bufferView]
        n = {"SCALAR": 1, "VEC3": 3, "VEC4": 4, "MAT4": 16}[a.type]
        dt = {5126: "<f4", 5123: "<u2", 5121: "u1", 5125: "<u4"}[a.componentType]
        stride = v.byteStride or np.dtype(dt).itemsize * n
        start = (v.byteOffset or 0) + (a.byteOffset or 0)
        rows = [np.frombuffer(blob, dt, n, start + k * stride) for k in range(a.count)]
        return np.array(rows, dtype=np.float64)

    trs = {
        i: [
            np.array(nd.translation or [0, 0, 0.0]),
            np.array(nd.rotation or [0, 0, 0, 1.0]),
            np.array(nd.scale or [1, 1, 1.0]),
        ]
        for i, nd in enumerate(g.nodes)
    }
    anim = g.animations[0]
    for ch in anim.channels:
        out = acc(anim.samplers[ch.sampler].output)
        trs[ch.target.node][{"translation": 0, "rotation": 1, "scale": 2}[ch.target.path]] = out[key]
    parent = {c: i for i, nd in enumerate(g.nodes) for c in (nd.children or [])}

    def local(i):
        nd = g.nodes[i]
        if nd.matrix is not None:
            return np.array(nd.matrix).reshape(4, 4).T
        t, r, s = trs[i]
        m = np.eye(4)
        m[:3, :3] = Rotation.from_quat(r).as_matrix() @ np.diag(s)
        m[:3, 3] = t
        return m

    def world(i):
        return local(i) if i not in parent else world(parent[i]) @ local(i)

    prim = g.meshes[0].primitives[0]
    v = np.append(acc(prim.attributes.POSITION)[vertex], 1.0)
    joints = acc(prim.attributes.JOINTS_0)[vertex].astype(int)
    weights = acc(prim.attributes.WEIGHTS_0)[vertex]
    ibm = acc(g.skins[0].inverseBindMatrices)
    out = np.zeros(4)
    for j, w in zip(joints, weights):
        node = g.skins[0].joints[j]
        out += w * (world(node) @ ibm[j].reshape(4, 4).T @ v)
    return out[:3]


@pytest.mark.corpus
def test_corpus_cesium_man(corpus):
    path = corpus / "gltf-skinned" / "CesiumMan.glb"
    seq = load_sequence(path, fps=24)
    assert seq.frames.shape == (49, 3273, 3)  # 0 .. 2.0 s at 24 fps
    assert seq.faces.shape == (4672, 3) and seq.metadata["duration"] == "2.0"
    # keyframe 11 is at t = 0.5 s = frame 12 at 24 fps (float32 key times: tiny interpolation)
    for vertex in (0, 1234, 3000):
        expected = _hand_skinned_vertex(path, vertex, 11)
        np.testing.assert_allclose(seq.frames[12, vertex], expected, atol=1e-5)
    assert read_gltf(path, time_range=(0, 0)).n_frames == 1


@pytest.mark.corpus
def test_corpus_fox_animations(corpus):
    path = corpus / "gltf-skinned" / "Fox.glb"
    for name, duration in (("Survey", 3.41), ("Walk", 0.70), ("Run", 1.15)):
        seq = read_gltf(path, animation=name, fps=30)
        assert float(seq.metadata["duration"]) == pytest.approx(duration, abs=0.02)
        # about 30 frames per second, a frame on the last key: the clip's duration is kept
        assert seq.n_frames == int(round(float(seq.metadata["duration"]) * 30)) + 1
        assert (seq.n_frames - 1) / seq.fps == pytest.approx(float(seq.metadata["duration"]), rel=1e-9)
        assert seq.n_points == 1728 and seq.faces.shape == (576, 3)
        assert np.array_equal(seq.faces.reshape(-1), np.arange(1728))  # non-indexed soup kept as stored


@pytest.mark.corpus
def test_corpus_brainstem_components(corpus):
    seq = read_gltf(corpus / "gltf-skinned" / "BrainStem_threejs-reexport.glb", time_range=(0, 0.2))
    assert seq.n_points == 34159 and seq.faces.shape == (61666, 3)
    assert len(seq.components) == 60 and len(json.loads(seq.metadata["component_names"])) == 59
    assert float(seq.metadata["duration"]) == pytest.approx(34.88, abs=1e-4)
    extent = np.ptp(seq.frames[0], axis=0)
    assert 1.7 < extent[1] < 1.9  # a standing figure, Y-up


@pytest.mark.corpus
def test_corpus_brainstem_draco(corpus):
    pytest.importorskip("DracoPy")
    draco = read_gltf(corpus / "gltf-skinned" / "BrainStem_draco.glb", time_range=(0, 0))
    plain = read_gltf(corpus / "gltf-skinned" / "BrainStem_threejs-reexport.glb", time_range=(0, 0))
    assert draco.n_points == 34239 and draco.faces.shape == (61666, 3) and len(draco.components) == 60
    # its skeleton lives outside the scene's Z-up root, so it stays Z-up: (x, y, z) -> (x, z, -y)
    lo, hi = draco.frames[0].min(0), draco.frames[0].max(0)
    lo2, hi2 = plain.frames[0].min(0), plain.frames[0].max(0)
    np.testing.assert_allclose([lo[0], lo[2], -hi[1]], lo2, atol=2e-3)
    np.testing.assert_allclose([hi[0], hi[2], -lo[1]], hi2, atol=2e-3)


@pytest.mark.corpus
@pytest.mark.parametrize(
    "rel, frames, points, duration",
    [
        ("AnimatedMorphCube/glTF/AnimatedMorphCube.gltf", 127, 24, 4.2),
        ("AnimatedMorphSphere/glTF/AnimatedMorphSphere.gltf", 217, 1876, 7.2),
        ("SimpleMorph/glTF/SimpleMorph.gltf", 121, 3, 4.0),
    ],
)
def test_corpus_morph_samples(corpus, rel, frames, points, duration):
    seq = read_gltf(corpus / "gltf-morph-assimp" / rel, fps=30)
    assert seq.n_points == points
    assert float(seq.metadata["duration"]) == pytest.approx(duration, abs=0.04)
    assert abs(seq.n_frames - frames) <= 1


@pytest.mark.corpus
def test_corpus_simple_morph_values(corpus):
    path = corpus / "gltf-morph-assimp" / "SimpleMorph" / "glTF" / "SimpleMorph.gltf"
    g = pygltflib.GLTF2().load(str(path))
    anim = g.animations[0]
    seq = read_gltf(path, fps=1)  # keys at whole seconds
    doc = read_gltf(path, reference="bind")
    times = _raw(path, g, anim.samplers[0].input).reshape(-1)
    weights = _raw(path, g, anim.samplers[0].output).reshape(times.size, -1)
    base = _raw(path, g, g.meshes[0].primitives[0].attributes.POSITION).reshape(-1, 3)
    t0 = _raw(path, g, g.meshes[0].primitives[0].targets[0]["POSITION"]).reshape(-1, 3)
    t1 = _raw(path, g, g.meshes[0].primitives[0].targets[1]["POSITION"]).reshape(-1, 3)
    for k, t in enumerate(times):
        if float(t).is_integer():
            np.testing.assert_allclose(seq.frames[int(t)], base + weights[k, 0] * t0 + weights[k, 1] * t1, atol=1e-6)
    np.testing.assert_allclose(doc.reference, base + 0.5 * t0 + 0.5 * t1, atol=1e-6)  # mesh default weights


def _raw(path, g, index):
    a = g.accessors[index]
    v = g.bufferViews[a.bufferView]
    data = (path.parent / g.buffers[v.buffer].uri).read_bytes()
    n = {"SCALAR": 1, "VEC3": 3}[a.type] * a.count
    return np.frombuffer(data, "<f4", n, (v.byteOffset or 0) + (a.byteOffset or 0)).astype(np.float64)


@pytest.mark.corpus
@pytest.mark.slow
def test_corpus_brainstem_full(corpus):
    seq = read_gltf(corpus / "gltf-skinned" / "BrainStem_threejs-reexport.glb", fps=30)
    assert seq.n_frames == int(round(34.88 * 30)) + 1
