// The report's 3D view: estimated and ground-truth camera paths and the Gaussian map centres of one
// sequence at a time, drawn with three.js (served by the page's import map). Scenes are classic
// scripts beside the page, loaded on first use; they register themselves in window.ggdScenes.
import * as THREE from 'three';

const root = document.getElementById('viewer');
const canvas = root.querySelector('canvas');
const picker = root.querySelector('select');
const info = root.querySelector('.viewer-info');
const sources = JSON.parse(root.dataset.scenes);
const BACKGROUND = 0xf4f5f7;
const COLOURS = { estimate: 0x1f6fd1, reference: 0x333333 };

const renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
renderer.setPixelRatio(window.devicePixelRatio || 1);
const camera = new THREE.PerspectiveCamera(50, 1, 0.001, 1000);
let scene = new THREE.Scene();
let layers = {};
let view = null; // orbit state: target, radius, azimuth, elevation, up

function decode(text, Type) {
  const bytes = Uint8Array.from(atob(text), (c) => c.charCodeAt(0));
  return new Type(bytes.buffer);
}

function loadScene(name) {
  if (window.ggdScenes && window.ggdScenes[name]) return Promise.resolve(window.ggdScenes[name]);
  return new Promise((resolve, reject) => {
    const script = document.createElement('script');
    script.src = sources[name];
    const failed = () => reject(new Error(`cannot load the 3D scene ${sources[name]}`));
    script.onload = () => ((window.ggdScenes || {})[name] ? resolve(window.ggdScenes[name]) : failed());
    script.onerror = failed;
    document.head.appendChild(script);
  });
}

function line(positions, colour) {
  const geometry = new THREE.BufferGeometry();
  geometry.setAttribute('position', new THREE.BufferAttribute(positions, 3));
  return new THREE.Line(geometry, new THREE.LineBasicMaterial({ color: colour }));
}

function marker(positions, colour, size) {
  const geometry = new THREE.BufferGeometry();
  geometry.setAttribute('position', new THREE.BufferAttribute(positions.slice(0, 3), 3));
  return new THREE.Points(geometry, new THREE.PointsMaterial({ color: colour, size, sizeAttenuation: false }));
}

function build(data) {
  scene = new THREE.Scene();
  scene.background = new THREE.Color(BACKGROUND);
  layers = {};
  const estimate = decode(data.estimate, Float32Array);
  layers.estimate = new THREE.Group();
  layers.estimate.add(line(estimate, COLOURS.estimate), marker(estimate, COLOURS.estimate, 8));
  if (data.reference) {
    const reference = decode(data.reference, Float32Array);
    layers.reference = new THREE.Group();
    layers.reference.add(line(reference, COLOURS.reference), marker(reference, COLOURS.reference, 8));
  }
  if (data.points) {
    const geometry = new THREE.BufferGeometry();
    geometry.setAttribute('position', new THREE.BufferAttribute(decode(data.points, Float32Array), 3));
    geometry.setAttribute('color', new THREE.BufferAttribute(decode(data.colours, Uint8Array), 3, true));
    layers.map = new THREE.Points(geometry, new THREE.PointsMaterial({ size: 3, sizeAttenuation: false, vertexColors: true }));
  }
  for (const [name, object] of Object.entries(layers)) {
    const box = root.querySelector(`input[data-layer="${name}"]`);
    object.visible = box ? box.checked : true;
    scene.add(object);
  }
  for (const box of root.querySelectorAll('input[data-layer]')) box.disabled = !layers[box.dataset.layer];
  view = { target: new THREE.Vector3(...data.centre), radius: 2.2 * data.radius, azimuth: -0.9, elevation: 0.6,
           up: new THREE.Vector3(...data.up), home: null };
  view.home = { radius: view.radius, azimuth: view.azimuth, elevation: view.elevation, target: view.target.clone() };
  camera.near = data.radius / 1000;
  camera.far = data.radius * 100;
  camera.up.copy(view.up);
  const c = data.counts;
  info.textContent = `${c.estimate} estimated poses, ${c.reference || 'no'} ground-truth poses, ` +
    (c.points ? `${c.points} map points` : 'no map (mapping not run)');
  draw();
  // Once per scene (reading pixels back stalls the GPU): what the page check reports.
  root.dataset.drawnPixels = String(countDrawnPixels());
  root.dataset.state = 'drawn';
}

// Orbit around view.target on a sphere whose pole is view.up.
function draw() {
  const width = canvas.clientWidth || 800;
  const height = canvas.clientHeight || 450;
  renderer.setSize(width, height, false);
  camera.aspect = width / height;
  camera.updateProjectionMatrix();
  const up = view.up;
  const side = Math.abs(up.x) < 0.9 ? new THREE.Vector3(1, 0, 0) : new THREE.Vector3(0, 1, 0);
  const east = side.sub(up.clone().multiplyScalar(side.dot(up))).normalize();
  const north = new THREE.Vector3().crossVectors(up, east);
  const flat = east.clone().multiplyScalar(Math.cos(view.azimuth)).add(north.clone().multiplyScalar(Math.sin(view.azimuth)));
  const direction = flat.multiplyScalar(Math.cos(view.elevation)).add(up.clone().multiplyScalar(Math.sin(view.elevation)));
  camera.position.copy(view.target).add(direction.multiplyScalar(view.radius));
  camera.lookAt(view.target);
  renderer.render(scene, camera);
}

function countDrawnPixels() {
  const gl = renderer.getContext();
  const width = gl.drawingBufferWidth;
  const height = gl.drawingBufferHeight;
  const pixels = new Uint8Array(width * height * 4);
  gl.readPixels(0, 0, width, height, gl.RGBA, gl.UNSIGNED_BYTE, pixels);
  const [r, g, b] = [(BACKGROUND >> 16) & 255, (BACKGROUND >> 8) & 255, BACKGROUND & 255];
  let drawn = 0;
  for (let i = 0; i < pixels.length; i += 4) {
    if (Math.abs(pixels[i] - r) + Math.abs(pixels[i + 1] - g) + Math.abs(pixels[i + 2] - b) > 24) drawn += 1;
  }
  return drawn;
}

let drag = null;
canvas.addEventListener('contextmenu', (event) => event.preventDefault());
canvas.addEventListener('pointerdown', (event) => {
  drag = { x: event.clientX, y: event.clientY, pan: event.button === 2 || event.shiftKey };
  canvas.setPointerCapture(event.pointerId);
});
canvas.addEventListener('pointerup', () => { drag = null; });
canvas.addEventListener('pointermove', (event) => {
  if (!drag || !view) return;
  const dx = event.clientX - drag.x;
  const dy = event.clientY - drag.y;
  drag.x = event.clientX;
  drag.y = event.clientY;
  if (drag.pan) {
    const scale = (2 * view.radius * Math.tan((camera.fov * Math.PI) / 360)) / (canvas.clientHeight || 450);
    const right = new THREE.Vector3().setFromMatrixColumn(camera.matrixWorld, 0);
    const upward = new THREE.Vector3().setFromMatrixColumn(camera.matrixWorld, 1);
    view.target.add(right.multiplyScalar(-dx * scale)).add(upward.multiplyScalar(dy * scale));
  } else {
    view.azimuth -= dx * 0.01;
    view.elevation = Math.max(-1.55, Math.min(1.55, view.elevation + dy * 0.01));
  }
  draw();
});
canvas.addEventListener('wheel', (event) => {
  if (!view) return;
  event.preventDefault();
  view.radius *= Math.exp(event.deltaY * 0.001);
  draw();
}, { passive: false });
canvas.addEventListener('dblclick', () => {
  if (!view) return;
  Object.assign(view, { ...view.home, target: view.home.target.clone() });
  draw();
});
for (const box of root.querySelectorAll('input[data-layer]')) {
  box.addEventListener('change', () => {
    const layer = layers[box.dataset.layer];
    if (layer) layer.visible = box.checked;
    if (view) draw();
  });
}
window.addEventListener('resize', () => { if (view) draw(); });

function show(name) {
  root.dataset.state = 'loading';
  loadScene(name).then(build).catch((error) => {
    root.dataset.state = 'error';
    info.textContent = String(error.message || error);
    throw error;
  });
}

for (const name of Object.keys(sources)) picker.add(new Option(name, name));
picker.addEventListener('change', () => show(picker.value));
show(picker.value);
