"""Hostile and degenerate landmark files (issue 14): totals capped, nesting and size bounded, bad indices,
weights and coinciding landmarks refused before any expensive work, affinely degenerate sets warned about.

Every refusal is an :class:`~vhma.errors.InvalidInputError` (CLI: exit 3, one line on stderr) that comes
within 2 s and a small allocation.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
import tracemalloc
import warnings
from pathlib import Path

import numpy as np
import pytest

import vhma
from vhma.cage.boxes import box_cage
from vhma.errors import InvalidInputError
from vhma.retarget.landmarks import (
    MAX_LANDMARK_PAIRS,
    DegenerateLandmarksWarning,
    Landmarks,
    Shape,
    affine_rank,
    degeneracy,
    load_landmarks,
    max_file_bytes,
    max_landmark_pairs,
    warn_if_degenerate,
)
from vhma.retarget.transfer import TransferOperator

SAMPLES = 300
#: every refusal here must come within this many CPU seconds and this many bytes of allocation
MAX_SECONDS = 2.0
MAX_BYTES = 500 << 20
AXIS = np.column_stack([0.05 * np.sin(np.arange(6)), 0.05 * np.cos(np.arange(6)), np.linspace(0.15, 1.85, 6)])


def _write(tmp_path: Path, doc, name: str = "lm.json") -> Path:
    path = tmp_path / name
    path.write_text(doc if isinstance(doc, str) else json.dumps(doc))
    return path


def _pairs(points) -> list[dict]:
    return [{"source": list(map(float, p)), "target": list(map(float, p))} for p in points]


def _refused(call, message: str) -> InvalidInputError:
    """``call()`` raises InvalidInputError matching ``message``, within the time and memory bounds."""
    tracemalloc.start()
    t = time.process_time()
    try:
        with pytest.raises(InvalidInputError, match=message) as info:
            call()
    finally:
        dt = time.process_time() - t
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    assert dt < MAX_SECONDS, f"refusal took {dt:.1f} CPU s"
    assert peak < MAX_BYTES, f"refusal allocated {peak / 2**20:.0f} MiB"
    assert "\n" not in str(info.value)
    return info.value


@pytest.fixture(scope="module")
def tube(transfer_tube):
    """A bending tube encoded on a box cage, its rest pose as a target file and a target cage."""
    return transfer_tube


# ---- totals, size, nesting -------------------------------------------------------------------------


def test_pair_totals_are_capped(tmp_path):
    rng = np.random.default_rng(0)
    many = _write(tmp_path, {"pairs": _pairs(rng.uniform(0, 1, (MAX_LANDMARK_PAIRS + 1, 3)))})
    _refused(lambda: load_landmarks(many), f"10001 landmark pairs and segments, more than the limit of {10_000}")
    # 2000 segments x 10000 samples: 192 KB that used to sample 2e7 pairs (3.7 GB)
    seg = {"source": [[0, 0, 0], [0, 0, 1]], "target": [[0, 0, 0], [0, 0, 2]], "samples": 10_000}
    bomb = _write(tmp_path, {"segments": [seg] * 2000}, "segments.json")
    _refused(lambda: load_landmarks(bomb), r"20000 landmark pairs \(with the samples of segments 0..1\)")
    fixed = _write(tmp_path, {"pairs": _pairs(AXIS), "fixed": [0] * (MAX_LANDMARK_PAIRS + 1)}, "fixed.json")
    _refused(lambda: load_landmarks(fixed), "10001 'fixed' entries")
    # exactly the limit is accepted
    assert load_landmarks(_write(tmp_path, {"segments": [seg]}, "one.json")).n_pairs == 10_000


def test_marker_file_totals_are_capped(tmp_path):
    cons = _write(tmp_path, f"{MAX_LANDMARK_PAIRS + 1}\n" + "1, 2\n" * (MAX_LANDMARK_PAIRS + 1), "m.cons")
    _refused(lambda: load_landmarks(cons), "10001 markers")
    declared = _write(tmp_path, "99999999\n1, 2\n", "declared.cons")
    _refused(lambda: load_landmarks(declared), "99999999 markers")
    yml = _write(tmp_path, "markers:\n" + '  - "1:2"\n' * (MAX_LANDMARK_PAIRS + 1), "m.yml")
    _refused(lambda: load_landmarks(yml), "10001 markers")
    huge = _write(tmp_path, "1\n1, " + "9" * 30 + "\n", "huge.cons")
    _refused(lambda: load_landmarks(huge), "beyond any mesh")
    _refused(lambda: Landmarks.from_vertex_pairs(np.ones((MAX_LANDMARK_PAIRS + 1, 2), int)), "10001 marker pairs")


def test_the_cap_follows_the_environment(tmp_path, monkeypatch):
    doc = {"pairs": _pairs(AXIS)}
    monkeypatch.setenv("VHMA_MAX_LANDMARKS", "5")
    assert max_landmark_pairs() == 5
    _refused(lambda: load_landmarks(_write(tmp_path, doc)), "6 landmark pairs and segments, more than the limit of 5")
    for off in ("none", "0"):
        monkeypatch.setenv("VHMA_MAX_LANDMARKS", off)
        assert max_landmark_pairs() is None and max_file_bytes() is None
        assert load_landmarks(_write(tmp_path, doc)).n_pairs == 6
    monkeypatch.setenv("VHMA_MAX_LANDMARKS", "lots")
    _refused(lambda: load_landmarks(_write(tmp_path, doc)), "VHMA_MAX_LANDMARKS must be an integer")
    monkeypatch.delenv("VHMA_MAX_LANDMARKS")
    assert max_landmark_pairs() == MAX_LANDMARK_PAIRS and max_file_bytes() == 4 << 20


def test_oversized_file_refused_before_it_is_read(tmp_path):
    path = tmp_path / "big.json"
    with open(path, "wb") as fh:
        fh.write(b'{"pairs": []' + b" " * (max_file_bytes() + 1) + b"}")
    _refused(lambda: load_landmarks(path), f"landmark file of {path.stat().st_size} bytes, more than the limit")
    yml = tmp_path / "big.yml"
    yml.write_bytes(b"markers: []\n" + b"#" * (max_file_bytes() + 1))
    _refused(lambda: load_landmarks(yml), "more than the limit")


@pytest.mark.parametrize("text, message", [
    ("[" * 100_000 + "]" * 100_000, "nested 100000 deep"),
    ('{"pairs": ' + "[" * 100_000 + "]" * 100_000 + "}", "nested 100001 deep"),
    ('{"pairs": [{"source": ' + "[" * 20 + "0" + "]" * 20 + ', "target": [0, 0, 0]}]}', "nested 23 deep"),
    ('{"pairs": [{"source": [' + "1" * 5000 + ', 0, 0], "target": [0, 0, 0]}]}', "not valid JSON"),
    ('{"pairs": [{"source": [1e999, 0, 0], "target": [0, 0, 0]}]}', "3 finite numbers"),
    ('{"pairs": [{"source": [0, 0, 0], "target": [0, 0, 0], "weight": ' + "9" * 400 + "}]}", "weight"),
    ('{"pairs": [{"source": [0, 0, 0], "target": [0, 0, 0], "weight": 1e300}]}', "weight .*up to 1e\\+06"),
    ('{"pairs": [{"source": [0, 0, ' + "7" * 400 + '], "target": [0, 0, 0]}]}', "3 numbers"),
    ('{"pairs": [{"source": "' + "x" * 100_000 + '", "target": [0, 0, 0]}]}', "must be 3"),
])
def test_hostile_json(tmp_path, text, message):
    error = _refused(lambda: load_landmarks(_write(tmp_path, text)), message)
    assert len(str(error)) < 400  # quoted values are abbreviated


def test_hostile_yaml(tmp_path):
    deep = _write(tmp_path, "markers: " + "[" * 5000 + "]" * 5000 + "\n", "deep.yml")
    _refused(lambda: load_landmarks(deep), "nested too deeply|not valid YAML")
    dashes = _write(tmp_path, "markers:\n  " + "- " * 5000 + "x\n", "dashes.yml")
    _refused(lambda: load_landmarks(dashes), "nested too deeply|not valid YAML")
    # a billion laughs: aliases nest 9 lists of 9 ... (str() of it would take 9^9 items)
    lines = ['a0: &a0 ["1:2", "1:2", "1:2", "1:2", "1:2", "1:2", "1:2", "1:2", "1:2"]']
    lines += [f"a{i}: &a{i} [{', '.join(f'*a{i - 1}' for _ in range(9))}]" for i in range(1, 10)]
    lines.append("markers: [*a9]")
    laughs = _write(tmp_path, "\n".join(lines) + "\n", "laughs.yml")
    _refused(lambda: load_landmarks(laughs), r"markers\[0\] must be a quoted \"source:target\" string")


# ---- cheap checks before the expensive work -------------------------------------------------------------


def _shape(points):
    return Shape(np.asarray(points, dtype=np.float64))


def test_validate_refuses_bad_indices_weights_and_coinciding_landmarks():
    shape = _shape(np.vstack([AXIS, [[0.3, 0, 1]]]))
    pairs = _pairs(AXIS)
    cases = [
        ({"pairs": [{"source_vertex": 10_000, "target": [0, 0, 1]}] + pairs[1:]},
         "pair 0: source vertex 10000 is out of range"),
        ({"pairs": pairs, "fixed": [{"target_vertex": 99}]}, "fixed target vertex 99 is out of range"),
        ({"pairs": [{**p, "weight": 0} for p in pairs]}, "all 6 landmark weights are 0"),
        ({"pairs": [pairs[2]] * 6}, "source landmarks 0 and 1 coincide .*6 landmarks coincide"),
        ({"pairs": pairs + [{"source": pairs[3]["source"], "target": [0.3, 0, 1], "name": "knee"}]},
         r"source landmarks 3 and 6 \(knee\) coincide"),
        ({"pairs": [{"source_vertex": 2, "target_vertex": 2}, {"source_vertex": 2, "target_vertex": 3}]},
         "source landmarks 0 and 1 coincide"),
        ({"pairs": pairs, "segments": [{"source": [[0, 0, 1], [0, 0, 1]], "target": [[0, 0, 0], [0, 0, 1]]}]},
         r"source landmarks 6 \(segment 0 sample 0\) and 7 \(segment 0 sample 1\) coincide"),
    ]
    for doc, message in cases:
        lm = Landmarks.from_dict(doc)
        _refused(lambda lm=lm: lm.validate(shape, shape), message)
    Landmarks.from_dict({"pairs": pairs}).validate(shape, shape)  # a sound set passes


def test_affine_rank_and_degeneracy():
    tet = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    assert affine_rank(tet) == 3 and affine_rank(tet[:3]) == 2 and affine_rank(tet[:2]) == 1
    assert affine_rank(tet[:1]) == 0 and affine_rank(np.zeros((5, 3))) == 0
    assert affine_rank(tet * 1e-9 + 1e7) == 3  # relative, not absolute: scale and offset do not matter
    assert affine_rank(AXIS) == 3
    assert degeneracy(tet, tet * 2) is None
    assert "only 1 landmark pair" in degeneracy(tet[:1], tet[:1])
    assert "the 3 source and target landmarks lie in one plane" in degeneracy(tet[:3], tet[:3])
    line = np.outer(np.linspace(0, 1, 7), [1.0, 2.0, 3.0])
    reason = degeneracy(line, np.vstack([tet, tet[:3] + 5]))
    assert "the 7 source landmarks lie on one line" in reason and "target" not in reason.split("(")[0]
    assert "source landmarks lie on one line and the 7 target landmarks lie in one plane" in degeneracy(
        line, np.column_stack([line[:, 0], line[:, 0] ** 2, np.zeros(7)]))
    with pytest.warns(DegenerateLandmarksWarning, match="lie on one line"):
        warn_if_degenerate(line, line)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert warn_if_degenerate(tet, tet) is None


# ---- the operator's constraints --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def cages():
    return box_cage([-0.6, -0.6, -0.3], [0.6, 0.6, 2.3], 2), box_cage([-0.45, -0.5, -0.2], [0.5, 0.45, 2.2], 3)


@pytest.mark.parametrize("kwargs, message", [
    ({"pinned": [[0, 0, 1.0], [0, 0, 1.0]]}, "pinned point 0 and pinned point 1 hold the same target point"),
    ({"pinned": AXIS[:1]}, r"the anchor \(pair 0\) and pinned point 0 hold the same target point"),
    ({"pinned": [[0.0, 0.0, np.nan]]}, "non-finite"),
    ({"pinned": np.column_stack([0.1 * np.cos(np.arange(200)), 0.1 * np.sin(np.arange(200)),
                                 np.linspace(0.1, 2, 200)])}, "201 positional constraints .* at most 164"),
    ({"weights": np.zeros(6)}, "weights"),
])
def test_operator_refuses_dependent_constraints(cages, kwargs, message):
    source, target = cages
    _refused(lambda: TransferOperator(source, target, AXIS, AXIS, n_samples=SAMPLES, **kwargs), message)


def test_operator_refuses_coinciding_landmarks_with_their_names(cages):
    source, target = cages
    dup = AXIS.copy()
    dup[4] = dup[1]
    names = [f"pair {i}" for i in range(6)]
    names[4] = "tail"
    _refused(lambda: TransferOperator(source, target, AXIS, dup, n_samples=SAMPLES, names=names),
             r"target landmarks 1 and 4 \(tail\) coincide")


# ---- the transfer: refused before the cage is generated -------------------------------------------------------


def test_transfer_refuses_before_generating_a_cage(tmp_path, tube, monkeypatch):
    import vhma.retarget.transfer as transfer_module

    def no_cage(*_args, **_kwargs):
        raise AssertionError("the target cage was generated before the landmarks were checked")

    monkeypatch.setattr(transfer_module, "choose_cage", no_cage)
    seq, src, target, _ = tube
    bad = [
        ({"pairs": [{"source_vertex": 5, "target_vertex": 10**6}]}, "target vertex 1000000 is out of range"),
        ({"pairs": [{**p, "weight": 0.0} for p in _pairs(AXIS)]}, "weights are 0"),
        ({"pairs": _pairs(AXIS[:1]) * 6}, "coincide"),
        ({"pairs": _pairs(AXIS), "fixed": [{"target_vertex": 10**6}]}, "fixed target vertex 1000000"),
    ]
    for doc, message in bad:
        path = _write(tmp_path, doc)
        _refused(lambda path=path: vhma.transfer(src, target, path, tmp_path / "out.vhma", n_samples=SAMPLES),
                 message)
    assert not (tmp_path / "out.vhma").exists()


def test_degenerate_but_usable_landmarks_transfer_with_a_warning(tmp_path, tube):
    seq, src, target, cage = tube
    line = {"segments": [{"source": [AXIS[0].tolist(), AXIS[-1].tolist()],
                          "target": [AXIS[0].tolist(), AXIS[-1].tolist()], "samples": 5}]}
    with pytest.warns(DegenerateLandmarksWarning, match="the 5 source and target landmarks lie on one line"):
        report = vhma.transfer(src, target, _write(tmp_path, line), tmp_path / "line.vhma", target_cage=cage,
                               n_samples=SAMPLES)
    assert report.n_landmarks == 5 and np.isfinite(vhma.open(tmp_path / "line.vhma").frames()).all()
    with warnings.catch_warnings():
        warnings.simplefilter("error", DegenerateLandmarksWarning)
        vhma.transfer(src, target, _write(tmp_path, {"pairs": _pairs(AXIS)}, "ok.json"), tmp_path / "ok.vhma",
                      target_cage=cage, n_samples=SAMPLES)


# ---- the command line ------------------------------------------------------------------------------------------


def _cli_args(tube, landmarks: Path, out: Path) -> list[str]:
    _, src, target, cage = tube
    return ["transfer", str(src), "--target", str(target), "-l", str(landmarks), "-o", str(out),
            "--target-cage", str(cage), "--samples", str(SAMPLES)]


def test_cli_refuses_hostile_landmarks_with_exit_code_3(tmp_path, tube, capsys):
    from vhma.cli.main import main

    seg = {"source": [[0, 0, 0.2], [0, 0, 1.8]], "target": [[0, 0, 0.2], [0, 0, 1.8]], "samples": 10_000}
    files = {
        "segments.json": {"segments": [seg] * 2000},
        "deep.json": "[" * 100_000 + "]" * 100_000,
        "index.json": {"pairs": [{"source_vertex": 10**6, "target": [0, 0, 1]}]},
        "weights.json": {"pairs": [{**p, "weight": 0} for p in _pairs(AXIS)]},
        "six.json": {"pairs": _pairs(AXIS[2:3]) * 6},
        "pinned.json": {"pairs": _pairs(AXIS), "fixed": [{"target": [0, 0, 1]}, {"target": [0, 0, 1]}]},
    }
    for name, doc in files.items():
        out = tmp_path / f"{name}.vhma"
        t = time.process_time()
        code = main(_cli_args(tube, _write(tmp_path, doc, name), out))
        dt = time.process_time() - t
        err = capsys.readouterr().err
        assert code == 3, (name, err)
        assert len(err.strip().splitlines()) == 1 and err.startswith("vhma transfer: error: "), (name, err)
        assert "Traceback" not in err and not out.exists()
        assert dt < MAX_SECONDS, (name, dt)
    # a usable but degenerate set: exit 0 and one warning line with the reason
    line = {"segments": [{"source": [AXIS[0].tolist(), AXIS[-1].tolist()],
                          "target": [AXIS[0].tolist(), AXIS[-1].tolist()], "samples": 5}]}
    assert main(_cli_args(tube, _write(tmp_path, line, "line.json"), tmp_path / "line.vhma") + ["-q"]) == 0
    assert capsys.readouterr().err == ""
    assert main(_cli_args(tube, _write(tmp_path, line, "line.json"), tmp_path / "line2.vhma")) == 0
    warned = [ln for ln in capsys.readouterr().err.splitlines() if "warning" in ln]
    assert len(warned) == 1 and warned[0].startswith("vhma transfer: warning: degenerate landmarks: the 5 source")


def test_cli_entry_point_one_line_and_exit_3(tmp_path, tube):
    """The real console entry point: exit status 3 and exactly one line on stderr, no traceback."""
    seg = {"source": [[0, 0, 0.2], [0, 0, 1.8]], "target": [[0, 0, 0.2], [0, 0, 1.8]], "samples": 10_000}
    for name, doc in (("bomb.json", {"segments": [seg] * 2000}), ("dup.json", {"pairs": _pairs(AXIS[:1]) * 6})):
        out = tmp_path / f"{name}.vhma"
        proc = subprocess.run([sys.executable, "-m", "vhma.cli", *_cli_args(tube, _write(tmp_path, doc, name), out)],
                              capture_output=True, text=True, timeout=120)
        assert proc.returncode == 3, proc.stderr
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("vhma transfer: error: "), proc.stderr
        assert proc.stdout == "" and not out.exists()
