"""Effort levels: every level writes a valid file within its bound; level 9 is the exhaustive
search, byte for byte what the encoder wrote before effort levels existed."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest

import vhma
from vhma.cage.boxes import box_cage
from vhma.encoder.options import DEFAULT_EFFORT, EncodeOptions, effort_policy
from vhma.errors import InvalidInputError
from vhma.synthetic import bending_tube

#: sha256 of each test-vector source (bench/vectors.py) encoded with its options by the encoder as it
#: was before effort levels (commit bbc01dc) carried to format 1.3 (its group checks and payload work
#: limits, merge of the hardening work), on the numpy backend. Recomputed once when ``meta``'s
#: diagnostics became rounded to four significant digits (their last bits had depended on the CPU's
#: BLAS kernels): the encoder of that commit (ce865b9) wrote the earlier hashes, and since then the
#: files differ from those only in ``meta``'s two diagnostics and in GIDX's offsets after them.
PRE_EFFORT_SHA256 = {
    "tube-residuals-delta": "3de96e15ec0efd7e82b714aba7deb0a3f098acf6089c0606daa8131190150a05",
    "tube-cube-lattice": "30490b386bb1f6bcb58d313ccdc1f4c4cf142be80be0a9193fc75a889da91d77",
    "tube-no-residuals": "02b5bfbbdf286e1d14b969d9db5549d136d1be280d3febccc4add4ad10c9afdb",
    "blocks-components": "416f55f9505b487ff37f891c7413f0c01ed51f091f4271785f73f2274e234c81",
    "tets-raw-points": "92c82c0cd86b21dd23410a838641048a7be32672f177e3ffa3d477ba14ed1f55",
    "sphere-draco-mapped": "8e6893058336a4701e52ed45492abcc5f8d6ba158b7261d887b877929c7ec297",
    "tube-low-rank-bcc": "e956d062e1775b9b9032f881c700216f6ae217ee09c35a06b175300eb2f73558",
    "sphere-draco-mesh": "699ca0915fe9e06dace05d6e05abc6874ef8336fb96f7f4e66941ee72e189ea9",
    "sphere-draco-reordered": "dc5a93a99fc7bec3774aed1a7f53080096d1c83961cc7b19cedaa2a724fd75de",
    "points-residual-model": "4a0aa9b9076848f06aca55520da4d8eec2864bfd1ebdc683f1c4fce8e2b9e768",
    "sphere-residual-prediction": "4400925cb1cd35ed461adf4bd7dde7ec671ea126024c1d2a4689ffef2acea615",
    "points-trajectory-model": "ade7fed05fd00f15557afca29f77029217bda664e7066397edfd3759769af7d1",
    "sphere-residual-context": "aedcaf36983250836baf4a991c2ec15eb56d1113f3e38a8b716353bd2c8788b9",
}


def _cases():
    from vhma.bench.vectors import _cases as vector_cases

    return {name: (seq, cage, options) for name, seq, cage, options in vector_cases()}


@pytest.mark.parametrize("name", sorted(PRE_EFFORT_SHA256))
def test_effort_9_writes_the_pre_effort_bytes(name, tmp_path):
    seq, cage, options = _cases()[name]
    path = tmp_path / f"{name}.vhma"
    # format 1.4 (no geometric prediction of the residual model, format 1.5): the search of level 9
    # is the pre-effort one, byte for byte
    report = vhma.encode(seq, path, cage=cage, backend="numpy", effort=9, format_version="1.4", **options)
    assert report.effort == 9
    assert hashlib.sha256(path.read_bytes()).hexdigest() == PRE_EFFORT_SHA256[name]


def _tube():
    return bending_tube(n_frames=40, rings=10, segments=10), box_cage([-1.0, -0.5, -0.3], [1.0, 0.5, 2.4], 1)


@pytest.mark.parametrize("effort", range(1, 10))
@pytest.mark.parametrize("bound", ["0.1%", "0.02%"])
def test_every_effort_meets_the_bound_on_every_point(effort, bound, tmp_path):
    seq, cage = _tube()
    path = tmp_path / "t.vhma"
    report = vhma.encode(seq, path, max_error=bound, cage=cage, backend="numpy", effort=effort,
                         frames_per_group=16)
    f = vhma.open(path)
    err = np.linalg.norm(f.frames() - seq.frames, axis=2)
    assert err.max() <= f.header.max_error
    assert report.max_error == pytest.approx(err.max(), rel=0, abs=1e-12 * report.diagonal)
    assert f.info()["effort"] == effort
    meta = f.meta
    assert ("effort" in meta) == (effort != 9)  # level 9 files are what the encoder always wrote
    assert report.effort == effort
    assert {"input", "reference", "cage", "basis", "analysis", "quantize", "streams", "container",
            "write"} <= set(report.timings)


def test_lower_efforts_find_a_residual_model_where_it_pays(tmp_path):
    """A remainder of two shared modes: the modelled search finds the model the exhaustive one does."""
    rng = np.random.default_rng(3)
    ref = rng.uniform(-0.4, 0.4, (300, 3))
    modes = 0.01 * rng.standard_normal((2, 300, 3))
    frames = np.stack([ref * (1 + 0.01 * k) + np.sin(0.3 * k) * modes[0] + np.cos(0.2 * k) * modes[1]
                       for k in range(40)])
    seq = vhma.Sequence(frames, reference=ref)
    cage = box_cage([-0.6] * 3, [0.6] * 3, 1)
    sizes = {}
    for effort in (1, DEFAULT_EFFORT, 9):
        path = tmp_path / f"e{effort}.vhma"
        sizes[effort] = vhma.encode(seq, path, max_error="0.05%", cage=cage, backend="numpy", effort=effort).bytes
        assert vhma.open(path).info()["residual_model"] is not None
        plain = vhma.encode(seq, tmp_path / "plain.vhma", max_error="0.05%", cage=cage, backend="numpy",
                            effort=effort, residual_model="none").bytes
        assert sizes[effort] < plain
    assert sizes[DEFAULT_EFFORT] <= 1.25 * sizes[9]


@pytest.mark.parametrize("bad", [0, 10, -1, 2.5, True, "5"])
def test_invalid_effort_refused_before_work(bad, tmp_path):
    seq, cage = _tube()
    with pytest.raises(InvalidInputError, match="effort"):
        vhma.encode(seq, tmp_path / "x.vhma", cage=cage, effort=bad)
    assert not (tmp_path / "x.vhma").exists()


def test_options_validated_once():
    with pytest.raises(InvalidInputError, match="coefficient model"):
        EncodeOptions(coefficient_model="pca")
    with pytest.raises(InvalidInputError, match="lattice"):
        EncodeOptions(residual_lattice="hex")
    with pytest.raises(InvalidInputError, match="residual model"):
        EncodeOptions(residual_model=True)
    assert EncodeOptions(effort=9).policy.exhaustive
    assert not EncodeOptions(effort=1).policy.exhaustive
    assert effort_policy(9).step_ratios == (0.25, 0.5)


def test_the_default_level_codes_small_sequences_frame_groups_at_the_options_level(tmp_path, monkeypatch):
    """Level 5: the residual model at a capped zstd level (its coding chosen there); the frame groups of a
    sequence of at most ``FULL_LEVEL_VALUES`` coordinates at the options' level, of a larger one at
    the cap. Level 9 codes everything at the options' level."""
    import vhma.encoder.pipeline as pipeline
    from vhma.encoder.options import FULL_LEVEL_VALUES
    from vhma.format.residual_model import ResidualModel

    five, nine = EncodeOptions(effort=5), EncodeOptions(effort=9)
    assert five.zstd_level == 9 and nine.zstd_level == 19
    assert five.group_zstd_level(FULL_LEVEL_VALUES) == 19 and five.group_zstd_level(FULL_LEVEL_VALUES + 1) == 9
    assert EncodeOptions(effort=5, level=6).group_zstd_level(1) == 6
    assert nine.group_zstd_level(10 * FULL_LEVEL_VALUES) == 19
    assert EncodeOptions(effort=1).group_zstd_level(1) == EncodeOptions(effort=1).zstd_level
    model_levels: set[int] = set()
    group_levels: set[int] = set()
    choose, block = ResidualModel.choose_coding, pipeline._residual_block

    def spy_model(self, level, neighbours=None):
        model_levels.add(level)
        return choose(self, level, neighbours)

    def spy_block(r, level, estimate=False, trial_level=None):
        group_levels.add(level)
        assert trial_level == 9  # the layouts weighed at the models' level
        return block(r, level, estimate, trial_level)

    monkeypatch.setattr(ResidualModel, "choose_coding", spy_model)
    monkeypatch.setattr(pipeline, "_residual_block", spy_block)
    seq, cage = _tube()
    vhma.encode(seq, tmp_path / "t.vhma", cage=cage, max_error="0.05%", residual_model=4)
    assert model_levels == {9} and group_levels == {19}
    monkeypatch.setattr(EncodeOptions, "group_zstd_level", lambda self, n: 9 if n > 100 else 19)
    group_levels.clear()
    vhma.encode(seq, tmp_path / "t.vhma", cage=cage, max_error="0.05%", residual_model=4)
    assert group_levels == {9}


def test_cli_effort_recorded_and_stage_times(tmp_path, capsys):
    from vhma.cli.main import main

    seq, _ = _tube()
    src = tmp_path / "t.npz"
    vhma.save_sequence(seq, src) if hasattr(vhma, "save_sequence") else np.savez(
        src, frames=seq.frames, reference=seq.reference, faces=seq.faces)
    out = tmp_path / "t.vhma"
    assert main(["encode", str(src), "-o", str(out), "--effort", "2", "-v", "--max-error", "0.1%"]) == 0
    text = capsys.readouterr().out
    assert "effort 2:" in text and "cage" in text and "vertex-frames per second" in text
    assert main(["info", str(out), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["effort"] == 2
    assert main(["encode", str(src), "-o", str(out), "--effort", "12"]) == 2


def test_a_candidate_whose_coefficients_cost_more_than_a_found_file_is_not_searched(tmp_path, monkeypatch):
    """The search skips the residual model of a candidate whose coefficient bytes alone exceed
    COEFFICIENT_PRUNE times a whole-file estimate found before it, and writes the same file."""
    import vhma.encoder.pipeline as pipeline

    seq = bending_tube(n_frames=24, rings=12, segments=12)
    searched = []
    original = pipeline.search_residual_model_modelled
    monkeypatch.setattr(pipeline, "search_residual_model_modelled",
                        lambda *a, **k: (searched.append(1), original(*a, **k))[1])
    files = {}
    for prune in (pipeline.COEFFICIENT_PRUNE, float("inf")):
        monkeypatch.setattr(pipeline, "COEFFICIENT_PRUNE", prune)
        searched.clear()
        vhma.encode(seq, tmp_path / "p.vhma", max_error="0.05%", effort=DEFAULT_EFFORT)
        files[prune] = ((tmp_path / "p.vhma").read_bytes(), len(searched))
    (pruned, n_pruned), (full, n_full) = files.values()
    assert pruned == full and n_pruned < n_full


def test_later_steps_search_only_the_models_near_the_first_steps_best():
    """A later coefficient step re-plans only the step-dependent models whose first-step estimate came
    within the policy's prune factor of the best (the rest pose is the same at every step)."""
    from types import SimpleNamespace

    from vhma.encoder.pipeline import _modes_worth_another_step

    modes = ("rest", "low-rank", "low-rank", "direct")
    ranked = [(100.0, 0, None), (104.0, 1, None), (110.0, 2, None), (130.0, 3, None)]
    first = SimpleNamespace(ranked=ranked, candidates=[SimpleNamespace(mode=m) for m in modes])
    prune = effort_policy(DEFAULT_EFFORT).step_prune
    assert 1.04 <= prune < 1.3
    assert _modes_worth_another_step(first, prune) == {"low-rank"}
    assert _modes_worth_another_step(first, 1.01) == set()  # only the rest pose came near: no later step
    assert _modes_worth_another_step(first, 1.5) == {"low-rank", "direct"}
    assert _modes_worth_another_step(first, None) is None  # no prune: every model at every step


def test_the_quick_cage_grid_grows_with_the_face_budget():
    """The default level's quick mode tries a finer first envelope grid for large cages (the last
    step the face budget reaches); levels 1-4 keep one grid at every budget; level 9 has none (the
    generator's own grid)."""
    from vhma.encoder.options import CAGE_QUICK_RESOLUTION, CAGE_QUICK_RESOLUTION_DEFAULT

    policy = effort_policy(DEFAULT_EFFORT)
    steps = policy.cage_quick_resolution
    assert steps == CAGE_QUICK_RESOLUTION_DEFAULT and len(steps) >= 2
    assert steps[0][0] == 0 and list(steps) == sorted(steps)
    for (_, resolution), (next_faces, next_resolution) in zip(steps, steps[1:]):
        assert policy.quick_cage_resolution(next_faces - 1) == resolution
        assert policy.quick_cage_resolution(next_faces) == next_resolution > resolution
    assert policy.quick_cage_resolution(10**6) == steps[-1][1]
    (only,) = CAGE_QUICK_RESOLUTION
    for effort in (1, 3):
        assert {effort_policy(effort).quick_cage_resolution(f) for f in (12, 799, 800, 1000)} == {only[1]}
    assert effort_policy(9).quick_cage_resolution(1000) is None
