"""`vhma view FILE.vhma`: play a file in the browser (the web player, served on localhost).

The page and its scripts are the web package's build (``web/dist``, made by ``web/ci.sh`` or
``npm run build`` in ``web/``); the file is served beside them as ``animation.vhma``. The server
listens on 127.0.0.1 only, on an ephemeral port unless ``--port`` says otherwise, and serves only
those files. It prints the URL and runs until interrupted; ``--open`` also opens a browser.
"""

from __future__ import annotations

import os
from pathlib import Path

from vhma.errors import InvalidInputError, UsageError, VhmaError
from vhma.format.container import read_container

#: where the web player's build lives in a source checkout (``cli/`` is beside ``web/``)
_CHECKOUT_DIST = Path(__file__).resolve().parents[2] / "web" / "dist"
#: the name the page loads the file by
FILE_NAME = "animation.vhma"
_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8", ".wasm": "application/wasm",
          ".json": "application/json", ".vhma": "application/octet-stream"}


def register(sub) -> None:
    p = sub.add_parser("view", help="play a .vhma file in the browser (served on localhost)",
                       description="Serve the web player and a .vhma file on 127.0.0.1 and print the page's URL.")
    p.add_argument("input", help=".vhma file")
    p.add_argument("--port", type=int, default=0, help="port to listen on (default: any free port)")
    p.add_argument("--open", action="store_true", help="open the page in the default browser")
    p.add_argument("--assets", metavar="DIR", default=None,
                   help="the web player's build (default: $VHMA_WEB_DIST, else web/dist of this checkout)")
    p.set_defaults(handler=run)


def web_dist(assets: str | None = None) -> Path:
    """The web player's build folder.

    Raises
    ------
    VhmaError
        When it is missing or incomplete (the player has not been built).
    """

    folder = Path(assets or os.environ.get("VHMA_WEB_DIST") or _CHECKOUT_DIST)
    needed = ("index.html", "vhma-player.js", "vhma-basis-worker.js", "draco/draco_decoder.wasm")
    missing = [name for name in needed if not (folder / name).is_file()]
    if missing:
        raise VhmaError(f"the web player is not built ({folder / missing[0]} is missing): run `bash web/ci.sh --build` "
                        "(or `npm ci && npm run build` in web/) in a source checkout, or pass --assets DIR")
    return folder


def _files(dist: Path, vhma_file: Path) -> dict[str, Path]:
    """URL path -> file: the build's files and the animation, nothing else."""
    files = {"/" + p.relative_to(dist).as_posix(): p for p in dist.rglob("*") if p.is_file()}
    files["/" + FILE_NAME] = vhma_file
    files["/"] = dist / "index.html"
    return files


def make_server(vhma_file: Path, dist: Path, port: int = 0):
    """A threading HTTP server on 127.0.0.1 serving the player and ``vhma_file`` (not yet started)."""
    from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
    from urllib.parse import urlsplit

    files = _files(dist, vhma_file)

    class Handler(BaseHTTPRequestHandler):
        def do_GET(self) -> None:  # noqa: N802 (http.server's name)
            self._send(body=True)

        def do_HEAD(self) -> None:  # noqa: N802
            self._send(body=False)

        def _send(self, body: bool) -> None:
            path = files.get(urlsplit(self.path).path)
            if path is None:
                self.send_error(404)
                return
            data = path.read_bytes()
            self.send_response(200)
            self.send_header("Content-Type", _TYPES.get(path.suffix, "application/octet-stream"))
            self.send_header("Content-Length", str(len(data)))
            self.send_header("Cache-Control", "no-store")
            self.end_headers()
            if body:
                self.wfile.write(data)

        def log_message(self, format, *args) -> None:  # noqa: A002 (http.server's signature)
            pass  # quiet: the command prints the URL only

    return ThreadingHTTPServer(("127.0.0.1", port), Handler)


def page_url(server) -> str:
    """The player page's URL for a server from :func:`make_server`."""
    return f"http://127.0.0.1:{server.server_address[1]}/index.html?file={FILE_NAME}"


def run(args) -> int:

    if not 0 <= args.port <= 65535:
        raise UsageError(f"--port must be within 0..65535, got {args.port}")
    path = Path(args.input)
    if not path.is_file():
        raise InvalidInputError(f"file not found: {path}")
    read_container(path.read_bytes())  # a file the player would refuse is refused here, in one line
    dist = web_dist(args.assets)
    try:
        server = make_server(path.resolve(), dist, args.port)
    except OSError as exc:
        raise UsageError(f"cannot listen on 127.0.0.1:{args.port} ({exc.strerror})") from None
    url = page_url(server)
    print(url, flush=True)
    if args.open:
        import webbrowser

        webbrowser.open(url)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
    return 0
