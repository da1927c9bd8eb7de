// The debride console page: every action goes through the REST API with the bearer token the
// person entered (kept for this tab only). No build step, no framework.
"use strict";

const $ = (sel) => document.querySelector(sel);
const $$ = (sel) => Array.from(document.querySelectorAll(sel));
const state = {
  token: sessionStorage.getItem("debride-token") || "",
  role: null,
  running: null,        // the running trial's id
  trial: null,          // ... and its row
  items: [],            // every question waiting, oldest first
  sel: null,            // the id of the question shown (Tab moves on)
  shownKey: null,       // what the question panel was last drawn for
  drop: new Set(),      // detections the person rejected (indices)
  named: new Map(),     // detections whose tissue the person named (index -> "diseased" or "healthy")
  add: [],              // detections the person added ([x, y])
  modes: { left: "auto", right: "auto" },
  manualArm: null,      // the arm map clicks drive
  selected: new Set(),  // trial ids ticked for the report and exports
  trials: null,         // the last list of trials, for the table's sorting and filter
  workspace: [[-0.08, 0.08], [-0.09, 0.08], [0.002, 0.1]],
  live: null,           // the running trial as the robot believes it (GET .../live)
  surface: [-0.15, 0.15, -0.12, 0.12],
  receptacle: null,
  firstSeen: new Map(), // question id -> wall ms the page first showed it
  decisions: [],        // this page's answers: {kind, waited_s}
  images: new Map(),    // question id -> {left, right} object URLs
  connected: true,
  estop: null,
  lastStatus: new Map(),// trial id -> status, to see a trial end
  paper: null,          // the paper's Table I columns and the chart's colours
};
const ARM_COLOUR = { left: "#2a8a55", right: "#c28a10" };
const WAITING = "#c828c8";  // a plan waiting for approval: its own colour, here and in 3D
const OPERATOR_ONLY = "#start-form button[type=submit], .arm button, #estop, #estop-reset, #queue-resume, #pending button, #apply-supervision, #trial-table button.edit";

// ---- HTTP ------------------------------------------------------------------------------------
async function api(method, path, body, timeoutMs = 5000) {
  const headers = { Authorization: `Bearer ${state.token}` };
  if (body !== undefined) headers["Content-Type"] = "application/json";
  const ctl = new AbortController();
  const timer = setTimeout(() => ctl.abort(), timeoutMs);
  let res;
  try {
    res = await fetch(path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body), signal: ctl.signal });
  } finally {
    clearTimeout(timer);
  }
  const text = await res.text();
  let data = text;
  try { data = JSON.parse(text); } catch (_) { /* CSV or plain text */ }
  if (!res.ok) {
    const detail = data && data.detail ? (typeof data.detail === "string" ? data.detail : JSON.stringify(data.detail)) : text;
    const err = new Error(`${res.status}: ${detail}`);
    err.status = res.status;
    throw err;
  }
  return data;
}

async function blobUrl(path) {
  const res = await fetch(path, { headers: { Authorization: `Bearer ${state.token}` } });
  if (!res.ok) throw new Error(`${res.status}`);
  return URL.createObjectURL(await res.blob());
}

// Text from the server goes into HTML only escaped.
function esc(v) {
  return String(v).replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" })[c]);
}

let messageTimer = null;
function say(text, kind = "bad") {
  const m = $("#message");
  m.textContent = text;
  m.className = `message ${kind}`;
  clearTimeout(messageTimer);
  messageTimer = setTimeout(() => { m.textContent = ""; }, 10000);  // old messages do not linger
}

async function act(label, fn) {
  try {
    const out = await fn();
    say(`${label}: ${out && out.detail ? out.detail : "done"}`, "ok");
    return out;
  } catch (e) {
    say(`${label} refused: ${e.message}`);
    return null;
  }
}

// ---- token and role --------------------------------------------------------------------------
async function checkToken() {
  const badge = $("#role");
  if (!state.token) { badge.textContent = "no token"; badge.className = "badge"; state.role = null; applyRole(); return; }
  try {
    const me = await api("GET", "/api/whoami");
    state.role = me.role;
    badge.textContent = me.role;
    badge.className = `badge ${me.role}`;
    const info = await api("GET", "/api/console");
    state.workspace = info.workspace;
    if (info.scene_url) {  // same origin, with a ticket: the token never goes into a URL
      const url = new URL(info.scene_url, location.href).href;
      $("#console-link").href = url;
      if (!$("#console").src.startsWith(url.split("?")[0]) || !state.sceneOpen) { $("#console").src = url; state.sceneOpen = true; }
    }
  } catch (e) {
    state.role = null;
    badge.textContent = "unknown token";
    badge.className = "badge";
  }
  applyRole();
  drawMap();
}

// Controls the token's role may not use are disabled, with the reason on hover.
function applyRole() {
  const why = state.role === "operator" ? ""
    : state.role ? `the ${state.role} role may read and export only: enter the operator's token to act`
      : "enter a token first";
  for (const el of $$(OPERATOR_ONLY)) {
    const estopBlocked = el.id === "start-submit" && state.estop && state.estop.engaged;
    el.disabled = Boolean(why) || estopBlocked;
    el.title = why || (estopBlocked ? "the e-stop is engaged: reset it first" : el.dataset.title || "");
  }
  $("#role-why").textContent = why;
}

// ---- the map (world x right, y away from the front; metres to pixels) ---------------------------
const MAP = 400;
// The view: where the arms work (the manual workspace and the receptacle) and 15 mm around, at true
// scale, on the worksurface (clipped to it).
function view() {
  const [[wx0, wx1], [wy0, wy1]] = state.workspace;
  let [x0, x1, y0, y1] = [wx0, wx1, wy0, wy1];
  const r = state.receptacle;
  if (r) {
    x0 = Math.min(x0, r.centre[0] - r.size[0] / 2 - r.wall_m); x1 = Math.max(x1, r.centre[0] + r.size[0] / 2 + r.wall_m);
    y0 = Math.min(y0, r.centre[1] - r.size[1] / 2 - r.wall_m); y1 = Math.max(y1, r.centre[1] + r.size[1] / 2 + r.wall_m);
  }
  const [sx0, sx1, sy0, sy1] = state.surface;
  return [Math.max(sx0, x0 - 0.015), Math.min(sx1, x1 + 0.015), Math.max(sy0, y0 - 0.015), Math.min(sy1, y1 + 0.015)];
}
function scale() {
  const [x0, x1, y0, y1] = view();
  const s = (MAP - 40) / Math.max(x1 - x0, y1 - y0);
  return { s, cx: (x0 + x1) / 2, cy: (y0 + y1) / 2 };
}
function toPx(x, y) { const { s, cx, cy } = scale(); return [MAP / 2 + (x - cx) * s, MAP / 2 - (y - cy) * s]; }
function toWorld(px, py) { const { s, cx, cy } = scale(); return [cx + (px - MAP / 2) / s, cy - (py - MAP / 2) / s]; }
const mm = (v) => Math.round(v * 1000);

function svg(tag, attrs, text) {
  const el = document.createElementNS("http://www.w3.org/2000/svg", tag);
  for (const [k, v] of Object.entries(attrs)) el.setAttribute(k, v);
  if (text !== undefined) el.textContent = text;
  return el;
}
function poly(points) { return points.map((p) => toPx(p[0], p[1]).map((v) => v.toFixed(1)).join(",")).join(" "); }

function selected() { return state.items.find((i) => i.id === state.sel) || null; }

function drawMap() {
  const map = $("#map");
  map.replaceChildren();
  const [x0, x1, y0, y1] = view();
  const [ax, ay] = toPx(x0, y1), [bx, by] = toPx(x1, y0);
  map.append(svg("rect", { x: ax, y: ay, width: bx - ax, height: by - ay, fill: "#f4efe6", stroke: "#b9ae9a", class: "surface" }));
  for (let v = Math.ceil(x0 * 50) / 50; v <= x1 + 1e-9; v += 0.02) {  // a grid every 20 mm, in mm from the centre
    const [px] = toPx(v, 0);
    map.append(svg("line", { x1: px, y1: ay, x2: px, y2: by, stroke: "#e4dccd", "stroke-width": 0.6 }));
    if (Math.round(v * 1000) % 40 === 0) map.append(svg("text", { x: px, y: by + 12, "font-size": 9, fill: "#888", "text-anchor": "middle" }, `${mm(v)}`));
  }
  for (let v = Math.ceil(y0 * 50) / 50; v <= y1 + 1e-9; v += 0.02) {
    const [, py] = toPx(0, v);
    map.append(svg("line", { x1: ax, y1: py, x2: bx, y2: py, stroke: "#e4dccd", "stroke-width": 0.6 }));
    if (Math.round(v * 1000) % 40 === 0) map.append(svg("text", { x: ax - 3, y: py + 3, "font-size": 9, fill: "#888", "text-anchor": "end" }, `${mm(v)}`));
  }
  map.append(svg("text", { x: bx, y: by + 24, "font-size": 9, fill: "#888", "text-anchor": "end" }, "mm from the worksurface's centre · the front (receptacle side) below"));
  const [[wx0, wx1], [wy0, wy1]] = state.workspace;  // where a manual target may go
  const [qx, qy] = toPx(wx0, wy1), [rx, ry] = toPx(wx1, wy0);
  map.append(svg("rect", { x: qx, y: qy, width: rx - qx, height: ry - qy, fill: "none", stroke: "#99a", "stroke-dasharray": "4 3", class: "workspace" }));
  const r = state.receptacle;
  if (r) {
    const [cx, cy] = r.centre, [sx, sy] = r.size, w = r.wall_m;
    const [p, q] = [toPx(cx - sx / 2 - w, cy + sy / 2 + w), toPx(cx + sx / 2 + w, cy - sy / 2 - w)];
    const [p2, q2] = [toPx(cx - sx / 2, cy + sy / 2), toPx(cx + sx / 2, cy - sy / 2)];
    map.append(svg("rect", { x: p[0], y: p[1], width: q[0] - p[0], height: q[1] - p[1], fill: "#5a6ea0", class: "receptacle" }));
    map.append(svg("rect", { x: p2[0], y: p2[1], width: q2[0] - p2[0], height: q2[1] - p2[1], fill: "#c4b6a5" }));
    map.append(svg("text", { x: (p[0] + q[0]) / 2, y: q[1] + 11, "font-size": 10, fill: "#456", "text-anchor": "middle" }, "receptacle"));
  }
  const item = selected();
  const live = state.live;
  if (item && item.kind === "detections") drawDetectionQuestion(map, item);
  else if (live) {
    for (const d of live.detections) {  // the last look's, unnumbered: numbers belong to a question's detections
      if (d.outline && d.outline.length > 2) map.append(svg("polygon", { points: poly(d.outline), fill: "#e33", opacity: 0.55, class: "seen" }));
    }
  }
  if (live) {
    for (const [arm, a] of Object.entries(live.arms_now)) drawArm(map, arm, a);
  }
  if (item && item.kind === "plan" && item.content.tips) {
    map.append(svg("polyline", { points: poly(item.content.tips), fill: "none", stroke: WAITING, "stroke-width": 3, class: "plan", "stroke-dasharray": "6 3" }));
    const [tx, ty] = toPx(item.content.target[0], item.content.target[1]);
    map.append(svg("circle", { cx: tx, cy: ty, r: 6, fill: "none", stroke: WAITING, "stroke-width": 2 }));
    map.append(svg("text", { x: tx + 8, y: ty - 8, "font-size": 11, fill: WAITING, "font-weight": 600 }, "waiting for approval"));
    if (item.content.toward) {  // the fragment the arm's attempt is about, as the question names it
      const [fx, fy] = toPx(item.content.toward[0], item.content.toward[1]);
      map.append(svg("circle", { cx: fx, cy: fy, r: 11, fill: "none", stroke: "#900", "stroke-width": 1.5, "stroke-dasharray": "3 2" }));
      const n = item.content.fragment;
      map.append(svg("text", { x: fx - 12, y: fy + 22, "font-size": 11, fill: "#700" }, n !== null && n !== undefined ? `fragment ${n}` : "its fragment"));
    }
  }
  $("#map-hint").textContent = item && item.kind === "detections"
    ? "Click a detection to reject it (again to undo); right-click it to name its tissue (diseased: taken; healthy; a third time: as its colour says); click the surface to add a missed one (click it to remove it); then confirm."
    : state.manualArm ? `Click inside the dashed rectangle to send the ${state.manualArm} arm's jaws there.`
      : "The worksurface seen from above, as the robot believes it.";
}

function drawArm(map, arm, a) {
  const seg = a.segments || [];
  const colours = ["#777", "#555", ARM_COLOUR[arm], ARM_COLOUR[arm]];
  seg.forEach((s, k) => {
    const [p, q] = [toPx(s[0][0], s[0][1]), toPx(s[1][0], s[1][1])];
    map.append(svg("line", { x1: p[0], y1: p[1], x2: q[0], y2: q[1], stroke: colours[k], "stroke-width": k < 2 ? 4 : 2.5, "stroke-linecap": "round", opacity: 0.85 }));
  });
  if (a.plan && a.plan.length > 1) map.append(svg("polyline", { points: poly(a.plan), fill: "none", stroke: ARM_COLOUR[arm], "stroke-width": 1, opacity: 0.6 }));
  if (a.step && a.step.length > 1) map.append(svg("polyline", { points: poly(a.step), fill: "none", stroke: "#d22", "stroke-width": 2 }));
  if (a.tip) {
    const [px, py] = toPx(a.tip[0], a.tip[1]);
    map.append(svg("circle", { cx: px, cy: py, r: 4, fill: ARM_COLOUR[arm], stroke: a.mode === "manual" ? "#c0262d" : "#fff", "stroke-width": 2, class: `arm-tip arm-${arm}` }));
    map.append(svg("text", { x: px + 6, y: py + 12, "font-size": 10, fill: "#333" }, `${arm} · ${mm(a.tip[2])} mm up`));
  }
}

// A detection's tissue: as a person named it, else as its colour says (the class and how sure):
// diseased from the probability an arm fetches at, healthy below one half, doubtful between (left).
function tissueOf(item, i) {
  const named = state.named.get(i);
  if (named) return { healthy: named === "healthy", taken: named === "diseased", text: `named ${named}` };
  const p = (item.content.p_diseased || [])[i];
  if (p === undefined) return { healthy: false, taken: true, text: "" };
  const fetch = item.content.fetch_p ?? 0.9;
  if (p >= fetch) return { healthy: false, taken: true, text: `diseased ${Math.round(100 * p)}%` };
  if (p < 0.5) return { healthy: true, taken: false, text: `healthy ${Math.round(100 * (1 - p))}%` };
  return { healthy: false, taken: false, text: `doubtful (diseased ${Math.round(100 * p)}%, left)` };
}

// Right clicks name a detection's tissue: first the other way from what its colour has the arms
// do, then the opposite, then back to its colour.
function toggleTissue(item, i) {
  const p = (item.content.p_diseased || [])[i];
  const byColour = p === undefined || p >= (item.content.fetch_p ?? 0.9);  // fetched as its colour says
  const first = byColour ? "healthy" : "diseased";
  const named = state.named.get(i);
  if (named === undefined) state.named.set(i, first);
  else if (named === first) state.named.set(i, first === "healthy" ? "diseased" : "healthy");
  else state.named.delete(i);
  drawMap();
  drawCameras();
}

function drawDetectionQuestion(map, item) {
  const outlines = item.content.outlines || [];
  item.content.positions.forEach((p, i) => {
    const dropped = state.drop.has(i);
    const tissue = tissueOf(item, i);
    const fill = dropped ? "#fff" : tissue.healthy ? "#f4a6b4" : tissue.taken ? "#e33" : "#f0a030";  // doubtful: amber
    const o = outlines[i];
    if (o && o.length > 2) map.append(svg("polygon", { points: poly(o), fill, stroke: "#900", opacity: 0.7, "pointer-events": "none" }));
    const [px, py] = toPx(p[0], p[1]);
    const c = svg("circle", { cx: px, cy: py, r: 9, class: "detection", "data-index": i, "data-tissue": tissue.text,
      fill, stroke: "#900", "stroke-width": 2, opacity: dropped ? 0.6 : 0.9 });
    c.addEventListener("click", (ev) => { ev.stopPropagation(); toggleDrop(i); });
    c.addEventListener("contextmenu", (ev) => { ev.preventDefault(); ev.stopPropagation(); toggleTissue(item, i); });
    map.append(c);
    if (dropped) map.append(svg("path", { d: `M${px - 7} ${py - 7}L${px + 7} ${py + 7}M${px + 7} ${py - 7}L${px - 7} ${py + 7}`, stroke: "#900", "stroke-width": 2, "pointer-events": "none", class: "dropped" }));
    map.append(svg("text", { x: px + 11, y: py + 4, "font-size": 11, "pointer-events": "none" }, tissue.text ? `${i} ${tissue.text}` : String(i)));
  });
  state.add.forEach(([x, y], k) => {
    const [px, py] = toPx(x, y);
    const g = svg("g", { class: "added-mark", "data-added": k });
    g.append(svg("circle", { cx: px, cy: py, r: 9, fill: "#fff", opacity: 0.01 }));  // a target as large as a detection's
    g.append(svg("path", { d: `M${px - 8} ${py}L${px + 8} ${py}M${px} ${py - 8}L${px} ${py + 8}`, stroke: "#2a2", "stroke-width": 3, class: "added" }));
    g.addEventListener("click", (ev) => { ev.stopPropagation(); state.add.splice(k, 1); drawMap(); drawCameras(); });
    map.append(g);
  });
}

function toggleDrop(i) {
  if (state.drop.has(i)) state.drop.delete(i); else state.drop.add(i);
  drawMap();
  drawCameras();
}

$("#map").addEventListener("click", (ev) => {
  const m = ev.currentTarget.getScreenCTM().inverse();  // page pixels to the map's own units
  const p = new DOMPoint(ev.clientX, ev.clientY).matrixTransform(m);
  const [x, y] = toWorld(p.x, p.y);
  const item = selected();
  if (item && item.kind === "detections") {
    state.add.push([x, y]);
    drawMap();
  } else if (state.manualArm) {
    const z = parseFloat($("#target-z").value);
    act("target", () => api("POST", `/api/arms/${state.manualArm}/target`, { position: [x, y, z] }));
  }
});

// ---- the cameras and the side view of the question shown ------------------------------------
async function drawCameras() {
  const box = $("#cameras");
  const item = selected();
  if (!item || !item.content.images) { box.hidden = true; return; }
  box.hidden = false;
  let urls = state.images.get(qkey(item));
  if (!urls) {
    try {
      const base = `/api/trials/${item.trial}/pending/${item.id}`;
      urls = { left: await blobUrl(`${base}/left.jpg`), right: await blobUrl(`${base}/right.jpg`) };
      state.images.set(qkey(item), urls);
    } catch (e) { box.hidden = true; return; }
  }
  const [w, h] = item.content.image_size;
  const left = $("#cam-left");
  left.setAttribute("viewBox", `0 0 ${w} ${h}`);
  left.replaceChildren(svg("image", { href: urls.left, x: 0, y: 0, width: w, height: h }));
  for (const o of item.content.outlines_px || []) {
    if (o.px.length < 3) continue;
    const dropped = state.drop.has(o.index);
    const pg = svg("polygon", { points: o.px.map((p) => p.join(",")).join(" "), fill: dropped ? "none" : "rgba(255,255,0,0.15)",
      stroke: dropped ? "#fff" : "#ff0", "stroke-width": 2, "stroke-dasharray": dropped ? "4 3" : "", class: "detection-image", "data-index": o.index });
    if (item.kind === "detections") pg.addEventListener("click", () => toggleDrop(o.index));
    left.append(pg);
    const top = o.px.reduce((a, p) => (p[1] < a[1] ? p : a), o.px[0]);
    const tissue = item.kind === "detections" ? tissueOf(item, o.index).text : "";
    left.append(svg("text", { x: top[0], y: top[1] - 5, "font-size": 16, fill: "#ff0", stroke: "#000", "stroke-width": 0.6, "font-weight": 700 }, `${o.index}${tissue ? " " + tissue : ""}${dropped ? " (rejected)" : ""}`));
  }
  $("#cam-right").src = urls.right;
}

function drawSide() {
  const box = $("#side");
  const item = selected();
  if (!item || item.kind !== "plan" || !item.content.tips) { box.hidden = true; return; }
  box.hidden = false;
  const tips = item.content.tips, low = item.content.low_z || tips.map((t) => t[2]);
  const dist = [0];
  for (let i = 1; i < tips.length; i++) dist.push(dist[i - 1] + Math.hypot(tips[i][0] - tips[i - 1][0], tips[i][1] - tips[i - 1][1]));
  const W = 400, H = 170, L = 44, B = 30, T = 12;
  const dmax = Math.max(dist[dist.length - 1], 0.01), zmax = Math.max(...tips.map((t) => t[2]), 0.02) * 1.1;
  const X = (d) => L + (d / dmax) * (W - L - 10), Y = (z) => H - B - (z / zmax) * (H - B - T);
  const g = $("#side-view");
  g.replaceChildren();
  g.append(svg("rect", { x: L, y: Y(0), width: W - L - 10, height: 6, fill: "#b9ae9a" }));
  g.append(svg("text", { x: L + 4, y: Y(0) + 16, "font-size": 10, fill: "#776" }, "worksurface"));
  const m = item.content.margin_m || 0;
  g.append(svg("line", { x1: L, y1: Y(m), x2: W - 10, y2: Y(m), stroke: "#c0262d", "stroke-dasharray": "5 3", class: "margin" }));
  g.append(svg("text", { x: W - 12, y: Y(m) - 3, "font-size": 10, fill: "#c0262d", "text-anchor": "end" }, `safety margin ${fmt(m * 1000, 1)} mm`));
  const line = (zs, attrs) => svg("polyline", { points: zs.map((z, i) => `${X(dist[i]).toFixed(1)},${Y(z).toFixed(1)}`).join(" "), fill: "none", ...attrs });
  g.append(line(tips.map((t) => t[2]), { stroke: WAITING, "stroke-width": 2.5 }));
  g.append(line(low, { stroke: WAITING, "stroke-width": 1, "stroke-dasharray": "3 2", opacity: 0.8 }));
  g.append(svg("line", { x1: L, y1: T, x2: L, y2: H - B, stroke: "#999" }));
  g.append(svg("line", { x1: L, y1: H - B, x2: W - 10, y2: H - B, stroke: "#999" }));
  for (const z of [0, zmax / 2, zmax]) g.append(svg("text", { x: L - 4, y: Y(z) + 3, "font-size": 9, "text-anchor": "end", fill: "#666" }, fmt(z * 1000, 0)));
  g.append(svg("text", { x: L - 4, y: H - 4, "font-size": 9, "text-anchor": "end", fill: "#666" }, "0"));
  g.append(svg("text", { x: W - 10, y: H - 4, "font-size": 9, "text-anchor": "end", fill: "#666" }, `${fmt(dmax * 1000, 0)} mm across the surface`));
  g.append(svg("text", { x: 12, y: (T + H - B) / 2, "font-size": 9, fill: "#666", transform: `rotate(-90 12 ${(T + H - B) / 2})`, "text-anchor": "middle" }, "height [mm]"));
  $("#side-caption").textContent = `Jaw path (solid) and the jaws' lowest point (dashed), ${fmt(Math.min(...low) * 1000, 1)} mm above the surface at the lowest.`;
}

// ---- questions ---------------------------------------------------------------------------------
const STAGES = {
  approach: "move above", descend: "descend onto", lift: "lift", carry: "carry", "put back": "put back",
  home: "go to its safe pose", "back off": "back off to its safe pose", manual: "go to the person's target",
};

function describe(item) {
  const c = item.content, arm = `the ${item.arm} arm`;
  if (item.kind === "detections") {
    return `<b>${c.positions.length} detection${c.positions.length === 1 ? "" : "s"}</b> for ${esc(arm)} to choose from`;
  }
  if (item.kind === "fault" && c.kind === "stuck") return `<b>The ${esc(item.arm)} arm gave its move up</b>: ${esc(c.why)}. It opened its jaws and backed off to its safe pose`;
  if (item.kind === "fault") return `<b>The ${esc(item.arm)} arm halted for a fault</b>: ${esc(c.why)}. It stays where it stopped`;
  const verb = STAGES[c.stage] || (c.stage ? c.stage : "move");
  const what = c.fragment !== null && c.fragment !== undefined ? ` fragment ${c.fragment}` : c.toward ? ` the fragment at (${mm(c.toward[0])}, ${mm(c.toward[1])}) mm` : "";
  const where = c.stage === "carry" ? " to the receptacle" : "";
  const travel = c.travel_m !== null && c.travel_m !== undefined ? `, ${fmt(c.travel_m * 1000, 0)} mm` : "";
  return `<b>A plan</b> for ${esc(arm)}: ${esc(verb)}${esc(what)}${where}${travel}`;
}

function buttonsFor(item) {
  if (item.kind === "detections") return [["Confirm detections", "confirm-detections", "A", () => decideDetections(item)], ["Reject all", "reject-detections", "R", () => decide(item, { action: "reject" })]];
  if (item.kind === "fault" && item.content.kind === "stuck") return [["Go on with the next fragment", "resume-arm", "A", () => decide(item, { action: "approve", note: "let go on in the console" })], ["Keep it where it is", "keep-halted", "R", () => decide(item, { action: "reject", note: "kept backed off in the console" })]];
  if (item.kind === "fault") return [["Let it go on", "resume-arm", "A", () => decide(item, { action: "approve", note: "looked at in the console" })], ["Keep it halted", "keep-halted", "R", () => decide(item, { action: "reject", note: "kept halted in the console" })]];
  return [["Approve plan", "approve-plan", "A", () => decide(item, { action: "approve" })], ["Reject plan", "reject-plan", "R", () => decide(item, { action: "reject", note: "rejected in the console" })]];
}

// A question's key across trials (each trial numbers its questions from 1).
const qkey = (item) => `${item.trial}:${item.id}`;

function waitedFor(item) {
  if (item.waited_s !== undefined) return item.waited_s + (Date.now() - (state.fetchedAt || Date.now())) / 1000;
  return (Date.now() - (state.firstSeen.get(qkey(item)) || Date.now())) / 1000;
}

function showPending(items) {
  const fresh = items.filter((i) => !state.firstSeen.has(qkey(i)));
  for (const i of fresh) state.firstSeen.set(qkey(i), Date.now());
  if (fresh.length && document.hidden) chime();
  state.items = items;
  if (!items.some((i) => i.id === state.sel)) {  // the one shown was answered or withdrawn: the oldest next
    state.sel = items.length ? items[0].id : null;
    state.drop = new Set();
    state.named = new Map();
    state.add = [];
  }
  document.title = items.length ? `(${items.length}) waiting · debride console` : "debride console";
  const key = `${items.map((i) => i.id).join(",")}|${state.sel}|${state.role}`;
  if (key === state.shownKey) { updateWaits(); return; }  // unchanged: leave the buttons (and the person's edits) alone
  state.shownKey = key;
  const box = $("#pending");
  box.replaceChildren(Object.assign(document.createElement("h3"), { textContent: items.length ? `Waiting for you (${items.length})` : "Waiting for you" }));
  if (!items.length) {
    box.append(Object.assign(document.createElement("p"), { className: "none", textContent: "Nothing." }));
  } else {
    if (items.length > 1) box.append(button("Approve everything waiting", "approve-all", "Shift+A", approveAll));
    const list = document.createElement("ol");
    list.hidden = items.length < 2;
    list.className = "queue";
    for (const i of items) {
      const li = document.createElement("li");
      li.dataset.id = i.id;
      li.className = i.id === state.sel ? "current" : "";
      li.innerHTML = `${esc(i.kind)} · ${esc(i.arm)} arm · <span class="waited" data-id="${i.id}"></span>`;
      li.addEventListener("click", () => { select(i.id); });
      list.append(li);
    }
    box.append(list);
    const item = selected();
    const div = document.createElement("div");
    div.className = "item";
    div.dataset.kind = item.kind;
    div.dataset.id = item.id;
    const other = item.arm === "left" ? "right" : "left";
    div.innerHTML = `<p>${describe(item)}.</p><p class="meta">Asked at t = ${item.t.toFixed(1)} s, waiting <span class="waited" data-id="${item.id}"></span>.
      The ${esc(item.arm)} arm holds meanwhile; the ${other} arm goes on.</p>`;
    for (const [text, id, key, fn] of buttonsFor(item)) div.append(button(text, id, key, fn));
    if (items.length > 1) div.append(Object.assign(document.createElement("p"), { className: "hint", textContent: "Tab: the next question." }));
    box.append(div);
  }
  updateWaits();
  applyRole();
  drawMap();
  drawCameras();
  drawSide();
  const drawn = (window.debrideDrawn = window.debrideDrawn || {});  // when each question was first drawn (a benchmark reads it)
  for (const i of fresh) drawn[qkey(i)] = Date.now();
}

function updateWaits() {
  for (const el of $$("#pending .waited")) {
    const item = state.items.find((i) => String(i.id) === el.dataset.id);
    if (item) el.textContent = `${fmt(waitedFor(item), 0)} s`;
  }
}

function select(id) {
  state.sel = id;
  state.drop = new Set();
  state.named = new Map();
  state.add = [];
  state.shownKey = null;
  showPending(state.items);
}

function button(text, id, key, fn) {
  const b = document.createElement("button");
  b.innerHTML = `${esc(text)} <kbd>${esc(key)}</kbd>`;
  b.dataset.action = id;
  b.addEventListener("click", fn);
  return b;
}

function decideDetections(item) {
  const edited = state.drop.size || state.add.length || state.named.size;
  const named = (tissue) => [...state.named].filter(([, t]) => t === tissue).map(([i]) => i);
  const body = edited ? { action: "edit", drop: [...state.drop], add: state.add, diseased: named("diseased"), healthy: named("healthy") } : { action: "approve" };
  return decide(item, body);
}

async function decide(item, body) {
  if (state.role !== "operator") return null;
  const waited = waitedFor(item);
  const out = await act(`${item.kind}`, () => api("POST", `/api/trials/${item.trial}/decisions`, { pending_id: item.id, ...body }));
  if (out) {
    state.decisions.push({ kind: item.kind, waited_s: waited, action: body.action });
    const urls = state.images.get(qkey(item));
    if (urls) { URL.revokeObjectURL(urls.left); URL.revokeObjectURL(urls.right); state.images.delete(qkey(item)); }
    showPending(state.items.filter((i) => i.id !== item.id));
  }
  return out;
}

async function approveAll() {
  const items = [...state.items];
  let n = 0;
  for (const item of items) {
    const body = item.kind === "detections" ? { action: "approve" } : { action: "approve", note: "approved with everything waiting" };
    try {
      await api("POST", `/api/trials/${item.trial}/decisions`, { pending_id: item.id, ...body });
      state.decisions.push({ kind: item.kind, waited_s: waitedFor(item), action: "approve" });
      n += 1;
    } catch (e) { /* answered or withdrawn meanwhile */ }
  }
  say(`approved ${n} of ${items.length} waiting`, "ok");
  showPending(state.items.filter((i) => !items.some((j) => j.id === i.id)));
}

let audio = null;
function chime() {  // a question arrived while the tab is in the background
  try {
    audio = audio || new AudioContext();
    const o = audio.createOscillator(), g = audio.createGain();
    o.frequency.value = 880;
    g.gain.setValueAtTime(0.15, audio.currentTime);
    g.gain.exponentialRampToValueAtTime(0.001, audio.currentTime + 0.4);
    o.connect(g).connect(audio.destination);
    o.start();
    o.stop(audio.currentTime + 0.4);
  } catch (e) { /* no sound allowed yet: the title says it */ }
}

// ---- the keyboard: A approve, Shift+A approve all, R reject, Tab next, Space or Esc e-stop ------
document.addEventListener("keydown", (ev) => {
  const typing = ev.target.closest && ev.target.closest("input, select, textarea");
  if (ev.key === "Escape" || (ev.key === " " && !typing)) {
    ev.preventDefault();
    if (state.role === "operator") engageEstop(ev.key === "Escape" ? "Esc" : "Space");
    return;
  }
  if (typing || ev.ctrlKey || ev.metaKey || ev.altKey) return;
  const item = selected();
  if (ev.key === "Tab" && state.items.length) {
    ev.preventDefault();
    const k = state.items.findIndex((i) => i.id === state.sel);
    select(state.items[(k + (ev.shiftKey ? state.items.length - 1 : 1)) % state.items.length].id);
  } else if (ev.key === "A" && ev.shiftKey && state.items.length) {
    approveAll();
  } else if ((ev.key === "a" || ev.key === "r") && item && state.role === "operator") {
    const [, , , fn] = buttonsFor(item)[ev.key === "a" ? 0 : 1];
    fn();
  }
});
document.addEventListener("keyup", (ev) => { if (ev.key === " " && !(ev.target.closest && ev.target.closest("input, select, textarea"))) ev.preventDefault(); });

// ---- arms --------------------------------------------------------------------------------------
$$(".arm button").forEach((b) => b.addEventListener("click", async () => {
  const arm = b.closest(".arm").dataset.arm;
  const what = b.dataset.act;
  if (what === "manual" || what === "auto") {
    const out = await act("mode", () => api("POST", `/api/arms/${arm}/mode`, { mode: what }));
    if (out) {
      state.modes[arm] = what;
      state.manualArm = what === "manual" ? arm : (state.manualArm === arm ? null : state.manualArm);
      const m = b.closest(".arm").querySelector(".mode");
      m.textContent = what;
      m.className = `mode ${what}`;
      drawMap();
    }
  } else {
    const body = { closed: what === "close" };
    await act("jaws", () => api("POST", `/api/arms/${arm}/jaws`, body));
  }
}));

// ---- supervision during a trial ------------------------------------------------------------------
$("#apply-supervision").addEventListener("click", () => {
  if (!state.running) { say("no trial is running"); return; }
  const body = { supervision: $("#sup-mode").value };
  const width = parseFloat($("#corridor-mm").value);
  if (Number.isFinite(width)) body.corridor_m = width / 1000;
  act("supervision", () => api("POST", `/api/trials/${state.running}/supervision`, body));
});

// ---- e-stop ------------------------------------------------------------------------------------
async function engageEstop(how) {
  try {
    const s = await api("POST", "/api/estop");
    showEstop(s);
    say(`E-STOP ENGAGED${how ? ` (${how})` : ""}: the arms are halted`, "warn");
  } catch (e) {
    say(`e-stop refused: ${e.message}`);
  }
}
$("#estop").addEventListener("click", () => engageEstop(""));
$("#estop-reset").addEventListener("click", () => act("e-stop", async () => { const s = await api("POST", "/api/estop/reset"); showEstop(s); return { detail: "reset" }; }));
$("#queue-resume").addEventListener("click", () => act("queue", async () => { const s = await api("POST", "/api/queue/resume"); showEstop(s); return { detail: "queue resumed" }; }));
function showEstop(s) {
  state.estop = s;
  const b = $("#estop-state");
  const paused = s.queue_paused ? ` · queue paused${s.queued ? ` (${s.queued} waiting)` : ""}` : "";
  b.textContent = (s.engaged ? `e-stop ENGAGED by ${s.by}` : "e-stop: clear") + paused;
  b.title = s.paused_why || "";
  b.className = s.engaged ? "badge engaged" : "badge";
  $("#queue-resume").hidden = !(s.queue_paused && !s.engaged);
  const banner = $("#estop-banner");
  banner.hidden = !s.engaged;
  banner.textContent = s.engaged ? `E-STOP ENGAGED by ${s.by}: the arms are halted and no trial starts. Reset it when it is safe.` : "";
  document.body.classList.toggle("estopped", Boolean(s.engaged));
  applyRole();
}

// ---- the connection: a banner within 2 s of the server going away --------------------------------
function setConnected(ok) {
  if (ok === state.connected) return;
  state.connected = ok;
  $("#lost-banner").hidden = ok;
  if (!ok) {
    const b = $("#estop-state");
    b.textContent = "e-stop: unknown (no server)";
    b.className = "badge unknown";
  }
}
let checking = false;
setInterval(async () => {
  if (checking) return;
  checking = true;
  try {
    await api("GET", "/api/health", undefined, 1200);
    setConnected(true);
  } catch (e) {
    setConnected(false);
  } finally {
    checking = false;
  }
}, 400);

// ---- start a trial -----------------------------------------------------------------------------
$("#start-form").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  const f = new FormData(ev.target);
  const body = {
    arms: parseInt(f.get("arms"), 10), fragments: parseInt(f.get("fragments"), 10), seed: parseInt(f.get("seed"), 10),
    profile: f.get("profile"), supervision: f.get("supervision"),
  };
  if (f.get("pace")) body.pace = parseFloat(f.get("pace"));
  if (f.get("manual")) body.manual_arms = f.get("manual").split(",");
  const out = await act("start", () => api("POST", "/api/trials", body));
  if (out) { say(`trial ${out.id} queued`, "ok"); refresh(); }
});

// ---- trials, live progress -----------------------------------------------------------------------
function fmt(v, d = 1) { return v === null || v === undefined || Number.isNaN(v) ? "-" : Number(v).toFixed(d); }

function seconds(a, b) { return a && b ? (Date.parse(b) - Date.parse(a)) / 1000 : null; }

const COLUMNS = [
  (t) => String(t.id), (t) => t.status, (t) => t.origin || "api", (t) => t.profile, (t) => String(t.arms),
  (t) => String(t.seed), (t) => String(t.fragments), (t) => t.supervision, (t) => (t.overrides || []).join("; "),
  (t) => (t.created_at || "").slice(0, 16).replace("T", " "), (t) => fmt(seconds(t.started_at, t.finished_at), 0),
  (t) => (t.metrics || {}).stop_reason || (t.status === "failed" ? "error" : "-"),
  (t) => `${fmt(100 * t.progress, 0)}%`, (t) => String((t.metrics || {}).fragments_removed ?? "-"),
  (t) => fmt((t.metrics || {}).per_fragment_s), (t) => String((t.metrics || {}).collisions ?? "-"),
  (t) => t.note || "", (t) => (t.labels || []).join(", "),
];
const NOTE = 16, LABELS = 17;  // the cells a person writes in (the operator): a note, a failure mode seen
// The paper's nine failure modes, as the API takes them (autonomy.harness.labelling.FAILURE_MODES).
const FAILURE_MODES = [
  "fragment_false_negative", "fragment_false_positive", "pickup_false_negative", "pickup_false_positive",
  "grasp_failure", "multiple_grasp", "pickup_failure", "drop_en_route", "dropoff_failure",
];
const NUMERIC = new Set([0, 4, 5, 6, 10, 12, 13, 14, 15]);
const sorting = { column: 0, descending: true };  // newest first, as the server lists them

function cellValue(t, k) {
  const v = COLUMNS[k](t);
  if (!NUMERIC.has(k)) return v;
  const n = parseFloat(v);
  return Number.isNaN(n) ? -Infinity : n;
}

// Rows are updated in place (a click on a row's box is never lost to a redraw), then ordered
// by the chosen column and shown when they match the filter.
function showTrials(trials) {
  state.trials = trials;
  const tbody = $("#trial-table tbody");
  const keep = new Set(trials.map((t) => String(t.id)));
  for (const tr of $$("#trial-table tbody tr")) if (!keep.has(tr.dataset.id)) tr.remove();
  const { column, descending } = sorting;
  const ordered = [...trials].sort((a, b) => {
    const x = cellValue(a, column), y = cellValue(b, column);
    const c = x < y ? -1 : x > y ? 1 : b.id - a.id;
    return descending ? -c : c;
  });
  const words = ($("#trial-filter").value || "").toLowerCase().split(/[,\s]+/).filter(Boolean);
  let before = null;
  for (const t of ordered) {
    let tr = tbody.querySelector(`tr[data-id='${t.id}']`);
    if (!tr) {
      tr = document.createElement("tr");
      tr.dataset.id = t.id;
      const box = document.createElement("td");
      const input = Object.assign(document.createElement("input"), { type: "checkbox", checked: state.selected.has(t.id) });
      input.addEventListener("change", (ev) => { if (ev.target.checked) state.selected.add(t.id); else state.selected.delete(t.id); });
      box.append(input);
      tr.append(box);
      COLUMNS.forEach((_, k) => tr.append(Object.assign(document.createElement("td"), { className: NUMERIC.has(k) ? "num" : "" })));
      editable(tr.children[NOTE + 1], t.id, "note");
      editable(tr.children[LABELS + 1], t.id, "label");
    }
    const texts = COLUMNS.map((f) => f(t));
    texts.forEach((v, k) => {
      const td = tr.children[k + 1];
      const text = k === NOTE || k === LABELS ? td.querySelector(".text") : td;
      if (text.textContent !== v) text.textContent = v;
    });
    tr.children[2].className = `status-${t.status}`;
    const row = `${texts.join(" ")} seed ${t.seed} ${(t.overrides || []).join(" ")}`.toLowerCase();
    tr.hidden = !words.every((w) => row.includes(w));
    if (before) { if (before.nextSibling !== tr) before.after(tr); } else if (tbody.firstChild !== tr) tbody.prepend(tr);
    before = tr;
  }
  if (tbody.querySelector("button.edit:not([data-role-applied])")) {  // new rows: their buttons as the role allows
    applyRole();
    for (const b of tbody.querySelectorAll("button.edit")) b.dataset.roleApplied = "1";
  }
  for (const th of $$("#trial-table th[data-sort]")) {
    const k = parseInt(th.dataset.sort, 10);
    th.dataset.order = k === column ? (descending ? "descending" : "ascending") : "";
  }
}

// A note or a label written in the table: the cell's text, and a button that opens a field
// (a note: Enter keeps it, a click elsewhere leaves it; a label: one of the nine). Each is kept by the API as
// a new record: an older note stays in GET /api/trials/{id}/notes, nothing is overwritten.
function editable(td, tid, what) {
  td.classList.add("editable");
  const text = Object.assign(document.createElement("span"), { className: "text" });
  const button = Object.assign(document.createElement("button"), {
    className: "edit", textContent: what === "note" ? "edit" : "+", title: what === "note" ? "write a note" : "label a failure mode",
  });
  button.dataset.edit = what;
  td.append(text, button);
  button.addEventListener("click", () => {
    if (td.querySelector(".field")) return;
    const field = what === "note"
      ? Object.assign(document.createElement("input"), { className: "field", value: text.textContent, maxLength: 4000 })
      : Object.assign(document.createElement("select"), { className: "field" });
    if (what === "label") {
      field.append(new Option("failure mode...", ""), ...FAILURE_MODES.map((m) => new Option(m.replaceAll("_", " "), m)));
    }
    const done = () => field.remove();
    const save = async (value) => {
      done();
      const path = what === "note" ? `/api/trials/${tid}/notes` : `/api/trials/${tid}/labels`;
      const out = await act(what, () => api("POST", path, what === "note" ? { text: value } : { mode: value }));
      if (out) { say(`trial ${tid}: ${what} kept`, "ok"); refresh(); }
    };
    if (what === "note") {
      field.addEventListener("keydown", (ev) => {
        if (ev.key === "Enter" && field.value.trim()) { ev.preventDefault(); save(field.value.trim()); }
      });  // Esc stays the e-stop, even here: a click elsewhere leaves the field
    } else {
      field.addEventListener("change", () => { if (field.value) save(field.value); else done(); });
    }
    field.addEventListener("blur", () => setTimeout(done, 150));
    td.insertBefore(field, button);
    field.focus();
  });
}

for (const th of $$("#trial-table th[data-sort]")) {
  th.addEventListener("click", () => {
    const k = parseInt(th.dataset.sort, 10);
    sorting.descending = sorting.column === k ? !sorting.descending : NUMERIC.has(k);
    sorting.column = k;
    if (state.trials) showTrials(state.trials);
  });
}
$("#trial-filter").addEventListener("input", () => { if (state.trials) showTrials(state.trials); });

let refreshing = false;  // one refresh at a time: a slow server never gets a pile of them
async function refresh() {
  if (!state.token || refreshing) return;
  refreshing = true;
  try {
    const { trials } = await api("GET", "/api/trials");
    showTrials(trials);
    const running = trials.find((t) => t.status === "running");
    const prev = state.running;
    state.running = running ? running.id : null;
    state.trial = running || null;
    $("#live-id").textContent = running ? `#${running.id}` : "";
    const queued = trials.some((t) => t.status === "queued");
    const info = !running && queued ? await api("GET", "/api/console") : null;
    showActivity(running, queued, info);
    if (running && running.id !== prev) { startedBy(running); $("#summary").hidden = true; }
    if (running) {
      await showLive(running.id);
    } else if (prev !== null) {
      showPending([]);
      state.manualArm = null;
      state.live = null;
      resetModes();
      drawMap();
      const ended = trials.find((t) => t.id === prev);
      if (ended) showSummary(ended);
    }
    showEstop(await api("GET", "/api/estop"));
  } catch (e) {
    if (e.status) say(e.message);
  } finally {
    refreshing = false;
  }
}

function showActivity(running, queued, info) {
  const activity = info ? info.activity : "";
  const calibrating = activity.startsWith("calibrating");
  $("#live-title").textContent = running ? "Running trial" : calibrating ? "Calibrating the rig (first start only)" : "Running trial";
  $("#live-status").textContent = running
    ? `${running.arms} arm(s), ${running.fragments} fragments, ${running.profile}, ${running.supervision}`
    : activity || (queued ? "A trial is queued." : "No trial running.");
  const bar = $("#live-progress");
  if (running) { bar.value = running.progress; bar.max = 1; } else if (info && info.activity_progress !== undefined && info.activity_progress !== null) {
    bar.value = info.activity_progress; bar.max = 1;
  } else bar.value = 0;
  $("#live-eta").textContent = info && info.activity_eta_s ? `about ${fmt(info.activity_eta_s, 0)} s left` : "";
}

async function showLive(tid) {
  try {
    const live = await api("GET", `/api/trials/${tid}/live`);
    state.live = live;
    state.surface = live.worksurface;
    state.receptacle = live.receptacle;
  } catch (e) {
    state.live = null;
  }
  drawMap();
}

async function showSummary(trial) {
  let t = trial;
  try { t = await api("GET", `/api/trials/${trial.id}`); } catch (e) { /* the row we have */ }
  const m = t.metrics || {};
  const failures = Object.entries(m.failures || {}).filter(([, n]) => n).map(([k, n]) => `${k.replaceAll("_", " ")} ${n}`).join(", ") || "none";
  const waits = state.decisions.map((d) => d.waited_s).sort((a, b) => a - b);
  const median = waits.length ? waits[Math.floor(waits.length / 2)] : null;
  const box = $("#summary");
  box.hidden = false;
  box.innerHTML = `<h3>Trial #${t.id} ${esc(t.status)}${m.stop_reason ? ` (${esc(m.stop_reason)})` : ""}</h3>
    <p>Removed <b>${m.fragments_removed ?? "-"}/${m.fragments_total ?? t.fragments}</b> fragments,
    <b>${fmt(m.per_fragment_s)} s</b> per fragment, ${m.collisions ?? "-"} collisions. Failures: ${esc(failures)}.</p>
    <p>Your decisions in this page: <b>${waits.length}</b>${waits.length ? `, each after ${fmt(median, 1)} s (median), the longest ${fmt(waits[waits.length - 1], 1)} s` : ""}.</p>`;
  box.append(Object.assign(document.createElement("button"), { textContent: "Dismiss", className: "small", onclick: () => { box.hidden = true; } }));
  state.decisions = [];
}

function startedBy(trial) {
  // A trial may start with arms by hand: show them so, the first one driven by map clicks.
  resetModes();
  state.manualArm = null;
  state.decisions = [];
  if (state.items.some((i) => i.trial !== trial.id)) {  // questions of another trial: gone
    state.sel = null;
    state.shownKey = null;
    showPending(state.items.filter((i) => i.trial === trial.id));
  }
  $("#sup-mode").value = trial.supervision;
  for (const arm of trial.manual_arms || []) {
    state.modes[arm] = "manual";
    const m = $(`.arm[data-arm=${arm}] .mode`);
    m.textContent = "manual";
    m.className = "mode manual";
    state.manualArm = state.manualArm || arm;
  }
  drawMap();
}

function resetModes() {
  $$(".arm .mode").forEach((m) => { m.textContent = "auto"; m.className = "mode"; });
  state.modes = { left: "auto", right: "auto" };
}

// ---- Table I and exports: ours beside the paper's, as the CLI prints it --------------------------
// What a report or an export takes: the ticked trials the table shows; none ticked, the rows
// the filter shows; no filter either, every trial. A ticked row the filter hides is left out.
function chosen() {
  const shown = $$("#trial-table tbody tr:not([hidden])").map((tr) => parseInt(tr.dataset.id, 10));
  const ticked = shown.filter((id) => state.selected.has(id));
  if (ticked.length) return ticked.sort((a, b) => a - b);
  if (($("#trial-filter").value || "").trim()) return shown.sort((a, b) => a - b);
  return null;  // every trial
}

function query() {
  const ids = chosen();
  if (ids && !ids.length) throw new Error("no trial matches the filter");
  return ids ? `?trials=${ids.join(",")}` : "";
}

$("#report-btn").addEventListener("click", async () => {
  const groups = await act("Table I", () => api("GET", `/api/reports/table1${query()}`));
  if (!groups) return;
  if (!state.paper) { try { state.paper = await api("GET", "/api/reports/paper"); } catch (e) { state.paper = { columns: {}, colours: {} }; } }
  showReport(groups, state.paper);
});

const SHARES = ["perception", "planning", "movement", "waiting"];

function showReport(groups, paper) {
  const names = Object.keys(groups);
  const box = $("#report");
  box.replaceChildren();
  if (!names.length) { box.textContent = "No finished trials selected."; return; }
  const cols = { ...groups, ...paper.columns };
  const all = Object.keys(cols);
  const ours = new Set(names);
  const num = (v, d = 1) => (v === null || v === undefined ? "-" : fmt(v, d));
  const rows = [
    ["Trials", (g, n) => (ours.has(n) ? g.trials : "-")], ["Removed / fragments", (g, n) => (ours.has(n) ? `${g.removed}/${g.fragments}` : g.fragments ?? "-")],
    ["s per fragment", (g) => num(g.per_fragment_s)], ...SHARES.map((k) => [`${k} %`, (g) => num(g[k])]),
    ["compute %", (g) => num(g.compute)], ["plans per fragment", (g) => num(g.replans_per_fragment, 2)],
    ["collisions", (g) => g.collisions ?? "-"], ["trial / motion lower bound", (g) => num(g.lower_bound_ratio, 2)],
  ];
  const table = document.createElement("table");
  table.id = "table1";
  table.innerHTML = `<thead><tr><th></th>${all.map((n) => `<th class="${ours.has(n) ? "" : "paper"}">${esc(n)}</th>`).join("")}</tr></thead>`;
  const body = document.createElement("tbody");
  for (const [label, f] of rows) body.innerHTML += `<tr><td>${label}</td>${all.map((n) => `<td class="num ${ours.has(n) ? "" : "paper"}">${esc(f(cols[n], n))}</td>`).join("")}</tr>`;
  table.append(body);
  box.append(table);
  box.append(breakdownChart(cols, paper.colours));
}

function breakdownChart(groups, colours) {
  // Seconds per fragment, split into the time shares: one bar per group, ours then the paper's.
  const names = Object.keys(groups).filter((n) => groups[n].per_fragment_s);
  const W = 720, left = 190, bar = 20, top = 24, H = top + names.length * (bar + 10) + 60;
  const vmax = Math.max(1, ...names.map((n) => groups[n].per_fragment_s || 0)) * 1.05;
  const k = (W - left - 60) / vmax;
  const chart = svg("svg", { width: W, height: H, viewBox: `0 0 ${W} ${H}`, id: "breakdown" });
  chart.append(svg("text", { x: 10, y: 14, "font-size": 12, "font-weight": 600 }, "Time per fragment [s], split as in Table I"));
  names.forEach((n, i) => {
    const g = groups[n], y = top + i * (bar + 10);
    chart.append(svg("text", { x: left - 6, y: y + bar / 2 + 4, "text-anchor": "end", "font-size": 12 }, n));
    let x = left;
    const norm = SHARES.reduce((a, s) => a + (g[s] || 0), 0) || 100;
    for (const s of SHARES) {
      const w = ((g.per_fragment_s || 0) * (g[s] || 0) / norm) * k;
      chart.append(svg("rect", { x, y, width: Math.max(w, 0), height: bar, fill: colours[s] || "#999" }));
      x += w;
    }
    chart.append(svg("text", { x: x + 4, y: y + bar / 2 + 4, "font-size": 12 }, `${fmt(g.per_fragment_s)} s`));
  });
  const axisY = top + names.length * (bar + 10);
  chart.append(svg("line", { x1: left, y1: axisY, x2: left + vmax * k, y2: axisY, stroke: "#666" }));
  const step = vmax > 50 ? 20 : vmax > 20 ? 10 : vmax > 8 ? 2 : 1;
  for (let v = 0; v <= vmax; v += step) {
    chart.append(svg("line", { x1: left + v * k, y1: axisY, x2: left + v * k, y2: axisY + 4, stroke: "#666" }));
    chart.append(svg("text", { x: left + v * k, y: axisY + 15, "font-size": 10, "text-anchor": "middle", fill: "#444" }, String(v)));
  }
  chart.append(svg("text", { x: left + (vmax * k) / 2, y: axisY + 28, "font-size": 11, "text-anchor": "middle", class: "axis-label" }, "seconds per fragment"));
  SHARES.forEach((s, i) => {
    const x = left + i * 120, y = H - 8;
    chart.append(svg("rect", { x, y: y - 9, width: 10, height: 10, fill: colours[s] || "#999" }));
    chart.append(svg("text", { x: x + 14, y, "font-size": 11 }, s));
  });
  return chart;
}

$$("[data-export]").forEach((b) => b.addEventListener("click", async () => {
  const table = b.dataset.export;
  try {
    const q = query();
    const path = table === "table1" ? `/api/reports/table1${q}${q ? "&" : "?"}format=csv` : `/api/export/${table}.csv${q}`;
    const res = await fetch(path, { headers: { Authorization: `Bearer ${state.token}` } });
    if (!res.ok) throw new Error(`${res.status}: ${(await res.json()).detail}`);
    const url = URL.createObjectURL(await res.blob());
    const a = Object.assign(document.createElement("a"), { href: url, download: `${table}.csv` });
    document.body.append(a);
    a.click();
    a.remove();
    setTimeout(() => URL.revokeObjectURL(url), 5000);
  } catch (e) {
    say(`export refused: ${e.message}`);
  }
}));

// The questions come as they are asked: the server answers a waiting request as soon as what is
// pending changes (no polling interval between a question and the page). Each wait is short (2 s),
// so that a server shutting down never waits long on a page's request.
const sleep = (ms) => new Promise((r) => setTimeout(r, ms));
async function pendingLoop() {
  let version = null;
  for (;;) {
    if (!state.token) { version = null; await sleep(200); continue; }
    try {
      const q = version === null ? "" : `?after=${version}&wait_s=2`;
      const out = await api("GET", `/api/pending${q}`, undefined, 20000);
      state.fetchedAt = Date.now();
      state.questionsTrial = out.trial_id;
      if (version === null || out.version !== version) showPending(out.pending.map((i) => ({ ...i, trial: out.trial_id })));
      version = out.version;
    } catch (e) {
      version = null;
      await sleep(500);
    }
  }
}

// ---- start -------------------------------------------------------------------------------------
$("#token").value = state.token;
$("#token").addEventListener("change", (ev) => {
  state.token = ev.target.value.trim();
  sessionStorage.setItem("debride-token", state.token);
  ev.target.blur();  // the keys (A, R, Tab, Space) act on the questions from here
  checkToken().then(refresh);
});
applyRole();
drawMap();
checkToken().then(refresh);
setInterval(refresh, 500);
pendingLoop();
setInterval(updateWaits, 1000);

// The deadman: while this page is open and shown, each arm it drives is kept going (a manual arm
// holds 500 ms after its driver goes quiet: a closed tab, a lost network, a hidden page).
setInterval(() => {
  if (document.visibilityState !== "visible" || state.role !== "operator") return;
  for (const arm of ["left", "right"]) {
    if (state.modes && state.modes[arm] === "manual") api("POST", `/api/arms/${arm}/alive`).catch(() => {});
  }
}, 150);

// ---- replay of a recorded trial ------------------------------------------------------------------
const replay = { tid: null, t: 0, duration: 0, events: [], timer: null, busy: false, wanted: null };

async function replayAt(t) {
  replay.t = Math.max(0, Math.min(t, replay.duration));
  $("#replay-slider").value = String(replay.t);
  $("#replay-t").textContent = `${replay.t.toFixed(1)} s of ${replay.duration.toFixed(1)} s`;
  const shown = replay.events.filter((e) => e.t <= replay.t + 1e-9).slice(-12);
  const list = $("#replay-events");
  list.replaceChildren(...shown.map((e) => Object.assign(document.createElement("li"), {
    textContent: `${e.t.toFixed(2)} s ${e.arm || ""} ${e.kind}`,
  })));
  list.dataset.last = shown.length ? String(shown[shown.length - 1].seq) : "";
  if (replay.busy) { replay.wanted = replay.t; return; }  // one request at a time: the newest time wins
  replay.busy = true;
  try {
    const [view] = await Promise.all([
      api("GET", `/api/trials/${replay.tid}/replay?t=${replay.t}`),
      replayScene(replay.t),
    ]);
    if (!state.running) {  // a running trial's live view has the map
      state.live = view;
      state.surface = view.worksurface;
      state.receptacle = view.receptacle;
      drawMap();
      $("#map").dataset.replayT = String(view.t);
    }
  } catch (e) {
    say(e.message || String(e));
  } finally {
    replay.busy = false;
    if (replay.wanted !== null) { const w = replay.wanted; replay.wanted = null; replayAt(w); }
  }
}

// The 3D scene replays too, where this page shows it; a running trial keeps it (409), and a
// refusal is said once beside the slider, not at every step.
async function replayScene(t) {
  if (!state.sceneOpen) return;
  const note = $("#replay-scene");
  try {
    const out = await api("POST", `/api/trials/${replay.tid}/replay/scene`, { t });
    note.textContent = "3D scene follows";
    note.dataset.t = String(out.t);
  } catch (e) {
    note.textContent = `3D scene: ${e.message || String(e)}`;
    delete note.dataset.t;
  }
}

function replayStop() {
  if (replay.timer) clearInterval(replay.timer);
  replay.timer = null;
  $("#replay-play").textContent = "play";
}

$("#replay-btn").addEventListener("click", async () => {
  const tid = (chosen() || []).filter((id) => state.selected.has(id))[0];  // ticked and shown
  if (tid === undefined) { say("tick the trial to replay"); return; }
  const view = await act("replay", () => api("GET", `/api/trials/${tid}/replay?t=0`));
  if (!view) return;
  const ev = await api("GET", `/api/trials/${tid}/events?limit=10000`);
  replayStop();
  Object.assign(replay, { tid, duration: view.duration_s || 0, events: ev.events || [] });
  $("#replay-id").textContent = `#${tid}`;
  $("#replay-slider").max = String(replay.duration);
  $("#replay").hidden = false;
  replayAt(0);
});

$("#replay-slider").addEventListener("input", (ev) => { replayStop(); replayAt(parseFloat(ev.target.value)); });

$("#replay-play").addEventListener("click", () => {
  if (replay.timer) { replayStop(); return; }
  if (replay.t >= replay.duration) replay.t = 0;
  $("#replay-play").textContent = "pause";
  const tick = 0.2;  // wall seconds between frames
  replay.timer = setInterval(() => {
    const next = replay.t + tick * parseFloat($("#replay-speed").value);
    if (next >= replay.duration) { replayAt(replay.duration); replayStop(); } else replayAt(next);
  }, tick * 1000);
});
