// AeroResQ live map: roads from the ground map (no tiles needed), the fire's versions,
// the fleet, every evacuee and every failure, pushed by the server (Server-Sent Events).
// Drones, evacuees and routes are drawn on one canvas in Web Mercator pixels cached at
// zoom 0, so 10,000 evacuees cost one pass per frame and nothing per pan.
"use strict";
(function () {
  const STATE_COLOURS = { PENDING: "#f0a020", ACTIVE: "#1f6fff", PROCESSED: "#2ca02c", NO_ROUTE: "#111111" };
  const CD_COLOURS = ["#e6194b", "#3cb44b", "#4363d8", "#f58231", "#911eb4", "#42d4f4", "#f032e6",
    "#9a6324", "#469990", "#800000", "#808000", "#000075"];
  const LOST = "#9a9a9a";

  const S = {
    drones: new Map(), evacuees: new Map(), perimeters: [], perimeterId: null, safeZones: [],
    fireReports: [], events: [], segments: {}, rev: 0, seq: 0, meta: 0, t_s: 0, clock: {},
    panels: {}, cdIndex: new Map(), updates: 0, frameTimes: [], drawMs: [], recording: false,
    latencyMs: [], pageMs: [], routesDrawn: 0, routeOwner: null,
  };

  const map = L.map("map", { preferCanvas: true, zoomAnimation: false, fadeAnimation: false });
  const roadRenderer = L.canvas({ padding: 0.2 });
  let tileLayer = null;
  const fireLayer = L.geoJSON(null, {
    style: () => ({ color: "#d4380d", weight: 1.5, fillColor: "#ff5a1f", fillOpacity: 0.28 }),
    interactive: false,
  }).addTo(map);
  const fireReportLayer = L.layerGroup().addTo(map);
  const zoneLayer = L.layerGroup().addTo(map);

  function p0(lat, lon) {
    const p = map.options.crs.project(L.latLng(lat, lon)); // metres, EPSG:3857
    const t = map.options.crs.transformation.transform(p, 1); // pixels at scale 1
    return [t.x, t.y];
  }

  // container pixels of zoom-0 Mercator positions (clicks, tests)
  function view() {
    const z = map.getZoom();
    const k = 256 * Math.pow(2, z);
    const o = map.getPixelOrigin();
    const pane = map._getMapPanePos ? map._getMapPanePos() : L.point(0, 0);
    return { k, ox: pane.x - o.x, oy: pane.y - o.y };
  }
  function toScreen(v, x0, y0) { return [x0 * v.k + v.ox, y0 * v.k + v.oy]; }

  function ownerColour(c) {
    if (!S.cdIndex.has(c)) S.cdIndex.set(c, S.cdIndex.size);
    return CD_COLOURS[S.cdIndex.get(c) % CD_COLOURS.length];
  }
  function evColour(e) {
    if (document.getElementById("by-state").checked) return STATE_COLOURS[e.state] || "#000";
    return ownerColour(e.c_id);
  }

  // the dynamic layers (render.js): drawn at animation frames, only what changed
  const render = window.LiveRender(map, S, {
    colour: evColour,
    ownerColour,
    showRoutes: () => document.getElementById("show-routes").checked,
    showSegments: () => document.getElementById("show-segments").checked,
    selectedOwner: () => S.routeOwner || null,
  });
  const inbox = []; // push messages received since the last frame, applied together
  let painted = []; // messages drawn in the last frame: visible from the next one on

  function frame(ts) {
    if (S.recording) {
      S.frameTimes.push(ts);
      const wall = performance.timeOrigin + ts;
      for (const m of painted) {
        if (m.sent_ms) S.latencyMs.push(wall - m.sent_ms);
        S.pageMs.push(ts - m.recv);
      }
    }
    painted = [];
    if (inbox.length) {
      const batch = inbox.splice(0, inbox.length);
      for (const m of batch) applyDelta(m.msg);
      painted = batch;
    }
    const ms = render.draw();
    if (ms >= 0) { S.drawMs.push(ms); if (S.drawMs.length > 2000) S.drawMs.shift(); }
    requestAnimationFrame(frame);
  }

  // ---- state -------------------------------------------------------------------------------
  function setDrone(d) {
    const q = p0(d.lat, d.lon);
    d.x0 = q[0]; d.y0 = q[1];
    if (d.hover) { d.h0 = p0(d.hover[0], d.hover[1]); }
    S.drones.set(d.id, d);
    render.mark("drones");
  }
  function setEvacuee(e) {
    const old = S.evacuees.get(e.r_id);
    const q = p0(e.lat, e.lon);
    e.x0 = q[0]; e.y0 = q[1];
    if (e.route) {
      const a = new Float64Array(e.route.length * 2);
      const b = [Infinity, Infinity, -Infinity, -Infinity];
      e.route.forEach((p, i) => {
        const z = p0(p[0], p[1]); a[2 * i] = z[0]; a[2 * i + 1] = z[1];
        b[0] = Math.min(b[0], z[0]); b[1] = Math.min(b[1], z[1]); b[2] = Math.max(b[2], z[0]); b[3] = Math.max(b[3], z[1]);
      });
      e.rp0 = a; e.rbox = b; e.nroute = e.route.length; delete e.route;
      render.mark("routes");
    } else if (old) { e.rp0 = old.rp0; e.rbox = old.rbox; e.nroute = old.nroute; }
    // a route appears, disappears or changes colour with the state and the owner
    if (!old || old.state !== e.state || old.c_id !== e.c_id) render.mark("routes");
    S.evacuees.set(e.r_id, e);
    render.mark("evacuees");
  }
  function setMeta(m) {
    if (!m) return;
    S.perimeters = m.perimeter_versions || [];
    S.perimeterId = m.perimeter ? m.perimeter.id : null;
    S.perimeterFeature = m.perimeter;
    S.safeZones = m.safe_zones || [];
    S.fireReports = m.fire_reports || [];
    if (m.segments) {
      S.segments = {};
      for (const [id, seg] of Object.entries(m.segments)) S.segments[id] = { p0: seg.map((p) => p0(p[0], p[1])) };
    }
    renderFire(); renderZoneMarkers(); renderZones(); renderReports();
  }
  function addEvents(evs) {
    const ol = document.getElementById("events");
    for (const ev of evs) {
      S.events.push(ev); S.seq = Math.max(S.seq, ev.seq);
      const li = document.createElement("li");
      li.className = ev.kind; li.value = ev.seq;
      li.textContent = `${Math.round(ev.t_s)} s  ${ev.text}`;
      ol.insertBefore(li, ol.firstChild);
    }
    while (ol.childNodes.length > 400) ol.removeChild(ol.lastChild);
  }

  // ---- fire ----------------------------------------------------------------------------------
  const fireCache = new Map();
  const slider = document.getElementById("fire");
  let followFire = true;
  async function showFire(idx) {
    const v = S.perimeters[idx];
    if (!v) return;
    let f = fireCache.get(v.id);
    if (!f && v.id === S.perimeterId && S.perimeterFeature) f = S.perimeterFeature;
    if (!f) {
      const r = await api(`/api/perimeter?id=${encodeURIComponent(v.id)}`);
      f = r.ok ? await r.json() : null;
    }
    if (!f) return;
    fireCache.set(v.id, f);
    fireLayer.clearLayers(); fireLayer.addData(f);
    document.getElementById("fire-label").textContent =
      `${v.id}${v.time_utc ? " (" + v.time_utc + ")" : ""}${v.id === S.perimeterId ? " — in force" : ""}`;
  }
  function renderFire() {
    slider.max = Math.max(0, S.perimeters.length - 1);
    const inForce = S.perimeters.findIndex((v) => v.id === S.perimeterId);
    if (followFire && inForce >= 0) slider.value = inForce;
    showFire(Number(slider.value));
  }
  slider.addEventListener("input", () => {
    const inForce = S.perimeters.findIndex((v) => v.id === S.perimeterId);
    followFire = Number(slider.value) === inForce;
    showFire(Number(slider.value));
  });
  function renderReports() {
    fireReportLayer.clearLayers();
    for (const r of S.fireReports) {
      if (r.lat == null) continue;
      L.circleMarker([r.lat, r.lon], { radius: 4, color: "#700", fillColor: "#ff0", fillOpacity: 0.9, weight: 1 })
        .bindTooltip(`fire report ${r.label} by ${r.sd} at ${r.t_s} s`).addTo(fireReportLayer);
    }
  }

  // ---- safe zones and operator actions ---------------------------------------------------------
  const zoneRows = new Map(); // zone id -> its table row, kept so buttons survive updates
  function renderZoneMarkers() {
    zoneLayer.clearLayers();
    for (const z of S.safeZones) {
      const col = z.burnt ? "#d00" : z.open ? "#0a8a2a" : "#777";
      L.marker([z.lat, z.lon], {
        icon: L.divIcon({ className: "", html: `<div style="width:14px;height:14px;background:${col};border:2px solid #fff;box-shadow:0 0 2px #000"></div>`, iconSize: [14, 14] }),
        title: z.id,
      }).bindTooltip(`${z.id} ${z.name || ""} ${z.burnt ? "(burnt)" : z.open ? "(open)" : "(closed)"}`).addTo(zoneLayer);
    }
  }
  function renderZones() {
    const tb = document.getElementById("zones");
    const heading = new Map();
    for (const e of S.evacuees.values()) {
      if (e.state === "ACTIVE" && e.safe_zone_id) heading.set(e.safe_zone_id, (heading.get(e.safe_zone_id) || 0) + 1);
    }
    for (const z of S.safeZones) {
      let row = zoneRows.get(z.id);
      if (!row) {
        const tr = document.createElement("tr");
        const cells = [0, 1, 2].map(() => tr.appendChild(document.createElement("td")));
        const b = document.createElement("button");
        b.dataset.zone = z.id;
        b.className = "zone-action";
        b.addEventListener("click", () => {
          const cur = S.safeZones.find((q) => q.id === z.id);
          zoneAction(z.id, cur && cur.open ? "close" : "open");
        });
        tr.appendChild(document.createElement("td")).appendChild(b);
        tb.appendChild(tr);
        row = { cells, b };
        zoneRows.set(z.id, row);
      }
      row.cells[0].textContent = z.id + (z.added_by ? ` (by ${z.added_by})` : "");
      row.cells[0].className = z.burnt ? "zone-burnt" : z.open ? "" : "zone-closed";
      row.cells[1].textContent = z.burnt ? "burnt" : z.open ? "open" : "closed";
      row.cells[2].textContent = String(heading.get(z.id) || 0);
      row.cells[2].title = "evacuees heading there";
      row.b.textContent = z.open ? "close" : "open";
    }
  }
  async function zoneAction(id, what) {
    const r = await api(`/api/safe_zones/${encodeURIComponent(id)}/${what}`, { who: operator() });
    const j = await r.json();
    if (!r.ok) alert(j.error || "failed");
    S.lastAction = j;
  }
  function operator() { return localStorage.getItem("aeroresq-operator") || "operator"; }
  let adding = false;
  document.getElementById("add-zone").addEventListener("click", () => {
    adding = !adding; document.body.classList.toggle("adding", adding);
  });

  // ---- clicks -----------------------------------------------------------------------------------
  map.on("click", async (ev) => {
    if (adding) {
      adding = false; document.body.classList.remove("adding");
      const r = await api("/api/safe_zones", { lat: ev.latlng.lat, lon: ev.latlng.lng, who: operator() });
      S.lastAction = await r.json();
      return;
    }
    const v = view();
    const px = ev.containerPoint;
    let best = null, bestD = 64;
    for (const d of S.drones.values()) {
      const s = toScreen(v, d.x0, d.y0); const dd = (s[0] - px.x) ** 2 + (s[1] - px.y) ** 2;
      if (dd < bestD) { best = { drone: d }; bestD = dd; }
    }
    for (const e of S.evacuees.values()) {
      const s = toScreen(v, e.x0, e.y0); const dd = (s[0] - px.x) ** 2 + (s[1] - px.y) ** 2;
      if (dd < bestD) { best = { evacuee: e }; bestD = dd; }
    }
    if (!best) return;
    let text;
    S.routeOwner = best.drone && best.drone.role === "cd" ? best.drone.id : null; // its routes only
    render.mark("routes");
    if (best.drone) {
      const d = best.drone;
      text = `${d.id} (${d.role}${d.autopilot ? ` on ${d.autopilot}` : ""})${d.lost ? `  LOST at ${d.lost_at_s} s: ${d.lost_reason}` : ""}\n` +
        `position ${d.lat.toFixed(5)}, ${d.lon.toFixed(5)}  alt ${d.alt_m} m  heading ${d.heading_deg}°\n` +
        `mode ${d.mode}  battery ${d.battery_pct} %  mission item ${d.mission_seq}/${d.mission_count}` +
        (d.hover ? `\nhover point ${d.hover[0].toFixed(5)}, ${d.hover[1].toFixed(5)}` : "");
    } else {
      const r = await api(`/api/evacuee/${encodeURIComponent(best.evacuee.r_id)}`);
      const j = await r.json();
      text = JSON.stringify({ tuple: j.tuple, mode: j.mode || "unknown", reroutes: j.reroutes, history: j.history }, null, 1);
    }
    S.selected = text;
    document.getElementById("detail").textContent = text;
    document.getElementById("detail-box").hidden = false;
  });
  document.getElementById("detail-close").addEventListener("click", () => {
    document.getElementById("detail-box").hidden = true;
    if (S.routeOwner) { S.routeOwner = null; render.mark("routes"); }
  });
  for (const id of ["show-routes", "show-segments", "by-state"]) {
    document.getElementById(id).addEventListener("change", () => { render.markAll(); legend(); });
  }
  function legend() {
    const byState = document.getElementById("by-state").checked;
    const el = document.getElementById("legend");
    el.innerHTML = byState
      ? Object.entries(STATE_COLOURS).map(([k, c]) => `<span class="swatch" style="background:${c}"></span>${k}`).join("")
      : [...S.cdIndex.keys()].map((k) => `<span class="swatch" style="background:${ownerColour(k)}"></span>${k}`).join("") +
        "<br>filled ACTIVE · white dot PENDING · hollow PROCESSED · × no route" +
        "<br>■ on foot · ◆ by car · click a CD: its routes only";
  }

  // ---- panels -------------------------------------------------------------------------------------
  function renderPanels() {
    const p = S.panels || {};
    const c = p.counts || {};
    const o = p.outcomes || {};
    const nSd = [...S.drones.values()].filter((d) => d.role === "sd").length;
    const nCd = S.drones.size - nSd;
    document.getElementById("counts").innerHTML =
      `<tr><td>drones</td><td>${nSd} SD · ${nCd} CD · ${p.drones_lost || 0} lost</td></tr>` +
      `<tr><td>evacuees</td><td>${c.total || 0}</td></tr>` +
      ["PENDING", "ACTIVE", "PROCESSED", "NO_ROUTE"].map((k) => `<tr><td><span class="swatch" style="background:${STATE_COLOURS[k]}"></span>${k}</td><td>${c[k] || 0}</td></tr>`).join("") +
      `<tr><td>on foot · by car · unknown</td><td>${(p.modes || {}).foot || 0} · ${(p.modes || {}).car || 0} · ${(p.modes || {}).unknown || 0}</td></tr>` +
      `<tr><td>duplicates merged</td><td>${o.duplicates || 0}</td></tr>`;
    const tb = document.querySelector("#latency tbody");
    tb.innerHTML = Object.entries(p.latency_ms || {}).map(([k, s]) => `<tr><td>${k}</td><td>${s.p50}</td><td>${s.p99}</td><td>${s.n}</td></tr>`).join("");
    const clk = S.clock || {};
    document.getElementById("clock").textContent = `t = ${Math.round(S.t_s)} s` + (clk.mode === "replay" ? ` / ${Math.round(clk.t_end_s)} s` : "");
    if (clk.mode === "replay") {
      document.getElementById("replay").hidden = false;
      document.getElementById("play").textContent = clk.playing ? "pause" : "play";
      const sk = document.getElementById("seek");
      sk.max = Math.round(clk.t_end_s || 0);
      if (!seeking) sk.value = Math.round(clk.t_s || 0);
    }
  }
  let seeking = false;
  document.getElementById("play").addEventListener("click", () => api("/api/replay", { action: S.clock.playing ? "pause" : "play" }));
  document.getElementById("speed").addEventListener("change", (e) => api("/api/replay", { action: "speed", value: Number(e.target.value) }));
  const seek = document.getElementById("seek");
  seek.addEventListener("input", () => { seeking = true; });
  seek.addEventListener("change", async () => { await api("/api/replay", { action: "seek", value: Number(seek.value) }); seeking = false; });

  // ---- transport ------------------------------------------------------------------------------------
  function api(path, body) {
    const opts = body === undefined ? {} : { method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body) };
    return fetch(path, Object.assign({ credentials: "same-origin" }, opts));
  }
  let lastZones = 0;
  function applyDelta(msg) {
    if (msg.epoch !== undefined && msg.epoch !== S.epoch) {
      // the picture restarted (a replay seeking back): drop what the server no longer has
      S.epoch = msg.epoch; S.evacuees.clear(); S.events = []; S.seq = 0;
      document.getElementById("events").innerHTML = "";
      for (const d of S.drones.values()) d.lost = false;
      render.markAll();
    }
    for (const d of msg.drones || []) setDrone(d);
    for (const e of msg.evacuees || []) setEvacuee(e);
    if (msg.meta) setMeta(msg.meta);
    addEvents(msg.events || []);
    S.rev = msg.rev; S.t_s = msg.t_s; S.clock = msg.clock || S.clock;
    if (msg.panels) S.panels = msg.panels;
    S.updates += 1;
    renderPanels();
    const now = performance.now();
    if (msg.meta || ((msg.evacuees || []).length && now - lastZones > 1000)) { lastZones = now; renderZones(); legend(); }
  }
  function connect() {
    const es = new EventSource(`/api/stream?rev=${S.rev}&seq=${S.seq}&meta=${S.meta}&epoch=${S.epoch}`);
    es.onopen = () => { const c = document.getElementById("conn"); c.textContent = "live"; c.className = "ok"; };
    es.onmessage = (m) => {
      const recv = performance.now();
      const msg = JSON.parse(m.data);
      if (msg.meta) S.meta = msg.rev;
      inbox.push({ msg, recv, sent_ms: msg.t_wall_ms });
    };
    es.onerror = () => {
      const c = document.getElementById("conn"); c.textContent = "reconnecting"; c.className = "bad";
    };
  }

  async function start() {
    const cfg = await (await api("/api/config")).json();
    if (cfg.tiles) { tileLayer = L.tileLayer(cfg.tiles, { maxZoom: 19, attribution: "tiles: " + new URL(cfg.tiles.replace(/[{}]/g, "")).host }).addTo(map); }
    const roads = await (await api("/api/basemap")).json();
    const st = await (await api("/api/state")).json();
    document.getElementById("title").textContent = st.title || "AeroResQ";
    let bounds = null;
    if (roads.features && roads.features.length) {
      L.geoJSON(roads, {
        renderer: roadRenderer, interactive: false,
        style: (f) => ({ color: f.properties.major ? "#8a7f70" : "#c2b8a8", weight: f.properties.major ? 2 : 0.8, opacity: 0.9 }),
      }).addTo(map);
      const b = roads.bbox; bounds = L.latLngBounds([b[1], b[0]], [b[3], b[2]]);
    }
    render.layer.addTo(map);
    setMeta(Object.assign({ segments: cfg.segments }, st));
    for (const d of st.drones) setDrone(d);
    for (const e of st.evacuees) setEvacuee(e);
    renderZones();
    if (st.perimeter && !bounds) bounds = L.geoJSON(st.perimeter).getBounds();
    if (!bounds) {
      const pts = st.drones.map((d) => [d.lat, d.lon]);
      bounds = pts.length ? L.latLngBounds(pts) : L.latLngBounds([[39.7, -121.7], [39.9, -121.5]]);
    }
    if (st.perimeter) bounds = L.geoJSON(st.perimeter).getBounds().pad(0.25);
    map.fitBounds(bounds, { maxZoom: 17 }); // one drone and no fire: a point, no zoom without a cap
    S.meta = st.rev; S.epoch = st.epoch;
    applyDelta({ epoch: st.epoch, rev: st.rev, t_s: st.t_s, clock: st.clock, panels: st.panels, events: st.events, drones: [], evacuees: [] });
    legend();
    requestAnimationFrame(frame);
    connect();
    S.ready = true;
  }

  // ---- what tests and benches read ---------------------------------------------------------------------
  window.livemap = {
    state: S,
    map,
    counts() {
      let routes = 0;
      for (const e of S.evacuees.values()) if (e.nroute >= 2) routes += 1;
      const modes = { foot: 0, car: 0, unknown: 0 };
      for (const e of S.evacuees.values()) modes[e.mode === "foot" || e.mode === "car" ? e.mode : "unknown"] += 1;
      return { drones: S.drones.size, evacuees: S.evacuees.size, routes, modes, lost: [...S.drones.values()].filter((d) => d.lost).length, rev: S.rev, updates: S.updates };
    },
    evacueePixel(id) { const e = S.evacuees.get(id); return e ? render.canvasXY(e.x0, e.y0) : null; },
    droneScreen(id) { const d = S.drones.get(id); if (!d) return null; const s = toScreen(view(), d.x0, d.y0); return { x: s[0], y: s[1], lat: d.lat, lon: d.lon, t_s: d.t_s }; },
    closeZone(id) { return zoneAction(id, "close"); },
    addZone(lat, lon, name) { return api("/api/safe_zones", { lat, lon, name: name || "", who: operator() }).then((r) => r.json()); },
    startRecording() { S.frameTimes = []; S.drawMs = []; S.latencyMs = []; S.pageMs = []; S.recording = true; },
    stopRecording() {
      S.recording = false;
      return { frames: S.frameTimes.slice(), draw_ms: S.drawMs.slice(), latency_ms: S.latencyMs.slice(), page_ms: S.pageMs.slice(), updates: S.updates, routes_drawn: S.routesDrawn };
    },
    redraw() { render.markAll(); },
  };
  start().catch((e) => { console.error("live map failed to start", e); });
})();
