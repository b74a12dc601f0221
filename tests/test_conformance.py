"""The conformance suite of ``format_spec/``: the reference decoder passes every vector, the suite covers
everything the specification defines, and the specification's pseudo-code decodes what the library does.

* every positive vector decodes to its expected frames, coefficients, basis, reference, cage and
  connectivity, within the tolerances the manifest (and section 12 of the specification) states;
* every negative vector is refused with exactly the error class the manifest names, for the rule it
  names (the message fragment);
* the features the manifest lists are exactly those the format's constants define, every one is
  exercised by some positive vector, and each vector exercises exactly what the manifest says (as the
  decoder meets it);
* the specification's table of the suite (section 12.3) lists every vector with its sections, and its
  own tables (chunks, methods, tags, flags, modes, widths, layouts, spaces, codings) define exactly
  the manifest's features;
* a level prefix (format 1.4, section 9.3) is the whole vector's bytes up to a level end, decodes at
  the levels it holds (``levels``: its expected ``frames_LEVEL``) and refuses the others as truncated;
* a second decoder written from the specification alone (``tests/spec_decoder.py``: no ``vhma``
  import) decodes every positive vector and refuses every negative one with the right class;
* a context block decoder written from the pseudo-code of sections 2.3 and 2.4 alone (no
  ``constriction``) reproduces every context block of every vector.
"""

from __future__ import annotations

import json
import re
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
import spec_decoder

import vhma
from vhma.bench import conformance
from vhma.format import context as context_module
from vhma.format import integers as integers_module
from vhma.format import residual_model as residual_model_module
from vhma.format.container import read_container_prefix

SPEC = Path(__file__).resolve().parent.parent / "format_spec"
MANIFEST = json.loads((SPEC / "conformance.json").read_text())
POSITIVE = {e["name"]: e for e in MANIFEST["positive"]}
NEGATIVE = {e["name"]: e for e in MANIFEST["negative"]}
TOL = MANIFEST["tolerances"]


LEVELS = ("harmonic", "model", "full")


def _open(entry: dict, expected: dict):
    reference = expected["reference"] if entry.get("reference") == "expected:reference" else None
    return vhma.open(SPEC / entry["file"], reference=reference), reference


def _held(entry: dict) -> list[str]:
    """The decoding levels a positive vector holds: those of a level prefix, else all of them."""
    return entry.get("levels", list(LEVELS))


def _frames_checked(entry: dict, expected: dict, decode, diagonal: float) -> None:
    """The frames of every level the vector pins (``frames`` of a whole file, ``frames_LEVEL`` of each level
    a level prefix holds) within the manifest's tolerance; ``decode(level)`` decodes them; a level beyond
    those a prefix holds is refused by ``decode`` (the caller's ``pytest.raises``)."""
    held = _held(entry)
    for level in held:
        key = "frames" if level == "full" else f"frames_{level}"
        if key not in expected:
            continue
        frames = decode(level)
        assert frames.shape == expected[key].shape, level
        assert np.abs(frames - expected[key]).max() <= TOL["frames"] * diagonal, level
    assert "frames" in expected or "levels" in entry, entry["name"]


def test_manifest_lists_files_that_exist():
    assert len(POSITIVE) >= 38 and len(NEGATIVE) >= 70
    for entry in [*POSITIVE.values(), *NEGATIVE.values()]:
        assert (SPEC / entry["file"]).is_file(), entry["file"]
    for entry in POSITIVE.values():
        for name in entry["expected"]:
            assert (SPEC / name).is_file(), name
    legacy = {p.stem for p in (SPEC / "vectors").glob("*.vhma")}
    assert legacy <= set(POSITIVE), "every vector of format_spec/vectors is in the suite"


@pytest.mark.parametrize("name", sorted(POSITIVE))
def test_positive_vector(name):
    entry = POSITIVE[name]
    exp = conformance.load_expected(entry, SPEC)
    f, _ = _open(entry, exp)
    W = f.coefficients()
    assert W.shape == exp["coefficients"].shape
    assert np.abs(W - exp["coefficients"]).max() <= TOL["coefficients"] * np.abs(exp["coefficients"]).max()
    _frames_checked(entry, exp, lambda level: f.frames(level=level), f.header.diagonal)
    for level in LEVELS[len(_held(entry)):]:  # a level prefix holds the coarser levels only (section 9.3)
        with pytest.raises(vhma.TruncatedError):
            f.frames(level=level)
    phi = f.basis_matrix[exp["basis_points"]]
    assert np.abs(phi - exp["basis"]).max() <= TOL["basis"] * np.abs(exp["basis"]).max()
    assert np.array_equal(f.reference, exp["reference"])
    assert np.array_equal(f.cage.vertices, exp["cage_vertices"])
    assert np.array_equal(f.cage.faces, exp["cage_faces"])
    for key in ("faces", "tets", "components"):
        got = getattr(f, key)
        assert (got is None) == (key not in exp), key
        if got is not None:
            assert np.array_equal(got, exp[key]), key
    assert (f.polygons is None) == ("polygon_indices" not in exp)
    if f.polygons is not None:
        assert np.array_equal(f.polygons[0], exp["polygon_indices"])
        assert np.array_equal(f.polygons[1], exp["polygon_offsets"])


@pytest.mark.parametrize("name", sorted(NEGATIVE))
def test_negative_vector(name):
    entry = NEGATIVE[name]
    with pytest.raises(vhma.VhmaError) as info:
        f = vhma.open(SPEC / entry["file"])
        f.coefficients()
        f.frames()
    assert type(info.value).__name__ == entry["error"], str(info.value)
    assert entry["message"].lower() in str(info.value).lower(), str(info.value)


def test_error_classes_are_the_public_ones():
    for entry in NEGATIVE.values():
        assert issubclass(getattr(vhma, entry["error"]), vhma.CorruptDataError)


def test_features_are_what_the_format_defines_and_all_covered():
    defined = conformance.defined_features()
    assert set(MANIFEST["features"]) == defined
    covered = set().union(*(set(e["exercises"]) for e in POSITIVE.values()))
    assert covered == defined, f"not exercised: {sorted(defined - covered)}"
    # the constants the list is read from hold what the specification's tables define
    assert {f for f in defined if f.startswith("refs-method:")} == {f"refs-method:{k}" for k in range(6)}
    assert {f for f in defined if f.startswith("conn-tag:")} == {f"conn-tag:{k}" for k in range(1, 6)}
    assert {f for f in defined if f.startswith("flag:")} == {"flag:0", "flag:1", "flag:2", "flag:3"}
    assert {f for f in defined if f.startswith("chunk:")} == {
        f"chunk:{k}" for k in "HEAD REFS CONN CAGE QPAR CBAS RBAS GIDX FGRP FRES IEND".split()}
    assert {f for f in defined if f.startswith("level-prefix:")} == {"level-prefix:harmonic", "level-prefix:model"}


@pytest.mark.parametrize("name", sorted(POSITIVE))
def test_vector_exercises_what_the_manifest_says(name):
    entry = POSITIVE[name]
    exp = conformance.load_expected(entry, SPEC)
    reference = exp["reference"] if entry.get("reference") else None
    assert sorted(conformance.features(SPEC / entry["file"], reference=reference)) == entry["exercises"]
    assert entry["sections"] == conformance.sections_of(entry["exercises"])


def _spec_sections() -> set[str]:
    text = (SPEC / "vhma-format.md").read_text()
    return set(re.findall(r"^#{2,4} (\d+(?:\.\d+)*)\.? ", text, flags=re.M))


def test_spec_table_lists_every_vector_with_its_sections():
    text = (SPEC / "vhma-format.md").read_text()
    rows = {}
    for line in text.splitlines():
        m = re.match(r"\| `([^`]+\.vhma)` \| [^|]* \| ([^|]*) \|", line)
        if m:
            rows[m.group(1)] = [s.strip() for s in m.group(2).split(",")]
    sections = _spec_sections()
    for entry in [*POSITIVE.values(), *NEGATIVE.values()]:
        assert entry["file"] in rows, f"{entry['file']} is not in the specification's table"
        assert rows[entry["file"]] == entry["sections"], entry["file"]
        assert set(entry["sections"]) <= sections, entry["sections"]


def test_spec_is_self_contained():
    """The specification points at nothing outside format_spec/ but the public standards it cites."""
    text = (SPEC / "vhma-format.md").read_text()
    for target in re.findall(r"\]\(([^)]+)\)", text):
        if target.startswith(("https://", "#")):
            continue
        assert (SPEC / target.split("#")[0]).exists(), target
    for word in ("constriction", "../shared", "vhm-basis.md", "DracoPy", "vhma.Cage", "codec/"):
        hits = [line for line in text.splitlines() if word in line and "informative" not in line.lower()]
        assert not hits, (word, hits[:2])


# ---- the specification's context block decoder (sections 2.3 and 2.4), written from the text ------

def _context_blocks() -> list[tuple[str, bytes, int, int, object, np.ndarray]]:
    """Every context block the reference decoder reads in the suite, with what it decoded."""
    seen = []
    original = context_module.decode_rows

    def recording(block, n, c, neighbours, what):
        values, used = original(block, n, c, neighbours, what)
        seen.append((what, bytes(block[:used]), n, c, neighbours, values))
        return values, used

    mp = pytest.MonkeyPatch()
    for module in (integers_module, residual_model_module):
        mp.setattr(module, "decode_rows", recording)
    try:
        for entry in POSITIVE.values():
            exp = conformance.load_expected(entry, SPEC)
            f, _ = _open(entry, exp)
            f.coefficients()
            f.frames(level=_held(entry)[-1])
    finally:
        mp.undo()
    return seen


def test_spec_context_decoder_reproduces_every_block():
    blocks = _context_blocks()
    assert len(blocks) >= 10
    kinds = {("chain" if nb is not None and nb[1].size == max(n - 1, 0) and np.array_equal(
        nb[1], np.arange(max(n - 1, 0))) else "mesh") if nb is not None else "none"
        for _, _, n, c, nb, _ in blocks}
    assert kinds == {"none", "chain", "mesh"}
    for what, block, n, c, nb, values in blocks:
        earlier = None if nb is None else (lambda i, nb=nb: nb[1][nb[0][i]:nb[0][i + 1]].tolist())
        p = spec_decoder.Payload(block)
        got = spec_decoder.context_block(p, n, c, earlier)
        p.done()  # the block ends where the reference decoder's does
        assert np.array_equal(got, values.reshape(n, c)), what


def test_spec_range_decoder_matches_the_library_on_random_streams():
    constriction = pytest.importorskip("constriction")
    rng = np.random.default_rng(5)
    for trial in range(200):
        S = int(rng.integers(2, 30))
        weights = rng.integers(0, 50, S).astype(np.float64)
        weights[rng.integers(S)] += 1
        symbols = rng.choice(S, size=int(rng.integers(0, 80)), p=weights / weights.sum()).astype(np.int32)
        model = constriction.stream.model.Categorical(weights, perfect=False)
        encoder = constriction.stream.queue.RangeEncoder()
        if symbols.size:
            encoder.encode(symbols, model)
        words = [int(w) for w in encoder.get_compressed()]
        for extra in ([], [1], [7, 9]):
            d = spec_decoder.RangeDecoder(words + extra)
            assert [d.decode(spec_decoder.cdf(weights.tolist())) for _ in symbols] == symbols.tolist()
            lib = constriction.stream.queue.RangeDecoder(np.array(words + extra, dtype=np.uint32))
            if symbols.size:
                lib.decode(model, symbols.size)
            assert d.exhausted() == lib.maybe_exhausted(), (trial, extra)


# ---- the basis of section 10.1 and the Draco header of section 4.1, written from the text ---------

@pytest.mark.parametrize("name", ["widths-4-8", "cage-draco", "tube-low-rank-bcc", "sphere-draco-mapped"])
def test_spec_basis_closed_forms_reproduce_the_expected_basis(name):
    exp = conformance.load_expected(POSITIVE[name], SPEC)
    rows = exp["basis_points"][:24]
    phi = spec_decoder.basis(exp["cage_vertices"], exp["cage_faces"], exp["reference"][rows])
    assert np.abs(phi - exp["basis"][:24]).max() <= TOL["basis"] * np.abs(exp["basis"]).max()
    assert np.abs(phi[:, :exp["cage_vertices"].shape[0]].sum(axis=1) - 1).max() < 1e-12  # partition of unity


def test_spec_draco_header_layout_matches_every_draco_payload():
    checked = 0
    for entry in POSITIVE.values():
        data = (SPEC / entry["file"]).read_bytes()
        chunks = {c.type: c.payload for c in read_container_prefix(data)[1]}  # level prefixes too
        m = struct.unpack_from("<I", chunks["HEAD"], 4)[0]
        payloads = []
        if chunks["REFS"][0] in (1, 2, 4, 5):
            (length,) = struct.unpack_from("<I", chunks["REFS"], 5)
            payloads.append((chunks["REFS"][9:9 + length], m, chunks["REFS"][0]))
        if chunks["CAGE"][8] == 0:
            (length,) = struct.unpack_from("<I", chunks["CAGE"], 9)
            payloads.append((chunks["CAGE"][13:13 + length], struct.unpack_from("<I", chunks["CAGE"])[0], "cage"))
        for bits, count, method in payloads:
            # section 4.1's header checks (geometry, method, flags, the counts of a sequential mesh)
            geometry = 0 if method == 2 else 1
            methods = (0,) if method in (1, 2) else (1,) if method == "cage" else (0, 1)
            spec_decoder.draco(bits, geometry, methods, count)
            checked += 1
    assert checked >= 6


# ---- a second decoder written from the specification alone (tests/spec_decoder.py) ---------------

@pytest.mark.parametrize("name", sorted(POSITIVE))
def test_spec_decoder_decodes_every_positive_vector(name):
    entry = POSITIVE[name]
    exp = conformance.load_expected(entry, SPEC)
    data = (SPEC / entry["file"]).read_bytes()
    reference = exp["reference"] if entry.get("reference") else None
    held = _held(entry)
    out = spec_decoder.decode(data, reference, level=held[-1])
    assert list(out["levels"]) == held
    W = out["coefficients"]
    assert np.abs(W - exp["coefficients"]).max() <= TOL["coefficients"] * np.abs(exp["coefficients"]).max()
    diagonal = struct.unpack_from("<d", data, 16 + 8 + 56)[0]
    _frames_checked(entry, exp, lambda level: spec_decoder.decode(data, reference, level=level)["frames"], diagonal)
    for level in LEVELS[len(held):]:
        with pytest.raises(spec_decoder.Truncated):
            spec_decoder.decode(data, reference, level=level)
    phi = out["basis"][exp["basis_points"]]
    assert np.abs(phi - exp["basis"]).max() <= TOL["basis"] * np.abs(exp["basis"]).max()
    for key in ("reference", "cage_vertices", "cage_faces"):
        assert np.array_equal(out[key], exp[key]), key
    for key in ("faces", "tets", "components"):
        assert (out[key] is None) == (key not in exp), key
        if out[key] is not None:
            assert np.array_equal(out[key], exp[key]), key
    assert (out["polygons"] is None) == ("polygon_indices" not in exp)
    if out["polygons"] is not None:
        assert np.array_equal(out["polygons"][0], exp["polygon_indices"])
        assert np.array_equal(out["polygons"][1], exp["polygon_offsets"])


@pytest.mark.parametrize("name", sorted(NEGATIVE))
def test_spec_decoder_refuses_every_negative_vector(name):
    entry = NEGATIVE[name]
    with pytest.raises(spec_decoder.Corrupt) as info:
        spec_decoder.decode((SPEC / entry["file"]).read_bytes())
    assert info.value.name == entry["error"], str(info.value)


#: format 1.3's negative vectors, with what lifts the one rule each breaks in the reference decoder
_LIFTED = {
    "group-check-integer": ("vhma.decode", "verify_group", lambda *args: None),
    "group-check-model": ("vhma.decode", "verify_group", lambda *args: None),
    "running-sum-range": ("vhma.decode", "running_sum", lambda values, axis, what: np.cumsum(values, axis=axis)),
    "zstd-trailing-frame": ("vhma.format.zstd_blocks", "frame_length", lambda frame, what: len(frame)),
    "padded-work": ("vhma.decode", "critical_size",
                    lambda chunks: 16 + 12 + sum(12 + len(c.payload) for c in chunks if c.type != "IEND")),
    "context-rows-unpaid": ("vhma.format.context", "max_rows", lambda coded_bytes: context_module.MAX_ROWS),
}


@pytest.mark.parametrize("name", sorted(_LIFTED))
def test_1_3_negative_vector_breaks_only_its_rule(name, monkeypatch):
    """Each 1.3 negative vector decodes once the reference decoder stops enforcing the one rule it breaks
    (section 12.1: every negative vector breaks exactly one rule); the padding of ``padded-work`` would
    pay for its basis if ancillary chunks counted."""
    import importlib

    assert name in NEGATIVE
    module, attr, lifted = _LIFTED[name]
    monkeypatch.setattr(importlib.import_module(module), attr, lifted)
    f = vhma.open(SPEC / NEGATIVE[name]["file"])
    assert np.all(np.isfinite(f.coefficients())) and np.all(np.isfinite(f.frames()))


#: format 1.4's negative vectors whose rule the reference decoder can be made to stop enforcing, and the
#: finest level each then decodes at
_LIFTED_1_4 = {
    "fres-check-integer": ("vhma.decode", "verify_group", lambda *args: None, "full"),
    "fres-check-model": ("vhma.decode", "verify_group", lambda *args: None, "full"),
    "prefix-work": ("vhma.decode", "check_work", lambda *args: None, "harmonic"),
}


@pytest.mark.parametrize("name", sorted(_LIFTED_1_4))
def test_1_4_negative_vector_breaks_only_its_rule(name, monkeypatch):
    """The residual-check vectors decode at every level once the checks are not compared (and their
    coarser levels, which no residual check covers, decode as they are); the prefix whose chunks do not
    pay for its basis decodes its level once the work limit is lifted."""
    import importlib

    entry = NEGATIVE[name]
    module, attr, lifted, level = _LIFTED_1_4[name]
    if level == "full":
        f = vhma.open(SPEC / entry["file"])
        assert np.all(np.isfinite(f.frames(level="model")))  # FGRP checks (seeded without RBAS) hold
    monkeypatch.setattr(importlib.import_module(module), attr, lifted)
    f = vhma.open(SPEC / entry["file"])
    assert np.all(np.isfinite(f.coefficients())) and np.all(np.isfinite(f.frames(level=level)))


def test_1_4_rules_each_have_a_negative_vector():
    """Sections 2, 3, 8, 9.2 and 9.3 of format 1.4: each new rule is broken by some negative vector."""
    for name, section, error in (
            ("unknown-flag", "3", "CorruptDataError"),  # flags bit 3 in a minor-2 file (the minor-version rule)
            ("level-order-minor-3", "3", "CorruptDataError"),
            ("fres-check-integer", "9.2", "CorruptDataError"), ("fres-check-model", "9.2", "CorruptDataError"),
            ("fres-group-index", "9.2", "CorruptDataError"), ("fres-residual-mode", "9.2", "CorruptDataError"),
            ("level-order-fgrp-residual-mode", "9.2", "CorruptDataError"),
            ("gidx-harmonic-end", "8", "CorruptDataError"), ("gidx-model-end", "8", "CorruptDataError"),
            ("gidx-level-length", "8", "CorruptDataError"), ("gidx-fres-offset", "8", "CorruptDataError"),
            ("level-order-rbas-before-gidx", "9.2", "CorruptDataError"),
            ("fres-without-residuals", "9.2", "CorruptDataError"),
            ("fres-without-level-order", "9.2", "CorruptDataError"),
            ("prefix-cut-in-groups", "9.3", "TruncatedError"), ("prefix-cut-in-residuals", "9.3", "TruncatedError"),
            ("prefix-work", "9.3", "CorruptDataError")):
        assert section in NEGATIVE[name]["sections"], name
        assert NEGATIVE[name]["error"] == error, name
    # the cuts are of a positive vector's bytes, at chunk boundaries that are not level ends
    whole = (SPEC / POSITIVE["level-order-residuals"]["file"]).read_bytes()
    for name in ("prefix-cut-in-groups", "prefix-cut-in-residuals"):
        cut = (SPEC / NEGATIVE[name]["file"]).read_bytes()
        assert whole.startswith(cut) and len(cut) not in _level_ends(whole), name


def _level_ends(data: bytes) -> tuple[int, int]:
    """``(harmonic end, model end)`` of a level-ordered file, from its GIDX (section 8)."""
    chunks = {c.type: c.payload for c in read_container_prefix(data)[1]}
    return struct.unpack_from("<QQ", chunks["GIDX"])


@pytest.mark.parametrize("name", sorted(n for n, e in POSITIVE.items() if "prefix_of" in e))
def test_level_prefix_is_its_vector_cut_at_a_level_end(name):
    """Section 9.3: a level prefix's bytes are its whole vector's up to the level end it holds, and it
    decodes those levels as the whole file does (reference and specification decoder)."""
    entry = POSITIVE[name]
    whole_entry = next(e for e in POSITIVE.values() if e["file"] == entry["prefix_of"])
    whole = (SPEC / whole_entry["file"]).read_bytes()
    data = (SPEC / entry["file"]).read_bytes()
    harmonic_end, model_end = _level_ends(whole)
    assert len(data) in (harmonic_end, model_end) and whole[:len(data)] == data
    assert entry["levels"] == (["harmonic", "model"] if len(data) == model_end else ["harmonic"])
    prefix, full = vhma.open(SPEC / entry["file"]), vhma.open(SPEC / whole_entry["file"])
    assert prefix.held_level == entry["levels"][-1] and full.held_level == "full"
    assert np.array_equal(prefix.coefficients(), full.coefficients())
    diagonal = full.header.diagonal
    for level in entry["levels"]:
        got, want = prefix.frames(level=level), full.frames(level=level)
        assert np.abs(got - want).max() <= TOL["frames"] * diagonal, level
        spec = spec_decoder.decode(data, level=level)["frames"]
        assert np.abs(spec - want).max() <= TOL["frames"] * diagonal, level
    # the prefix with IEND appended is no whole file: what lies past its end (RBAS, FRES) is missing
    iend = whole[-12:]
    with pytest.raises(vhma.CorruptDataError):
        vhma.VhmaFile(data + iend).frames(level=entry["levels"][-1])
    with pytest.raises(spec_decoder.Corrupt):
        spec_decoder.decode(data + iend, level=entry["levels"][-1])


@pytest.mark.parametrize("name", ["level-order-residuals", "level-order-low-rank", "level-order-no-residuals",
                                  "rbas-space0-coding0", "rbas-space1-coding3", "points-residual-model",
                                  "widths-4-8"])
def test_spec_decoder_levels_agree_with_the_reference(name):
    """Section 10.2's levels of whole files, level-ordered or not, from both decoders."""
    entry = POSITIVE[name]
    data = (SPEC / entry["file"]).read_bytes()
    f = vhma.open(SPEC / entry["file"])
    for level in LEVELS:
        want = f.frames(level=level)
        got = spec_decoder.decode(data, level=level)["frames"]
        assert np.abs(got - want).max() <= TOL["frames"] * f.header.diagonal, level


def _has_harmonic_weights(entry: dict) -> bool:
    """Whether a vector's ``RBAS`` has harmonic weights (coding bit 3, format 1.6, section 7.2), from its
    bytes (the spec decoder's chunk walk)."""
    path = SPEC / entry["file"]
    if not path.is_file():  # test_manifest_lists_files_that_exist reports it
        return False
    found, _, _ = spec_decoder.chunks(path.read_bytes())
    rbas = [payload for kind, payload, _ in found if kind == "RBAS"]
    return bool(rbas) and len(rbas[0]) > 5 and bool(rbas[0][5] & 8)


@pytest.mark.parametrize("name", sorted(n for n, e in POSITIVE.items() if _has_harmonic_weights(e)))
def test_spec_decoder_harmonic_weights_agree_with_the_reference(name):
    """Format 1.6 (section 7.2, coding bit 3; section 10.2): both decoders report the harmonic coefficients
    ``W_h`` and map them at the ``harmonic`` level, and agree on the ``model`` and ``full`` levels, which
    keep ``W``; the coefficients reported are those the harmonic level maps."""
    entry = POSITIVE[name]
    data = (SPEC / entry["file"]).read_bytes()
    f = vhma.open(SPEC / entry["file"])
    out = {level: spec_decoder.decode(data, level=level) for level in LEVELS}
    W = out["full"]["coefficients"]
    assert np.abs(W - f.coefficients()).max() <= TOL["coefficients"] * np.abs(f.coefficients()).max()
    for level in LEVELS:
        want = f.frames(level=level)
        assert np.abs(out[level]["frames"] - want).max() <= TOL["frames"] * f.header.diagonal, level
    harmonic = np.einsum("ma,tac->tmc", out["full"]["basis"], W)  # the harmonic level is Phi W_h
    assert np.abs(out["harmonic"]["frames"] - harmonic).max() <= TOL["frames"] * f.header.diagonal


def test_newer_minor_version_that_uses_only_known_features_decodes():
    """Section 2: a decoder does not refuse a file for its minor number alone: a level-ordered file that
    declares minor version 5 decodes (flags bit 3 is defined from 1.4), with both decoders."""
    data = bytearray((SPEC / POSITIVE["level-order-residuals"]["file"]).read_bytes())
    struct.pack_into("<H", data, 10, 5)
    exp = conformance.load_expected(POSITIVE["level-order-residuals"], SPEC)
    diagonal = struct.unpack_from("<d", data, 16 + 8 + 56)[0]
    out = spec_decoder.decode(bytes(data))
    assert np.abs(out["frames"] - exp["frames"]).max() <= TOL["frames"] * diagonal
    f = vhma.VhmaFile(bytes(data))
    assert np.abs(f.frames() - exp["frames"]).max() <= TOL["frames"] * diagonal


def test_1_3_rules_each_have_a_negative_vector():
    sections = {name: entry["sections"] for name, entry in NEGATIVE.items()}
    for name, section in (("group-check-integer", "9.1"), ("group-check-model", "9.1"),
                          ("group-check-missing", "9.1"), ("residual-step-bound", "3"),
                          ("running-sum-range", "1"), ("zstd-trailing-frame", "1"), ("padded-work", "3"),
                          ("context-rows-unpaid", "2.3")):
        assert section in sections[name], name
        assert NEGATIVE[name]["error"] == "CorruptDataError"


def test_spec_zstd_frame_length_walks_every_frame_kind():
    """Section 1's exact frames: the spec decoder's RFC 8878 walk finds the end of frames of every shape
    (content size or not, checksum or not, RLE, raw and compressed blocks, several blocks, empty)."""
    import zstandard

    rng = np.random.default_rng(3)
    payloads = [b"", b"\0" * 5000, bytes(rng.integers(0, 256, 300_000, dtype=np.uint8)),
                bytes(rng.integers(0, 4, 200_000, dtype=np.uint8)), b"abc" * 100_000]
    for data in payloads:
        for options in ({}, {"write_checksum": True}, {"write_content_size": False}, {"level": 1},
                        {"level": 19, "write_checksum": True}):
            frame = zstandard.ZstdCompressor(**options).compress(data)
            assert spec_decoder.zstd_frame_length(frame + b"\x50\x2a\x4d\x18tail") == len(frame)
            assert spec_decoder.zstd(frame, len(data)) == data
            with pytest.raises(spec_decoder.Corrupt):
                spec_decoder.zstd(frame + b"\0", len(data))
            with pytest.raises(spec_decoder.Corrupt):
                spec_decoder.zstd(frame[:-1], len(data))


def test_spec_model_check_example():
    """Section 9.1's example value, as the spec decoder computes the model check."""
    assert zlib.crc32(b"HEAD" + struct.pack("<I", 72) + bytes(72)) == 0x420B9D00


def test_spec_decoder_imports_nothing_of_vhma():
    import ast

    tree = ast.parse(Path(spec_decoder.__file__).read_text())
    names = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
    names += [n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    assert not [n for n in names if n and n.split(".")[0] == "vhma"]
    assert {n.split(".")[0] for n in names} <= {"__future__", "hashlib", "math", "struct", "zlib", "numpy",
                                                 "zstandard", "DracoPy"}


def test_spec_range_encoder_output_decodes_with_both_decoders():
    """The informative encoder of section 2.4: the spec's decoder and the library's decode its output."""
    constriction = pytest.importorskip("constriction")
    rng = np.random.default_rng(9)
    for trial in range(300):
        S = int(rng.integers(2, 40))
        weights = rng.integers(0, 60, S).astype(np.float64)
        weights[rng.integers(S)] += 1
        if trial % 4 == 0:  # skewed: long runs without renormalisation, carries
            weights[:] = 0
            weights[:2] = (1e4, 1)
        C = spec_decoder.cdf(weights.tolist())
        symbols = rng.choice(S, size=int(rng.integers(0, 200)), p=weights / weights.sum())
        encoder = spec_decoder.RangeEncoder()
        for s in symbols:
            encoder.encode(int(s), C)
        words = encoder.finish()
        decoder = spec_decoder.RangeDecoder(words)
        assert [decoder.decode(C) for _ in symbols] == symbols.tolist()
        assert decoder.exhausted()
        lib = constriction.stream.queue.RangeDecoder(np.array(words, dtype=np.uint32))
        if symbols.size:
            model = constriction.stream.model.Categorical(weights, perfect=False)
            assert lib.decode(model, symbols.size).tolist() == symbols.tolist()
        assert lib.maybe_exhausted()


def _table_after(text: str, heading: str, first_column: str) -> list[list[str]]:
    """Rows of the first markdown table after ``heading`` whose header starts with ``first_column``."""
    part = text[text.index(heading):]
    lines = part.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(f"| {first_column} |"))
    rows = []
    for line in lines[start + 2:]:
        if not line.startswith("|"):
            break
        rows.append([c.strip() for c in line.strip("|").split("|")])
    return rows


def test_spec_tables_define_what_the_manifest_lists():
    """The specification's own tables, the format's constants and the manifest's features agree."""
    text = (SPEC / "vhma-format.md").read_text()
    features = set(MANIFEST["features"])
    chunks = {r[0].strip("`") for r in _table_after(text, "### 2.1 Chunks", "type")}
    # section 9.2's table of a level-ordered file adds FRES (its first row stands for HEAD .. CBAS)
    chunks |= {r[0].strip("`") for r in _table_after(text, "### 9.2 Level order", "type") if "..." not in r[0]}
    assert {f"chunk:{c}" for c in chunks} == {f for f in features if f.startswith("chunk:")}
    methods = {r[0] for r in _table_after(text, "## 4. `REFS`", "method")}
    assert {f"refs-method:{m}" for m in methods} == {f for f in features if f.startswith("refs-method:")}
    tags = {r[0] for r in _table_after(text, "## 5. `CONN`", "tag")}
    assert {f"conn-tag:{t}" for t in tags} == {f for f in features if f.startswith("conn-tag:")}
    head = {r[2]: r[3] for r in _table_after(text, "## 3. `HEAD`", "offset")}
    bits = set(re.findall(r"bit (\d+)(?: \(format [\d.]+\))?:", head["flags"]))
    assert {f"flag:{b}" for b in bits} == {f for f in features if f.startswith("flag:")}
    fgrp = {r[1]: r[2] for r in _table_after(text, "## 9. `FGRP`", "size")}
    modes = set(re.findall(r"`(\d)` [a-z]", fgrp["coefficient mode"]))
    assert {f"coefficient-mode:{m}" for m in modes} == {f for f in features if f.startswith("coefficient-mode:")}
    modes = set(re.findall(r"`(\d)` [a-z]|; `?(\d)`? [a-z]", fgrp["residual mode"]))
    assert {f"residual-mode:{a or b}" for a, b in modes} == {f for f in features if f.startswith("residual-mode:")}
    blocks = {r[1]: r[2] for r in _table_after(text, "### 2.2 Integer blocks", "size")}
    widths = set(re.findall(r"`(\d)`", blocks["width"]))
    assert {f"int-width:{w}" for w in widths} == {f for f in features if f.startswith("int-width:")}
    layouts = set(re.findall(r"`(\d)`", blocks["layout"]))
    assert {f"int-layout:{v}" for v in layouts} == {f for f in features if f.startswith("int-layout:")}
    rbas = {r[1]: r[2] for r in _table_after(text, "### 7.2 `RBAS`", "size")}
    assert {f"rbas-space:{v}" for v in re.findall(r"`(\d)`", rbas["space"])} == {
        f for f in features if f.startswith("rbas-space:")}
    coding_bits = set(re.findall(r"bit (\d)", rbas["coding"]))
    assert "bit 0 must be set" in rbas["coding"]  # bit 2 (geometric) qualifies bit 0's prediction
    # bit 3 (harmonic weights, format 1.6) adds a block after the others whatever the low bits say: the
    # feature rbas-harmonic, not eight more coding values
    assert "3" in coding_bits and "rbas-harmonic" in features
    low_bits = len(coding_bits - {"3"})
    assert {f"rbas-coding:{v}" for v in range(1 << low_bits) if v & 5 != 4} == {
        f for f in features if f.startswith("rbas-coding:")}
    cage = {r[1]: r[1] for r in _table_after(text, "## 6. `CAGE`", "size")}
    width_row = next(k for k in cage if k.startswith("vertex width"))
    assert {f"cage-width:{v}" for v in re.findall(r"(\d) \(", width_row)} == {
        f for f in features if f.startswith("cage-width:")}
