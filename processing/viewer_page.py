"""The CesiumJS page ``arcpro view`` serves (see :mod:`.viewer` for its query parameters)."""

PAGE = r"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>arcpro view</title>
<script>window.CESIUM_BASE_URL = "/cesium/";</script>
<script src="/cesium/Cesium.js"></script>
<link href="/cesium/Widgets/widgets.css" rel="stylesheet">
<style>html, body, #view { margin: 0; width: 100%; height: 100%; overflow: hidden; }
#info { position: absolute; top: 8px; left: 8px; padding: 4px 8px; font: 13px sans-serif; color: #fff;
        background: rgba(0, 0, 0, 0.55); white-space: pre; pointer-events: none; }</style>
</head><body><div id="view"></div><div id="info"></div>
<script>
"use strict";
const q = new URLSearchParams(location.search);
const num = (k, d) => (q.has(k) ? Number(q.get(k)) : d);
const state = {tiles: 0, features: {}, failed: [], error: null, done: false};
window.arcproState = state;

function frame(scene) {
  return new Promise((resolve) => { const off = scene.postRender.addEventListener(() => { off(); resolve(); }); });
}

async function loaded(scene, tileset) {
  // every tile the view needs requested, loaded and processed (an empty tileset is loaded at once)
  for (;;) { await frame(scene); if (tileset.tilesLoaded) return; }
}

window.arcproReady = (async () => {
  try {
    const widget = new Cesium.CesiumWidget("view", {
      baseLayer: false, terrainProvider: new Cesium.EllipsoidTerrainProvider(), skyBox: false,
      skyAtmosphere: false, requestRenderMode: false, msaaSamples: 1,
      contextOptions: {webgl: {preserveDrawingBuffer: true}},
    });
    const scene = widget.scene;
    scene.backgroundColor = Cesium.Color.fromCssColorString(q.get("background") || "#b9d3ea");
    scene.globe.baseColor = Cesium.Color.fromCssColorString(q.get("ground") || "#5b6168");
    scene.globe.showGroundAtmosphere = false;
    scene.fog.enabled = false;
    if (scene.sun) scene.sun.show = false;
    if (scene.moon) scene.moon.show = false;
    const tileset = await Cesium.Cesium3DTileset.fromUrl(q.get("tileset") || "/tileset/tileset.json");
    tileset.tileLoad.addEventListener((tile) => {
      state.tiles += 1;
      const c = tile.content;
      for (let i = 0; i < c.featuresLength; i++) {
        const f = c.getFeature(i);
        const props = {};
        for (const name of f.getPropertyIds()) props[name] = f.getProperty(name);
        state.features[String(f.getProperty("id"))] = props;
      }
    });
    tileset.tileFailed.addEventListener((e) => state.failed.push(`${e.url}: ${e.message}`));
    const style = q.get("style") || "kind";
    if (style !== "kind") tileset.colorBlendMode = Cesium.Cesium3DTileColorBlendMode.REPLACE;  // not tinted
    if (style === "flat") {
      tileset.style = new Cesium.Cesium3DTileStyle({color: `color("${q.get("color") || "#ff00ff"}")`});
    } else if (style === "height") {
      tileset.style = new Cesium.Cesium3DTileStyle({color: {conditions: [  // viridis, 4 m steps
        ["${max_height} >= 20", "color('#fde725')"], ["${max_height} >= 16", "color('#5ec962')"],
        ["${max_height} >= 12", "color('#21918c')"], ["${max_height} >= 8", "color('#3b528b')"],
        ["true", "color('#440154')"]]}});
    }
    scene.primitives.add(tileset);
    const bs = tileset.boundingSphere;
    const c = Cesium.Cartographic.fromCartesian(bs.center);
    state.center = {lon: Cesium.Math.toDegrees(c.longitude), lat: Cesium.Math.toDegrees(c.latitude),
                    height: c.height, radius: bs.radius};
    const rad = Cesium.Math.toRadians;
    widget.camera.viewBoundingSphere(bs, new Cesium.HeadingPitchRange(
      rad(num("heading", 20)), rad(num("pitch", -40)), Math.max(bs.radius, 10) * num("range", 2.2)));
    widget.camera.lookAtTransform(Cesium.Matrix4.IDENTITY);
    await loaded(scene, tileset);
    await frame(scene);
    await frame(scene);
    const n = Object.keys(state.features).length;
    document.getElementById("info").textContent =
      `${n} buildings in ${state.tiles} tiles` + (state.failed.length ? `, ${state.failed.length} failed` : "");
    await frame(scene);
  } catch (e) {
    state.error = String(e && e.stack ? e.stack : e);
  }
  state.done = true;
  return state;
})();
</script></body></html>
"""
