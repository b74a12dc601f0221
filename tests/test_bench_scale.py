"""``vhma bench scale``: peak memory (a child process per point) and time of encode and decode against m
and F, every decoded point within the bound, JSON, table and log-log plots; the batch part's bytes."""

from __future__ import annotations

import json

import pytest

from vhma.bench.scale import run_child, slopes
from vhma.cli.main import main


def test_bench_scale_quick_sweep(tmp_path, capsys):
    out = tmp_path / "scale"
    assert main(["bench", "scale", "--quick", "--no-batch", "--points", "150,300", "--frames", "6",
                 "--points-at", "150", "--frames-at", "6",
                 "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "log-log slopes against m" in text
    result = json.loads((out / "scale.json").read_text())
    rows = result["sweep"]["points"] + result["sweep"]["frames"]
    assert len(rows) == 3
    for row in rows:
        for kind in ("encode", "decode"):
            r = row[kind]
            assert r["peak_rss"] >= r["peak_rss_above_baseline"] > 0
            assert r["seconds"] > 0 and r["cpu_seconds"] > 0
        assert row["decode"]["within_bound"] and row["decode"]["max_error"] <= row["decode"]["bound"]
    assert result["sweep"]["points"][1]["points"] > result["sweep"]["points"][0]["points"]
    assert isinstance(result["sweep"]["slopes_points"]["encode"]["seconds"], float)
    for key in ("points", "frames"):
        assert (out / f"scale-vs-{key}.png").stat().st_size > 0
    assert (out / "scale.md").read_text().startswith("| m | F |")


def test_child_failure_is_reported_not_raised(tmp_path):
    r = run_child({"kind": "decode", "input": str(tmp_path / "missing.vhma"), "source": "", "output": ""})
    assert "error" in r and r["peak_rss"] > 0
    assert slopes([], "points")["encode"]["seconds"] != slopes([], "points")["encode"]["seconds"]  # nan


def test_bench_scale_refuses_bad_sizes(tmp_path):
    assert main(["bench", "scale", "--quick", "--points", "0,x", "--out", str(tmp_path)]) == 2


@pytest.mark.slow
def test_bench_scale_quick_with_batch(tmp_path, capsys):
    out = tmp_path / "scale"
    assert main(["bench", "scale", "--quick", "--no-sweep", "--out", str(out)]) == 0
    batch = json.loads((out / "scale.json").read_text())["batch"]
    assert batch["identical"] and batch["speedup"] > 0
    if isinstance(batch.get("dask"), dict):
        assert batch["dask"]["identical"]


@pytest.mark.slow
def test_a_large_smooth_shape_encodes_at_effort_1(tmp_path):
    # found by `vhma bench scale`: a 30k-point tube at 0.1 % made a residual model whose context rows
    # were too cheap for the format's row bound, and effort 1 raised instead of using integer blocks
    import vhma
    from vhma.bench.scale import CAGE_BOX, _tube
    from vhma.cage.boxes import box_cage

    seq = _tube(30000, 32)
    report = vhma.encode(seq, tmp_path / "big.vhma", max_error="0.1%", cage=box_cage(*CAGE_BOX), effort=1)
    assert report.max_error <= report.max_error_bound
