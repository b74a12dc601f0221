"""Issue 20's must-show on the corpus glTF assets: ``vhma encode A.glb -o a.vhma && vhma decode a.vhma
-o b.glb --like A.glb`` without --compress: b.glb within 2x of a.vhma plus the source's static parts
(counted as exported and as in the source, :mod:`vhma.bench.deliver`), within the bound of the
source's bake at its own key times, and with no error or warning from the Khronos validator where it is
installed (``npm ci`` in ``web/``)."""

from __future__ import annotations

import pytest

pytest.importorskip("pygltflib", reason="glTF needs pygltflib (pip install 'vhma[gltf]')")

from vhma.bench.deliver import ASSETS, round_trip  # noqa: E402

#: the others take longest to encode: run with -m slow (BrainStem, 59 meshes x 1309 frames, the slowest
#: and largest asset by far: a quarter of an hour and about 7 GB)
QUICK = ["Fox", "SimpleSkin", "SimpleMorph", "AnimatedMorphCube"]
SLOW = ["CesiumMan", "AnimatedMorphSphere", "MorphStressTest", "BrainStem"]


@pytest.mark.corpus
@pytest.mark.parametrize("name", QUICK + [pytest.param(name, marks=pytest.mark.slow) for name in SLOW])
def test_round_trip_within_2x_and_the_bound(name, corpus, tmp_path):
    source = corpus / ASSETS[name]
    if not source.is_file():
        pytest.skip(f"{source} not in the corpus")
    r = round_trip(source, tmp_path)
    print(f"{name}: a.vhma {r['vhma_bytes']} B, b.glb {r['glb_bytes']} B, "
          f"{r['ratio_static_as_exported']:.3f}x (static as exported), {r['ratio_static_in_source']:.3f}x "
          f"(static in source), error {r['error_over_bound']:.4f} of the bound")
    assert r["ratio_static_as_exported"] <= 2.0 and r["ratio_static_in_source"] <= 2.0
    assert r["error_over_bound"] <= 1.0
    if r["validator"] is not None:
        assert r["validator"]["errors"] == 0 and r["validator"]["warnings"] == 0, r["validator"]
