// The three.js scene: sky, ground, road and the other vehicles, seen from the ego driver's eye.
// World frame (x east, y north, z up) maps to three.js (y up) as (x, z, -y); a heading yaw
// (counter-clockwise from +x) is then a rotation of +yaw about three's +Y axis.
import * as THREE from 'three';
import { buildRoad, disposeRoad } from './road.js';
import { num, numOr } from './num.js';

const HORIZON = new THREE.Color(0xd6e6f2);
const ZENITH = new THREE.Color(0x4f86c9);
const GROUND = 0x6d8a4f;
const GROUND_Y = -0.2;                    // [m] the ground plane below the road (three's y)
const BODY_H = 1.5;                       // vehicle box height [m]
const PALETTE = [0x2f6db5, 0xc0392b, 0xe0e0e0, 0x27864a, 0x7f8c8d, 0xd68910, 0x1c2833, 0x8e44ad];
const FAR = 6000;

// Sky dome: vertical gradient from horizon colour to zenith; it follows the camera.
function makeSky() {
  const material = new THREE.ShaderMaterial({
    side: THREE.BackSide,
    depthWrite: false,
    uniforms: { horizon: { value: HORIZON }, zenith: { value: ZENITH } },
    vertexShader: `varying vec3 vDir;
      void main() { vDir = position; gl_Position = projectionMatrix * modelViewMatrix * vec4(position, 1.0); }`,
    fragmentShader: `uniform vec3 horizon; uniform vec3 zenith; varying vec3 vDir;
      void main() { float h = max(normalize(vDir).y, 0.0); gl_FragColor = vec4(mix(horizon, zenith, pow(h, 0.6)), 1.0); }`,
  });
  const sky = new THREE.Mesh(new THREE.SphereGeometry(FAR * 0.9, 32, 16), material);
  sky.renderOrder = -1;
  sky.frustumCulled = false;
  return sky;
}

// A vehicle: unit body box scaled to length x height x width, and two rear brake lights.
// The local frame has +X forward, +Y up, +Z to the right.
const unitBox = new THREE.BoxGeometry(1, 1, 1);
const bodyMaterials = PALETTE.map((c) => new THREE.MeshLambertMaterial({ color: c }));
const brakeOn = new THREE.MeshStandardMaterial({ color: 0xff2a2a, emissive: 0xff0000, emissiveIntensity: 3 });
const brakeOff = new THREE.MeshLambertMaterial({ color: 0x4a0808 });

const hasPosition = (o) => Number.isFinite(num(o.x)) && Number.isFinite(num(o.y));

function colourIndex(id) {
  let h = 0;
  for (const ch of String(id)) h = (h * 31 + ch.charCodeAt(0)) >>> 0;
  return h % PALETTE.length;
}

function makeVehicle(id) {
  const group = new THREE.Group();
  const body = new THREE.Mesh(unitBox, bodyMaterials[colourIndex(id)]);
  const lights = [new THREE.Mesh(unitBox, brakeOff), new THREE.Mesh(unitBox, brakeOff)];
  group.add(body, ...lights);
  return { group, body, lights, length: 0, width: 0, lit: false };
}

function shapeVehicle(v, length, width) {
  if (v.length === length && v.width === width) return;
  v.length = length; v.width = width;
  v.body.scale.set(length, BODY_H, width);
  v.body.position.set(0, BODY_H / 2, 0);
  v.lights.forEach((m, k) => {
    m.scale.set(0.06, 0.16, Math.min(0.35, width / 4));
    m.position.set(-length / 2 - 0.03, 0.85, (k ? 1 : -1) * (width / 2 - 0.3));
  });
}

export function createScene(canvas) {
  const renderer = new THREE.WebGLRenderer({ canvas, antialias: true });
  renderer.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));

  const scene = new THREE.Scene();
  scene.background = HORIZON;
  scene.fog = new THREE.Fog(HORIZON, 400, 3500);
  scene.add(new THREE.HemisphereLight(0xdfefff, 0x556644, 2.0));
  const sun = new THREE.DirectionalLight(0xffffff, 1.6);
  sun.position.set(-0.4, 1, 0.3);
  scene.add(sun);

  const sky = makeSky();
  scene.add(sky);
  // The featureless ground is a backdrop: drawn first, without depth, so the road is always over it (3 cm below
  // the road, one 12 km quad hid the road from an eye 1.2 m high in software GL: depth over huge clipped
  // triangles); tiled so nothing else depends on such triangles either.
  const ground = new THREE.Mesh(new THREE.PlaneGeometry(2 * FAR, 2 * FAR, 120, 120),
    new THREE.MeshLambertMaterial({ color: GROUND, depthWrite: false }));
  ground.renderOrder = -1;
  ground.rotation.x = -Math.PI / 2;      // plane's normal +Z -> three +Y (up)
  ground.position.y = GROUND_Y;
  scene.add(ground);

  // rig = driver's head: yaw, pitch, roll of the ego; camera = view direction inside the rig.
  const rig = new THREE.Object3D();
  const camera = new THREE.PerspectiveCamera(50, 1, 0.2, FAR);
  rig.add(camera);
  scene.add(rig);
  let eye;
  setEye({});
  setView({});

  let road = null;
  const vehicles = new Map();   // id -> vehicle meshes (the ego is never added)
  let brakeLightsOn = 0;

  function resize() {
    const w = window.innerWidth, h = window.innerHeight;
    renderer.setSize(w, h, false);
    camera.aspect = w / Math.max(h, 1);
    camera.updateProjectionMatrix();
  }
  window.addEventListener('resize', resize);
  resize();

  // view: {yaw_deg (positive = looking left), fov_deg (vertical)}.
  // The camera looks down its -Z; turning it by -90° about Y makes it look along the rig's +X (forward).
  function setView(view) {
    camera.fov = numOr(view?.fov_deg, 50);
    camera.rotation.set(0, THREE.MathUtils.degToRad(numOr(view?.yaw_deg, 0)) - Math.PI / 2, 0);
    camera.updateProjectionMatrix();
  }

  function setEye(e) {
    eye = { forward_m: numOr(e?.forward_m, 0), left_m: numOr(e?.left_m, 0), height_m: numOr(e?.height_m, 1.2) };
  }

  function setRoad(lanes) {
    if (road) { scene.remove(road); disposeRoad(road); }
    road = buildRoad(lanes);
    scene.add(road);
  }

  // Places the camera at the ego's eye: CG + eye offset turned by the yaw (forward, left, up).
  function placeEgo(ego) {
    const yaw = numOr(ego.yaw, 0), c = Math.cos(yaw), s = Math.sin(yaw);
    const x = num(ego.x) + eye.forward_m * c - eye.left_m * s;
    const y = num(ego.y) + eye.forward_m * s + eye.left_m * c;
    const z = numOr(ego.z, 0) + eye.height_m;
    rig.position.set(x, z, -y);
    // Intrinsic yaw, then pitch (nose-down positive = negative turn about the rig's right axis +Z),
    // then roll (right-side-down positive = positive turn about the forward axis +X).
    rig.rotation.set(numOr(ego.roll, 0), yaw, -numOr(ego.pitch, 0), 'YZX');
    ground.position.set(x, GROUND_Y, -y);   // the ground is featureless: keep it under the driver
  }

  function updateVehicles(list, egoId) {
    const seen = new Set();
    brakeLightsOn = 0;
    for (const v of list) {
      if (v == null || v.id == null || v.id === egoId || !hasPosition(v)) continue;
      seen.add(v.id);
      let m = vehicles.get(v.id);
      if (!m) { m = makeVehicle(v.id); vehicles.set(v.id, m); scene.add(m.group); }
      shapeVehicle(m, numOr(v.length, 4.5), numOr(v.width, 1.8));
      // Boxes stand on the road plane (z = 0): the flat road has no height to follow.
      m.group.position.set(num(v.x), 0, -num(v.y));
      m.group.rotation.y = numOr(v.yaw, 0);
      const lit = Boolean(v.brake_light);
      if (lit !== m.lit) { m.lit = lit; m.lights.forEach((l) => { l.material = lit ? brakeOn : brakeOff; }); }
      if (lit) brakeLightsOn++;
    }
    for (const [id, m] of vehicles) {
      if (!seen.has(id)) { scene.remove(m.group); vehicles.delete(id); }
    }
  }

  // Applies the newest state message (fields may be missing early on).
  function applyState(state) {
    if (state.ego && hasPosition(state.ego)) placeEgo(state.ego);
    if (Array.isArray(state.vehicles)) updateVehicles(state.vehicles, state.ego_id);
  }

  function render() {
    sky.position.copy(rig.position);
    renderer.render(scene, camera);
  }

  return {
    setView, setEye, setRoad, applyState, render,
    get vehicleCount() { return vehicles.size; },
    get brakeLightsOn() { return brakeLightsOn; },
  };
}
