"""``arcpro view``: a loopback HTTP server (standard library, threaded) that serves a run's 3D Tiles
tileset and a CesiumJS page showing it, CesiumJS taken from its npm package (:mod:`.clients`).

Routes: ``/`` the page, ``/cesium/...`` CesiumJS's build folder, ``/tileset/...`` the tileset folder.
The page needs no network beyond this server: no imagery layer, an ellipsoid terrain, no Cesium ion
token. Query parameters of the page: ``pitch``, ``heading`` (degrees), ``range`` (times the
tileset's bounding radius), ``style`` (``kind``: the tiles' own colours, default; ``height``:
coloured by the ``max_height`` property; ``flat``: every building ``color``), ``background``,
``ground`` (CSS colours). The page exposes ``window.arcproReady``, a promise that resolves, once
every tile the view needs is loaded and drawn, to what was loaded (tile and feature counts, the
features' ids and properties, failures, the bounding sphere's centre as longitude/latitude/height).
"""
from __future__ import annotations

import logging
import mimetypes
import posixpath
import threading
from functools import partial
from http import HTTPStatus
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import unquote, urlsplit

from .viewer_page import PAGE

log = logging.getLogger(__name__)


class ViewError(ValueError):
    """The folder holds no tileset (the message says where it looked and how to make one)."""


def find_tileset(run_dir) -> Path:
    """The folder holding ``tileset.json``: ``RUN_DIR/3dtiles`` or RUN_DIR itself."""
    run_dir = Path(run_dir)
    for folder in (run_dir / "3dtiles", run_dir):
        if (folder / "tileset.json").is_file():
            return folder
    if not run_dir.is_dir():
        raise ViewError(f"{run_dir}: no such directory")
    raise ViewError(f"{run_dir}: no 3D Tiles tileset ({run_dir / '3dtiles' / 'tileset.json'}); write one with "
                    f"`arcpro export {run_dir} --formats 3dtiles --out {run_dir}`")


class _Handler(SimpleHTTPRequestHandler):
    extensions_map = {**SimpleHTTPRequestHandler.extensions_map, ".glb": "model/gltf-binary", ".json": "application/json",
                      ".js": "text/javascript", ".wasm": "application/wasm", ".css": "text/css"}

    def __init__(self, *args, roots: dict[str, Path], **kw):
        self.roots = roots
        super().__init__(*args, directory=str(next(iter(roots.values()))), **kw)

    def translate_path(self, path: str) -> str:
        """``/<route>/<rel>`` -> a file under that route's folder; anything else -> a path that
        does not exist (404). ``..`` never leaves a folder."""
        parts = [p for p in posixpath.normpath(unquote(urlsplit(path).path)).split("/") if p]
        if len(parts) < 2 or parts[0] not in self.roots or any(p in ("..", ".") for p in parts):
            return "/nonexistent/arcpro-view"
        return str(self.roots[parts[0]].joinpath(*parts[1:]))

    def list_directory(self, path):
        self.send_error(HTTPStatus.NOT_FOUND, "no directory listings")
        return None

    def do_GET(self):
        if urlsplit(self.path).path in ("/", "/index.html"):
            body = PAGE.encode("utf-8")
            self.send_response(HTTPStatus.OK)
            self.send_header("Content-Type", "text/html; charset=utf-8")
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "no-store")
            self.end_headers()
            self.wfile.write(body)
            return
        super().do_GET()

    def end_headers(self):
        self.send_header("Access-Control-Allow-Origin", "*")
        super().end_headers()

    def log_message(self, fmt, *args):
        log.debug("%s %s", self.address_string(), fmt % args)


class TilesetServer:
    """A threaded loopback server of one tileset and CesiumJS; ``url`` is the page's address."""

    def __init__(self, tileset_dir: Path, cesium_dir: Path, host: str = "127.0.0.1", port: int = 0):
        mimetypes.add_type("model/gltf-binary", ".glb")
        handler = partial(_Handler, roots={"tileset": Path(tileset_dir), "cesium": Path(cesium_dir)})
        self.httpd = ThreadingHTTPServer((host, port), handler)
        self.httpd.daemon_threads = True
        self.thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        host, port = self.httpd.server_address[:2]
        return f"http://{host}:{port}/"

    def serve_forever(self) -> None:
        self.httpd.serve_forever()

    def start(self) -> "TilesetServer":
        self.thread = threading.Thread(target=self.httpd.serve_forever, name="arcpro-view", daemon=True)
        self.thread.start()
        return self

    def close(self) -> None:
        if self.thread is not None:
            self.httpd.shutdown()
            self.thread.join()
        self.httpd.server_close()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.close()
