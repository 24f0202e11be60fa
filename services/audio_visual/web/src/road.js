// Road geometry: lanes as flat ribbons along their centre lines, with white markings.
// Everything is built in the world frame (x east, y north) and mapped to three.js
// as (x, z, -y); the road is the plane z = 0 (lanes carry no height).
import * as THREE from 'three';
import { num } from './num.js';

const MARK_W = 0.12;      // marking width [m]
const DASH = 3;           // dash length [m]
const DASH_PERIOD = 12;   // dash + gap [m]
const SHARE_TOL = 0.5;    // an edge is shared if another lane's edge lies this close [m]
const MARK_LIFT = 0.01;   // markings sit just above the asphalt [m]

const MAX_SEGMENT = 10;    // [m] long straight segments are split: a SUMO straight lane is two points, and one
                          // triangle pair a kilometre long loses to the ground plane's depth (seen in swiftshader)

// Clean polyline [[x, y], ...] without repeated points, no segment longer than MAX_SEGMENT.
function polyline(xs, ys) {
  const pts = [];
  const n = Math.min(xs?.length ?? 0, ys?.length ?? 0);
  for (let i = 0; i < n; i++) {
    const p = [num(xs[i]), num(ys[i])];
    if (!Number.isFinite(p[0]) || !Number.isFinite(p[1])) continue;
    const q = pts[pts.length - 1];
    const d = q ? Math.hypot(p[0] - q[0], p[1] - q[1]) : Infinity;
    if (d <= 1e-6) continue;
    if (q) {
      const k = Math.ceil(d / MAX_SEGMENT);
      for (let j = 1; j < k; j++) pts.push([q[0] + (p[0] - q[0]) * j / k, q[1] + (p[1] - q[1]) * j / k]);
    }
    pts.push(p);
  }
  return pts;
}

// Unit left normals at each vertex (averaged tangent of the adjacent segments).
function leftNormals(pts) {
  return pts.map((_, i) => {
    const a = pts[Math.max(i - 1, 0)], b = pts[Math.min(i + 1, pts.length - 1)];
    const dx = b[0] - a[0], dy = b[1] - a[1], l = Math.hypot(dx, dy) || 1;
    return [-dy / l, dx / l];
  });
}

// Copy of pts shifted sideways by d (left positive).
function offset(pts, d) {
  const ns = leftNormals(pts);
  return pts.map((p, i) => [p[0] + ns[i][0] * d, p[1] + ns[i][1] * d]);
}

function arcLengths(pts) {
  const s = [0];
  for (let i = 1; i < pts.length; i++) {
    s.push(s[i - 1] + Math.hypot(pts[i][0] - pts[i - 1][0], pts[i][1] - pts[i - 1][1]));
  }
  return s;
}

// Appends a ribbon of half width h around pts (at height z) to out {pos, idx}.
function ribbon(pts, h, z, out) {
  if (pts.length < 2) return;
  const ns = leftNormals(pts);
  const base = out.pos.length / 3;
  pts.forEach((p, i) => {
    const [nx, ny] = ns[i];
    out.pos.push(p[0] + nx * h, z, -(p[1] + ny * h));   // left vertex
    out.pos.push(p[0] - nx * h, z, -(p[1] - ny * h));   // right vertex
  });
  for (let i = 0; i < pts.length - 1; i++) {
    const l = base + 2 * i, r = l + 1, l2 = l + 2, r2 = l + 3;
    out.idx.push(l, r, l2, r, r2, l2);   // counter-clockwise seen from above
  }
}

// Sub-polyline of pts (arc lengths s) between arc lengths a < b.
function slice(pts, s, a, b) {
  const at = (i, t) => [pts[i][0] + (pts[i + 1][0] - pts[i][0]) * t, pts[i][1] + (pts[i + 1][1] - pts[i][1]) * t];
  const out = [];
  const push = (p) => {
    const q = out[out.length - 1];
    if (!q || Math.hypot(p[0] - q[0], p[1] - q[1]) > 1e-6) out.push(p);
  };
  for (let i = 0; i < pts.length - 1; i++) {
    const s0 = s[i], s1 = s[i + 1];
    if (s1 < a) continue;
    const len = s1 - s0 || 1;
    if (!out.length) push(at(i, Math.max(0, (a - s0) / len)));
    if (s1 < b) push(pts[i + 1]);
    else { push(at(i, (b - s0) / len)); break; }
  }
  return out;
}

function dashed(pts, out) {
  const s = arcLengths(pts);
  const total = s[s.length - 1];
  for (let a = 0; a < total; a += DASH_PERIOD) ribbon(slice(pts, s, a, Math.min(a + DASH, total)), MARK_W / 2, MARK_LIFT, out);
}

function distToPolyline(p, pts) {
  let best = Infinity;
  for (let i = 0; i < pts.length - 1; i++) {
    const [ax, ay] = pts[i], [bx, by] = pts[i + 1];
    const dx = bx - ax, dy = by - ay, l2 = dx * dx + dy * dy || 1;
    const t = Math.max(0, Math.min(1, ((p[0] - ax) * dx + (p[1] - ay) * dy) / l2));
    best = Math.min(best, Math.hypot(p[0] - ax - t * dx, p[1] - ay - t * dy));
  }
  return best;
}

// Index of the lane whose edge runs along this edge (most samples within SHARE_TOL), or -1.
function sharedWith(edge, lanes, self) {
  const samples = [];
  const step = Math.max(1, Math.floor(edge.length / 9));
  for (let i = 0; i < edge.length; i += step) samples.push(edge[i]);
  for (let j = 0; j < lanes.length; j++) {
    if (j === self || lanes[j].pts.length < 2) continue;
    const { pts, width, box } = lanes[j], half = width / 2, m = half + SHARE_TOL;
    const near = (p) => p[0] > box[0] - m && p[0] < box[2] + m && p[1] > box[1] - m && p[1] < box[3] + m;
    const hits = samples.filter((p) => near(p) && Math.abs(distToPolyline(p, pts) - half) < SHARE_TOL).length;
    if (hits * 2 > samples.length) return j;
  }
  return -1;
}

// Builds a THREE.Group with the asphalt and the markings of all lanes.
// Shared lane edges get one dashed line, outer edges a solid line.
export function buildRoad(rawLanes) {
  const lanes = (rawLanes ?? []).map((l) => {
    const pts = polyline(l.xs, l.ys);
    const xs = pts.map((p) => p[0]), ys = pts.map((p) => p[1]);
    const box = [Math.min(...xs), Math.min(...ys), Math.max(...xs), Math.max(...ys)];   // for a quick reject
    return { width: Number(l.width) || 3.5, pts, box };
  });
  const asphalt = { pos: [], idx: [] }, marks = { pos: [], idx: [] };
  lanes.forEach((lane, i) => {
    if (lane.pts.length < 2) return;
    ribbon(lane.pts, lane.width / 2, 0, asphalt);
    for (const side of [1, -1]) {
      const edge = offset(lane.pts, side * lane.width / 2);
      const other = sharedWith(edge, lanes, i);
      if (other < 0) ribbon(offset(lane.pts, side * (lane.width / 2 - MARK_W)), MARK_W / 2, MARK_LIFT, marks);
      else if (other > i) dashed(edge, marks);   // the lower-indexed lane draws a shared edge
    }
  });
  const group = new THREE.Group();
  group.add(mesh(asphalt, new THREE.MeshLambertMaterial({ color: 0x3b3d40, polygonOffset: true, polygonOffsetFactor: -1, polygonOffsetUnits: -1 })));
  group.add(mesh(marks, new THREE.MeshBasicMaterial({ color: 0xf2f2f2, polygonOffset: true, polygonOffsetFactor: -2, polygonOffsetUnits: -2 })));
  return group;
}

function mesh({ pos, idx }, material) {
  const g = new THREE.BufferGeometry();
  g.setAttribute('position', new THREE.Float32BufferAttribute(pos, 3));
  g.setAttribute('normal', new THREE.Float32BufferAttribute(pos.map((_, k) => (k % 3 === 1 ? 1 : 0)), 3));
  g.setIndex(idx);
  return new THREE.Mesh(g, material);
}

// Frees the GPU resources of a group made by buildRoad.
export function disposeRoad(group) {
  group.traverse((o) => { if (o.isMesh) { o.geometry.dispose(); o.material.dispose(); } });
}
