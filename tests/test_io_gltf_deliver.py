"""glTF round trips worth shipping: clips, key times, weights, meshopt input, the low-rank deliverable."""

from __future__ import annotations

import base64
import io
import json
import warnings
from pathlib import Path

import numpy as np
import pytest

import vhma
from vhma.bench.deliver import validate, validator
from vhma.cage.boxes import bounding_box_cage
from vhma.cli.main import main
from vhma.errors import InvalidInputError
from vhma.synthetic import bending_tube

pytest.importorskip("pygltflib", reason="glTF needs pygltflib (pip install 'vhma[gltf]')")

from vhma.io.gltf import read_gltf  # noqa: E402
from vhma.io.gltf_deliver import bake_at, low_rank_targets  # noqa: E402

#: uneven key times whose last is not a multiple of 1/30 s (the reader used to drop it)
KEYS = np.array([0.0, 0.3, 0.7, 1.25], np.float32)


class _Doc:
    def __init__(self):
        self.blob = bytearray()
        self.doc = {"asset": {"version": "2.0"}, "bufferViews": [], "accessors": [], "scene": 0}

    def view(self, raw: bytes, **extra) -> int:
        while len(self.blob) % 4:
            self.blob.append(0)
        self.doc["bufferViews"].append({"buffer": 0, "byteOffset": len(self.blob), "byteLength": len(raw), **extra})
        self.blob += raw
        return len(self.doc["bufferViews"]) - 1

    def accessor(self, array, kind, component=5126, **extra) -> int:
        dtype = {5126: "<f4", 5123: "<u2", 5121: "u1"}[component]
        arr = np.ascontiguousarray(array, dtype=dtype)
        acc = {"bufferView": self.view(arr.tobytes()), "componentType": component,
               "count": arr.shape[0] if kind != "SCALAR" else arr.size, "type": kind, **extra}
        if kind == "VEC3" and component == 5126:
            acc["min"], acc["max"] = arr.min(0).tolist(), arr.max(0).tolist()
        if kind == "SCALAR" and component == 5126:
            acc["min"], acc["max"] = [float(arr.min())], [float(arr.max())]
        self.doc["accessors"].append(acc)
        return len(self.doc["accessors"]) - 1

    def write(self, path: Path) -> Path:
        self.doc["buffers"] = [{"byteLength": len(self.blob),
                                "uri": "data:application/octet-stream;base64," + base64.b64encode(self.blob).decode()}]
        path.write_text(json.dumps(self.doc))
        return path


def _png() -> bytes:
    from PIL import Image

    out = io.BytesIO()
    Image.new("RGB", (4, 4), (200, 80, 40)).save(out, format="PNG")
    return out.getvalue()


def _vertex_normals(points, faces):
    n = np.zeros_like(points)
    tri = points[faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    for c in range(3):
        np.add.at(n, faces[:, c], fn)
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def _tube_source(tmp_path, weight_scale=1.0, name="tube.gltf", indexed=True) -> Path:
    """A morphing tube with normals (and morph normals), UVs, a textured material, two named clips;
    ``indexed=False``: every triangle corner its own vertex, as in Fox.glb."""
    seq = bending_tube(n_frames=3, rings=8, segments=8)
    faces = seq.faces
    corners = slice(None) if indexed else faces.reshape(-1)
    base = seq.reference.astype(np.float32)[corners]
    d = _Doc()
    targets = []
    for f in (1, 2):
        disp = (seq.frames[f] - seq.reference).astype(np.float32)[corners]
        dn = (_vertex_normals(seq.frames[f], faces) - _vertex_normals(seq.reference, faces)).astype(np.float32)
        targets.append({"POSITION": d.accessor(disp, "VEC3"), "NORMAL": d.accessor(dn[corners], "VEC3")})
    n = seq.reference.shape[0]
    uv = np.column_stack([np.linspace(0, 1, n), np.linspace(1, 0, n)]).astype(np.float32)[corners]
    normals = _vertex_normals(seq.reference, faces).astype(np.float32)[corners]
    prim = {"attributes": {"POSITION": d.accessor(base, "VEC3"), "NORMAL": d.accessor(normals, "VEC3"),
                           "TEXCOORD_0": d.accessor(uv, "VEC2")}, "material": 0, "targets": targets}
    if indexed:
        prim["indices"] = d.accessor(faces.reshape(-1), "SCALAR", 5123)
    d.doc["meshes"] = [{"name": "tube_mesh", "primitives": [prim], "weights": [0.0, 0.0]}]
    d.doc["nodes"] = [{"name": "tube_node", "mesh": 0}]
    d.doc["scenes"] = [{"nodes": [0]}]
    d.doc["images"] = [{"bufferView": d.view(_png()), "mimeType": "image/png"}]
    d.doc["samplers"] = [{"magFilter": 9729}]
    d.doc["textures"] = [{"source": 0, "sampler": 0}]
    d.doc["materials"] = [{"name": "skin", "pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}]
    w = np.array([[0, 0], [0.6, 0], [0.2, 0.9], [0, weight_scale]], np.float32)
    keys = d.accessor(KEYS, "SCALAR")
    keys2 = d.accessor(np.array([0.0, 0.5], np.float32), "SCALAR")
    d.doc["animations"] = [
        {"name": "bend", "samplers": [{"input": keys, "output": d.accessor(w.reshape(-1), "SCALAR")}],
         "channels": [{"sampler": 0, "target": {"node": 0, "path": "weights"}}]},
        {"name": "twitch", "samplers": [{"input": keys2, "output": d.accessor(np.array([0, 0, 1, 0], np.float32),
                                                                               "SCALAR")}],
         "channels": [{"sampler": 0, "target": {"node": 0, "path": "weights"}}]},
    ]
    return d.write(tmp_path / name)


def _cage(tmp_path, src):
    path = tmp_path / "cage.obj"
    frames = np.concatenate([read_gltf(src, animation=i, fps=30).frames for i in (0, 1)])
    bounding_box_cage(frames.reshape(-1, 3)).save(path)
    return path


# ---- reading --------------------------------------------------------------------------------------


def test_evenly_spaced_keys_off_the_rate_s_grid_are_recorded():
    """Keys at 37.5 per second but tens of microseconds off i / 37.5 (as BrainStem's are): a decoder that
    assumed the grid would pose a fast motion off by more than a tight bound, so the times are kept."""
    from vhma.io.gltf import on_grid, sample_times

    grid = np.arange(1309) / 37.5
    exact = grid.astype(np.float32).astype(np.float64)  # float32 rounding only
    noisy = exact + 3e-5 * np.sin(np.arange(1309))
    for keys, kept in ((exact, True), (noisy, False)):
        times, rate, uniform = sample_times([(None, None, keys)], 0.0, float(keys[-1]), None)
        assert uniform and rate == 37.5 and on_grid(times, rate) is kept


def test_default_keeps_the_clips_own_key_times_last_included(tmp_path):
    src = _tube_source(tmp_path)
    seq = read_gltf(src)
    assert seq.n_frames == KEYS.size
    times = json.loads(seq.metadata["frame_times"])
    np.testing.assert_allclose(times, KEYS, atol=1e-6)
    frames, _, _, _ = bake_at(src, 0, KEYS.astype(np.float64))
    np.testing.assert_allclose(seq.frames, frames, atol=1e-9)
    # --fps resamples explicitly, still ending on the last key: the duration is kept
    at30 = read_gltf(src, fps=30)
    assert (at30.n_frames - 1) / at30.fps == pytest.approx(1.25, abs=1e-6)
    np.testing.assert_allclose(at30.frames[-1], seq.frames[-1], atol=1e-9)


def test_skin_weights_normalised_with_a_warning_naming_the_count(tmp_path):
    from test_io_gltf import _skinned_and_morphed

    src = _skinned_and_morphed(tmp_path)
    doc = json.loads(src.read_text())
    good = read_gltf(src, fps=1)
    blob = bytearray(base64.b64decode(doc["buffers"][0]["uri"].split(",", 1)[1]))
    acc = doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"]["WEIGHTS_0"]]
    start = doc["bufferViews"][acc["bufferView"]]["byteOffset"]
    weights = np.frombuffer(bytes(blob[start : start + 64]), "<f4").reshape(4, 4).copy()
    weights[[1, 3]] *= 0.5  # two vertices whose weights sum to 0.5
    blob[start : start + 64] = weights.astype("<f4").tobytes()
    doc["buffers"][0]["uri"] = "data:application/octet-stream;base64," + base64.b64encode(bytes(blob)).decode()
    bad = tmp_path / "bad_weights.gltf"
    bad.write_text(json.dumps(doc))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        seq = read_gltf(bad, fps=1)
    messages = [str(w.message) for w in caught]
    assert any("2 vertices" in m and "normalised" in m for m in messages), messages
    np.testing.assert_allclose(seq.frames, good.frames, atol=1e-6)  # what three.js shows


def test_meshopt_compressed_views_read_as_the_plain_file(tmp_path):
    meshopt = pytest.importorskip("meshopt")
    src = _tube_source(tmp_path)
    doc = json.loads(src.read_text())
    blob = bytearray(base64.b64decode(doc["buffers"][0]["uri"].split(",", 1)[1]))
    extra = bytearray()
    for acc in doc["accessors"]:
        if acc["type"] not in ("VEC3", "VEC2"):
            continue
        view = doc["bufferViews"][acc["bufferView"]]
        raw = bytes(blob[view["byteOffset"] : view["byteOffset"] + view["byteLength"]])
        stride = {"VEC3": 12, "VEC2": 8}[acc["type"]]
        rows = np.frombuffer(raw, np.uint8).reshape(acc["count"], stride)
        packed = meshopt.encode_gltf_buffer(rows, "ATTRIBUTES")
        while len(extra) % 4:
            extra.append(0)
        view["extensions"] = {"EXT_meshopt_compression": {"buffer": 1, "byteOffset": len(extra),
                                                           "byteLength": len(packed), "byteStride": stride,
                                                           "count": acc["count"], "mode": "ATTRIBUTES"}}
        view["byteStride"] = stride
        extra += packed
        blob[view["byteOffset"] : view["byteOffset"] + view["byteLength"]] = b"\0" * view["byteLength"]
    doc["buffers"][0]["uri"] = "data:application/octet-stream;base64," + base64.b64encode(bytes(blob)).decode()
    doc["buffers"].append({"byteLength": len(extra),
                           "uri": "data:application/octet-stream;base64," + base64.b64encode(bytes(extra)).decode()})
    doc["extensionsUsed"] = doc["extensionsRequired"] = ["EXT_meshopt_compression"]
    packed_path = tmp_path / "packed.gltf"
    packed_path.write_text(json.dumps(doc))
    np.testing.assert_array_equal(read_gltf(packed_path).frames, read_gltf(src).frames)
    # a hostile count is refused before anything that size is allocated
    view = next(v for v in doc["bufferViews"] if "extensions" in v)
    view["extensions"]["EXT_meshopt_compression"]["count"] = 10**8
    (tmp_path / "hostile.gltf").write_text(json.dumps(doc))
    with pytest.raises(InvalidInputError, match="out of range"):
        read_gltf(tmp_path / "hostile.gltf")


def test_clip_names_in_probe_and_info_and_every_clip_encoded(tmp_path, capsys):
    src = _tube_source(tmp_path)
    assert main(["probe", str(src), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert [c["name"] for c in doc["clips"]] == ["bend", "twitch"]
    assert doc["clips"][0]["keys"] == 4 and doc["clips"][0]["duration_seconds"] == pytest.approx(1.25)
    assert doc["frames"] == 4 and doc["points"] == doc["components"][0]["points"] and doc["materials"] == 1
    cage = _cage(tmp_path, src)
    out = tmp_path / "tube.vhma"
    assert main(["encode", str(src), "-o", str(out), "--cage", str(cage), "--animation", "all", "-q"]) == 0
    assert sorted(p.name for p in tmp_path.glob("tube-*.vhma")) == ["tube-bend.vhma", "tube-twitch.vhma"]
    assert main(["info", str(tmp_path / "tube-twitch.vhma")]) == 0
    text = capsys.readouterr().out
    assert "clip 'twitch'" in text and "0.5 s" in text
    assert main(["info", str(tmp_path / "tube-bend.vhma"), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["animation"] == "bend" and info["clip_duration_seconds"] == pytest.approx(1.25)


# ---- the deliverable ------------------------------------------------------------------------------


def test_low_rank_targets_find_the_rank_and_keep_the_tolerance():
    rng = np.random.default_rng(3)
    ref = rng.normal(size=(50, 3))
    modes = rng.normal(size=(3, 50, 3))
    weights = rng.normal(size=(40, 3))
    frames = ref[None] + np.einsum("fk,knc->fnc", weights, modes)
    fit = low_rank_targets(frames, ref, frames, 1e-3)
    assert fit["rank"] == 3 and fit["error"] <= 1e-3
    values = np.stack([np.maximum(q / (2 ** (b - 1) - 1), -1.0) for q, b in zip(fit["targets"], fit["bits"])])
    recon = fit["base"].astype(np.float64)[None] + np.einsum("fk,knc->fnc", fit["weights"].astype(np.float64), values)
    assert np.linalg.norm(recon - frames, axis=2).max() <= 1e-3
    noisy = frames + rng.normal(scale=1e-2, size=frames.shape)
    loose = low_rank_targets(noisy, ref, noisy, 0.2)
    tight = low_rank_targets(noisy, ref, noisy, 1e-4)
    assert loose["rank"] < tight["rank"] <= 40 and tight["error"] <= 1e-4


@pytest.mark.parametrize("compress", ["none", "meshopt"])
def test_decode_like_source_is_a_deliverable(tmp_path, capsys, compress):
    if compress == "meshopt":
        pytest.importorskip("meshopt")
    src = _tube_source(tmp_path)
    cage = _cage(tmp_path, src)
    out, glb = tmp_path / "a.vhma", tmp_path / "b.glb"
    assert main(["encode", str(src), "-o", str(out), "--cage", str(cage), "--max-error", "0.05%", "-q"]) == 0
    assert main(["decode", str(out), "-o", str(glb), "--like", str(src), "--compress", compress, "--json"]) == 0
    report = json.loads(capsys.readouterr().out)["gltf"]
    f = vhma.open(out)
    bound = f.header.max_error
    # frames within the bound of the source's own bake at its key times (last key included)
    back = read_gltf(glb)
    bake, _, _, _ = bake_at(src, 0, KEYS.astype(np.float64))
    assert back.n_frames == KEYS.size
    assert np.linalg.norm(back.frames - bake, axis=2).max() <= bound
    assert float(back.metadata["duration"]) == pytest.approx(1.25, abs=1e-6)
    assert report["compared_with"].startswith("tube.gltf") and report["targets"] <= KEYS.size
    # the source's attributes, material, texture and names are kept
    doc = _glb_json(glb)
    prim = doc["meshes"][0]["primitives"][0]
    assert {"POSITION", "NORMAL", "TEXCOORD_0"} <= set(prim["attributes"]) and prim["material"] == 0
    assert doc["materials"][0]["name"] == "skin" and len(doc["images"]) == 1 and len(doc["textures"]) == 1
    assert doc["nodes"][0]["name"] == "tube_node" and doc["meshes"][0]["name"] == "tube_mesh"
    assert doc["animations"][0]["name"] == "bend"
    weights = doc["accessors"][doc["animations"][0]["samplers"][0]["output"]]
    assert weights["count"] == KEYS.size * len(prim["targets"])  # F x K weights
    normals = np.concatenate([_accessor(glb, doc, prim["attributes"]["NORMAL"])])
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-5)


@pytest.mark.parametrize("compress", ["none", "meshopt"])
def test_deliverable_passes_the_khronos_validator(tmp_path, capsys, compress):
    command = validator()
    if command is None:
        pytest.skip("the Khronos glTF validator is not installed (npm ci in web/; or set VHMA_GLTF_VALIDATOR "
                    "to its folder)")
    if compress == "meshopt":
        pytest.importorskip("meshopt")
    src = _tube_source(tmp_path)
    out, glb = tmp_path / "a.vhma", tmp_path / "b.glb"
    assert main(["encode", str(src), "-o", str(out), "--cage", str(_cage(tmp_path, src)), "-q"]) == 0
    assert main(["decode", str(out), "-o", str(glb), "--like", str(src), "--compress", compress, "-q"]) == 0
    result = validate(glb, command)
    assert result["errors"] == 0 and result["warnings"] == 0, result


def _glb_json(path: Path) -> dict:
    import struct

    data = path.read_bytes()
    length = struct.unpack_from("<I", data, 12)[0]
    return json.loads(data[20 : 20 + length])


def _accessor(path: Path, doc: dict, index: int) -> np.ndarray:
    """A plain float32 VEC3 accessor of a .glb (the deliverable's base attributes are such)."""
    import struct

    data = path.read_bytes()
    length = struct.unpack_from("<I", data, 12)[0]
    binary = data[28 + length :]
    acc = doc["accessors"][index]
    view = doc["bufferViews"][acc["bufferView"]]
    assert acc["componentType"] == 5126 and acc["type"] == "VEC3"
    stride = view.get("byteStride", 12)
    rows = np.frombuffer(binary, np.uint8, count=acc["count"] * stride, offset=view["byteOffset"])
    return rows.reshape(acc["count"], stride)[:, :12].copy().view("<f4").reshape(acc["count"], 3)


def test_glb_output_takes_the_recorded_source_beside_the_file_by_default(tmp_path, capsys):
    src = _tube_source(tmp_path)
    out = tmp_path / "a.vhma"
    assert main(["encode", str(src), "-o", str(out), "--cage", str(_cage(tmp_path, src)), "-q"]) == 0
    assert main(["decode", str(out), "-o", str(tmp_path / "b.glb"), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)["gltf"]
    assert report["compared_with"].startswith("tube.gltf") and report["materials"] == 1 and report["images"] == 1
    assert main(["decode", str(out), "-o", str(tmp_path / "c.glb")]) == 0
    assert "the source the file records" in capsys.readouterr().out
    # elsewhere (the source not beside it): the decoded frames alone
    away = tmp_path / "away"
    away.mkdir()
    (away / "a.vhma").write_bytes(out.read_bytes())
    assert main(["decode", str(away / "a.vhma"), "-o", str(away / "b.glb"), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)["gltf"]
    assert report["compared_with"] == "decoded frames" and report["materials"] == 0


def test_like_refused_for_other_outputs_and_sources_before_decoding(tmp_path, capsys, monkeypatch):
    src = _tube_source(tmp_path)
    fake = tmp_path / "x.vhma"
    fake.write_bytes(b"never read")

    def forbidden(*args, **kwargs):
        raise AssertionError("decoded before the arguments were checked")

    monkeypatch.setattr(vhma, "open", forbidden)
    assert main(["decode", str(fake), "-o", str(tmp_path / "y.npz"), "--like", str(src)]) == 2
    assert main(["decode", str(fake), "-o", str(tmp_path / "y.glb"), "--like", str(tmp_path / "s.obj")]) == 2
    assert main(["decode", str(fake), "-o", str(tmp_path / "y.glb"), "--like", str(tmp_path / "none.glb")]) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tube.gltf", "x.vhma"]


def test_identical_vertices_merged_within_the_bound_and_kept_with_no_weld(tmp_path, capsys):
    from vhma.io.gltf_deliver import weld_index

    src = _tube_source(tmp_path, indexed=False)
    tube = bending_tube(n_frames=3, rings=8, segments=8)
    cage = _cage(tmp_path, src)
    out, glb, whole = tmp_path / "a.vhma", tmp_path / "b.glb", tmp_path / "c.glb"
    assert main(["encode", str(src), "-o", str(out), "--cage", str(cage), "--max-error", "0.05%", "-q"]) == 0
    assert main(["decode", str(out), "-o", str(glb), "--like", str(src), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)["gltf"]
    corners = tube.faces.size
    assert report["points"] == corners and report["points_written"] == tube.n_points
    bound = vhma.open(out).header.max_error
    bake, _, doc, prims = bake_at(src, 0, KEYS.astype(np.float64))
    index = weld_index(doc, prims)
    back = read_gltf(glb)
    assert back.n_points == tube.n_points and np.linalg.norm(back.frames[:, index] - bake, axis=2).max() <= bound
    # the same triangles: each source corner's triangle drawn on its merged vertex
    assert (back.faces.reshape(-1) == index).all()
    assert main(["decode", str(out), "-o", str(whole), "--like", str(src), "--no-weld", "-q"]) == 0
    assert read_gltf(whole).n_points == corners and whole.stat().st_size > glb.stat().st_size


def test_the_rank_fit_within_the_bound_of_a_bake_needs_fewer_targets_than_the_plain_fit():
    rng = np.random.default_rng(5)
    ref = rng.normal(size=(200, 3))
    modes = rng.normal(size=(4, 200, 3))
    bake = ref[None] + np.einsum("fk,knc->fnc", rng.normal(size=(30, 4)), modes)
    noise = rng.normal(size=bake.shape)
    bound = 0.05
    decoded = bake + 0.97 * bound * noise / np.linalg.norm(noise, axis=2, keepdims=True)  # near the bound
    fit = low_rank_targets(decoded, ref, bake, bound)
    plain = low_rank_targets(decoded, ref, decoded, bound)  # within the bound of the decoded frames
    assert fit["rank"] <= 6 < plain["rank"] and fit["error"] <= bound


def test_no_weld_refused_for_other_outputs_before_decoding(tmp_path, capsys):
    fake = tmp_path / "x.vhma"
    fake.write_bytes(b"never read")
    assert main(["decode", str(fake), "-o", str(tmp_path / "y.npz"), "--no-weld"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--no-weld" in err[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.vhma"]


def test_each_mesh_has_its_own_targets_and_weights(tmp_path):
    """Two parts, one still and one bending: the still one gets no morph targets (a joint fit would give
    it the bending one's), the moving one its own; every point stays within the tolerance and the file
    validates."""
    from vhma.bench.deliver import _document
    from vhma.io.gltf_deliver import write_deliverable
    from vhma.sequence import Sequence

    tube = bending_tube(n_frames=12)
    still = tube.reference + np.array([3.0, 0.0, 0.0])
    m = tube.n_points
    frames = np.concatenate([np.broadcast_to(still, tube.frames.shape), tube.frames], axis=1)
    seq = Sequence(frames, reference=np.concatenate([still, tube.reference]),
                   faces=np.concatenate([tube.faces, tube.faces + m]), components=np.array([0, m, 2 * m]))
    tolerance = 2e-3 * float(np.ptp(frames.reshape(-1, 3), axis=0).max())
    report = write_deliverable(seq, tmp_path / "two.glb", tolerance)
    doc = _document(tmp_path / "two.glb")
    counts = [len(mesh["primitives"][0].get("targets", [])) for mesh in doc["meshes"]]
    assert counts[0] == 0 and counts[1] > 0 and report.targets == counts[1] and report.meshes_animated == 1
    assert [ch["target"]["node"] for ch in doc["animations"][0]["channels"]] == [1]
    back = read_gltf(tmp_path / "two.glb")
    assert back.frames.shape == frames.shape
    assert np.linalg.norm(back.frames - frames, axis=2).max() <= tolerance
    checked = validate(tmp_path / "two.glb")
    if checked is not None:
        assert checked["errors"] == 0 and checked["warnings"] == 0, checked


def test_a_part_that_turns_in_place_gets_targets_for_its_normals():
    """A small ring turning a quarter turn about its axis moves its points by less than the tolerance
    (no position target needed) but turns its normals by 90 degrees: it gets normal-only targets until
    its morph normals are within the normal tolerance."""
    from vhma.io.gltf_deliver import NORMAL_TOLERANCE_DEGREES, _fit_normals, _Part

    angles = np.linspace(0.0, np.pi / 2, 16)
    around = np.linspace(0.0, 2 * np.pi, 24, endpoint=False)
    ring = np.column_stack([np.cos(around), np.sin(around), np.zeros_like(around)])
    turn = np.stack([np.column_stack([np.cos(around + a), np.sin(around + a), np.zeros_like(around)])
                     for a in angles])
    frames, reference, normals = 0.01 * turn, 0.01 * ring, turn
    part = _Part(0, ring.shape[0], None, None, low_rank_targets(frames, reference, frames, 0.02))
    assert part.k == 0
    _fit_normals(part, normals)
    assert part.j > 0 and part.normal_degrees <= NORMAL_TOLERANCE_DEGREES
    posed = part.normal_base[None] + np.einsum("fj,jmc->fmc", part.normal_only_weights.astype(np.float64),
                                               part.normal_only / 127.0)
    posed /= np.linalg.norm(posed, axis=2, keepdims=True)
    worst = np.degrees(np.arccos(np.clip(np.sum(posed * normals, axis=2), -1, 1))).max()
    assert worst <= NORMAL_TOLERANCE_DEGREES + 1e-9
