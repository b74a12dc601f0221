"""Describe a glTF file before encoding it: clips, frames, points, components, materials, warnings.

What ``vhma probe`` prints for glTF input, read from the document alone (nothing is baked): every
animation clip with its name, duration, key count and key rate, the frames ``vhma encode`` would read
from it, the drawn primitives (points, triangles, skinning, morph targets), the static parts a
decoded ``.glb`` keeps (materials, textures, images) and what a viewer would show differently from
the stored data (skin weights that do not sum to 1, non-uniform key times).
"""

from __future__ import annotations

import warnings
from os import PathLike
from pathlib import Path

import numpy as np

from vhma.io.gltf import (
    WEIGHT_SUM_TOLERANCE,
    GltfDocument,
    _channels,
    _pick_animation,
    _Scene,
    _warn_non_unit_rotations,
    clip_key_times,
    sample_times,
)

__all__ = ["probe_gltf", "clip_names"]


def clip_names(path: str | PathLike) -> list[str]:
    """Names of the file's animation clips, in order (``"#i"`` for an unnamed clip)."""
    doc = GltfDocument(Path(path))
    return [a.name or f"#{i}" for i, a in enumerate(doc.gltf.animations or [])]


def _clip(doc, index: int, anim, fps: float | None) -> dict:
    channels = _channels(doc, anim)
    duration = max((float(c[2][-1]) for c in channels), default=0.0)
    times, rate, uniform = sample_times(channels, 0.0, duration, fps)
    return {
        "index": index,
        "name": anim.name or f"#{index}",
        "duration_seconds": duration,
        "channels": len(channels),
        "keys": int(clip_key_times(channels, 0.0, duration).size),
        "interpolations": sorted({c[4] for c in channels}),
        "frames": int(times.size),
        "frames_per_second": rate,
        "uniform_key_times": uniform,
    }


def probe_gltf(path: str | PathLike, animation: str | int | None = None, fps: float | None = None) -> dict:
    """A description of a glTF file (see the module docstring) as a JSON-ready dict.

    Parameters
    ----------
    path : str or path-like
        ``.glb`` or ``.gltf``.
    animation : str or int, optional
        The clip whose frames are counted (default the first).
    fps : float, optional
        Count frames as ``vhma encode --fps`` would read them (default: the clip's own key times).
    """
    path = Path(path)
    doc = GltfDocument(path)
    g = doc.gltf
    notes: list[str] = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        scene = _Scene(doc)
        prims = scene.primitives()
    notes += [str(w.message) for w in caught]
    components = []
    off_weights = 0
    for p in prims:
        comp = {"name": p.name, "points": int(p.positions.shape[0]),
                "triangles": 0 if p.faces is None else int(p.faces.shape[0]),
                "skinned": p.skin is not None, "morph_targets": 0 if p.targets is None else int(p.targets.shape[0])}
        if p.weights is not None:
            bad = int(np.count_nonzero(np.abs(np.abs(p.weights).sum(axis=1) - 1.0) > WEIGHT_SUM_TOLERANCE))
            comp["weights_not_summing_to_1"] = bad
            off_weights += bad
        components.append(comp)
    if off_weights:
        notes.append(f"the skin weights of {off_weights} vertices do not sum to 1; vhma normalises them as viewers "
                     "(three.js) do")
    clips = [_clip(doc, i, a, fps) for i, a in enumerate(g.animations or [])]
    for c in clips:
        if fps is None and not c["uniform_key_times"]:
            notes.append(f"clip {c['name']!r} has unevenly spaced key times; the frames keep them (the .vhma "
                         "file records them)")
    chosen = None
    if clips:
        index, _ = _pick_animation(doc, animation)
        chosen = clips[index]
    elif animation is not None:
        _pick_animation(doc, animation)  # refuses with the list of clips (none)
    if clips:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            _warn_non_unit_rotations(scene, _channels(doc, g.animations[index]), path.name)
        notes += [str(w.message).split(": ", 1)[-1] for w in caught]
    images = g.images or []
    embedded = sum(1 for im in images if im.bufferView is not None or (im.uri or "").startswith("data:"))
    return {
        "file": path.name,
        "bytes": path.stat().st_size if path.is_file() else None,
        "generator": (g.asset.generator if g.asset else None) or None,
        "extensions_used": sorted(g.extensionsUsed or []),
        "extensions_required": sorted(g.extensionsRequired or []),
        "clips": clips,
        "clip": None if chosen is None else chosen["name"],
        "frames": 1 if chosen is None else chosen["frames"],
        "frames_per_second": None if chosen is None else chosen["frames_per_second"],
        "duration_seconds": 0.0 if chosen is None else chosen["duration_seconds"],
        "points": int(sum(c["points"] for c in components)),
        "triangles": int(sum(c["triangles"] for c in components)),
        "components": components,
        "nodes": len(g.nodes or []),
        "skins": len(g.skins or []),
        "joints": int(sum(len(s.joints or []) for s in g.skins or [])),
        "materials": len(g.materials or []),
        "textures": len(g.textures or []),
        "images": len(images),
        "embedded_images": embedded,
        "warnings": notes,
    }
