"""Built-in synthetic animations and cages: the demo's default input and the tests' fixtures."""

from __future__ import annotations

import numpy as np

from vhma.sequence import Sequence

__all__ = ["bending_tube", "bending_tube_frames", "twisting_blocks"]


def _tube_mesh(length: float, radius: float, rings: int, segments: int) -> tuple[np.ndarray, np.ndarray]:
    """A closed tube along z from 0 to ``length`` (capped), as vertices and outward triangles."""
    z = np.linspace(0.0, length, rings)
    theta = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    ring = np.stack([radius * np.cos(theta), radius * np.sin(theta)], 1)
    side = np.concatenate([np.column_stack([ring, np.full(segments, zi)]) for zi in z])
    caps = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, length]])
    V = np.vstack([side, caps])
    faces = []
    for r in range(rings - 1):
        for s in range(segments):
            a = r * segments + s
            b = r * segments + (s + 1) % segments
            c, d = a + segments, b + segments
            faces += [[a, b, d], [a, d, c]]
    bottom, top = len(V) - 2, len(V) - 1
    last = (rings - 1) * segments
    for s in range(segments):
        faces.append([bottom, (s + 1) % segments, s])
        faces.append([top, last + s, last + (s + 1) % segments])
    return V, np.asarray(faces, dtype=np.int64)


def bending_tube(n_frames: int = 24, rings: int = 40, segments: int = 24, seed: int = 0) -> Sequence:
    """A capped tube (about 1000 points) that bends back and forth, with a small wobble.

    Deterministic for a given ``seed``. The tube spans z in [0, 2] with radius 0.25; every frame stays
    inside :func:`vhma.cage.boxes.box_cage` of the default size.
    """
    V, F, frames = bending_tube_frames(n_frames, rings, segments, seed)
    return Sequence(np.asarray(list(frames)), reference=V, faces=F, fps=24.0, metadata={"name": "bending-tube"})


def bending_tube_frames(n_frames: int = 24, rings: int = 40, segments: int = 24, seed: int = 0):
    """``(reference (m, 3), faces, frames)`` of :func:`bending_tube`, the frames an iterator of
    (m, 3) arrays made one at a time (a long or large tube never held whole)."""
    length, radius = 2.0, 0.25
    V, F = _tube_mesh(length, radius, rings, segments)
    rng = np.random.default_rng(seed)
    phase = rng.uniform(0, 2 * np.pi)

    def frames():
        for t in range(n_frames):
            angle = 0.6 * np.sin(2 * np.pi * t / n_frames + phase)  # total bend angle
            P = V.copy()
            s = P[:, 2] / length  # 0..1 along the tube
            curvature = angle / length
            if abs(curvature) < 1e-12:
                bent = P
            else:
                rad = 1.0 / curvature
                th = s * angle
                x = P[:, 0]
                bent = P.copy()
                bent[:, 0] = rad - (rad - x) * np.cos(th)
                bent[:, 2] = (rad - x) * np.sin(th)
            bent[:, 1] += 0.03 * np.sin(3 * np.pi * s + t * 0.4)
            yield bent

    return V, F, frames()


def twisting_blocks(n_frames: int = 12) -> Sequence:
    """Three separate boxes (a multi-component mesh) that rotate rigidly, each about its own axis."""
    import trimesh

    parts, faces, offsets = [], [], [0]
    centres = np.array([[-0.6, 0.0, 0.0], [0.0, 0.0, 0.0], [0.6, 0.0, 0.0]])
    for c in centres:
        box = trimesh.creation.box(extents=(0.3, 0.3, 0.3))
        faces.append(np.asarray(box.faces) + offsets[-1])
        parts.append(np.asarray(box.vertices) + c)
        offsets.append(offsets[-1] + len(box.vertices))
    V = np.vstack(parts)
    frames = []
    for t in range(n_frames):
        P = V.copy()
        for i, c in enumerate(centres):
            th = 0.5 * np.sin(2 * np.pi * t / n_frames + i)
            Rz = np.array([[np.cos(th), -np.sin(th), 0], [np.sin(th), np.cos(th), 0], [0, 0, 1]])
            sl = slice(offsets[i], offsets[i + 1])
            P[sl] = (V[sl] - c) @ Rz.T + c
        frames.append(P)
    return Sequence(np.asarray(frames), reference=V, faces=np.vstack(faces), components=np.asarray(offsets),
                    fps=12.0, metadata={"name": "twisting-blocks"})
