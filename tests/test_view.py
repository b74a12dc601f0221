"""`vhma view`: the web player and the file served on 127.0.0.1, and its refusals."""

from __future__ import annotations

import threading
import urllib.error
import urllib.request
from pathlib import Path

import pytest

from vhma.cli.commands import view
from vhma.cli.main import main

VECTORS = Path(__file__).resolve().parents[1] / "format_spec" / "vectors"


def _fake_dist(tmp_path: Path) -> Path:
    dist = tmp_path / "dist"
    (dist / "draco").mkdir(parents=True)
    for name in ("index.html", "vhma-player.js", "vhma-basis-worker.js", "draco/draco_decoder.wasm"):
        (dist / name).write_bytes(f"contents of {name}".encode())
    return dist


def test_serves_the_page_and_the_file_on_localhost(tmp_path):
    dist = _fake_dist(tmp_path)
    vhma_file = VECTORS / "tube-no-residuals.vhma"
    server = view.make_server(vhma_file, view.web_dist(str(dist)))
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        url = view.page_url(server)
        assert url.startswith("http://127.0.0.1:") and url.endswith("/index.html?file=animation.vhma")
        base = url.split("index.html")[0]
        with urllib.request.urlopen(url, timeout=10) as r:
            assert r.read() == b"contents of index.html"
            assert r.headers["Content-Type"].startswith("text/html")
        with urllib.request.urlopen(base + "animation.vhma", timeout=10) as r:
            assert r.read() == vhma_file.read_bytes()
        with urllib.request.urlopen(base + "draco/draco_decoder.wasm", timeout=10) as r:
            assert r.headers["Content-Type"] == "application/wasm"
        with urllib.request.urlopen(base + "vhma-player.js", timeout=10) as r:
            assert r.headers["Content-Type"].startswith("text/javascript")
        for missing in ("nothing.js", "../tests/test_view.py", "%2e%2e/pyproject.toml"):
            with pytest.raises(urllib.error.HTTPError) as info:
                urllib.request.urlopen(base + missing, timeout=10)
            assert info.value.code == 404
    finally:
        server.shutdown()
        server.server_close()
        thread.join(timeout=10)
    assert server.server_address[0] == "127.0.0.1"


def test_refuses_without_a_built_player(tmp_path, capsys):
    code = main(["view", str(VECTORS / "tube-no-residuals.vhma"), "--assets", str(tmp_path / "none")])
    err = capsys.readouterr().err
    assert code == 1
    assert "web player is not built" in err and len(err.strip().splitlines()) == 1


def test_refuses_bad_input_before_serving(tmp_path, capsys):
    dist = _fake_dist(tmp_path)
    assert main(["view", str(tmp_path / "missing.vhma"), "--assets", str(dist)]) == 3
    bad = tmp_path / "bad.vhma"
    bad.write_bytes(b"not a vhma file at all")
    assert main(["view", str(bad), "--assets", str(dist)]) == 3
    assert main(["view", str(VECTORS / "tube-no-residuals.vhma"), "--assets", str(dist), "--port", "70000"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(line.startswith("vhma view: ") for line in err)
