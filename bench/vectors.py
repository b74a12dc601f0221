"""Generate the format's test vectors: ``python -m vhma.bench.vectors --write``.

Each vector is a small ``.vhma`` file plus ``.expected.npz`` with the decoded ``frames`` and the
harmonic ``coefficients``. Vectors are written once per released format version and then only read:
``tests/test_vectors.py`` decodes them on every run.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import vhma
from vhma.cage.boxes import box_cage
from vhma.sequence import Sequence
from vhma.synthetic import bending_tube, twisting_blocks

VECTOR_DIR = Path(__file__).resolve().parent.parent / "format_spec" / "vectors"


def _cases():

    tube = bending_tube(n_frames=6, rings=6, segments=8)
    cage = box_cage([-1.0, -0.5, -0.3], [1.0, 0.5, 2.4], 1)
    yield "tube-residuals-delta", tube, cage, {"max_error": "0.05%", "frames_per_group": 4}
    yield "tube-cube-lattice", tube, cage, {"max_error": "0.05%", "residual_lattice": "cube"}
    yield "tube-no-residuals", tube, cage, {"residuals": False, "frames_per_group": 3}
    blocks = twisting_blocks(n_frames=4)
    bcage = box_cage([-1.0, -0.5, -0.5], [1.0, 0.5, 0.5], 1)
    yield "blocks-components", blocks, bcage, {"max_error": 1e-3}
    rng = np.random.default_rng(7)
    pts = rng.uniform(-0.4, 0.4, size=(40, 3))
    from scipy.spatial import Delaunay

    tets = Delaunay(pts).simplices
    frames = np.stack([pts * (1 + 0.05 * k) + 0.02 * np.sin(5 * pts + k) for k in range(3)])
    tet_seq = Sequence(frames, reference=pts, tets=tets, fps=10.0)
    yield "tets-raw-points", tet_seq, box_cage([-0.6] * 3, [0.6] * 3, 1), {"max_error": "0.02%"}
    import trimesh

    sphere = trimesh.creation.icosphere(2, radius=0.5)
    V, Fc = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    waves = np.stack([V * (1 + 0.1 * np.sin(3 * V[:, [1]] + k)) for k in range(5)])
    sph = Sequence(waves, reference=V, faces=Fc, fps=25.0)
    scage = box_cage([-0.8] * 3, [0.8] * 3, 2)
    yield "sphere-draco-mapped", sph, scage, {"max_error": "0.05%", "reference_coding": "draco-mapped",
                                              "reference_bits": 12}
    long_tube = bending_tube(n_frames=20, rings=8, segments=8)
    yield "tube-low-rank-bcc", long_tube, cage, {"max_error": "0.05%", "coefficient_model": "low-rank",
                                                 "frames_per_group": 8}
    yield "sphere-draco-mesh", sph, scage, {"max_error": "0.1%", "reference_coding": "draco-mesh",
                                            "frames_per_group": 2}
    # format 1.1
    yield "sphere-draco-reordered", sph, scage, {"max_error": "0.05%", "vertex_order": "coder",
                                                 "reference_bits": 12, "frames_per_group": 4}
    rng = np.random.default_rng(11)
    ref = rng.uniform(-0.4, 0.4, (60, 3))
    modes = 0.01 * rng.standard_normal((2, 60, 3))
    residual_model = np.stack([ref * (1 + 0.03 * k) + np.sin(0.7 * k) * modes[0] + np.cos(0.4 * k) * modes[1]
                       for k in range(8)])
    yield "points-residual-model", Sequence(residual_model, reference=ref), box_cage([-0.6] * 3, [0.6] * 3, 1), {
        "max_error": "0.05%", "residual_model": 2, "frames_per_group": 3, "reference_coding": "raw"}
    # smooth per-point amplitudes on a mesh: the residual model with mesh-neighbour prediction
    amp2 = np.stack([np.sin(4 * V[:, 2]), np.cos(3 * V[:, 0])], axis=1)
    wob = np.stack([V + 0.01 * np.outer(amp2[:, 0], [1, 0, 0]) * np.sin(0.5 * k)
                    + 0.01 * np.outer(amp2[:, 1], [0, 1, 0]) * np.cos(0.3 * k) for k in range(40)])
    yield "sphere-residual-prediction", Sequence(wob, reference=V, faces=Fc, fps=25.0), scage, {
        "max_error": "0.02%", "frames_per_group": 16}
    # per-point amplitudes of three shared trajectories: the trajectory-space residual model wins
    amp = rng.standard_normal((120, 3))
    paths = 0.01 * np.stack([np.stack([np.sin(0.2 * k * (j + 1) + j * np.arange(3)) for k in range(48)])
                             for j in range(3)])  # (3, F, 3)
    ref2 = rng.uniform(-0.4, 0.4, (120, 3))
    traj = ref2[None] * (1 + 0.01 * np.arange(48)[:, None, None]) + np.einsum("ij,jtc->tic", amp, paths)
    yield "points-trajectory-model", Sequence(traj, reference=ref2), box_cage([-0.7] * 3, [0.7] * 3, 1), {
        "max_error": "0.05%", "frames_per_group": 16, "reference_coding": "raw"}
    # (format 1.2) per-point amplitudes over a mesh, of scale varying over it, on eight shared
    # trajectories: the residual model's basis and weights are context-coded
    amp3 = np.exp(2.0 * np.sin(3 * V[:, :1])) * np.stack([np.sin(5 * V[:, 0] + j) * np.cos(4 * V[:, 1] - j)
                                                          for j in range(8)], axis=1)
    paths3 = 0.004 * np.stack([np.stack([np.sin(0.15 * k * (j + 1) + j * np.arange(3)) for k in range(40)])
                               for j in range(8)])
    ctx = V[None] + np.einsum("ij,jtc->tic", amp3, paths3)
    yield "sphere-residual-context", Sequence(ctx, reference=V, faces=Fc, fps=25.0), scage, {
        "max_error": "0.005%", "frames_per_group": 16}
    # (format 1.3) group checks (every FGRP ends with the CRC-32 of its decoded integers, seeded by
    # the model chunks): residual mode 2 in three groups, the low-rank model, no residuals at all
    yield "tube-checked-delta", tube, cage, {"max_error": "0.05%", "frames_per_group": 2}
    yield "tube-checked-low-rank", long_tube, cage, {"max_error": "0.05%", "coefficient_model": "low-rank",
                                                     "frames_per_group": 8}
    yield "tube-checked-no-residuals", tube, cage, {"residuals": False, "frames_per_group": 4}
    yield "sphere-checked-context", Sequence(ctx, reference=V, faces=Fc, fps=25.0), scage, {
        "max_error": "0.005%", "frames_per_group": 8}
    # (format 1.4) the level order: every group's coefficients (FGRP), then RBAS, then every group's
    # residuals (FRES), so that the file's first bytes up to a level end decode that level; the tube
    # with per-point detail of rank 2 over time, which the residual model captures
    rng = np.random.default_rng(14)
    detail = 0.01 * rng.standard_normal((2, tube.n_points, 3))
    t = np.arange(tube.n_frames)
    weights = np.stack([np.sin(0.9 * t), np.cos(0.6 * t)], axis=1)
    detailed = tube.replace(frames=tube.frames + np.einsum("tk,kic->tic", weights, detail))
    yield "tube-level-ordered", detailed, cage, {"max_error": "0.05%", "frames_per_group": 2, "residual_model": 2,
                                                 "progressive": True}
    # (format 1.5) the geometric prediction of the residual model's per-point values (RBAS coding bit 2):
    # the context-coded sphere's amplitudes on a finer sphere, where they vary smoothly from point to
    # point (and the cage cannot follow them)
    fine = trimesh.creation.icosphere(3, radius=0.5)
    V5, F5 = np.asarray(fine.vertices), np.asarray(fine.faces)
    amp5 = np.exp(2.0 * np.sin(3 * V5[:, :1])) * np.stack(
        [np.sin(5 * V5[:, 0] + j) * np.cos(4 * V5[:, 1] - j) for j in range(8)], axis=1)
    geo = V5[None] + np.einsum("ij,jtc->tic", amp5, paths3)
    yield "sphere-geometric-prediction", Sequence(geo, reference=V5, faces=F5, fps=25.0), scage, {
        "max_error": "0.005%", "frames_per_group": 8}
    # (format 1.6) the harmonic weights of a trajectory-space residual model (RBAS coding bit 3): the
    # same motion on the rest pose's coefficients, all of it in the residual model, whose leading
    # components' weight fields the cage basis also carries (the harmonic level and the coefficients)
    yield "sphere-harmonic-weights", Sequence(geo, reference=V5, faces=F5, fps=25.0), scage, {
        "max_error": "0.005%", "frames_per_group": 8, "coefficient_model": "rest"}


def write_vectors(folder: Path = VECTOR_DIR, rewrite: bool = False, only: list[str] | None = None) -> list[Path]:
    """Encode every case not yet written (every case with ``rewrite``; of those named in ``only``, when
    given) and store its decoded values.

    ``source`` holds the encoded frames in the file's point order.
    """

    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for name, seq, cage, options in _cases():
        if only is not None and name not in only:
            continue
        path = folder / f"{name}.vhma"
        if path.exists() and not rewrite:
            continue
        report = vhma.encode(seq, path, cage=cage, backend="numpy", **options)
        f = vhma.open(path)
        source = seq.frames if report.point_order is None else seq.frames[:, report.point_order]
        np.savez_compressed(folder / f"{name}.expected.npz", frames=f.frames(), coefficients=f.coefficients(),
                            source=source)
        written.append(path)
    return written


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--write", action="store_true",
                        help="write the vectors not yet written (a new format version's)")
    parser.add_argument("--rewrite", action="store_true",
                        help="also rewrite the existing ones (never for a released version)")
    parser.add_argument("--out", type=Path, default=VECTOR_DIR)
    parser.add_argument("--only", nargs="+", metavar="NAME", help="only these vectors")
    args = parser.parse_args(argv)
    if not args.write:
        parser.error("pass --write to regenerate the vectors")
    for p in write_vectors(args.out, rewrite=args.rewrite, only=args.only):
        print(p, p.stat().st_size, "bytes")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
