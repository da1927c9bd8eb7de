// The debride console page: every action goes through the REST API with the bearer token the
// person entered (kept for this tab only). No build step, no framework.
"use strict";

const $ = (sel) => document.querySelector(sel);
const $$ = (sel) => Array.from(document.querySelectorAll(sel));
const state = {
  token: sessionStorage.getItem("debride-token") || "",
  role: null,
  running: null,        // the running trial's id
  pending: null,        // the item shown for a decision
  shownId: null,        // its id (null: nothing shown)
  drop: new Set(),      // detections the person rejected (indices)
  add: [],              // detections the person added ([x, y])
  modes: { left: "auto", right: "auto" },
  manualArm: null,      // the arm map clicks drive
  selected: new Set(),  // trial ids ticked for the report and exports
  workspace: [[-0.08, 0.08], [-0.09, 0.08], [0.002, 0.1]],
};

// ---- HTTP ------------------------------------------------------------------------------------
async function api(method, path, body) {
  const headers = { Authorization: `Bearer ${state.token}` };
  if (body !== undefined) headers["Content-Type"] = "application/json";
  const res = await fetch(path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
  const text = await res.text();
  let data = text;
  try { data = JSON.parse(text); } catch (_) { /* CSV or plain text */ }
  if (!res.ok) {
    const detail = data && data.detail ? (typeof data.detail === "string" ? data.detail : JSON.stringify(data.detail)) : text;
    throw new Error(`${res.status}: ${detail}`);
  }
  return data;
}

// Text from the server goes into HTML only escaped.
function esc(v) {
  return String(v).replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" })[c]);
}

function say(text, ok = false) {
  const m = $("#message");
  m.textContent = text;
  m.className = ok ? "message ok" : "message";
}

async function act(label, fn) {
  try {
    const out = await fn();
    say(`${label}: ${out && out.detail ? out.detail : "done"}`, true);
    return out;
  } catch (e) {
    say(`${label} refused: ${e.message}`);
    return null;
  }
}

// ---- token and role --------------------------------------------------------------------------
async function checkToken() {
  const badge = $("#role");
  if (!state.token) { badge.textContent = "no token"; badge.className = "badge"; state.role = null; return; }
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
    drawMap();
  } catch (e) {
    state.role = null;
    badge.textContent = "unknown token";
    badge.className = "badge";
  }
}

// ---- the map (world x right, y up; metres to pixels) -----------------------------------------
const MAP = 400;
function scale() {
  const [[x0, x1], [y0, y1]] = state.workspace;
  const s = (MAP - 40) / Math.max(x1 - x0, y1 - y0);
  return { s, cx: (x0 + x1) / 2, cy: (y0 + y1) / 2 };
}
function toPx(x, y) { const { s, cx, cy } = scale(); return [MAP / 2 + (x - cx) * s, MAP / 2 - (y - cy) * s]; }
function toWorld(px, py) { const { s, cx, cy } = scale(); return [cx + (px - MAP / 2) / s, cy - (py - MAP / 2) / s]; }

function svg(tag, attrs, text) {
  const el = document.createElementNS("http://www.w3.org/2000/svg", tag);
  for (const [k, v] of Object.entries(attrs)) el.setAttribute(k, v);
  if (text !== undefined) el.textContent = text;
  return el;
}

function drawMap() {
  const map = $("#map");
  map.replaceChildren();
  const [[x0, x1], [y0, y1]] = state.workspace;
  const [ax, ay] = toPx(x0, y1), [bx, by] = toPx(x1, y0);
  map.append(svg("rect", { x: ax, y: ay, width: bx - ax, height: by - ay, fill: "#fff", stroke: "#bbb" }));
  map.append(svg("text", { x: ax + 4, y: by - 6, "font-size": 11, fill: "#999" }, "front (receptacle side)"));
  const item = state.pending;
  if (item && item.kind === "detections") {
    item.content.positions.forEach((p, i) => {
      const [px, py] = toPx(p[0], p[1]);
      const dropped = state.drop.has(i);
      const c = svg("circle", { cx: px, cy: py, r: 9, class: "detection", "data-index": i,
        fill: dropped ? "#fff" : "#e33", stroke: "#900", "stroke-width": 2, opacity: dropped ? 0.6 : 0.9 });
      c.addEventListener("click", (ev) => { ev.stopPropagation(); toggleDrop(i); });
      map.append(c);
      if (dropped) map.append(svg("path", { d: `M${px - 7} ${py - 7}L${px + 7} ${py + 7}M${px + 7} ${py - 7}L${px - 7} ${py + 7}`, stroke: "#900", "stroke-width": 2 }));
      map.append(svg("text", { x: px + 11, y: py + 4, "font-size": 11 }, String(i)));
    });
    state.add.forEach(([x, y]) => {
      const [px, py] = toPx(x, y);
      map.append(svg("path", { d: `M${px - 8} ${py}L${px + 8} ${py}M${px} ${py - 8}L${px} ${py + 8}`, stroke: "#2a2", "stroke-width": 3, class: "added" }));
    });
  }
  if (item && item.kind === "plan" && item.content.tips) {
    const pts = item.content.tips.map((t) => toPx(t[0], t[1]).join(",")).join(" ");
    map.append(svg("polyline", { points: pts, fill: "none", stroke: item.arm === "left" ? "#2a8" : "#c90", "stroke-width": 3, class: "plan" }));
    const [tx, ty] = toPx(item.content.target[0], item.content.target[1]);
    map.append(svg("circle", { cx: tx, cy: ty, r: 5, fill: "none", stroke: "#333" }));
  }
  $("#map-hint").textContent = item && item.kind === "detections"
    ? "Click a detection to reject it; click the surface to add a missed one; then confirm."
    : state.manualArm ? `Click to send the ${state.manualArm} arm's jaws there.` : "The worksurface seen from above.";
}

function toggleDrop(i) {
  if (state.drop.has(i)) state.drop.delete(i); else state.drop.add(i);
  drawMap();
}

$("#map").addEventListener("click", (ev) => {
  const r = ev.currentTarget.getBoundingClientRect();
  const [x, y] = toWorld((ev.clientX - r.left) * MAP / r.width, (ev.clientY - r.top) * MAP / r.height);
  if (state.pending && state.pending.kind === "detections") {
    state.add.push([x, y]);
    drawMap();
  } else if (state.manualArm) {
    const z = parseFloat($("#target-z").value);
    act("target", () => api("POST", `/api/arms/${state.manualArm}/target`, { position: [x, y, z] }));
  }
});

// ---- pending decisions -------------------------------------------------------------------------
function showPending(items) {
  const box = $("#pending");
  const first = items[0] || null;
  const id = first ? first.id : null;
  if (id === state.shownId) return;  // unchanged: leave the buttons (and the person's edits) alone
  state.shownId = id;
  state.pending = first;
  state.drop = new Set();
  state.add = [];
  drawMap();
  box.replaceChildren(Object.assign(document.createElement("h3"), { textContent: "Waiting for you" }));
  if (!first) { box.append(Object.assign(document.createElement("p"), { className: "none", textContent: "Nothing." })); return; }
  const div = document.createElement("div");
  div.className = "item";
  div.dataset.kind = first.kind;
  if (first.kind === "detections") {
    div.innerHTML = `<p><b>${first.content.positions.length} detections</b> for the ${esc(first.arm)} arm (t = ${first.t.toFixed(1)} s)</p>`;
    div.append(button("Confirm detections", "confirm-detections", () => decideDetections(first)));
    div.append(button("Reject", "reject-detections", () => decide(first, { action: "reject" })));
  } else if (first.kind === "fault" && first.content.kind === "stuck") {
    div.innerHTML = `<p><b>The ${esc(first.arm)} arm gave its move up</b> (t = ${first.t.toFixed(1)} s): ${esc(first.content.why)}. It opened its jaws and backed off to its safe pose; the other arm goes on.</p>`;
    div.append(button("Go on with the next fragment", "resume-arm", () => decide(first, { action: "approve", note: "let go on in the console" })));
    div.append(button("Keep it where it is", "keep-halted", () => decide(first, { action: "reject", note: "kept backed off in the console" })));
  } else if (first.kind === "fault") {
    div.innerHTML = `<p><b>The ${esc(first.arm)} arm halted for a fault</b> (t = ${first.t.toFixed(1)} s): ${esc(first.content.why)}. It stays where it stopped; the other arm goes on.</p>`;
    div.append(button("Let it go on", "resume-arm", () => decide(first, { action: "approve", note: "looked at in the console" })));
    div.append(button("Keep it halted", "keep-halted", () => decide(first, { action: "reject", note: "kept halted in the console" })));
  } else {
    const mm = (p) => `(${p.map((v) => (v * 1000).toFixed(0)).join(", ")})`;
    div.innerHTML = `<p><b>A plan</b> for the ${esc(first.arm)} arm (t = ${first.t.toFixed(1)} s): jaws from ${mm(first.content.start)} to ${mm(first.content.target)} mm</p>`;
    div.append(button("Approve plan", "approve-plan", () => decide(first, { action: "approve" })));
    div.append(button("Reject plan", "reject-plan", () => decide(first, { action: "reject", note: "rejected in the console" })));
  }
  box.append(div);
}

function button(text, id, fn) {
  const b = document.createElement("button");
  b.textContent = text;
  b.dataset.action = id;
  b.addEventListener("click", fn);
  return b;
}

function decideDetections(item) {
  const edited = state.drop.size || state.add.length;
  const body = edited ? { action: "edit", drop: [...state.drop], add: state.add } : { action: "approve" };
  return decide(item, body);
}

async function decide(item, body) {
  const out = await act(`${item.kind}`, () => api("POST", `/api/trials/${state.running}/decisions`, { pending_id: item.id, ...body }));
  if (out) showPending([]);
}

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

// ---- e-stop ------------------------------------------------------------------------------------
$("#estop").addEventListener("click", () => act("e-stop", async () => { const s = await api("POST", "/api/estop"); showEstop(s); return { detail: "engaged" }; }));
$("#estop-reset").addEventListener("click", () => act("e-stop", async () => { const s = await api("POST", "/api/estop/reset"); showEstop(s); return { detail: "reset" }; }));
$("#queue-resume").addEventListener("click", () => act("queue", async () => { const s = await api("POST", "/api/queue/resume"); showEstop(s); return { detail: "queue resumed" }; }));
function showEstop(s) {
  const b = $("#estop-state");
  const paused = s.queue_paused ? ` · queue paused${s.queued ? ` (${s.queued} waiting)` : ""}` : "";
  b.textContent = (s.engaged ? `e-stop ENGAGED by ${s.by}` : "e-stop: clear") + paused;
  b.title = s.paused_why || "";
  b.className = s.engaged ? "badge engaged" : "badge";
  $("#queue-resume").hidden = !(s.queue_paused && !s.engaged);
}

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
  if (out) { say(`trial ${out.id} queued`, true); refresh(); }
});

// ---- trials, live progress -----------------------------------------------------------------------
function fmt(v, d = 1) { return v === null || v === undefined || Number.isNaN(v) ? "-" : Number(v).toFixed(d); }

function showTrials(trials) {
  const tbody = $("#trial-table tbody");
  tbody.replaceChildren();
  for (const t of trials) {
    const m = t.metrics || {};
    const tr = document.createElement("tr");
    tr.dataset.id = t.id;
    tr.innerHTML = `<td><input type="checkbox" ${state.selected.has(t.id) ? "checked" : ""}></td><td>${t.id}</td>
      <td class="status-${esc(t.status)}">${esc(t.status)}</td><td>${esc(t.profile)}</td><td class="num">${t.arms}</td>
      <td class="num">${t.fragments}</td><td>${esc(t.supervision)}</td><td class="num">${fmt(100 * t.progress, 0)}%</td>
      <td class="num">${m.fragments_removed ?? "-"}</td><td class="num">${fmt(m.per_fragment_s)}</td><td class="num">${m.collisions ?? "-"}</td>`;
    tr.querySelector("input").addEventListener("change", (ev) => {
      if (ev.target.checked) state.selected.add(t.id); else state.selected.delete(t.id);
    });
    tbody.append(tr);
  }
}

async function refresh() {
  if (!state.token) return;
  try {
    const { trials } = await api("GET", "/api/trials");
    showTrials(trials);
    const running = trials.find((t) => t.status === "running");
    const prev = state.running;
    state.running = running ? running.id : null;
    $("#live-id").textContent = running ? `#${running.id}` : "";
    const queued = trials.some((t) => t.status === "queued");
    const activity = !running && queued ? (await api("GET", "/api/console")).activity : "";
    $("#live-status").textContent = running
      ? `${running.arms} arm(s), ${running.fragments} fragments, ${running.profile}, ${running.supervision}`
      : activity || (queued ? "A trial is queued." : "No trial running.");
    $("#live-progress").value = running ? running.progress : 0;
    if (running && running.id !== prev) startedBy(running);
    if (running) showPending((await api("GET", `/api/trials/${running.id}/pending`)).pending);
    else if (prev !== null) { showPending([]); state.manualArm = null; resetModes(); }
    showEstop(await api("GET", "/api/estop"));
  } catch (e) {
    say(e.message);
  }
}

function startedBy(trial) {
  // A trial may start with arms by hand: show them so, the first one driven by map clicks.
  resetModes();
  state.manualArm = null;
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

// ---- Table I and exports -----------------------------------------------------------------------
function query() { return state.selected.size ? `?trials=${[...state.selected].sort((a, b) => a - b).join(",")}` : ""; }

$("#report-btn").addEventListener("click", async () => {
  const groups = await act("Table I", () => api("GET", `/api/reports/table1${query()}`));
  if (groups) showReport(groups);
});

const SHARES = ["perception", "planning", "movement", "waiting"];
const SHARE_COLOURS = { perception: "#6a8fd8", planning: "#e0a030", movement: "#4aa36b", waiting: "#b8b8c0" };

function showReport(groups) {
  const names = Object.keys(groups);
  const box = $("#report");
  box.replaceChildren();
  if (!names.length) { box.textContent = "No finished trials selected."; return; }
  const rows = [
    ["Trials", (g) => g.trials], ["Removed / fragments", (g) => `${g.removed}/${g.fragments}`],
    ["s per fragment", (g) => fmt(g.per_fragment_s)], ...SHARES.map((k) => [`${k} %`, (g) => fmt(g[k])]),
    ["compute %", (g) => fmt(g.compute)], ["plans per fragment", (g) => fmt(g.replans_per_fragment, 2)],
    ["collisions", (g) => g.collisions], ["trial / motion lower bound", (g) => fmt(g.lower_bound_ratio, 2)],
  ];
  const table = document.createElement("table");
  table.id = "table1";
  table.innerHTML = `<thead><tr><th></th>${names.map((n) => `<th>${esc(n)}</th>`).join("")}</tr></thead>`;
  const body = document.createElement("tbody");
  for (const [label, f] of rows) body.innerHTML += `<tr><td>${label}</td>${names.map((n) => `<td class="num">${esc(f(groups[n]))}</td>`).join("")}</tr>`;
  table.append(body);
  box.append(table);
  box.append(breakdownChart(groups));
}

function breakdownChart(groups) {
  // Seconds per fragment, split into the time shares: one bar per group.
  const names = Object.keys(groups);
  const W = 640, left = 150, bar = 22, H = 40 + names.length * (bar + 12);
  const vmax = Math.max(1, ...names.map((n) => groups[n].per_fragment_s || 0)) * 1.05;
  const k = (W - left - 20) / vmax;
  const chart = svg("svg", { width: W, height: H, viewBox: `0 0 ${W} ${H}`, id: "breakdown" });
  names.forEach((n, i) => {
    const g = groups[n], y = 10 + i * (bar + 12);
    chart.append(svg("text", { x: left - 6, y: y + bar / 2 + 4, "text-anchor": "end", "font-size": 12 }, n));
    let x = left;
    for (const s of SHARES) {
      const w = ((g.per_fragment_s || 0) * (g[s] || 0) / 100) * k;
      chart.append(svg("rect", { x, y, width: Math.max(w, 0), height: bar, fill: SHARE_COLOURS[s] }, undefined));
      x += w;
    }
    chart.append(svg("text", { x: x + 4, y: y + bar / 2 + 4, "font-size": 12 }, `${fmt(g.per_fragment_s)} s`));
  });
  SHARES.forEach((s, i) => {
    const x = left + i * 110, y = H - 14;
    chart.append(svg("rect", { x, y: y - 9, width: 10, height: 10, fill: SHARE_COLOURS[s] }));
    chart.append(svg("text", { x: x + 14, y, "font-size": 11 }, s));
  });
  return chart;
}

$$("[data-export]").forEach((b) => b.addEventListener("click", async () => {
  const table = b.dataset.export;
  const path = table === "table1" ? `/api/reports/table1${query()}${query() ? "&" : "?"}format=csv` : `/api/export/${table}.csv${query()}`;
  try {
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

// ---- start -------------------------------------------------------------------------------------
$("#token").value = state.token;
$("#token").addEventListener("change", (ev) => {
  state.token = ev.target.value.trim();
  sessionStorage.setItem("debride-token", state.token);
  checkToken().then(refresh);
});
drawMap();
checkToken().then(refresh);
setInterval(refresh, 700);

// The deadman: while this page is open and shown, each arm it drives is kept going (a manual arm
// holds 500 ms after its driver goes quiet: a closed tab, a lost network, a hidden page).
setInterval(() => {
  if (document.visibilityState !== "visible" || state.role !== "operator") return;
  for (const arm of ["left", "right"]) {
    if (state.modes && state.modes[arm] === "manual") api("POST", `/api/arms/${arm}/alive`).catch(() => {});
  }
}, 150);
