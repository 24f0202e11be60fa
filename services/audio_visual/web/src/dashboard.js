// Dashboard overlay (HTML over the canvas): speed, rpm, gear, headway, condition, connection.
import { num, numOr } from './num.js';

function gearText(gear) {
  const g = num(gear);
  if (!Number.isFinite(g)) return '—';
  return g < 0 ? 'R' : g === 0 ? 'N' : String(Math.round(g));
}

export function createDashboard(doc = document) {
  const el = (id) => doc.getElementById(id);
  const fields = { speed: el('d-speed'), rpm: el('d-rpm'), gear: el('d-gear'), thw: el('d-thw'), condition: el('d-condition') };
  const conn = el('conn');
  const shown = { speed_kmh: null, rpm: null };

  const put = (node, text) => { if (node.textContent !== text) node.textContent = text; };

  // Shows the newest state; dash fields win, ego fields fill in when dash is missing.
  function update(state) {
    const dash = state.dash ?? {}, ego = state.ego ?? {};
    const kmh = numOr(dash.speed_kmh, num(ego.speed) * 3.6);
    const rpm = numOr(dash.rpm, num(ego.rpm));
    shown.speed_kmh = Number.isFinite(kmh) ? Math.round(kmh) : null;
    shown.rpm = Number.isFinite(rpm) ? Math.round(rpm) : null;
    put(fields.speed, shown.speed_kmh == null ? '—' : String(shown.speed_kmh));
    put(fields.rpm, shown.rpm == null ? '—' : String(shown.rpm));
    put(fields.gear, gearText(dash.gear ?? ego.gear));
    const thw = num(dash.time_headway_s);
    put(fields.thw, Number.isFinite(thw) ? thw.toFixed(1) : '—');
    put(fields.condition, dash.condition ? String(dash.condition) : '—');
  }

  function setConnected(up) {
    conn.classList.toggle('up', up);
    put(conn, up ? 'connected' : 'disconnected');
  }

  return {
    update, setConnected,
    setView(name) { put(el('d-view'), `${name} view`); },
    setDeskMode(on) { el('desk-hint').classList.toggle('on', on); },
    get speedKmhShown() { return shown.speed_kmh; },
    get rpmShown() { return shown.rpm; },
  };
}
