// minisim audio-visual page: connects to the server's WebSocket (/ws on the page's own host),
// draws the driver's view, the dashboard and the cabin sound, and in desk mode sends the
// driver's controls back.
//
// Server -> page (JSON text frames): "hello" (cabin, driver_input, cylinders, views, eye),
// "road" (lanes with centre lines and widths), "state" (ego, dash, vehicles; up to 60 Hz).
// Page -> server, only when hello.driver_input: {"type":"input", throttle, brake, clutch, gear, steer}
// at 50 Hz and whenever a key changes a control.
import { createScene } from './scene.js';
import { createAudio } from './audio.js';
import { createDashboard } from './dashboard.js';
import { createInput } from './input.js';

const RECONNECT_MS = 750;
const INPUT_PERIOD_MS = 20;

const requested = new URLSearchParams(location.search).get('view');
const viewName = ['left', 'center', 'right'].includes(requested) ? requested : 'center';

const scene = createScene(document.getElementById('view'));
const audio = createAudio();
const dash = createDashboard();
const input = createInput(sendInput);
dash.setView(viewName);

const counters = { frames: 0, messages: 0, inputs_sent: 0, last_seq: null };
let socket = null;
let connected = false;
let latest = null;        // newest state message, applied on the next frame
let lastInputAt = performance.now();

function debug() {
  return {
    frames: counters.frames,
    messages: counters.messages,
    connected,
    view: viewName,
    vehicles: scene.vehicleCount,
    speed_kmh_shown: dash.speedKmhShown,
    rpm_shown: dash.rpmShown,
    engine_hz: audio.engineHz,
    audio_running: audio.running,
    brake_lights_on: scene.brakeLightsOn,
    last_seq: counters.last_seq,
    inputs_sent: counters.inputs_sent,
  };
}
window.minisim = { debug };
const debugPre = document.getElementById('minisim-debug');
const publishDebug = () => { debugPre.textContent = JSON.stringify(debug()); };
setInterval(publishDebug, 1000);

const handlers = {
  hello(msg) {
    scene.setView(msg.views?.[viewName] ?? msg.views?.center);
    scene.setEye(msg.eye);
    audio.setCylinders(msg.cylinders);
    input.setEnabled(Boolean(msg.driver_input));
    dash.setDeskMode(input.enabled);
    publishDebug();
  },
  road(msg) {
    scene.setRoad(msg.lanes);
  },
  state(msg) {
    latest = msg;
    if (msg.seq != null) counters.last_seq = msg.seq;
    audio.update(msg);
  },
};

function connect() {
  const ws = new WebSocket(`${location.protocol === 'https:' ? 'wss' : 'ws'}://${location.host}/ws`);
  socket = ws;
  ws.onopen = () => {
    connected = true;
    dash.setConnected(true);
    publishDebug();
  };
  ws.onmessage = (ev) => {
    counters.messages++;
    let msg;
    try { msg = JSON.parse(ev.data); } catch { return; }
    handlers[msg?.type]?.(msg);
  };
  ws.onclose = () => {
    connected = false;
    dash.setConnected(false);
    setTimeout(connect, RECONNECT_MS);
  };
}

function sendInput() {
  if (!input.enabled || socket?.readyState !== WebSocket.OPEN) return;
  const now = performance.now();
  const msg = input.step(Math.min(0.1, (now - lastInputAt) / 1000));
  lastInputAt = now;
  socket.send(JSON.stringify(msg));
  counters.inputs_sent++;
}
setInterval(sendInput, INPUT_PERIOD_MS);

function frame() {
  if (latest) {
    scene.applyState(latest);
    dash.update(latest);
    latest = null;
  }
  scene.render();
  counters.frames++;
  requestAnimationFrame(frame);
}

const soundButton = document.getElementById('sound');
soundButton.addEventListener('click', async () => {
  await audio.toggle();
  soundButton.textContent = audio.muted ? 'Unmute' : 'Mute';
});

connect();
requestAnimationFrame(frame);
