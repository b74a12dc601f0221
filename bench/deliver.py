"""``vhma bench deliver``: glTF round trips, ``vhma encode A.glb -o a.vhma && vhma decode a.vhma -o b.glb
--like A.glb``, measured as issue 20's must-show states them.

Per asset: the sizes of ``a.vhma`` and ``b.glb``, and the ratio ``b.glb / (a.vhma + static)`` with the
source's static parts counted two ways (:func:`glb_parts`, :func:`source_static_bytes`):

* **as exported**: every byte of ``b.glb`` but its morph targets and its animation (the base
  positions, normals, texture coordinates, indices, images and the JSON; what ``b.glb`` would be with
  no animation);
* **as in the source**: every byte of ``A.glb``/``A.gltf`` (with its buffer and image files) but those
  of its animation samplers, skins, joints and skin weights and morph targets.

The must-show asks for at most 2x. Next to it the largest distance of a point of ``b.glb`` (read back
with :func:`vhma.io.gltf.read_gltf`, merged vertices expanded) from the source's bake at its own key
times, as a fraction of the file's bound, and the Khronos glTF validator's count of errors and
warnings on ``b.glb`` where it is installed (:func:`validator`: the npm package ``gltf-validator``,
a development dependency of ``web/``, run by ``node``).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import struct
import subprocess
import sys
import tempfile
import warnings
from pathlib import Path

import numpy as np

from vhma.cli.output import print_json

__all__ = ["add_arguments", "run", "ASSETS", "glb_parts", "source_static_bytes", "round_trip", "validator",
           "validate"]

#: asset name -> its path in the corpus
ASSETS = {
    "Fox": "gltf-skinned/Fox.glb",
    "CesiumMan": "gltf-skinned/CesiumMan.glb",
    "SimpleSkin": "gltf-morph-assimp/simple_skin/simple_skin.gltf",
    "SimpleMorph": "gltf-morph-assimp/SimpleMorph/glTF/SimpleMorph.gltf",
    "AnimatedMorphCube": "gltf-morph-assimp/AnimatedMorphCube/glTF/AnimatedMorphCube.gltf",
    "AnimatedMorphSphere": "gltf-morph-assimp/AnimatedMorphSphere/glTF/AnimatedMorphSphere.gltf",
    "MorphStressTest": "gltf-morph-assimp/MorphStressTest/glTF/MorphStressTest.gltf",
    # a multi-part skinned character, 1309 keys: one mesh of 59 Draco primitives, and three.js's re-export
    # of it as 59 meshes
    "BrainStem": "gltf-skinned/BrainStem_draco.glb",
    "BrainStem-threejs": "gltf-skinned/BrainStem_threejs-reexport.glb",
}


_VALIDATE = """
const v = require(process.argv[1]); const fs = require('fs');
v.validateBytes(new Uint8Array(fs.readFileSync(process.argv[2]))).then(r => {
  console.log(JSON.stringify({errors: r.issues.numErrors, warnings: r.issues.numWarnings,
                              messages: r.issues.messages.filter(m => m.severity <= 1).map(m => m.code)}));
});
"""


def validator() -> list[str] | None:
    """``[node, -e, SCRIPT, MODULE]`` running the Khronos glTF validator (npm ``gltf-validator``), or None.

    The module is looked for in ``$VHMA_GLTF_VALIDATOR`` (its folder), under
    ``$VHMA_GLTF_VALIDATOR_DIR/node_modules``, then in the checkout's ``web/node_modules`` (``npm ci``
    in ``web/`` installs it) and ``node_modules``.
    """
    node = shutil.which("node")
    if node is None:
        return None
    root = Path(__file__).resolve().parents[1]
    candidates = []
    if os.environ.get("VHMA_GLTF_VALIDATOR"):
        candidates.append(Path(os.environ["VHMA_GLTF_VALIDATOR"]))
    if os.environ.get("VHMA_GLTF_VALIDATOR_DIR"):
        candidates.append(Path(os.environ["VHMA_GLTF_VALIDATOR_DIR"]) / "node_modules" / "gltf-validator")
    candidates += [root / "web" / "node_modules" / "gltf-validator", root / "node_modules" / "gltf-validator"]
    for module in candidates:
        if (module / "package.json").is_file():
            return [node, "-e", _VALIDATE, str(module)]
    return None


def validate(path: str | Path, command: list[str] | None = None) -> dict | None:
    """The Khronos validator's ``{"errors", "warnings", "messages"}`` (codes of the errors and warnings)
    on a ``.glb``/``.gltf``; None where it is not installed (:func:`validator`)."""
    command = command or validator()
    if command is None:
        return None
    out = subprocess.run(command + [str(path)], capture_output=True, text=True, check=True, timeout=600)
    return json.loads(out.stdout)


def _document(path: Path) -> dict:
    """The glTF JSON of a ``.glb`` or ``.gltf``."""
    data = path.read_bytes()
    if data[:4] == b"glTF":
        length = struct.unpack_from("<I", data, 12)[0]
        return json.loads(data[20:20 + length])
    return json.loads(data)


def _view_owners(doc: dict) -> dict[int, set[str]]:
    """What each bufferView holds: "target", "animation", "skin", or "static" (everything else)."""
    kinds: dict[int, str] = {}
    for mesh in doc.get("meshes", []):
        for prim in mesh.get("primitives", []):
            for name, acc in prim.get("attributes", {}).items():
                kinds[acc] = "skin" if name.startswith(("JOINTS_", "WEIGHTS_")) else "static"
            if "indices" in prim:
                kinds[prim["indices"]] = "static"
            for target in prim.get("targets", []):
                for acc in target.values():
                    kinds[acc] = "target"
    for anim in doc.get("animations", []):
        for sampler in anim.get("samplers", []):
            kinds[sampler["input"]] = kinds[sampler["output"]] = "animation"
    for skin in doc.get("skins", []):
        if "inverseBindMatrices" in skin:
            kinds[skin["inverseBindMatrices"]] = "skin"
    owners: dict[int, set[str]] = {}
    for i, acc in enumerate(doc.get("accessors", [])):
        views = [acc.get("bufferView")]
        sparse = acc.get("sparse")
        if sparse:
            views += [sparse["indices"]["bufferView"], sparse["values"]["bufferView"]]
        for v in views:
            if v is not None:
                owners.setdefault(v, set()).add(kinds.get(i, "static"))
    for image in doc.get("images", []):
        if "bufferView" in image:
            owners.setdefault(image["bufferView"], set()).add("static")
    return owners


def _view_bytes(view: dict) -> int:
    ext = (view.get("extensions") or {}).get("EXT_meshopt_compression")
    return int(ext["byteLength"] if ext else view["byteLength"])


def glb_parts(path: str | Path) -> dict:
    """``{"total", "animation", "static"}`` bytes of a deliverable: ``animation`` the bufferViews of its
    morph targets and animation samplers, ``static`` the rest of the file (JSON included)."""
    path = Path(path)
    doc = _document(path)
    owners = _view_owners(doc)
    moving = sum(_view_bytes(v) for i, v in enumerate(doc.get("bufferViews", []))
                 if owners.get(i) and owners[i] <= {"target", "animation"})
    total = path.stat().st_size
    return {"total": total, "animation": moving, "static": total - moving}


def source_static_bytes(path: str | Path) -> int:
    """The bytes of a source glTF (with its external buffers and images) but those of its animation
    samplers, skins, joints and skin weights and morph targets."""
    path = Path(path)
    doc = _document(path)
    total = path.stat().st_size
    for item in doc.get("buffers", []) + doc.get("images", []):
        uri = item.get("uri")
        if uri and not uri.startswith("data:") and (path.parent / uri).is_file():
            total += (path.parent / uri).stat().st_size
    owners = _view_owners(doc)
    buffers = doc.get("buffers", [])
    moving = 0
    for i, v in enumerate(doc.get("bufferViews", [])):
        if owners.get(i) and owners[i] <= {"target", "animation", "skin"}:
            uri = buffers[v.get("buffer", 0)].get("uri", "") if v.get("buffer", 0) < len(buffers) else ""
            # a data URI carries base64: 4 characters per 3 bytes
            moving += _view_bytes(v) * 4 // 3 if uri.startswith("data:") else _view_bytes(v)
    return total - moving


def round_trip(source: Path, folder: Path, max_error: str = "0.02%") -> dict:
    """Encode ``source``, decode the deliverable ``--like`` it, and measure both (see the module)."""
    import vhma
    from vhma.cli.commands.decode import frame_times
    from vhma.cli.main import main
    from vhma.io.gltf import read_gltf
    from vhma.io.gltf_deliver import bake_at, weld_index

    out, glb = folder / f"{source.stem}.vhma", folder / f"{source.stem}.glb"
    if main(["encode", str(source), "-o", str(out), "--max-error", max_error, "-q"]) != 0:
        raise RuntimeError(f"vhma encode {source.name} failed")
    if main(["decode", str(out), "-o", str(glb), "--like", str(source), "-q"]) != 0:
        raise RuntimeError(f"vhma decode {out.name} --like {source.name} failed")
    f = vhma.open(out)
    times = frame_times(dict((f.meta or {}).get("metadata", {}) or {}), f.n_frames, f.header.fps)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        bake, _, doc, prims = bake_at(source, None, times)
        back = read_gltf(glb)
    index = weld_index(doc, prims) if back.n_points != bake.shape[1] else np.arange(bake.shape[1])
    error = float(np.linalg.norm(back.frames[:, index] - bake, axis=2).max())
    parts = glb_parts(glb)
    vhma_bytes = out.stat().st_size
    static_source = source_static_bytes(source)
    checked = validate(glb)
    return {"asset": source.name, "vhma_bytes": vhma_bytes, "glb_bytes": parts["total"],
            "glb_animation_bytes": parts["animation"], "static_as_exported": parts["static"],
            "static_in_source": static_source,
            "ratio_static_as_exported": parts["total"] / (vhma_bytes + parts["static"]),
            "ratio_static_in_source": parts["total"] / (vhma_bytes + static_source),
            "points": int(bake.shape[1]), "points_written": int(back.n_points),
            "error_over_bound": error / f.header.max_error, "validator": checked}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``vhma bench deliver``."""
    parser.add_argument("--assets", default=",".join(ASSETS), help=f"comma-separated (default {','.join(ASSETS)})")
    parser.add_argument("--corpus", type=Path, default=None, help="corpus folder (default ../shared/corpus)")
    parser.add_argument("--max-error", default="0.02%", help="the encoder's bound (default 0.02%%)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    """Round-trip each asset; print a table (or JSON)."""
    from vhma.io.corpus import corpus_dir

    root = args.corpus or corpus_dir()
    if root is None:
        print("vhma bench deliver: corpus not found (../shared/corpus or $VHMA_CORPUS)", file=sys.stderr)
        return 1
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.assets.split(","):
            if name not in ASSETS:
                print(f"vhma bench deliver: unknown asset {name!r} (one of {', '.join(ASSETS)})", file=sys.stderr)
                return 2
            source = Path(root) / ASSETS[name]
            if not source.is_file():
                print(f"vhma bench deliver: {name}: {source} not found, skipped", file=sys.stderr)
                continue
            rows.append({"name": name, **round_trip(source, Path(tmp), args.max_error)})
    if args.json:
        print_json("bench deliver", {"assets": rows})
        return 0
    print("| asset | a.vhma B | b.glb B | points (written) | ratio, static as exported | ratio, static in source "
          "| error / bound | validator errors, warnings |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['name']} | {r['vhma_bytes']} | {r['glb_bytes']} | {r['points']} ({r['points_written']}) | "
              f"{r['ratio_static_as_exported']:.3f}x | {r['ratio_static_in_source']:.3f}x | "
              f"{r['error_over_bound']:.4f} | {_checked(r['validator'])} |")
    return 0


def _checked(result: dict | None) -> str:
    if result is None:
        return "not installed"
    codes = ", ".join(sorted(set(result["messages"])))
    return f"{result['errors']}, {result['warnings']}" + (f" ({codes})" if codes else "")
