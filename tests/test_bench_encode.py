"""``vhma bench encode --quick``: every row meets its bound, the table and plots are written."""

from __future__ import annotations

import json

from vhma.cli.main import main


def test_bench_encode_quick(tmp_path, capsys):
    out = tmp_path / "enc"
    assert main(["bench", "encode", "--quick", "--efforts", "1,9", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "| tube-20x66 | 0.1% | 1 |" in text and "slope" in text
    results = json.loads((out / "encode.json").read_text())
    assert {r["effort"] for r in results["rows"]} == {1, 9}
    assert all(r["within_bound"] for r in results["rows"])
    for r in results["rows"]:
        assert r["bpvf"] > 0 and r["vertex_frames_per_second"] > 0 and "streams" in r["timings"]
    assert (out / "encode-cost-vs-points.png").stat().st_size > 0
    assert results["machine"]["cpu_count"] and results["versions"]["numpy"]


def test_bench_encode_refuses_bad_efforts(tmp_path):
    assert main(["bench", "encode", "--quick", "--efforts", "0,12", "--out", str(tmp_path)]) == 2
