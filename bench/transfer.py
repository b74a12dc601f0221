"""``vhma bench transfer``: deformation transfer against Sumner-Popovic ground truth, and its speed.

Accuracy. For each pair (cat-poses -> lion-poses with the corpus marker file ``markers-cat-lion.yml``,
horse-poses -> elephant-poses with the project's ``bench/landmarks/horse-elephant.json``, chosen with
the ground truth in view, and with ``horse-elephant-procedure.json``, made by the documented procedure
of :mod:`vhma.retarget.quadruped_landmarks` without it) the source
sequence is encoded to a ``.vhma`` on a generated cage (:func:`vhma.make_cage`), transferred through
the whole file pipeline onto the target reference pose and a generated target cage, decoded, and
compared with the target poses that Sumner and Popovic's deformation transfer produced (dense
correspondence). The error is the mean per-vertex distance after removing each frame's translation
(both frames centred on their centroids), in % of the target reference's bounding-box diagonal,
averaged over frames; next to it is the same error of leaving the target static (its reference pose).
Below the table, :func:`breakdown` says where the error is: by region (legs, trunk, head, tail), by
frame (split into the best global rotation onto the truth and the local shape error left after it),
and at the landmarks (rotation and stretch of the local Jacobians against the truth's).

Speed. On the cat -> lion operator (source cage of about 500 faces), or on synthetic box cages of
about 500 faces when the corpus is absent: the one-time operator set-up (landmark gradients, Hessian
Gram matrix, Cholesky factorisation, forming ``T``), and the marginal cost of one more transferred
pose, measured as the time to apply the operator to a batch of 1000 coefficient frames divided by
1000 (best of several runs), with a single-frame call beside it.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import vhma
from vhma.bench.basis import machine_info
from vhma.cage.boxes import box_cage
from vhma.cage.policy import choose_cage
from vhma.cli.output import print_json
from vhma.encoder.pipeline import encode
from vhma.errors import UsageError
from vhma.io.corpus import corpus_dir, load_corpus_sequence

__all__ = ["add_arguments", "run", "PAIRS", "ground_truth_error", "speed", "breakdown", "regions_of",
           "format_breakdown"]

_LANDMARKS = Path(__file__).resolve().parent / "landmarks"

#: pair name -> (source corpus sequence, target corpus sequence, landmark file relative to the corpus or
#: to bench/landmarks)
PAIRS = {
    "cat-lion": ("cat-poses", "lion-poses", ("corpus", "dt-markers-correspondences/markers-cat-lion.yml")),
    "horse-elephant": ("horse-poses", "elephant-poses", ("bench", "horse-elephant.json")),
    # the same pair with the landmarks of the documented procedure (no ground truth used)
    "horse-elephant-procedure": ("horse-poses", "elephant-poses", ("bench", "horse-elephant-procedure.json")),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``vhma bench transfer``."""
    parser.add_argument("--pairs", default=",".join(PAIRS), help=f"comma-separated pairs (default {','.join(PAIRS)})")
    parser.add_argument("--cage-faces", type=int, default=500, help="face budget of both cages (default 500)")
    parser.add_argument("--smoothness", type=float, default=None, help="lambda (default: the library default)")
    parser.add_argument("--samples", type=int, default=None, help="regularisation samples (default: library)")
    parser.add_argument("--cage-cache", metavar="DIR",
                        help="reuse generated cages saved in DIR (written there on first use)")
    parser.add_argument("--fix-contacts", action="store_true",
                        help="also transfer with the feet held on the ground (vhma transfer --fix-contacts) and "
                             "report the ground gaps and the error change")
    parser.add_argument("--no-speed", action="store_true", help="skip the speed measurement")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")


def ground_truth_error(transferred, truth, reference) -> tuple[float, float, list[float]]:
    """Mean per-vertex error after removing each frame's translation, in % of the reference's diagonal.

    Returns ``(transfer error, static error, per-frame transfer errors)``.
    """
    import numpy as np

    diag = float(np.linalg.norm(reference.max(0) - reference.min(0)))

    def per_frame(frames):
        out = []
        for a, b in zip(frames, truth):
            out.append(float(np.linalg.norm((a - a.mean(0)) - (b - b.mean(0)), axis=1).mean()) / diag * 100)
        return out

    ours = per_frame(transferred)
    static = per_frame([reference] * len(truth))
    return float(np.mean(ours)), float(np.mean(static)), ours


def _landmark_path(kind: str, rel: str, corpus: Path) -> Path:
    return (corpus / rel) if kind == "corpus" else (_LANDMARKS / rel)


def _run_pair(name: str, corpus: Path, args) -> dict:
    from vhma.retarget.transfer import DEFAULT_SAMPLES, DEFAULT_SMOOTHNESS, _run_transfer

    src_name, tgt_name, (kind, rel) = PAIRS[name]
    t0 = time.perf_counter()
    src = load_corpus_sequence(src_name)
    tgt = load_corpus_sequence(tgt_name)
    t_load = time.perf_counter() - t0
    t0 = time.perf_counter()
    cage_S, gen_S = _cage(src, src_name, args)
    cage_T, gen_T = _cage(tgt, tgt_name, args)
    t_cages = time.perf_counter() - t0
    print(f"vhma bench transfer:   loaded in {t_load:.1f} s, cages in {t_cages:.1f} s", file=sys.stderr)
    with tempfile.TemporaryDirectory(prefix="vhma-bench-transfer-") as tmp:
        src_path = Path(tmp) / f"{src_name}.vhma"
        out_path = Path(tmp) / f"{tgt_name}-transferred.vhma"
        t0 = time.perf_counter()
        encode(src, src_path, cage=cage_S)
        t_encode = time.perf_counter() - t0
        print(f"vhma bench transfer:   source encoded in {t_encode:.1f} s", file=sys.stderr)
        template = tgt.replace(frames=tgt.reference[None])
        report, op = _run_transfer(
            src_path, template, _landmark_path(kind, rel, corpus), out_path, cage_T,
            DEFAULT_SMOOTHNESS if args.smoothness is None else args.smoothness,
            DEFAULT_SAMPLES if args.samples is None else args.samples, "auto", args.cage_faces, None)
        t0 = time.perf_counter()
        frames = vhma.open(out_path).frames()
        t_decode = time.perf_counter() - t0
        contacts = None
        if getattr(args, "fix_contacts", False):
            contacts = _contacts(src_path, template, _landmark_path(kind, rel, corpus), Path(tmp), cage_T, args,
                                 frames, tgt)
    err, static, per_frame = ground_truth_error(frames, tgt.frames, tgt.reference)
    where = breakdown(frames, tgt.frames, tgt.reference, op.landmarks_target)
    return {
        "pair": name,
        "source": src_name,
        "target": tgt_name,
        "frames": int(frames.shape[0]),
        "landmarks": report.n_landmarks,
        "landmark_file": rel,
        "source_cage_faces": cage_S.n_faces,
        "target_cage_faces": cage_T.n_faces,
        "cage_generators": [gen_S, gen_T],
        "smoothness": op.smoothness,
        "error_percent": err,
        "static_error_percent": static,
        "per_frame_error_percent": per_frame,
        "breakdown": where,
        "contacts": contacts,
        "setup_seconds": op.setup_seconds,
        "seconds": {"load": t_load, "cages": t_cages, "encode_source": t_encode,
                    "transfer_total": report.total_seconds, "decode": t_decode},
        "_operator": op,
    }


def _contacts(src_path, template, landmarks, tmp: Path, cage_T, args, free_frames, tgt) -> dict:
    """The pair transferred again with ``fix_contacts``: ground gaps with and without, error change."""
    from vhma.retarget.contacts import ground_contact_report
    from vhma.retarget.transfer import DEFAULT_SAMPLES, DEFAULT_SMOOTHNESS, _run_transfer

    out = tmp / "contacts.vhma"
    report, op = _run_transfer(
        src_path, template, landmarks, out, cage_T,
        DEFAULT_SMOOTHNESS if args.smoothness is None else args.smoothness,
        DEFAULT_SAMPLES if args.samples is None else args.samples, "auto", args.cage_faces, None,
        fix_contacts=True)
    frames = vhma.open(out).frames()
    cc = op.contacts
    active = cc.contacts(vhma.open(src_path).motion_coefficients())
    err, _, _ = ground_truth_error(frames, tgt.frames, tgt.reference)
    return {"held_sole_frames": int(active.sum()), "soles": cc.target_soles.n_soles,
            "error_percent": err,
            "free": ground_contact_report(free_frames, tgt.reference, cc.target_soles, active),
            "fixed": ground_contact_report(frames, tgt.reference, cc.target_soles, active),
            "apply_ms_per_pose": 1e3 * report.apply_seconds / max(report.n_frames, 1), "_constraints": cc}


def _cage(seq, name: str, args):
    """The cage of a corpus sequence: from ``--cage-cache`` when there, else generated (and cached)."""

    cache = getattr(args, "cage_cache", None)
    path = Path(cache) / f"{name}-{args.cage_faces}.obj" if cache else None
    if path is not None and path.is_file():
        return vhma.Cage.load(path), f"cached {path.name}"
    choice = choose_cage(seq, args.cage_faces)
    cage, generator = choice.cage, choice.generator
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        cage.save(path)
    return cage, generator


def speed(op=None, batch: int = 1000, repeat: int = 5, contacts=None) -> dict:
    """Set-up time and marginal cost per transferred pose of an operator (built here when ``op`` is None).

    With ``contacts`` (a :class:`vhma.retarget.contacts.ContactConstraints` on ``op``), also the marginal cost
    with the contacts applied, on coefficient frames with every sole in contact (the source's rest
    coefficients plus small noise): the dearest case.
    """
    import numpy as np

    if op is None:
        from vhma.retarget.transfer import TransferOperator

        cage_S = box_cage([-1, -1, -1], [1, 1, 1], 6)  # 432 faces
        cage_T = box_cage([-1.5, -0.8, -1], [1.5, 0.8, 1], 7)  # 588 faces
        rng = np.random.default_rng(0)
        q = rng.uniform(-0.6, 0.6, (40, 3))
        op = TransferOperator(cage_S, cage_T, q, q * [1.4, 0.75, 0.9])
    rng = np.random.default_rng(1)
    W = rng.normal(size=(batch, op.n_source_functions, 3))
    op.apply(W[:2])  # warm up
    best_batch = min(_timed(lambda: op.apply(W)) for _ in range(repeat)) / batch
    one = W[0]
    best_one = min(_timed(lambda: op.apply(one), loops=50) for _ in range(repeat))
    contact_ms = None
    if contacts is not None:
        W_rest = op.source_basis.affine_coefficients(np.eye(3), np.zeros(3))
        Wc = W_rest + 1e-3 * op.source_cage.diagonal * rng.normal(size=(batch,) + W_rest.shape) / np.sqrt(
            W_rest.shape[0])
        contacts.apply(Wc[:2])
        contact_ms = 1e3 * min(_timed(lambda: contacts.apply(Wc)) for _ in range(repeat)) / batch
        held = contacts.contacts(Wc)
    return {
        "contacts_marginal_ms_per_pose": contact_ms,
        "contacts_held_fraction": None if contacts is None else float(held.mean()),
        "source_cage_faces": op.source_cage.n_faces,
        "source_functions": op.n_source_functions,
        "target_functions": op.n_target_functions,
        "setup_seconds": op.setup_seconds,
        "marginal_ms_per_pose": 1e3 * best_batch,
        "single_frame_call_ms": 1e3 * best_one,
        "batch": batch,
    }


def _timed(fn, loops: int = 1) -> float:
    t0 = time.perf_counter()
    for _ in range(loops):
        fn()
    return (time.perf_counter() - t0) / loops


def run(args: argparse.Namespace) -> int:
    """Run the suite; print a Markdown table (or JSON)."""

    names = [n.strip() for n in args.pairs.split(",") if n.strip()]
    for n in names:
        if n not in PAIRS:
            raise UsageError(f"unknown pair '{n}' (choose from {', '.join(PAIRS)})")
    corpus = corpus_dir()
    results, skipped = [], None
    if corpus is None:
        skipped = "corpus not found (../shared/corpus or $VHMA_CORPUS): ground-truth pairs skipped"
        print(f"vhma bench transfer: {skipped}", file=sys.stderr)
    else:
        for n in names:
            print(f"vhma bench transfer: {n} ...", file=sys.stderr)
            results.append(_run_pair(n, Path(corpus), args))
    speed_result = None
    if not args.no_speed:
        op = next((r["_operator"] for r in results if r["pair"] == "cat-lion"), None)
        cc = next(((r.get("contacts") or {}).get("_constraints") for r in results if r["pair"] == "cat-lion"), None)
        if cc is not None and op is not None:
            cc = type(cc)(op, cc.source_soles, cc.target_soles, cc.pairing)  # the same soles on this operator
        speed_result = speed(op, contacts=cc)
    for r in results:
        r.pop("_operator", None)
        if r.get("contacts"):
            r["contacts"].pop("_constraints", None)

    doc = {"pairs": results, "speed": speed_result, "skipped": skipped, "machine": machine_info()}
    if args.json:

        print_json("bench-transfer", json.loads(json.dumps(doc, default=str)))
        return 0
    if results:
        print("| pair | landmarks | cages (S/T faces, generator) | lambda | error % diag | static % diag | set-up s |")
        print("|---|---|---|---|---|---|---|")
        for r in results:
            print(f"| {r['source']} -> {r['target']} | {r['landmarks']} | {r['source_cage_faces']}/"
                  f"{r['target_cage_faces']} ({', '.join(dict.fromkeys(r['cage_generators']))}) | "
                  f"{r['smoothness']:g} | {r['error_percent']:.2f} | "
                  f"{r['static_error_percent']:.2f} | {r['setup_seconds']:.2f} |")
        print("\nerror: mean per-vertex distance to the Sumner-Popovic result after removing each frame's "
              "translation, % of the target's bounding-box diagonal; static: the target left in its rest pose")
        for r in results:
            print(format_breakdown(f"{r['source']} -> {r['target']}", r["breakdown"]))
        for r in results:
            c = r.get("contacts")
            if c:
                print(f"\n{r['source']} -> {r['target']} with --fix-contacts: {c['held_sole_frames']} (frame, sole) "
                      f"contacts of {c['soles']} soles; ground gap max {c['free']['max_gap_percent']:.3f} % diag "
                      f"free -> {c['fixed']['max_gap_percent']:.3f} % fixed "
                      f"(mean {c['fixed']['mean_gap_percent']:.3f}); "
                      f"error {r['error_percent']:.2f} -> {c['error_percent']:.2f} % diag "
                      f"({100 * (c['error_percent'] / r['error_percent'] - 1):+.1f} %); applied in "
                      f"{c['apply_ms_per_pose']:.2f} ms per pose")
    if speed_result:
        s = speed_result
        print(f"\nspeed (source cage {s['source_cage_faces']} faces, a_S={s['source_functions']}, "
              f"a_T={s['target_functions']}): set-up {s['setup_seconds']:.2f} s, marginal "
              f"{s['marginal_ms_per_pose']:.4f} ms per pose (batch of {s['batch']}), single-frame call "
              f"{s['single_frame_call_ms']:.4f} ms")
        if s.get("contacts_marginal_ms_per_pose") is not None:
            print(f"  with --fix-contacts: {s['contacts_marginal_ms_per_pose']:.4f} ms per pose "
                  f"({100 * s['contacts_held_fraction']:.0f} % of (pose, sole) held)")
    return 0


# ---- where the error is ---------------------------------------------------------------------------

#: regions of a quadruped standing on y = 0 and facing +z (the corpus convention), by fractions of the
#: target's bounding box: legs below ``legs`` of the height, head/neck ahead of ``head`` of the length,
#: tail behind ``tail`` of the length
_REGION_SPLIT = {"legs": 0.38, "head": 0.78, "tail": 0.12}
REGIONS = ("legs", "trunk", "head", "tail")


def regions_of(points, reference) -> list[str]:
    """The region of each point, from its place in the reference's bounding box (see ``_REGION_SPLIT``)."""
    import numpy as np

    P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    lo, hi = reference.min(0), reference.max(0)
    u = (P - lo) / np.maximum(hi - lo, 1e-300)
    out = []
    for y, z in zip(u[:, 1], u[:, 2]):
        if z >= _REGION_SPLIT["head"]:
            out.append("head")
        elif y < _REGION_SPLIT["legs"]:
            out.append("legs")
        elif z <= _REGION_SPLIT["tail"]:
            out.append("tail")
        else:
            out.append("trunk")
    return out


def _kabsch(X, Y):
    """Rotation R minimising |R X_i - Y_i| for centred point sets (rows)."""
    import numpy as np

    U, _, Vt = np.linalg.svd(Y.T @ X)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def _local_jacobians(rest, frame, centres, radius):
    """Least-squares affine Jacobian of rest -> frame over the points near each centre.

    The points within ``radius`` of the centre, or within twice its distance to the nearest point
    where that is larger (a medial centre in a thick part then sees the surrounding surface).
    """
    import numpy as np
    from scipy.spatial import cKDTree

    tree = cKDTree(rest)
    out = np.full((len(centres), 3, 3), np.nan)
    nearest = tree.query(centres, k=1)[0]
    for i, c in enumerate(centres):
        idx = tree.query_ball_point(c, max(radius, 2.0 * float(nearest[i])))
        if len(idx) < 8:
            idx = tree.query(c, k=8)[1]
        X = rest[idx] - rest[idx].mean(0)
        Y = frame[idx] - frame[idx].mean(0)
        out[i] = np.linalg.lstsq(X, Y, rcond=None)[0].T
    return out


def _polar(J):
    """Polar decomposition J = R S (R a rotation, S symmetric) of (k, 3, 3) matrices."""
    import numpy as np

    U, s, Vt = np.linalg.svd(J)
    d = np.sign(np.linalg.det(U @ Vt))
    U[:, :, 2] *= d[:, None]
    s[:, 2] *= d
    R = U @ Vt
    S = np.einsum("kji,kj,kjl->kil", Vt, s, Vt)
    return R, S


def _angle_deg(R):
    import numpy as np

    c = (np.trace(R, axis1=-2, axis2=-1) - 1) / 2
    return np.degrees(np.arccos(np.clip(c, -1, 1)))


def breakdown(transferred, truth, reference, landmarks_target=None, radius_fraction: float = 0.04) -> dict:
    """Where the transfer error is: per region, per frame, global orientation, Jacobian rotation/stretch.

    * **regions** (:func:`regions_of`): mean error (the :func:`ground_truth_error` measure, % of the
      diagonal) over the vertices of each region, and the share of the total error it holds;
    * **frames**: per frame the error, the error left after the best rotation of the whole frame onto
      the ground truth (the *local shape* error) and that rotation's angle (the *global orientation*
      error, degrees);
    * **Jacobians** at the target landmarks: the local deformation gradient of the transferred and of
      the true frame, each fitted by least squares to the vertices within ``radius_fraction`` of the
      diagonal; compared by polar decomposition ``J = R S``: the angle between the two rotations
      (degrees) and the relative difference of the stretches ``|S - S_true| / |S_true|``, per region.
    """
    import numpy as np

    diag = float(np.linalg.norm(reference.max(0) - reference.min(0)))
    reg = np.array(regions_of(reference, reference))
    frames_out, per_vertex = [], []
    for a, b in zip(transferred, truth):
        A, B = a - a.mean(0), b - b.mean(0)
        e = np.linalg.norm(A - B, axis=1) / diag * 100
        per_vertex.append(e)
        R = _kabsch(A, B)
        local = float(np.linalg.norm(A @ R.T - B, axis=1).mean() / diag * 100)
        frames_out.append({"error": float(e.mean()), "local_shape_error": local,
                           "orientation_deg": float(_angle_deg(R))})
    per_vertex = np.array(per_vertex)
    total = per_vertex.mean()
    regions = {}
    for name in REGIONS:
        m = reg == name
        if m.any():
            regions[name] = {"vertices": int(m.sum()), "error": float(per_vertex[:, m].mean()),
                             "share": float(per_vertex[:, m].sum() / per_vertex.sum()) if total > 0 else 0.0}
    out = {"regions": regions, "frames": frames_out}
    if landmarks_target is not None and len(landmarks_target):
        L = np.asarray(landmarks_target, dtype=np.float64).reshape(-1, 3)
        lreg = np.array(regions_of(L, reference))
        rot, stretch = [], []
        for a, b in zip(transferred, truth):
            Ra, Sa = _polar(_local_jacobians(reference, a, L, radius_fraction * diag))
            Rb, Sb = _polar(_local_jacobians(reference, b, L, radius_fraction * diag))
            rot.append(_angle_deg(np.einsum("kji,kjl->kil", Rb, Ra)))
            stretch.append(np.linalg.norm(Sa - Sb, axis=(1, 2)) / np.linalg.norm(Sb, axis=(1, 2)))
        rot, stretch = np.array(rot), np.array(stretch)  # (F, k)
        jac = {"all": {"rotation_deg": float(rot.mean()), "stretch": float(stretch.mean())}}
        for name in REGIONS:
            m = lreg == name
            if m.any():
                jac[name] = {"landmarks": int(m.sum()), "rotation_deg": float(rot[:, m].mean()),
                             "stretch": float(stretch[:, m].mean())}
        out["jacobians"] = jac
    return out


def format_breakdown(name: str, b: dict) -> str:
    """Markdown lines of a :func:`breakdown`."""
    lines = [f"\n{name}: error by region (% diag, share of the total)"]
    lines.append("  " + ", ".join(f"{k} {v['error']:.2f} ({100 * v['share']:.0f} %)" for k, v in b["regions"].items()))
    lines.append("  per frame: error / local shape error after the best global rotation / that rotation (deg)")
    lines.append("  " + "; ".join(f"{f['error']:.2f}/{f['local_shape_error']:.2f}/{f['orientation_deg']:.1f}"
                                  for f in b["frames"]))
    if "jacobians" in b:
        j = b["jacobians"]
        lines.append("  Jacobians at the target landmarks vs the truth: rotation error (deg) / relative stretch error")
        lines.append("  " + ", ".join(f"{k} {v['rotation_deg']:.1f}/{v['stretch']:.3f}" for k, v in j.items()))
    return "\n".join(lines)
