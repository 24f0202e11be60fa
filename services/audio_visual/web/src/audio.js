// Synthesised cabin sound (WebAudio): engine from rpm and throttle, tire and wind noise from
// speed, and the nearest other vehicles as quiet positional engine sources.
// The AudioContext can only start from a user gesture, so start() is called from a button;
// until then update() still computes the engine's target frequency.

import { num, numOr } from './num.js';

const TRAFFIC_VOICES = 4;
const TAU = 0.03;          // time constant of parameter changes [s]: follows a new rpm within a few frames
const MASTER = 0.8;

// Firing frequency of a four-stroke engine: every cylinder fires once per two revolutions.
export function firingHz(rpm, cylinders) {
  return (Math.max(0, rpm) / 60) * (cylinders / 2);
}

function noiseBuffer(ctx) {
  const buf = ctx.createBuffer(1, ctx.sampleRate * 2, ctx.sampleRate);
  const data = buf.getChannelData(0);
  for (let i = 0; i < data.length; i++) data[i] = Math.random() * 2 - 1;
  return buf;
}

export function createAudio() {
  let ctx = null, g = null, muted = false;
  let targetHz = null;
  let cylinders = 4;

  const clamp01 = (v) => Math.min(1, Math.max(0, v));
  const set = (param, value) => param.setTargetAtTime(value, ctx.currentTime, TAU);

  function build() {
    ctx = new AudioContext();
    const noise = noiseBuffer(ctx);
    const master = ctx.createGain();
    master.gain.value = MASTER;
    const limiter = ctx.createDynamicsCompressor();
    master.connect(limiter).connect(ctx.destination);

    const gain = (value, to = master) => { const n = ctx.createGain(); n.gain.value = value; n.connect(to); return n; };
    const filter = (type, frequency, Q, to) => { const f = ctx.createBiquadFilter(); f.type = type; f.frequency.value = frequency; f.Q.value = Q; f.connect(to); return f; };
    const noiseInto = (to) => {
      const src = ctx.createBufferSource();
      src.buffer = noise; src.loop = true; src.connect(to);
      src.start(0, Math.random() * 2);   // random offsets decorrelate the noise sources
    };
    const osc = (type, frequency, to) => { const o = ctx.createOscillator(); o.type = type; o.frequency.value = frequency; o.connect(to); o.start(); return o; };

    // Engine: firing frequency f (sawtooth) + harmonics 2f, 3f, through a throttle-opened low-pass.
    const engineGain = gain(0.3);
    const engineTone = filter('lowpass', 600, 0.7, engineGain);
    const f0 = targetHz ?? 30;
    const harmonics = [['sawtooth', 1, 0.5], ['triangle', 2, 0.25], ['sine', 3, 0.12]]
      .map(([type, k, level]) => ({ k, osc: osc(type, f0 * k, gain(level, engineTone)) }));
    // Load noise: band-pass around 3f, louder with throttle.
    const loadGain = gain(0);
    const loadBand = filter('bandpass', 3 * f0, 1.5, loadGain);
    noiseInto(loadBand);
    // Tire rumble (low-passed, ∝ speed) and wind (band-passed, ∝ speed²).
    const tireGain = gain(0);
    noiseInto(filter('lowpass', 500, 0.7, tireGain));
    const windGain = gain(0);
    noiseInto(filter('bandpass', 1000, 0.4, windGain));

    // Other vehicles: engine-like oscillator -> low-pass -> gain -> panner (HRTF).
    const traffic = Array.from({ length: TRAFFIC_VOICES }, () => {
      const panner = new PannerNode(ctx, { panningModel: 'HRTF', distanceModel: 'inverse', refDistance: 5, rolloffFactor: 1.2 });
      panner.connect(master);
      const level = gain(0, panner);
      const o = osc('sawtooth', 40, filter('lowpass', 700, 0.7, level));
      return { panner, level, osc: o };
    });
    g = { master, engineGain, engineTone, harmonics, loadGain, loadBand, tireGain, windGain, traffic };
  }

  // Starts the sound (from a user gesture) or toggles mute afterwards.
  async function toggle() {
    if (!ctx) build();
    else muted = !muted;
    set(g.master.gain, muted ? 0 : MASTER);
    if (ctx.state !== 'running') await ctx.resume();
  }

  // Listener at the ego facing its heading: WebAudio's default listener looks down -Z with +X to the right.
  function relative(ego, v) {
    const yaw = numOr(ego.yaw, 0), c = Math.cos(yaw), s = Math.sin(yaw);
    const dx = num(v.x) - num(ego.x), dy = num(v.y) - num(ego.y);
    const forward = dx * c + dy * s, left = -dx * s + dy * c;
    return { x: -left, y: 0, z: -forward, d: Math.hypot(dx, dy) };
  }

  function updateTraffic(state) {
    const ego = state.ego;
    const others = ego && Array.isArray(state.vehicles)
      ? state.vehicles.filter((v) => v && v.id !== state.ego_id).map((v) => ({ v, p: relative(ego, v) }))
        .filter((o) => Number.isFinite(o.p.d)).sort((a, b) => a.p.d - b.p.d).slice(0, TRAFFIC_VOICES)
      : [];
    g.traffic.forEach((voice, i) => {
      const o = others[i];
      set(voice.level.gain, o ? 0.05 : 0);
      if (!o) return;
      set(voice.panner.positionX, o.p.x);
      set(voice.panner.positionY, o.p.y);
      set(voice.panner.positionZ, o.p.z);
      // No rpm for other vehicles: a plausible engine speed from their road speed.
      const rpm = Math.min(3500, 900 + Math.abs(numOr(o.v.speed, 0)) * 70);
      set(voice.osc.frequency, firingHz(rpm, 4));
    });
  }

  // Follows the newest state message.
  function update(state) {
    const ego = state.ego ?? {};
    const rpm = numOr(ego.rpm, num(state.dash?.rpm));
    if (Number.isFinite(rpm)) targetHz = firingHz(rpm, cylinders);
    else targetHz ??= 0;   // no rpm yet: engine silent, but engine_hz is defined
    if (!ctx) return;
    const throttle = clamp01(numOr(ego.throttle, 0));
    const speed = Math.abs(numOr(ego.speed, numOr(state.dash?.speed_kmh, 0) / 3.6));
    const f = Math.max(targetHz, 1);
    g.harmonics.forEach(({ k, osc }) => set(osc.frequency, f * k));
    set(g.engineTone.frequency, 300 + 8 * f + 2500 * throttle);
    set(g.engineGain.gain, 0.25 + 0.35 * throttle);
    set(g.loadBand.frequency, 3 * f);
    set(g.loadGain.gain, 0.02 + 0.3 * throttle);
    set(g.tireGain.gain, Math.min(0.35, 0.012 * speed));
    set(g.windGain.gain, Math.min(0.5, 0.0004 * speed * speed));
    updateTraffic(state);
  }

  return {
    toggle, update,
    setCylinders(n) { cylinders = numOr(n, 0) > 0 ? num(n) : 4; },
    get running() { return ctx?.state === 'running'; },
    get muted() { return muted; },
    get started() { return ctx != null; },
    // The oscillator's current frequency while sound runs, else the computed target.
    get engineHz() { return ctx?.state === 'running' ? g.harmonics[0].osc.frequency.value : targetHz; },
  };
}
