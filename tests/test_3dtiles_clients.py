"""What real 3D Tiles consumers make of our tilesets: the Khronos glTF validator finds no error in
any tile's GLB (fixture city, ``arcpro demo``, Delft); loaders.gl (``@loaders.gl/3d-tiles``) parses
the tileset and every tile, with Y-up glTF content, the building ids and attributes from
``EXT_structural_metadata`` and per-vertex feature ids from ``EXT_mesh_features``; CesiumJS in
headless Chromium, served from loopback by ``arcpro view``'s server, loads every building of the
demo city as a feature with its properties, puts the tileset where pyproj puts the city, and draws
the buildings (counted by pixels), while a tileset with broken tiles draws none; and ``arcpro view``
serves the page and the tiles and stops cleanly on Ctrl-C."""
from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pyproj
import pytest

from arcpro_geo.export import write_outputs
from arcpro_geo.export.records import CityMeta, record_attributes
from arcpro_geo.export.run_dir import load_run
from test_export_fixtures import fixture_records
from validators import validate_gltf

pytestmark = pytest.mark.timeout(3600)
MAGENTA = "#ff00ff"


@pytest.fixture(scope="module")
def fixture_tileset(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("fixture_3dtiles")
    return write_outputs(fixture_records(), CityMeta(crs="EPSG:28992"), out, "3dtiles")["3dtiles"]


def _glbs(tileset: Path) -> list[Path]:
    files = sorted((tileset.parent / "tiles").glob("*.glb"))
    assert files, tileset
    return files


def _modelled(run: Path) -> dict:
    records, _ = load_run(run)
    return {r.id: r for r in records if r.has_geometry}


def test_gltf_validator_finds_no_error_in_any_tile(fixture_tileset, demo_run, delft_run, gltf_validator):
    for tileset in (fixture_tileset, demo_run / "3dtiles" / "tileset.json", delft_run / "3dtiles" / "tileset.json"):
        for glb in _glbs(tileset):
            issues = validate_gltf(gltf_validator, glb)
            errors = [m for m in issues["messages"] if m["severity"] == 0]
            assert issues["numErrors"] == 0 and not errors, (glb, errors[:5])


_LOADERS_SCRIPT = r"""
const fs = require('fs');
const {createRequire} = require('module');
const req = createRequire(process.argv[1] + '/');
const {parse} = req('@loaders.gl/core');
const {Tiles3DLoader} = req('@loaders.gl/3d-tiles');
(async () => {
  const file = process.argv[2];
  const tileset = await parse(fs.readFileSync(file), Tiles3DLoader, {'3d-tiles': {isTileset: true}}, {url: file});
  const out = {type: tileset.type, lodMetricValue: tileset.lodMetricValue, transform: tileset.root.transform,
               tiles: []};
  const walk = async (tile, depth) => {
    if (tile.contentUrl && tile.type !== 'empty' && tile.content) {
      const c = await parse(fs.readFileSync(tile.contentUrl), Tiles3DLoader, {'3d-tiles': {isTileset: false}});
      const table = c.gltf.extensions.EXT_structural_metadata.propertyTables[0];
      const prim = c.gltf.meshes[0].primitives[0];
      const ids = prim.extensions.EXT_mesh_features.featureIds[0];
      const props = {};
      for (const [k, v] of Object.entries(table.properties)) props[k] = Array.from(v.data);
      out.tiles.push({url: tile.contentUrl, depth, lodMetricValue: tile.lodMetricValue, upAxis: c.gltfUpAxis,
                      count: table.count, featureCount: ids.featureCount,
                      vertexFeatureIds: Array.from(new Set(Object.values(ids.data))).sort((a, b) => a - b),
                      props});
    }
    for (const child of tile.children || []) await walk(child, depth + 1);
  };
  await walk(tileset.root, 0);
  console.log(JSON.stringify(out));
})().catch((e) => { console.error(e && e.stack || String(e)); process.exit(2); });
"""


def loaders_gl_read(modules: Path, tileset: Path) -> dict:
    proc = subprocess.run(["node", "-e", _LOADERS_SCRIPT, str(modules), str(tileset)], capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout)


def _check_with_loaders_gl(modules: Path, tileset: Path, modelled: dict) -> None:
    out = loaders_gl_read(modules, tileset)
    doc = json.loads(tileset.read_text())
    assert out["type"] == "TILES3D" and out["lodMetricValue"] == doc["root"]["geometricError"]
    np.testing.assert_allclose(out["transform"], doc["root"]["transform"])
    seen = {}
    for t in out["tiles"]:
        assert t["upAxis"] == "Y" and t["lodMetricValue"] == 0 and t["depth"] >= 1
        assert t["count"] == t["featureCount"] and t["vertexFeatureIds"] == list(range(t["count"]))
        for i, bid in enumerate(t["props"]["id"]):
            seen[bid] = {k: v[i] for k, v in t["props"].items()}
    assert sorted(seen) == sorted(modelled)
    for bid, r in modelled.items():
        attrs = record_attributes(r)
        assert seen[bid]["max_height"] == pytest.approx(attrs["max_height"])
        assert seen[bid]["layers"] == attrs["layers"] and seen[bid]["verdict"] == r.verdict


def test_loaders_gl_reads_the_tilesets(fixture_tileset, demo_run, delft_run, loaders_gl):
    _check_with_loaders_gl(loaders_gl, fixture_tileset, {r.id: r for r in fixture_records() if r.has_geometry})
    for run in (demo_run, delft_run):
        _check_with_loaders_gl(loaders_gl, run / "3dtiles" / "tileset.json", _modelled(run))


def _render(tileset_dir: Path, cesium: Path, chromium: str, query: str, size=(960, 640)):
    from arcpro_geo.processing.browser import render_page
    from arcpro_geo.processing.viewer import TilesetServer

    with TilesetServer(tileset_dir, cesium) as server:
        result = render_page(f"{server.url}?{query}", "window.arcproReady", width=size[0], height=size[1],
                             browser=chromium, timeout_s=600)
    # nothing but this machine's server: no imagery, terrain or Cesium ion request
    assert result.requests and all(u.startswith((server.url, "data:", "blob:")) for u in result.requests), \
        [u for u in result.requests if not u.startswith((server.url, "data:", "blob:"))][:5]
    from PIL import Image
    import io

    return result.value, np.asarray(Image.open(io.BytesIO(result.png)).convert("RGB")).astype(int), result.console


def _magenta(img: np.ndarray) -> np.ndarray:
    """Pixels of a lit or shaded magenta surface: red and blue alike and high, green low."""
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return (r > 60) & (b > 60) & (g < 0.45 * np.minimum(r, b)) & (np.abs(r - b) < 0.25 * np.maximum(r, b))


def test_cesium_draws_every_building_of_the_demo_city(demo_run, cesium, chromium, tmp_path):
    tileset = demo_run / "3dtiles"
    modelled = _modelled(demo_run)
    state, img, console = _render(tileset, cesium, chromium, f"style=flat&color=%23ff00ff&pitch=-90&heading=0&range=2.0")
    assert state["done"] and not state["error"] and not state["failed"], (state, console[-10:])
    assert sorted(state["features"]) == sorted(modelled)  # every building a feature, picked up by its id
    for bid, r in modelled.items():
        props = state["features"][bid]
        assert props["max_height"] == pytest.approx(record_attributes(r)["max_height"]) and props["verdict"] == r.verdict
    # where Cesium puts the tileset: its bounding sphere's centre is the city's centre, per pyproj
    doc = json.loads((tileset / "tileset.json").read_text())
    box = np.array(doc["root"]["boundingVolume"]["box"][:3])
    m = np.array(doc["root"]["transform"]).reshape(4, 4).T
    lon, lat, _ = pyproj.Transformer.from_crs("EPSG:4978", "EPSG:4979", always_xy=True).transform(*(m[:3, :3] @ box + m[:3, 3]))
    lo = np.min([r.model.vertices.min(0) for r in modelled.values()], 0)
    hi = np.max([r.model.vertices.max(0) for r in modelled.values()], 0)
    want = pyproj.Transformer.from_crs(doc["asset"]["extras"]["arcpro_crs"], "EPSG:4326", always_xy=True).transform(
        (lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2)
    assert (state["center"]["lon"], state["center"]["lat"]) == pytest.approx((lon, lat), abs=1e-6)
    assert (lon, lat) == pytest.approx(want, abs=2e-5)  # about a metre: the box centre vs the extent's centre
    # the pixels: buildings (magenta) cover a good part of the middle of the view, seen from above
    mask = _magenta(img)
    h, w = mask.shape
    ys, xs = np.nonzero(mask)
    assert mask.mean() > 0.03, mask.mean()
    assert abs(xs.mean() - w / 2) < 0.15 * w and abs(ys.mean() - h / 2) < 0.15 * h
    assert np.ptp(xs) > 0.3 * w and np.ptp(ys) > 0.3 * h
    # negative control: the same tileset with every tile's GLB cut short draws no building
    broken = tmp_path / "broken"
    shutil.copytree(tileset, broken)
    for glb in (broken / "tiles").glob("*.glb"):
        glb.write_bytes(glb.read_bytes()[:100])
    state, img, console = _render(broken, cesium, chromium, f"style=flat&color=%23ff00ff&pitch=-90&heading=0&range=2.0")
    assert state["done"] and len(state["failed"]) == len(list((broken / "tiles").glob("*.glb"))), (state, console[-10:])
    assert not state["features"] and _magenta(img).mean() < 1e-4


def _get(url: str) -> tuple[int, bytes, str]:
    try:
        with urllib.request.urlopen(url, timeout=60) as r:
            return r.status, r.read(), r.headers.get("Content-Type", "")
    except urllib.error.HTTPError as e:
        return e.code, b"", ""


def test_arcpro_view_serves_the_page_and_the_tileset_and_stops_on_ctrl_c(fixture_tileset, cesium, tmp_path):
    run = fixture_tileset.parent.parent
    exe = Path(sys.executable).with_name("arcpro")
    proc = subprocess.Popen([str(exe), "view", str(run), "--port", "0"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()  # the server is listening once it prints its URL
        assert "http://127.0.0.1:" in line, (line, proc.stderr.read() if proc.poll() is not None else "")
        url = line.split(" at ")[1].split("?")[0]
        status, body, kind = _get(url)
        assert status == 200 and "text/html" in kind and b"Cesium3DTileset.fromUrl" in body
        status, body, kind = _get(url + "tileset/tileset.json")
        assert status == 200 and json.loads(body) == json.loads(fixture_tileset.read_text())
        uri = json.loads(body)["root"]["children"][0]["content"]["uri"]
        status, body, kind = _get(url + "tileset/" + uri)
        assert status == 200 and body[:4] == b"glTF" and kind == "model/gltf-binary"
        status, body, _ = _get(url + "cesium/Cesium.js")
        assert status == 200 and body == (cesium / "Cesium.js").read_bytes()
        assert _get(url + "tileset/../programs.jsonl")[0] == 404 and _get(url + "tileset/%2e%2e/report.json")[0] == 404
        assert _get(url + "elsewhere/x")[0] == 404
    finally:
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "stopped" in err and "Traceback" not in err, err


def test_arcpro_view_screenshot(fixture_tileset, cesium, chromium, tmp_path):
    from PIL import Image

    exe = Path(sys.executable).with_name("arcpro")
    png = tmp_path / "shot.png"
    proc = subprocess.run([str(exe), "view", str(fixture_tileset.parent), "--screenshot", str(png), "--size", "400x300",
                           "--style", "flat", "--pitch", "-90", "--browser", chromium], capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0 and "7 buildings in 2 tiles" in proc.stdout, proc.stdout + proc.stderr
    img = np.asarray(Image.open(png).convert("RGB")).astype(int)
    assert img.shape == (300, 400, 3) and _magenta(img).mean() > 0.03


def test_arcpro_view_without_a_tileset_says_how_to_make_one(tmp_path):
    exe = Path(sys.executable).with_name("arcpro")
    proc = subprocess.run([str(exe), "view", str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "--formats 3dtiles" in proc.stderr and "Traceback" not in proc.stderr
