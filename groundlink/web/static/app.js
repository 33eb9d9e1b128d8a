// groundwatch operator view: the live picture on a Leaflet map, the alert list, a vehicle's history.
// Protocol (groundlink/web/server.py): GET /api/config, /api/roads, /api/track/LABEL; POST /api/ack;
// WebSocket /ws: "snapshot" then "picture" (every open track as [label, lat, lon, mode, level]),
// "alert", "ack". window.gw holds the state (the browser tests read it).
"use strict";

const LEVEL_COLOURS = ["#6e7781", "#ff9f1c", "#d62728"];
const LEVELS = { suspicious: 1, worrying: 2 };
const gw = (window.gw = {
  config: null, map: null, tracks: new Map(), uavs: new Map(), alerts: [], alertShownMs: {},
  connected: false, snapshots: 0, updates: 0, applyMs: [], lastBytes: 0, colourBy: "mode", t_s: null,
  selected: null,
});

const $ = (id) => document.getElementById(id);

function el(tag, attrs, ...kids) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (k === "class") e.className = v; else if (k === "text") e.textContent = v; else e.setAttribute(k, v);
  }
  for (const k of kids) e.append(k);
  return e;
}

function svg(tag, attrs) {
  const e = document.createElementNS("http://www.w3.org/2000/svg", tag);
  for (const [k, v] of Object.entries(attrs || {})) e.setAttribute(k, v);
  return e;
}

function utc(wallS) {
  return new Date(wallS * 1000).toISOString().slice(11, 19) + "Z";
}

// the message clock: seconds of a run (emulator, replay) or Unix time (live MAVLink time): shown as such
function msgTime(t) {
  return t > 1e9 ? utc(t) : `t ${t.toFixed(1)} s`;
}

function colourOf(t) {
  if (gw.colourBy === "level") return LEVEL_COLOURS[t.level] || LEVEL_COLOURS[0];
  return t.mode >= 0 ? gw.config.mode_colours[t.mode] : "#9e9e9e";
}

// --- the map -------------------------------------------------------------------------------------------
function initMap(cfg) {
  const map = L.map("map", { preferCanvas: true, zoomSnap: 0.25, attributionControl: !!cfg.tile_url });
  gw.map = map;
  gw.renderer = L.canvas({ padding: 0.3 });
  map.setView([cfg.origin[0], cfg.origin[1]], 15);
  if (cfg.tile_url) {
    L.tileLayer(cfg.tile_url, { attribution: cfg.tile_attribution, maxZoom: 20 }).addTo(map);
  }
  const legend = L.control({ position: "bottomleft" });
  legend.onAdd = () => {
    const d = el("div", { class: "legend", id: "legend" });
    cfg.modes.forEach((name, i) => {
      const sw = el("i");
      sw.style.background = cfg.mode_colours[i];
      d.append(el("div", {}, sw, `${i} ${name}`));
    });
    const sw = el("i");
    sw.style.background = "#9e9e9e";
    d.append(el("div", {}, sw, "not classified yet"));
    return d;
  };
  legend.addTo(map);
  L.control.scale({ imperial: false }).addTo(map);
}

async function loadRoads() {
  const r = await fetch("/api/roads");
  const roads = await r.json();
  gw.roadLanes = roads.lanes;
  if (!roads.lines.length) return;
  gw.roads = L.polyline(roads.lines, { color: "#8c959f", weight: 3, opacity: 0.8, interactive: false,
                                       renderer: gw.renderer }).addTo(gw.map);
  gw.map.fitBounds(gw.roads.getBounds(), { padding: [20, 20] });
}

function styleTrack(t) {
  const c = colourOf(t);
  t.marker.setStyle({ color: t.level ? LEVEL_COLOURS[t.level] : "#1b1f24", fillColor: c,
                      weight: t.level ? 3 : 1, radius: t.level ? 7 : 5 });
  t.trail.setStyle({ color: c });
  if (t.level && !t.labelled) {
    t.marker.bindTooltip(t.label, { permanent: true, direction: "right", className: "trk", offset: [6, 0] });
    t.labelled = true;
  }
}

function addTrack(row, trail) {
  const [label, lat, lon, mode, level] = row;
  const t = { label, lat, lon, mode, level, pts: trail ? trail.slice() : [[lat, lon]] };
  t.trail = L.polyline(t.pts, { weight: 2, opacity: 0.65, interactive: false, renderer: gw.renderer })
    .addTo(gw.map);
  t.marker = L.circleMarker([lat, lon], { radius: 5, fillOpacity: 0.95, renderer: gw.renderer }).addTo(gw.map);
  t.marker.on("click", () => selectTrack(label));
  if (!level) t.marker.bindTooltip(label, { direction: "top", className: "trk" });
  styleTrack(t);
  gw.tracks.set(label, t);
  return t;
}

function applyTracks(rows, trails) {
  const t0 = performance.now();
  const maxPts = Math.max(2, Math.round((gw.config.trail_s || 30) * 2));
  const seen = new Set();
  for (const row of rows) {
    const [label, lat, lon, mode, level] = row;
    seen.add(label);
    let t = gw.tracks.get(label);
    if (!t) { addTrack(row, trails && trails[label]); continue; }
    if (lat !== t.lat || lon !== t.lon) {
      t.lat = lat; t.lon = lon;
      t.marker.setLatLng([lat, lon]);
      t.pts.push([lat, lon]);
      if (t.pts.length > maxPts) t.pts.splice(0, t.pts.length - maxPts);
      t.trail.setLatLngs(t.pts);
    }
    if (mode !== t.mode || level !== t.level) { t.mode = mode; t.level = level; styleTrack(t); }
  }
  for (const [label, t] of gw.tracks) {
    if (!seen.has(label)) { t.marker.remove(); t.trail.remove(); gw.tracks.delete(label); }
  }
  gw.applyMs.push(performance.now() - t0);
  if (gw.applyMs.length > 200) gw.applyMs.shift();
  $("ntracks").textContent = `${gw.tracks.size} tracks`;
}

function applyUavs(uavs) {
  const seen = new Set();
  for (const u of uavs) {
    seen.add(u.id);
    let v = gw.uavs.get(u.id);
    if (!v) {
      v = { fp: L.polygon([], { color: "#1f6feb", weight: 1, fillOpacity: 0.08, interactive: false }).addTo(gw.map),
            marker: L.circleMarker([u.lat, u.lon], { radius: 8, color: "#0b3d91", fillColor: "#58a6ff",
                                                     fillOpacity: 1, weight: 2 }).addTo(gw.map) };
      v.marker.bindTooltip("", { permanent: true, direction: "left", className: "trk", offset: [-8, 0] });
      gw.uavs.set(u.id, v);
    }
    Object.assign(v, { id: u.id, lat: u.lat, lon: u.lon, h: u.h, hdg: u.hdg, fpLatLon: u.fp });
    v.marker.setLatLng([u.lat, u.lon]);
    v.marker.setTooltipContent(`UAV ${u.id} ${Math.round(u.h)} m`);
    v.fp.setLatLngs(u.fp);
  }
  for (const [id, v] of gw.uavs) {
    if (!seen.has(id)) { v.fp.remove(); v.marker.remove(); gw.uavs.delete(id); }
  }
  $("nuavs").textContent = `${gw.uavs.size} UAVs`;
}

// --- alerts ----------------------------------------------------------------------------------------------
function operatorName() {
  return ($("operator").value || "").trim();
}

function alertItem(a) {
  const li = el("li", { class: `alert ${a.level}`, "data-seq": String(a.seq), id: `alert-${a.seq}` });
  li.append(el("div", { class: "a-head" },
    el("span", { class: "lvl", text: a.level }),
    el("span", { class: "beh", text: a.behaviour }),
    el("span", { class: "trk-id", text: `track ${a.track}` }),
    el("span", { class: "when muted", text: `${utc(a.wall_s)} (evidence ${msgTime(a.t_s)})` })));
  li.append(el("div", { class: "ev", text: a.evidence || "(no evidence recorded)" }));
  const foot = el("div", { class: "a-foot" }, el("span", { class: "muted", text: `#${a.seq}` }));
  const ack = el("span", { class: "ack" });
  foot.append(ack);
  li.append(foot);
  li.addEventListener("click", (ev) => { if (ev.target.tagName !== "BUTTON") selectAlert(a.seq); });
  renderAck(li, a);
  return li;
}

function renderAck(li, a) {
  const box = li.querySelector(".ack");
  box.replaceChildren();
  if (a.acked_by) {
    li.classList.add("acked");
    box.append(el("span", { class: "acked-by", text: `acknowledged by ${a.acked_by} ${utc(a.acked_wall_s)}` }));
  } else {
    const b = el("button", { type: "button", class: "ack-btn", text: "acknowledge" });
    b.addEventListener("click", () => acknowledge(a.seq, b));
    box.append(b);
  }
}

function addAlert(a, front) {
  const list = $("alerts");
  if (document.getElementById(`alert-${a.seq}`)) return;
  const li = alertItem(a);
  if (front) { gw.alerts.unshift(a); list.prepend(li); } else { gw.alerts.push(a); list.append(li); }
  gw.alertShownMs[a.seq] = Date.now();
  const t = gw.tracks.get(a.track);
  if (t) { t.level = Math.max(t.level, LEVELS[a.level] || 0); styleTrack(t); }
  $("nalerts").textContent = String(gw.alerts.length);
}

function onAck(m) {
  const a = gw.alerts.find((x) => x.seq === m.seq);
  if (!a) return;
  a.acked_by = m.acked_by; a.acked_wall_s = m.acked_wall_s;
  const li = document.getElementById(`alert-${m.seq}`);
  if (li) renderAck(li, a);
}

async function acknowledge(seq, button) {
  const body = { seq };
  if (!gw.config.login) {
    const who = operatorName();
    if (!who) { $("operator").focus(); $("operator").placeholder = "your name first"; return; }
    body.who = who;
  }
  button.disabled = true;
  const r = await fetch("/api/ack", { method: "POST", headers: { "Content-Type": "application/json",
                                                                   "X-Groundwatch": "1" },
                                      body: JSON.stringify(body) });
  if (!r.ok) { button.disabled = false; button.textContent = `failed (${r.status}), again`; return; }
  onAck(await r.json());
}

function selectAlert(seq) {
  const a = gw.alerts.find((x) => x.seq === seq);
  if (!a) return;
  document.querySelectorAll("#alerts li.selected").forEach((x) => x.classList.remove("selected"));
  document.getElementById(`alert-${seq}`)?.classList.add("selected");
  const t = gw.tracks.get(a.track);
  gw.map.setView(t ? [t.lat, t.lon] : [a.lat, a.lon], Math.max(gw.map.getZoom(), 17), { animate: false });
  selectTrack(a.track);
}

// --- a vehicle's history -----------------------------------------------------------------------------------
async function selectTrack(label) {
  gw.selected = label;
  const r = await fetch(`/api/track/${encodeURIComponent(label)}`);
  $("history").hidden = false;
  $("hist-track").textContent = label;
  const now = gw.tracks.get(label);
  $("hist-now").textContent = now
    ? `now: ${now.lat.toFixed(5)}, ${now.lon.toFixed(5)}; mode ${now.mode >= 0 ? `${now.mode} ${gw.config.modes[now.mode]}` : "not yet classified"}`
    : "closed";
  if (gw.histPath) { gw.histPath.remove(); gw.histPath = null; }
  if (!r.ok) { gw.history = null; drawModes(null); return; }
  const h = await r.json();
  gw.history = h;
  drawModes(h);
  const pts = h.samples.lat.map((la, i) => [la, h.samples.lon[i]]);
  if (pts.length) {
    gw.histPath = L.polyline(pts, { color: "#58a6ff", weight: 4, opacity: 0.5, interactive: false,
                                    dashArray: "6 4" }).addTo(gw.map);
  }
  $("hist-lanes").textContent = h.lanes ? "" : "lane timeline: not in the record";
  const ol = $("hist-alerts");
  ol.replaceChildren(...h.alerts.map((a) => el("li", {
    text: `${msgTime(a.t_s)} ${a.level} ${a.behaviour}${a.acked_by ? ` (ack ${a.acked_by})` : ""}` })));
}

function drawModes(h) {
  const s = $("hist-modes");
  s.replaceChildren();
  const W = 360, H = 150, L0 = 22, B = 16;
  if (!h || !h.modes.t_s.length) {
    s.append(Object.assign(svg("text", { x: 10, y: 20 }), { textContent: "no modes recorded yet" }));
    return;
  }
  const t = h.modes.t_s, m = h.modes.mode;
  const tEnd = Math.max(t[t.length - 1], h.samples.t_s.length ? h.samples.t_s[h.samples.t_s.length - 1] : 0);
  const t0 = t[0], span = Math.max(1e-6, tEnd - t0);
  const x = (v) => L0 + ((v - t0) / span) * (W - L0 - 4);
  const y = (v) => 6 + (8 - v) * ((H - B - 10) / 8);
  for (let k = 0; k <= 8; k++) {
    const lab = svg("text", { x: 2, y: y(k) + 3 });
    lab.textContent = String(k);
    s.append(lab);
  }
  for (let i = 0; i < t.length; i++) {
    const x1 = x(t[i]), x2 = x(i + 1 < t.length ? t[i + 1] : tEnd);
    s.append(svg("rect", { x: x1, y: y(m[i]) - 3, width: Math.max(1, x2 - x1), height: 6,
                           fill: gw.config.mode_colours[m[i]], class: "mode-seg" }));
  }
  const lab = svg("text", { x: L0, y: H - 3 });
  lab.textContent = `${msgTime(t0)} - ${msgTime(tEnd)} (${(tEnd - t0).toFixed(0)} s), mode 0-8`;
  s.append(lab);
}

// --- the WebSocket -------------------------------------------------------------------------------------
function onMessage(ev) {
  gw.lastBytes = ev.data.length;
  const m = JSON.parse(ev.data);
  if (m.type === "snapshot") {
    gw.snapshots += 1;
    applyTracks(m.tracks, m.trails);
    applyUavs(m.uavs);
    $("alerts").replaceChildren();
    gw.alerts = [];
    for (const a of m.alerts) addAlert(a, false);
  } else if (m.type === "picture") {
    gw.updates += 1;
    applyTracks(m.tracks, null);
    applyUavs(m.uavs);
  } else if (m.type === "alert") {
    addAlert(m.alert, true);
  } else if (m.type === "ack") {
    onAck(m);
  }
  if (m.t_s !== undefined && m.t_s !== null) { gw.t_s = m.t_s; $("clock").textContent = msgTime(m.t_s); }
}

function connect(delayMs) {
  const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`);
  gw.ws = ws;
  ws.onopen = () => { gw.connected = true; $("conn").textContent = "live"; $("conn").className = "conn up"; };
  ws.onmessage = onMessage;
  ws.onclose = () => {
    gw.connected = false;
    $("conn").textContent = "reconnecting";
    $("conn").className = "conn down";
    const next = Math.min(10000, (delayMs || 500) * 2);
    setTimeout(() => connect(next), delayMs || 500);
  };
}

async function main() {
  const r = await fetch("/api/config");
  if (r.status === 401) { location.reload(); return; }
  gw.config = await r.json();
  initMap(gw.config);
  $("colour-by").addEventListener("change", (e) => {
    gw.colourBy = e.target.value;
    for (const t of gw.tracks.values()) styleTrack(t);
  });
  $("hist-close").addEventListener("click", () => {
    $("history").hidden = true; gw.selected = null;
    if (gw.histPath) { gw.histPath.remove(); gw.histPath = null; }
  });
  if (gw.config.login) {
    $("who-box").hidden = true;
    $("user-box").hidden = false;
    $("user").textContent = gw.config.user;
    $("logout").addEventListener("click", async () => {
      await fetch("/logout", { method: "POST", headers: { "X-Groundwatch": "1" } });
      location.reload();
    });
  } else {
    $("operator").value = localStorage.getItem("gw_operator") || "";
    $("operator").addEventListener("change", () => localStorage.setItem("gw_operator", operatorName()));
  }
  await loadRoads();
  connect(500);
  gw.ready = true;
}

main();
