"""The viewer page's HTML, style and script (:mod:`pointgs_stages.report.viewer` fills in the data and three.js).

The page is one file that opens from disk: three.js's ES modules are inlined as ``data:`` addresses behind an import
map (a ``file://`` page may not load module files beside it in Chromium, but it may import ``data:`` modules), and
each scene's data is a JSON block parsed only when the scene is shown. The script below is the glue: one
``THREE.Points`` cloud per scene, drawn on demand (no animation loop, so an idle page costs nothing), a colour
buffer rewritten when the layer changes, ``OrbitControls`` for orbit, pan and zoom.

The page's state is in its address: ``#scene=NAME&layer=ID&size=PX&cut=F`` opens that scene, layer, point size and
height cut, and the page keeps the fragment current, so a view can be linked to. ``window.viewer`` exposes the same
(``showScene``, ``showLayer``, ``setPointSize``, ``setCut``, ``resetView``) and what a test reads: ``drawn`` (frames
drawn), ``firstDrawMs`` (when the first scene was on screen, from the start of the page's load) and ``errors`` (every
uncaught error, also shown on the page and in its title).
"""

from __future__ import annotations

#: Placeholders of :data:`PAGE`, filled in by :func:`pointgs_stages.report.viewer.write_page`.
PAGE = """<!doctype html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>__TITLE__</title>
<style>__STYLE__</style>
<script>__ERROR_HOOK__</script>
<script type="importmap">__IMPORT_MAP__</script>
</head>
<body>
<aside id="side">
  <h1 id="title"></h1>
  <p id="subtitle"></p>
  <h2>Scenes</h2><ul id="scenes"></ul>
  <h2>Layer <span class="key">(keys 1-9)</span></h2><div id="layers"></div>
  <h2>Point size <span id="size-value"></span></h2>
  <input type="range" id="size" min="1" max="12" step="0.5">
  <h2>Hide above <span id="cut-value"></span></h2>
  <input type="range" id="cut" min="0.05" max="1" step="0.01" title="of the scene's height (1st to 99th percentile)">
  <h2 id="legend-title">Legend</h2><div id="legend"></div>
  <p class="help">Drag: orbit. Right-drag or shift-drag: pan. Wheel: zoom. R: reset the view.</p>
  <p class="help" id="made-with"></p>
</aside>
<main id="view">
  <div id="corner"></div>
  <div id="note"></div>
  <pre id="errors" hidden></pre>
</main>
<script type="application/json" id="meta">__META__</script>
__SCENES__
<script type="module">__SCRIPT__</script>
</body>
</html>
"""

STYLE = """
html, body { margin: 0; height: 100%; font: 13px/1.35 system-ui, sans-serif; color: #1d1d1f; }
body { display: flex; }
#side { width: 300px; flex: none; overflow-y: auto; padding: 10px 14px; box-sizing: border-box;
        background: #f6f6f4; border-right: 1px solid #ccc; }
#side h1 { font-size: 17px; margin: 2px 0; }
#side h2 { font-size: 13px; margin: 14px 0 4px; text-transform: uppercase; letter-spacing: .04em; color: #555; }
#side .key { text-transform: none; font-weight: normal; color: #888; }
#subtitle, .help { color: #555; margin: 2px 0; }
#scenes { list-style: none; margin: 0; padding: 0; max-height: 30vh; overflow-y: auto; }
#scenes li { padding: 2px 6px; cursor: pointer; border-radius: 3px; }
#scenes li:hover { background: #e4e4e0; }
#scenes li.active { background: #2f5d8a; color: #fff; }
#scenes li .n { float: right; opacity: .7; font-size: 11px; }
#layers label { display: block; cursor: pointer; padding: 1px 0; }
#size, #cut { width: 100%; }
#legend .row { display: flex; align-items: center; gap: 6px; padding: 1px 0; }
#legend .swatch { width: 13px; height: 13px; flex: none; border: 1px solid rgba(0,0,0,.25); }
#legend .label { flex: 1; overflow: hidden; text-overflow: ellipsis; white-space: nowrap; }
#legend .detail { color: #555; font-size: 11px; white-space: nowrap; }
#legend .text { color: #555; }
#view { flex: 1; position: relative; overflow: hidden; background: #1f2329; }
#view canvas { display: block; }
#corner, #note { position: absolute; right: 10px; background: rgba(255,255,255,.88); padding: 6px 9px;
                 border-radius: 4px; max-width: 46%; }
#corner { top: 10px; }
#corner table { border-collapse: collapse; }
#corner td, #corner th { padding: 1px 6px; text-align: right; }
#corner th:first-child, #corner td:first-child { text-align: left; }
#note { bottom: 10px; color: #333; }
#errors { position: absolute; left: 10px; bottom: 10px; margin: 0; max-width: 60%; white-space: pre-wrap;
          background: #fde8e8; color: #8a1111; padding: 6px 9px; border-radius: 4px; }
"""

#: A classic script, run before the modules: it records every uncaught error, also those of the modules' loading.
ERROR_HOOK = """
window.viewerErrors = [];
function viewerError(text) {
  window.viewerErrors.push(String(text));
  document.title = 'error: ' + text;
  var box = document.getElementById('errors');
  if (box) { box.hidden = false; box.textContent = window.viewerErrors.join('\\n'); }
}
window.addEventListener('error', function (e) { viewerError(e.message || e); });
window.addEventListener('unhandledrejection', function (e) {
  viewerError((e.reason && (e.reason.stack || e.reason.message)) || e.reason);
});
"""

SCRIPT = r"""
import * as THREE from 'three';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';

performance.mark('viewer-start');  // three.js is loaded and compiled; bench/viewer.py reads the marks
const meta = JSON.parse(document.getElementById('meta').textContent);
const view = document.getElementById('view');
const TYPES = { u1: Uint8Array, u2: Uint16Array, u4: Uint32Array };
const viewer = window.viewer = {
  drawn: 0, firstDrawMs: null, ready: false, errors: window.viewerErrors,
  state: { scene: 0, layer: null, size: meta.point_size, cut: meta.cut },
};

function bytes(b64) {
  const text = atob(b64);
  const out = new Uint8Array(text.length);
  for (let i = 0; i < text.length; i++) out[i] = text.charCodeAt(i);
  return out;
}
function typed(b64, dtype) { return new TYPES[dtype](bytes(b64).buffer); }
function hex(rgb) { return '#' + rgb.map(v => v.toString(16).padStart(2, '0')).join(''); }
function el(tag, attrs, text) {
  const node = document.createElement(tag);
  Object.assign(node, attrs || {});
  if (text !== undefined) node.textContent = text;
  return node;
}

const renderer = new THREE.WebGLRenderer({ antialias: false });
renderer.setPixelRatio(window.devicePixelRatio || 1);
renderer.localClippingEnabled = true;  // the height cut: a clipping plane of the points' material
view.prepend(renderer.domElement);
const world = new THREE.Scene();
world.background = new THREE.Color(meta.background);
const camera = new THREE.PerspectiveCamera(50, 1, 0.01, 1000);
camera.up.set(0, 0, 1);  // every dataset here is z-up
const controls = new OrbitControls(camera, renderer.domElement);
controls.screenSpacePanning = true;
controls.addEventListener('change', draw);
const material = new THREE.PointsMaterial({ size: 1, sizeAttenuation: false, vertexColors: true });
const ceiling = new THREE.Plane(new THREE.Vector3(0, 0, -1), 0);  // keeps z <= constant
const cache = new Map();
let cloud = null;

function draw() {
  renderer.render(world, camera);
  viewer.drawn += 1;
}
function resize() {
  const w = view.clientWidth, h = view.clientHeight;
  renderer.setSize(w, h);
  camera.aspect = w / Math.max(h, 1);
  camera.updateProjectionMatrix();
  draw();
}

// A scene's points, decoded once: positions from the quantised uint16 grid, centred on the origin.
function loadScene(index) {
  if (cache.has(index)) return cache.get(index);
  const raw = JSON.parse(document.getElementById('scene-' + index).textContent);
  const grid = typed(raw.xyz, 'u2');
  const n = grid.length / 3;
  const position = new Float32Array(3 * n);
  for (let i = 0; i < 3 * n; i++) {
    const axis = i % 3;
    position[i] = raw.low[axis] + grid[i] * raw.step[axis] - raw.centre[axis];
  }
  const geometry = new THREE.BufferGeometry();
  geometry.setAttribute('position', new THREE.BufferAttribute(position, 3));
  geometry.setAttribute('color', new THREE.BufferAttribute(new Uint8Array(3 * n), 3, true));
  geometry.computeBoundingSphere();
  const scene = { raw, geometry, n, colours: new Map() };
  cache.set(index, scene);
  return scene;
}

// Colours of a layer: the points' own (rgb) or a palette indexed per point.
function layerColours(scene, id) {
  if (scene.colours.has(id)) return scene.colours.get(id);
  const layer = scene.raw.layers[id];
  let out;
  if (layer.rgb) {
    out = bytes(layer.rgb);
  } else {
    const index = typed(layer.index, layer.dtype);
    const palette = layer.palette;
    out = new Uint8Array(3 * scene.n);
    for (let i = 0; i < scene.n; i++) {
      const k = 3 * index[i];
      out[3 * i] = palette[k]; out[3 * i + 1] = palette[k + 1]; out[3 * i + 2] = palette[k + 2];
    }
  }
  scene.colours.set(id, out);
  return out;
}

function sceneMeta() { return meta.scenes[viewer.state.scene]; }

function showLegend(scene, id) {
  const box = document.getElementById('legend');
  box.replaceChildren();
  const layer = scene.raw.layers[id];
  document.getElementById('legend-title').textContent = layer.legend_title || 'Legend';
  for (const entry of layer.legend) {
    if (entry.rgb === undefined) { box.append(el('div', { className: 'text' }, entry.label)); continue; }
    const row = el('div', { className: 'row', title: entry.label + (entry.detail ? ': ' + entry.detail : '') });
    const swatch = el('span', { className: 'swatch' });
    swatch.style.background = hex(entry.rgb);
    row.append(swatch, el('span', { className: 'label' }, entry.label),
               el('span', { className: 'detail' }, entry.detail || ''));
    box.append(row);
  }
}

function showCorner(info) {
  const corner = document.getElementById('corner');
  corner.replaceChildren();
  corner.append(el('b', {}, info.name));
  if (!info.metrics.length) {
    corner.append(el('div', {}, info.unscored));
  } else {
    const table = el('table');
    const head = el('tr');
    for (const title of ['mIoU', 'dataset match', 'matched in scene']) head.append(el('th', {}, title));
    table.append(head);
    for (const row of info.metrics) {
      const tr = el('tr');
      for (const cell of row) tr.append(el('td', {}, cell));
      table.append(tr);
    }
    corner.append(table);
  }
  document.getElementById('note').textContent = info.note;
}

function updateAddress() {
  if (!viewer.ready) return;  // the address asked for is read first
  const s = viewer.state;
  const fragment = 'scene=' + encodeURIComponent(sceneMeta().name) + '&layer=' + s.layer + '&size=' + s.size
    + '&cut=' + s.cut;
  history.replaceState(null, '', '#' + fragment);
}

function showLayer(id) {
  const info = sceneMeta();
  if (!info.layers.includes(id)) id = info.layers.includes(viewer.state.layer) ? viewer.state.layer : info.layers[0];
  const scene = loadScene(viewer.state.scene);
  const attribute = scene.geometry.getAttribute('color');
  attribute.array.set(layerColours(scene, id));
  attribute.needsUpdate = true;
  viewer.state.layer = id;
  for (const input of document.querySelectorAll('#layers input')) input.checked = input.value === id;
  showLegend(scene, id);
  updateAddress();
  draw();
}

function resetView() {
  const scene = loadScene(viewer.state.scene);
  const r = Math.max(scene.geometry.boundingSphere.radius, 1e-3);
  const c = scene.geometry.boundingSphere.center;
  controls.target.copy(c);
  // from the room's south-west corner, looking down into it (as the oblique picture of the figures)
  camera.position.set(c.x - 1.3 * r, c.y - 1.3 * r, c.z + 1.2 * r);
  camera.near = r / 500; camera.far = r * 20;
  camera.updateProjectionMatrix();
  controls.update();
}

function showScene(which) {
  let index = typeof which === 'number' ? which : meta.scenes.findIndex(s => s.name === which);
  if (index < 0 || index >= meta.scenes.length) index = 0;
  viewer.state.scene = index;
  const scene = loadScene(index);
  if (cloud) world.remove(cloud);
  cloud = new THREE.Points(scene.geometry, material);
  world.add(cloud);
  const info = meta.scenes[index];
  document.querySelectorAll('#scenes li').forEach((li, i) => li.classList.toggle('active', i === index));
  const layers = document.getElementById('layers');
  layers.replaceChildren();
  info.layers.forEach((id, i) => {
    const input = el('input', { type: 'radio', name: 'layer', value: id });
    input.addEventListener('change', () => showLayer(id));
    const label = el('label', { title: 'key ' + (i + 1) });
    label.append(input, ' ' + meta.layer_titles[id]);
    layers.append(label);
  });
  showCorner(info);
  setCut(viewer.state.cut);
  resetView();
  showLayer(viewer.state.layer || info.layers[0]);
}

function setPointSize(px) {
  const size = Math.min(Math.max(Number(px) || meta.point_size, 0.5), 40);
  viewer.state.size = size;
  material.size = size * (window.devicePixelRatio || 1);
  document.getElementById('size').value = size;
  document.getElementById('size-value').textContent = size + ' px';
  updateAddress();
  draw();
}

// Hides the points above a fraction of the scene's robust height range (1 hides nothing), as the pictures cut the
// ceiling away so that a view from above sees into the room.
function setCut(fraction) {
  const f = Math.min(Math.max(Number(fraction), 0.05), 1) || 1;
  viewer.state.cut = f;
  const scene = loadScene(viewer.state.scene);
  const [low, high] = scene.raw.height;
  ceiling.constant = low + f * (high - low) - scene.raw.centre[2];
  material.clippingPlanes = f < 1 ? [ceiling] : [];
  material.needsUpdate = true;
  document.getElementById('cut').value = f;
  document.getElementById('cut-value').textContent = f < 1 ? Math.round(100 * f) + ' % of the height' : '(nothing)';
  updateAddress();
  draw();
}

function applyAddress() {
  const params = new URLSearchParams(location.hash.slice(1));
  if (params.has('size')) setPointSize(params.get('size'));
  if (params.has('cut')) viewer.state.cut = Number(params.get('cut'));
  if (params.has('layer')) viewer.state.layer = params.get('layer');
  const wanted = params.has('scene') ? params.get('scene') : viewer.state.scene;
  showScene(/^\d+$/.test(String(wanted)) && !meta.scenes.some(s => s.name === wanted) ? Number(wanted) : wanted);
}

document.getElementById('title').textContent = meta.title;
document.getElementById('subtitle').textContent = meta.subtitle;
document.getElementById('made-with').textContent = meta.made_with;
const list = document.getElementById('scenes');
meta.scenes.forEach((info, i) => {
  const li = el('li', { title: info.note }, info.name);
  li.append(el('span', { className: 'n' }, info.points_label));
  li.addEventListener('click', () => showScene(i));
  list.append(li);
});
document.getElementById('size').addEventListener('input', e => setPointSize(e.target.value));
document.getElementById('cut').addEventListener('input', e => setCut(e.target.value));
window.addEventListener('resize', resize);
window.addEventListener('hashchange', applyAddress);
window.addEventListener('keydown', e => {
  if (e.target.tagName === 'INPUT' && e.target.type !== 'radio') return;
  if (e.key === 'r' || e.key === 'R') { resetView(); draw(); return; }
  const layers = sceneMeta().layers;
  const n = Number(e.key);
  if (n >= 1 && n <= layers.length) showLayer(layers[n - 1]);
});
Object.assign(viewer, { showScene, showLayer, setPointSize, setCut, resetView });

resize();
setPointSize(meta.point_size);
applyAddress();
viewer.ready = true;
updateAddress();
// the frame after next: the first scene is on screen
requestAnimationFrame(() => requestAnimationFrame(() => { viewer.firstDrawMs = performance.now(); }));
"""
