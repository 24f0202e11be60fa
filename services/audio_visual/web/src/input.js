// Desk-mode driver controls from the keyboard and a gamepad (used only when hello.driver_input).
//
// Keyboard:
//   ArrowUp / W     throttle, ramps to 1 while held, 0 on release
//   ArrowDown / S   brake, same
//   ArrowLeft / A   steer left, ramps toward +1.5 rad while held
//   ArrowRight / D  steer right, toward -1.5 rad; with neither held the steer returns to 0
//   1..6 gear, R reverse (-1), N neutral (0)
// Gamepad (first connected pad, navigator.getGamepads()):
//   axis 0 (left stick x, -1 left .. +1 right)  steer = -axis0 * 2.5 rad (positive = left)
//   right trigger (button 7) or axis 1 pushed up     throttle 0..1
//   left trigger (button 6) or axis 1 pulled down    brake 0..1
//   RB (button 5) / LB (button 4)                     gear up / down (R, N, 1..6)
// Keyboard and pad combine: the larger throttle and brake win; a held steer key overrides the stick.

const PEDAL_RATE = 2;          // throttle / brake rise [1/s]
const STEER_MAX = 1.5;         // keyboard steer limit [rad]
const STEER_RATE = 1.5;        // keyboard steer ramp [rad/s]
const CENTRE_RATE = 3;         // keyboard steer return to centre [rad/s]
const PAD_STEER = 2.5;         // pad steer at full stick [rad]
const DEADZONE = 0.06;

const KEYS = {
  ArrowUp: 'throttle', KeyW: 'throttle', ArrowDown: 'brake', KeyS: 'brake',
  ArrowLeft: 'left', KeyA: 'left', ArrowRight: 'right', KeyD: 'right',
};

const toward = (v, target, step) => (v < target ? Math.min(target, v + step) : Math.max(target, v - step));
const dead = (a) => (Math.abs(a) < DEADZONE ? 0 : a);

function firstPad() {
  try {
    return Array.from(navigator.getGamepads?.() ?? []).find((p) => p && p.connected) ?? null;
  } catch {
    return null;   // the Gamepad API may be blocked (e.g. insecure context)
  }
}

// onChange() is called when a key changes a control, so the caller can send at once.
export function createInput(onChange) {
  const held = new Set();
  const kb = { throttle: 0, brake: 0, steer: 0 };
  const out = { throttle: 0, brake: 0, clutch: 0, gear: 1, steer: 0 };
  let padButtons = [];
  let enabled = false;

  // Gear keys: true if the key selected a gear.
  function selectGear(code) {
    const digit = /^(?:Digit|Numpad)([1-6])$/.exec(code);
    const gear = digit ? Number(digit[1]) : { KeyR: -1, KeyN: 0 }[code];
    if (gear === undefined) return false;
    out.gear = gear;
    return true;
  }

  function key(e, down) {
    if (!enabled || e.ctrlKey || e.metaKey || e.altKey) return;
    const action = KEYS[e.code];
    if (action) {
      e.preventDefault();
      if (down) held.add(action); else held.delete(action);
      if (!down && (action === 'throttle' || action === 'brake')) kb[action] = 0;
    } else if (!down || !selectGear(e.code)) {
      return;
    }
    if (!e.repeat) onChange();
  }
  window.addEventListener('keydown', (e) => key(e, true));
  window.addEventListener('keyup', (e) => key(e, false));
  window.addEventListener('blur', () => { held.clear(); kb.throttle = kb.brake = 0; });

  // Advances the ramps by dt seconds, reads the pad, and returns the input message.
  function step(dt) {
    for (const pedal of ['throttle', 'brake']) if (held.has(pedal)) kb[pedal] = Math.min(1, kb[pedal] + PEDAL_RATE * dt);
    const dir = (held.has('left') ? 1 : 0) - (held.has('right') ? 1 : 0);
    kb.steer = toward(kb.steer, dir * STEER_MAX, (dir ? STEER_RATE : CENTRE_RATE) * dt);

    let pad = { throttle: 0, brake: 0, steer: 0 };
    const gp = firstPad();
    if (gp) {
      const ax0 = dead(gp.axes[0] ?? 0), ax1 = dead(gp.axes[1] ?? 0);
      const trigger = (i) => gp.buttons[i]?.value ?? 0;
      pad = { steer: -ax0 * PAD_STEER, throttle: Math.max(trigger(7), -ax1, 0), brake: Math.max(trigger(6), ax1, 0) };
      const pressed = gp.buttons.map((b) => b.pressed);
      if (pressed[5] && !padButtons[5]) out.gear = Math.min(6, out.gear + 1);
      if (pressed[4] && !padButtons[4]) out.gear = Math.max(-1, out.gear - 1);
      padButtons = pressed;
    }
    out.throttle = Math.min(1, Math.max(kb.throttle, pad.throttle));
    out.brake = Math.min(1, Math.max(kb.brake, pad.brake));
    out.steer = dir || Math.abs(kb.steer) > 1e-3 ? kb.steer : pad.steer;
    return { type: 'input', ...out };
  }

  return {
    step,
    setEnabled(on) { enabled = on; if (!on) held.clear(); },
    get enabled() { return enabled; },
  };
}
