"""``arcpro view RUN_DIR``: serve a run's 3D Tiles tileset with a CesiumJS page on loopback, or
render it once in headless Chromium (``--screenshot``)."""
from __future__ import annotations

import argparse
from pathlib import Path

_EPILOG = """examples:
  arcpro view demo-run/run                       (prints the URL; Ctrl-C stops the server)
  arcpro view runs/delft --port 8080
  arcpro view demo-run/run --screenshot city.png (headless Chromium, then exits)

The run needs the 3dtiles format (arcpro run ... --formats 3dtiles, or
arcpro export RUN_DIR --formats 3dtiles --out RUN_DIR). CesiumJS comes from the npm package
cesium, installed once with npm under $ARCPRO_CLIENTS (default ~/.cache/arcpro-geo/clients).
"""


def register(subparsers, summary: str) -> None:
    p = subparsers.add_parser(
        "view", help=summary, epilog=_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Serve RUN_DIR/3dtiles (the run's 3D Tiles 1.1 tileset) and a CesiumJS page showing it from a "
        "small HTTP server on this machine; the page needs no internet (no imagery, an ellipsoid terrain). "
        "Buildings can be picked and styled by their program attributes.")
    p.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="a run directory with 3dtiles/tileset.json (or "
                   "a folder holding tileset.json)")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default: 127.0.0.1, this machine only)")
    p.add_argument("--port", type=int, default=8765, help="port (default: 8765; 0 picks a free one)")
    p.add_argument("--screenshot", type=Path, default=None, metavar="PNG",
                   help="render the page once in headless Chromium, write a PNG and exit")
    p.add_argument("--style", choices=["kind", "height", "flat"], default="kind",
                   help="colours: kind (roof, wall, ground; default), height (by max_height), flat")
    p.add_argument("--pitch", type=float, default=-40.0, help="camera pitch in degrees (default: -40; -90 looks down)")
    p.add_argument("--heading", type=float, default=20.0, help="camera heading in degrees (default: 20)")
    p.add_argument("--range", type=float, default=2.2, dest="distance",
                   help="camera distance in tileset bounding radii (default: 2.2)")
    p.add_argument("--size", default="1280x800", metavar="WxH", help="screenshot size (default: 1280x800)")
    p.add_argument("--browser", default=None, metavar="PATH", help="Chromium executable (default: chromium on PATH)")
    p.set_defaults(func=_view)


def _size(text: str) -> tuple[int, int]:
    from arcpro_geo.processing.cli import UsageError

    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise UsageError(f"--size must be WIDTHxHEIGHT, e.g. 1280x800, got {text!r}") from None
    if not (16 <= w <= 8192 and 16 <= h <= 8192):
        raise UsageError(f"--size {text}: width and height must be 16..8192 pixels")
    return w, h


def _view(args) -> int:
    import sys
    from urllib.parse import urlencode

    from arcpro_geo.processing.cli import EXIT_INTERRUPTED, EXIT_OK, FatalError, UsageError, terminated
    from arcpro_geo.processing.clients import CESIUM, ClientError, cesium_build, clients_dir
    from arcpro_geo.processing.viewer import TilesetServer, ViewError, find_tileset

    if not 0 <= args.port <= 65535:
        raise UsageError(f"--port must be 0..65535, got {args.port}")
    size = _size(args.size) if args.screenshot else None
    try:
        folder = find_tileset(args.run_dir)
    except ViewError as e:
        raise UsageError(str(e)) from None
    try:
        try:
            cesium = cesium_build(install=False)
        except ClientError:
            print(f"arcpro view: installing {CESIUM} with npm under {clients_dir()} (once)", file=sys.stderr, flush=True)
            cesium = cesium_build()
    except ClientError as e:
        raise UsageError(f"CesiumJS is needed: {e}") from None
    try:
        server = TilesetServer(folder, cesium, args.host, args.port)
    except OSError as e:
        raise UsageError(f"cannot listen on {args.host}:{args.port}: {e.strerror or e}") from None
    if not args.distance > 0:
        raise UsageError(f"--range must be > 0, got {args.distance}")
    query = urlencode({"style": args.style, "pitch": args.pitch, "heading": args.heading, "range": args.distance})
    if args.screenshot:
        from arcpro_geo.processing.browser import BrowserError, render_page

        with server:
            try:
                result = render_page(f"{server.url}?{query}", "window.arcproReady", width=size[0], height=size[1],
                                     browser=args.browser)
            except BrowserError as e:
                raise FatalError(f"the browser could not render {folder}: {e}") from None
        state = result.value or {}
        if state.get("error"):
            raise FatalError(f"CesiumJS could not load {folder / 'tileset.json'}: {state['error']}")
        args.screenshot.parent.mkdir(parents=True, exist_ok=True)
        args.screenshot.write_bytes(result.png)
        failed = state.get("failed") or []
        print(f"{args.screenshot}: {len(state.get('features', {}))} buildings in {state.get('tiles', 0)} tiles"
              + (f", {len(failed)} tiles failed: {failed[0]}" if failed else ""))
        return EXIT_OK if not failed else 1
    print(f"serving {folder} at {server.url}?{query}  (Ctrl-C stops)", flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        if terminated():  # SIGTERM: the command line's own handler says so and exits 143
            raise
        print("arcpro view: stopped", file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        server.httpd.server_close()
    return EXIT_OK
