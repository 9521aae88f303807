// usvlink view: draws the page state the server pushes (usvlink/view/picture.py) as SVG.
// World: local metres, x east, y north; screen: pixels, y down. No libraries, no network beyond the server.
"use strict";

const SVG_NS = "http://www.w3.org/2000/svg";
const svg = document.getElementById("map");
const layers = {};
for (const name of ["waypoints", "obstacles", "trails", "slots", "vessels", "scale"]) {
  layers[name] = document.getElementById("layer-" + name);
}
const view = { cx: 0, cy: 0, mpp: 0.1, fitted: false };  // centre (m) and metres per pixel; fitted: to every boat
let state = null;

function el(tag, attrs, parent) {
  const e = document.createElementNS(SVG_NS, tag);
  for (const k in attrs) e.setAttribute(k, attrs[k]);
  if (parent) parent.appendChild(e);
  return e;
}

function size() { const r = svg.getBoundingClientRect(); return [r.width || 800, r.height || 600]; }
function toScreen(x, y) {
  const [w, h] = size();
  return [w / 2 + (x - view.cx) / view.mpp, h / 2 - (y - view.cy) / view.mpp];
}
function toWorld(sx, sy) {
  const [w, h] = size();
  return [view.cx + (sx - w / 2) * view.mpp, view.cy - (sy - h / 2) * view.mpp];
}

function fit() {
  if (!state) return;
  const pts = [];
  for (const v of state.vessels) { if (v.xy) pts.push(v.xy); if (v.slot) pts.push(v.slot); }
  for (const o of state.obstacles) if (o.xy) {
    const r = o.r_m + o.margin_m;
    pts.push([o.xy[0] - r, o.xy[1] - r], [o.xy[0] + r, o.xy[1] + r]);
  }
  for (const p of state.waypoints) if (p) pts.push(p);
  if (state.goal) pts.push(state.goal);
  if (!pts.length) return;
  const xs = pts.map(p => p[0]), ys = pts.map(p => p[1]);
  const [x0, x1, y0, y1] = [Math.min(...xs), Math.max(...xs), Math.min(...ys), Math.max(...ys)];
  const [w, h] = size();
  view.cx = (x0 + x1) / 2; view.cy = (y0 + y1) / 2;
  view.mpp = Math.max((x1 - x0 + 10) / w, (y1 - y0 + 10) / h, 0.01);
  view.fitted = state.vessels.every(v => v.xy);
}

function hullPoints(v, L, W) {
  // the hull to scale, at least 14 px long so that a zoomed-out fleet stays visible
  const k = Math.max(1, 14 * view.mpp / L);
  const l = L * k / 2, b = W * k / 2;
  const shape = [[l, 0], [l * 0.4, b], [-l, b], [-l, -b], [l * 0.4, -b]];
  const c = Math.cos(v.heading_rad || 0), s = Math.sin(v.heading_rad || 0);
  return shape.map(([x, y]) => toScreen(v.xy[0] + c * x - s * y, v.xy[1] + s * x + c * y).map(a => a.toFixed(1)).join(",")).join(" ");
}

function fmt(x, digits) { return x === null || x === undefined ? "–" : Number(x).toFixed(digits); }

function draw() {
  if (!state) return;
  for (const name in layers) layers[name].replaceChildren();
  const L = state.boat.length_m, W = state.boat.width_m;
  // route and waypoints
  if (state.waypoints.length) {
    const pts = state.waypoints.filter(p => p).map(p => toScreen(p[0], p[1]).join(",")).join(" ");
    el("polyline", { class: "route", points: pts }, layers.waypoints);
  }
  state.waypoints.forEach((p, i) => {
    if (!p) return;
    const [sx, sy] = toScreen(p[0], p[1]);
    const current = i === state.goal_index;
    el("rect", { class: "waypoint" + (current ? " current" : ""), x: sx - 6, y: sy - 6, width: 12, height: 12,
                 transform: `rotate(45 ${sx} ${sy})`, "data-waypoint": i }, layers.waypoints);
    el("text", { x: sx + 10, y: sy + 4 }, layers.waypoints).textContent = state.waypoints.length > 1 ? `goal ${i + 1}` : "goal";
  });
  // obstacles, with the margin the planner keeps
  for (const o of state.obstacles) {
    if (!o.xy) continue;
    const g = el("g", { class: "obstacle", "data-obstacle": o.id, "data-source": o.source }, layers.obstacles);
    const [sx, sy] = toScreen(o.xy[0], o.xy[1]);
    el("circle", { class: "body", cx: sx, cy: sy, r: Math.max(2, o.r_m / view.mpp) }, g);
    if (o.margin_m > 0) el("circle", { class: "margin", cx: sx, cy: sy, r: (o.r_m + o.margin_m) / view.mpp }, g);
    el("text", { x: sx + (o.r_m + o.margin_m) / view.mpp + 3, y: sy - 3 }, g).textContent =
      `${o.source === "config" ? "config" : o.id} r ${fmt(o.r_m, 1)} m`;
  }
  // trails, slots, hulls
  for (const v of state.vessels) {
    if (v.trail.length > 1) {
      el("polyline", { class: "trail", "data-trail": v.id,
                       points: v.trail.map(p => toScreen(p[0], p[1]).map(a => a.toFixed(1)).join(",")).join(" ") }, layers.trails);
    }
    if (v.slot) {
      const [qx, qy] = toScreen(v.slot[0], v.slot[1]);
      if (v.xy) {
        const [px, py] = toScreen(v.xy[0], v.xy[1]);
        el("line", { class: "slot-line", x1: px, y1: py, x2: qx, y2: qy }, layers.slots);
      }
      el("circle", { class: "slot", cx: qx, cy: qy, r: Math.max(4, W / 2 / view.mpp), "data-slot": v.id }, layers.slots);
    }
    if (!v.xy) continue;
    const g = el("g", { class: "vessel" + (v.leader ? " leader" : ""), "data-vessel": v.id, "data-phase": v.phase,
                        "data-x": v.xy[0], "data-y": v.xy[1] }, layers.vessels);
    el("polygon", { class: "hull " + v.phase, points: hullPoints(v, L, W) }, g);
    const [sx, sy] = toScreen(v.xy[0], v.xy[1]);
    el("text", { x: sx + 10, y: sy - 10 }, g).textContent = v.id + (v.leader ? " (leader)" : "");
  }
  drawScale();
  drawPanel();
}

function drawScale() {
  const [, h] = size();
  const target = 120 * view.mpp;  // about 120 px
  const p = Math.pow(10, Math.floor(Math.log10(target)));
  const len = [1, 2, 5, 10].map(k => k * p).filter(x => x <= target).pop() || p;
  const px = len / view.mpp;
  const g = el("g", { class: "scale", id: "scale", "data-metres": len }, layers.scale);
  el("line", { x1: 16, y1: h - 20, x2: 16 + px, y2: h - 20 }, g);
  el("line", { x1: 16, y1: h - 26, x2: 16, y2: h - 14 }, g);
  el("line", { x1: 16 + px, y1: h - 26, x2: 16 + px, y2: h - 14 }, g);
  el("text", { x: 16, y: h - 30 }, g).textContent = `${len >= 1 ? len : len.toPrecision(1)} m`;
}

function drawPanel() {
  document.getElementById("fleet").textContent = `fleet ${state.fleet}`;
  document.getElementById("clock").textContent = state.source === "replay"
    ? `replay t = ${fmt(state.t_s, 1)} s (step ${state.step + 1}/${state.steps})` : "live";
  document.getElementById("mission").textContent = state.mission_phase
    ? `${state.mission_phase}, goal ${state.goal_index + 1}` : (state.frame ? "" : "waiting for the fleet's origin");
  const body = document.querySelector("#vessels tbody");
  body.replaceChildren();
  for (const v of state.vessels) {
    const tr = document.createElement("tr");
    tr.dataset.vesselRow = v.id;
    const link = v.link_age_s !== null && v.link_age_s !== undefined ? `${fmt(v.link_age_s, 2)} s`
      : v.bus_age_s !== null && v.bus_age_s !== undefined ? `bus ${fmt(v.bus_age_s, 1)} s` : "–";
    tr.innerHTML = `<td>${v.id}${v.leader ? " <small>leader</small>" : ""}</td>` +
      `<td><span class="phase ${v.phase}">${v.phase}</span><br><small class="detail"></small></td>` +
      `<td>${v.mode || "–"}</td><td>${link}</td>`;
    tr.querySelector(".detail").textContent = v.detail;
    body.appendChild(tr);
  }
  const list = document.getElementById("events");
  list.replaceChildren();
  for (const e of state.events.slice().reverse()) {
    const li = document.createElement("li");
    li.innerHTML = `<span class="t">${fmt(e.t_s, 1)} s</span><span class="v"></span><span class="x"></span>`;
    li.querySelector(".v").textContent = e.vessel || "";
    li.querySelector(".x").textContent = e.text;
    list.appendChild(li);
  }
}

// zoom about the cursor, pan by dragging, fit on double-click
svg.addEventListener("wheel", ev => {
  ev.preventDefault();
  const r = svg.getBoundingClientRect();
  const [wx, wy] = toWorld(ev.clientX - r.left, ev.clientY - r.top);
  const k = Math.exp(ev.deltaY * 0.0015);
  view.mpp = Math.min(Math.max(view.mpp * k, 0.002), 500);
  const [nx, ny] = toWorld(ev.clientX - r.left, ev.clientY - r.top);
  view.cx += wx - nx; view.cy += wy - ny;
  draw();
}, { passive: false });
let drag = null;
svg.addEventListener("mousedown", ev => { drag = [ev.clientX, ev.clientY]; svg.classList.add("dragging"); });
window.addEventListener("mouseup", () => { drag = null; svg.classList.remove("dragging"); });
window.addEventListener("mousemove", ev => {
  if (!drag) return;
  view.cx -= (ev.clientX - drag[0]) * view.mpp; view.cy += (ev.clientY - drag[1]) * view.mpp;
  drag = [ev.clientX, ev.clientY];
  draw();
});
svg.addEventListener("dblclick", () => { fit(); draw(); });
document.getElementById("fit").addEventListener("click", () => { fit(); draw(); });
window.addEventListener("resize", draw);

function connect() {
  const ws = new WebSocket((location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/ws");
  const link = document.getElementById("link");
  ws.onopen = () => { link.textContent = "connected"; link.className = "up"; };
  ws.onmessage = ev => {
    state = JSON.parse(ev.data);
    if (!view.fitted) fit();
    draw();
    document.body.dataset.updates = String(Number(document.body.dataset.updates || 0) + 1);
  };
  ws.onclose = () => { link.textContent = "disconnected, retrying"; link.className = "down"; setTimeout(connect, 1000); };
}
connect();
