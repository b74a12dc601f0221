"""Fuzzing the encoder's input readers (issue 14): npz, OBJ (file and folder), glTF/GLB and landmark JSON.

Every hostile input is read (or refused with a :class:`~vhma.errors.VhmaError`) within 2 s; nothing else
escapes, numpy warns about nothing. A short random run of a few hundred inputs, the command line of
``python -m vhma.bench.fuzz --target readers``, and a replay of every saved finding under
``tests/regressions/readers/`` (each was an escaping exception or a numpy warning before its fix).
"""

from __future__ import annotations

import json
import random
import subprocess
import sys
import time
from pathlib import Path

import pytest

from vhma.bench.fuzz import (
    READER_KINDS,
    main,
    pack_reader_input,
    random_reader_mutation,
    read_everything,
    read_path,
    reader_seed_files,
    unpack_reader_input,
    write_reader_input,
)

REGRESSIONS = Path(__file__).parent / "regressions" / "readers"
#: no hostile input may take longer than this (seconds of CPU time)
MAX_SECONDS = 2.0


@pytest.fixture(scope="module")
def seeds() -> dict[str, bytes]:
    return reader_seed_files()


def _timed(data: bytes) -> str:
    t = time.process_time()
    try:
        outcome = read_everything(data)
    except Exception as exc:  # pragma: no cover - a finding
        kind = unpack_reader_input(data)[0] if unpack_reader_input(data) else "?"
        raise AssertionError(f"{type(exc).__name__} escaped reading a hostile {kind} input: {exc}") from exc
    dt = time.process_time() - t
    assert dt < MAX_SECONDS, f"a hostile input took {dt:.1f} s"
    return outcome


def test_seeds_cover_every_reader_and_read(seeds):
    kinds = {unpack_reader_input(data)[0] for data in seeds.values()}
    expected = set(READER_KINDS)
    try:
        import pygltflib  # noqa: F401
    except ImportError:
        expected -= {"gltf", "glb"}
    assert kinds == expected
    for name, data in seeds.items():
        assert len(data) < 16_000, name
        assert read_everything(data) == "ok", name


def test_packing_round_trip_and_safe_names(tmp_path):
    files = [("frame_1.obj", b"v 0 0 0\n"), ("../../escape", b"v 1 1 1\n"), ("", b"")]
    kind, back = unpack_reader_input(pack_reader_input("objs", files))
    assert kind == "objs" and back[0] == files[0]
    assert [name for name, _ in back[1:]] == ["_.._escape.obj", "frame_2.obj"]  # nothing leaves the folder
    path, _ = write_reader_input(pack_reader_input("objs", files), tmp_path)
    assert sorted(p.name for p in path.iterdir()) == ["_.._escape.obj", "frame_1.obj", "frame_2.obj"]
    assert unpack_reader_input(b"npz:abc") == ("npz", b"abc")
    assert unpack_reader_input(b"zip:abc") is None and read_everything(b"garbage") == "skipped"


def test_mutations_keep_the_kind_and_stay_small(seeds):
    rng = random.Random(5)
    for name, data in seeds.items():
        kind = unpack_reader_input(data)[0]
        for _ in range(20):
            out = random_reader_mutation(data, rng)
            assert unpack_reader_input(out)[0] == kind, name
            assert len(out) < (1 << 20) + 16


def test_short_random_run(seeds):
    """A few hundred stacked random mutations across every reader: refused or read, never an escape."""
    rng = random.Random(2024)
    pool = list(seeds.values())
    outcomes: dict[str, int] = {}
    for _ in range(400):
        data = rng.choice(pool)
        for _ in range(rng.randint(1, 3)):
            data = random_reader_mutation(data, rng)
        outcome = _timed(data)
        outcomes[outcome] = outcomes.get(outcome, 0) + 1
    assert outcomes.get("rejected", 0) > 100 and outcomes.get("ok", 0) > 20, outcomes


def _regression_files():
    return sorted(p for p in REGRESSIONS.iterdir() if p.is_dir() or p.suffix in (".npz", ".obj", ".gltf", ".glb",
                                                                                ".json"))


@pytest.mark.parametrize("path", _regression_files(), ids=lambda p: p.name)
def test_regressions(path):
    """Each saved finding is now refused (or read), within the time bound."""
    if path.suffix in (".gltf", ".glb"):
        pytest.importorskip("pygltflib")
    t = time.process_time()
    outcome = read_path(path)
    assert time.process_time() - t < MAX_SECONDS
    assert outcome in ("ok", "rejected")


def test_encoder_refuses_regressions_with_exit_code_3_and_one_line(tmp_path):
    """``vhma encode`` on some of the saved findings: exit 3, one line on stderr, nothing written."""
    names = [p for p in _regression_files() if p.name.startswith(("npz-header-declares", "npz-fps-array",
                                                                  "npz-metadata-nested", "obj-face-index",
                                                                  "objs-face-index", "npz-bare-npy-"))]
    assert len(names) >= 6
    script = ("import sys\nfrom vhma.cli.main import main\n"
              "for i in range(1, len(sys.argv), 2):\n"
              "    code = main(['encode', sys.argv[i], '-o', sys.argv[i + 1]])\n"
              "    print(f'rc {code}', file=sys.stderr, flush=True)\n")
    args = []
    for k, path in enumerate(names):
        args += [str(path), str(tmp_path / f"out{k}.vhma")]
    proc = subprocess.run([sys.executable, "-c", script, *args], capture_output=True, text=True, timeout=300)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 2 * len(names), proc.stderr
    for k, path in enumerate(names):
        assert lines[2 * k].startswith("vhma encode: error: "), (path.name, lines[2 * k])
        assert lines[2 * k + 1] == "rc 3", (path.name, lines)
    assert not list(tmp_path.iterdir())


def test_fuzz_command_line_readers_target(tmp_path, capsys):
    out = tmp_path / "findings"
    code = main(["--target", "readers", "--engine", "random", "--inputs", "150", "--seconds", "120", "--seed", "7",
                 "--out", str(out)])
    doc = json.loads((out / "fuzz-stats.json").read_text())
    capsys.readouterr()
    assert code == 0 and doc["findings"] == []
    assert doc["target"] == "readers" and doc["inputs_tried"] == 150
    # (an input over the runner's time budget would be a finding, confirmed by a second run)
    assert doc["peak_rss_mb"] > 0
    slowest = doc["slowest_input"]
    assert slowest["kind"] in READER_KINDS and (out / slowest["file"]).exists()
    assert main(["--target", "readers", "--replay", str(REGRESSIONS)]) == 0
    replayed = capsys.readouterr().out.splitlines()
    assert len(replayed) == len(_regression_files())
    assert all(line.endswith((": ok", ": rejected")) for line in replayed), replayed


def test_gltf_object_count_is_capped_before_parsing(tmp_path, seeds, monkeypatch):
    """pygltflib decodes about 0.3 ms per JSON object: a 20 KB file of empty objects cost seconds (the
    long run's one slow input). Documents over VHMA_MAX_GLTF_OBJECTS (default 4096) are refused first."""
    pytest.importorskip("pygltflib")
    from vhma.errors import InvalidInputError
    from vhma.io.gltf import MAX_GLTF_OBJECTS
    from vhma.io.registry import load_sequence

    _, text = unpack_reader_input(seeds["gltf-skin"])
    doc = json.loads(text)
    doc["scenes"] += [{}] * MAX_GLTF_OBJECTS
    path = tmp_path / "many.gltf"
    path.write_text(json.dumps(doc))
    t = time.process_time()
    with pytest.raises(InvalidInputError, match=f"objects, more than the limit of {MAX_GLTF_OBJECTS}"):
        load_sequence(path)
    assert time.process_time() - t < 0.5
    monkeypatch.setenv("VHMA_MAX_GLTF_OBJECTS", "none")
    assert load_sequence(path).n_frames == 3  # the extra scenes are unused: the limit alone refused it
    monkeypatch.setenv("VHMA_MAX_GLTF_OBJECTS", "10")
    with pytest.raises(InvalidInputError, match="limit of 10"):
        load_sequence(path)


def test_gltf_object_cap_grows_with_the_file(tmp_path, seeds, monkeypatch):
    """By default a document may hold one object per GLTF_BYTES_PER_OBJECT bytes of its file beyond
    MAX_GLTF_OBJECTS (a many-part deliverable), so the cost stays in proportion to the input."""
    pytest.importorskip("pygltflib")
    from vhma.errors import InvalidInputError
    from vhma.io.gltf import GLTF_BYTES_PER_OBJECT, MAX_GLTF_OBJECTS, max_gltf_objects
    from vhma.io.registry import load_sequence

    monkeypatch.delenv("VHMA_MAX_GLTF_OBJECTS", raising=False)
    assert max_gltf_objects(file_bytes=0) == MAX_GLTF_OBJECTS
    assert max_gltf_objects(file_bytes=100 * MAX_GLTF_OBJECTS * GLTF_BYTES_PER_OBJECT) == 100 * MAX_GLTF_OBJECTS
    assert max_gltf_objects({"VHMA_MAX_GLTF_OBJECTS": "10"}, file_bytes=10**9) == 10  # a set cap is the cap
    _, text = unpack_reader_input(seeds["gltf-skin"])
    doc = json.loads(text)
    extra = MAX_GLTF_OBJECTS + 100
    doc["scenes"] += [{}] * extra
    small = tmp_path / "small.gltf"
    small.write_text(json.dumps(doc))
    with pytest.raises(InvalidInputError, match="more than the limit of"):
        load_sequence(small)
    doc["asset"]["extras"] = {"padding": "x" * (GLTF_BYTES_PER_OBJECT * (extra + 200))}  # data, as buffers are
    large = tmp_path / "large.gltf"
    large.write_text(json.dumps(doc))
    assert load_sequence(large).n_frames == 3
