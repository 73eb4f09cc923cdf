// The live map's dynamic layers, cheap at 500 drones and 10,000 evacuees without a GPU.
//
// Why it is built this way: in software raster (headless Chromium, or a laptop without GPU
// compositing) anti-aliased canvas paths cost about 40 ms per 10k shapes, and 6,000 route
// strokes several hundred. So:
// - routes and evacuees are written as pixels into one ImageData (Bresenham lines, small
//   sprites): a few ms per frame in JavaScript and one putImageData, no path rasterising;
// - routes are rasterised into a cached buffer only when a route or the view changes (and
//   only the routes whose box is in view); evacuees are blitted over a copy of it;
// - drones (arrows, labels) stay on a small 2D canvas of their own, redrawn when they move;
// - both canvases are padded around the viewport and live in the map pane, so a pan moves
//   them with the map and costs nothing until it leaves the padding; zoom redraws.
// Object positions are Web Mercator at zoom 0 (x0, y0), computed once per change.
"use strict";
window.LiveRender = function (map, S, opts) {
  const PAD = 0.25; // padding around the viewport, share of its size on each side
  const LOST = "#9a9a9a";
  const rgbaCache = new Map();
  function rgba(hex, a) { // CSS #rrggbb -> little-endian ABGR word of an ImageData's Uint32 view
    const key = hex + a;
    let v = rgbaCache.get(key);
    if (v === undefined) {
      const n = parseInt(hex.slice(1), 16);
      v = ((a << 24) | ((n & 0xff) << 16) | (n & 0xff00) | ((n >> 16) & 0xff)) >>> 0;
      rgbaCache.set(key, v);
    }
    return v;
  }
  const WHITE = rgba("#ffffff", 255), BLACK = rgba("#111111", 255);
  // sprites: [dx, dy, ink] with ink 0 = the evacuee's colour, 1 = white, 2 = black
  function sprite(fn) { const s = []; for (let dy = -4; dy <= 4; dy++) for (let dx = -4; dx <= 4; dx++) { const k = fn(dx, dy); if (k >= 0) s.push(dx, dy, k); } return s; }
  const SPRITES = {
    foot: sprite((x, y) => (Math.abs(x) <= 3 && Math.abs(y) <= 3 ? 0 : -1)),
    car: sprite((x, y) => (Math.abs(x) + Math.abs(y) <= 4 ? 0 : -1)),
    footPending: sprite((x, y) => (Math.abs(x) <= 3 && Math.abs(y) <= 3 ? (Math.abs(x) <= 1 && Math.abs(y) <= 1 ? 1 : 0) : -1)),
    carPending: sprite((x, y) => (Math.abs(x) + Math.abs(y) <= 4 ? (Math.abs(x) + Math.abs(y) <= 1 ? 1 : 0) : -1)),
    footDone: sprite((x, y) => (Math.max(Math.abs(x), Math.abs(y)) === 3 ? 0 : -1)),
    carDone: sprite((x, y) => (Math.abs(x) + Math.abs(y) === 4 ? 0 : -1)),
    noRoute: sprite((x, y) => (Math.abs(x) <= 3 && (x === y || x === -y) ? 2 : -1)),
  };
  function spriteOf(e) {
    const car = e.mode === "car";
    if (e.state === "NO_ROUTE") return SPRITES.noRoute;
    if (e.state === "PROCESSED") return car ? SPRITES.carDone : SPRITES.footDone;
    if (e.state === "PENDING") return car ? SPRITES.carPending : SPRITES.footPending;
    return car ? SPRITES.car : SPRITES.foot;
  }

  const R = { routes: true, evacuees: true, drones: true }; // what must be redrawn
  let W = 0, H = 0, tf = { k: 1, ox: 0, oy: 0 }, originLayer = L.point(0, 0), zoom = null;
  let pix = null, vec = null, img = null, img32 = null, routeBuf = null;

  const Layer = L.Layer.extend({
    onAdd(m) {
      pix = L.DomUtil.create("canvas", "leaflet-layer livemap-pix");
      vec = L.DomUtil.create("canvas", "leaflet-layer livemap-vec");
      for (const c of [pix, vec]) { c.style.pointerEvents = "none"; m.getPanes().overlayPane.appendChild(c); }
      m.on("viewreset zoomend resize", this._full, this);
      m.on("moveend", this._moved, this);
      this._full();
    },
    onRemove(m) {
      L.DomUtil.remove(pix); L.DomUtil.remove(vec);
      m.off("viewreset zoomend resize", this._full, this); m.off("moveend", this._moved, this);
    },
    _full() { place(); R.routes = R.evacuees = R.drones = true; },
    _moved() {
      // still inside the padded canvas at the same zoom: the pane moved it, nothing to draw
      const tl = map.layerPointToContainerPoint(originLayer), size = map.getSize();
      if (map.getZoom() === zoom && tl.x <= 0 && tl.y <= 0 && tl.x + W >= size.x && tl.y + H >= size.y) return;
      this._full();
    },
  });

  function place() {
    const size = map.getSize();
    const px = Math.round(size.x * PAD), py = Math.round(size.y * PAD);
    W = size.x + 2 * px; H = size.y + 2 * py;
    originLayer = map.containerPointToLayerPoint([-px, -py]);
    zoom = map.getZoom();
    for (const c of [pix, vec]) {
      L.DomUtil.setPosition(c, originLayer);
      if (c.width !== W || c.height !== H) { c.width = W; c.height = H; c.style.width = W + "px"; c.style.height = H + "px"; }
    }
    const k = 256 * Math.pow(2, zoom), o = map.getPixelOrigin();
    // canvas pixel = zoom-0 Mercator * k - pixel origin - canvas origin (layer points)
    tf = { k, ox: -o.x - originLayer.x, oy: -o.y - originLayer.y };
    if (!img || img.width !== W || img.height !== H) {
      img = pix.getContext("2d").createImageData(W, H);
      img32 = new Uint32Array(img.data.buffer);
      routeBuf = new Uint32Array(W * H);
    }
  }

  // ---- pixels ------------------------------------------------------------------------------
  function line(buf, x0, y0, x1, y1, c) { // Bresenham, clipped per pixel
    x0 |= 0; y0 |= 0; x1 |= 0; y1 |= 0;
    const dx = Math.abs(x1 - x0), dy = -Math.abs(y1 - y0), sx = x0 < x1 ? 1 : -1, sy = y0 < y1 ? 1 : -1;
    let err = dx + dy;
    for (;;) {
      if (x0 >= 0 && y0 >= 0 && x0 < W && y0 < H) buf[y0 * W + x0] = c;
      if (x0 === x1 && y0 === y1) return;
      const e2 = 2 * err;
      if (e2 >= dy) { err += dy; x0 += sx; }
      if (e2 <= dx) { err += dx; y0 += sy; }
    }
  }
  function drawRoutes() {
    routeBuf.fill(0);
    if (!opts.showRoutes()) return 0;
    const { k, ox, oy } = tf;
    const sel = opts.selectedOwner();
    let n = 0;
    for (const e of S.evacuees.values()) {
      const a = e.rp0;
      if (e.state !== "ACTIVE" || !a || a.length < 4) continue;
      if (sel && e.c_id !== sel) continue;
      const b = e.rbox; // [minx, miny, maxx, maxy] at zoom 0: routes out of view cost nothing
      if (b[2] * k + ox < 0 || b[0] * k + ox > W || b[3] * k + oy < 0 || b[1] * k + oy > H) continue;
      const c = rgba(opts.colour(e), 150);
      let px = a[0] * k + ox, py = a[1] * k + oy;
      for (let i = 2; i < a.length; i += 2) {
        const x = a[i] * k + ox, y = a[i + 1] * k + oy;
        // a vertex within 2 px of the last one drawn adds nothing at this zoom
        if (i < a.length - 2 && Math.abs(x - px) + Math.abs(y - py) < 2) continue;
        line(routeBuf, px, py, x, y, c); px = x; py = y;
      }
      n++;
    }
    return n;
  }
  function drawEvacuees() {
    img32.set(routeBuf);
    const { k, ox, oy } = tf;
    for (const e of S.evacuees.values()) {
      const x = (e.x0 * k + ox) | 0, y = (e.y0 * k + oy) | 0;
      if (x < 4 || y < 4 || x >= W - 4 || y >= H - 4) continue;
      const sp = spriteOf(e), col = rgba(opts.colour(e), 255), base = y * W + x;
      for (let i = 0; i < sp.length; i += 3) {
        const ink = sp[i + 2];
        img32[base + sp[i + 1] * W + sp[i]] = ink === 0 ? col : ink === 1 ? WHITE : BLACK;
      }
    }
    pix.getContext("2d").putImageData(img, 0, 0);
  }

  // ---- vectors: drones, hover rings, SD segments ---------------------------------------------
  function drawDrones() {
    const ctx = vec.getContext("2d");
    ctx.clearRect(0, 0, W, H);
    const { k, ox, oy } = tf;
    if (opts.showSegments()) {
      ctx.lineWidth = 3; ctx.globalAlpha = 0.35;
      for (const [id, seg] of Object.entries(S.segments)) {
        const d = S.drones.get(id);
        ctx.strokeStyle = d && d.lost ? LOST : "#6b2fb3";
        ctx.beginPath();
        seg.p0.forEach((q, i) => { const x = q[0] * k + ox, y = q[1] * k + oy; i ? ctx.lineTo(x, y) : ctx.moveTo(x, y); });
        ctx.stroke();
      }
      ctx.globalAlpha = 1;
    }
    // SD arrows: one path per colour (live / lost), vertices rotated here
    const sds = { "#5b1fa6": [], [LOST]: [] };
    for (const d of S.drones.values()) {
      const x = d.x0 * k + ox, y = d.y0 * k + oy;
      if (x < -10 || y < -10 || x > W + 10 || y > H + 10) continue;
      if (d.role === "cd") continue;
      sds[d.lost ? LOST : "#5b1fa6"].push(x, y, (d.heading_deg || 0) * Math.PI / 180);
    }
    ctx.lineWidth = 1; ctx.strokeStyle = "#fff";
    for (const [col, a] of Object.entries(sds)) {
      if (!a.length) continue;
      ctx.fillStyle = col; ctx.beginPath();
      for (let i = 0; i < a.length; i += 3) {
        const x = a[i], y = a[i + 1], c = Math.cos(a[i + 2]), s = Math.sin(a[i + 2]);
        const pt = (u, v) => [x + u * c - v * s, y + u * s + v * c];
        const p = [pt(0, -7), pt(5, 5), pt(0, 2), pt(-5, 5)];
        ctx.moveTo(p[0][0], p[0][1]); for (let j = 1; j < 4; j++) ctx.lineTo(p[j][0], p[j][1]); ctx.closePath();
      }
      ctx.fill(); ctx.stroke();
    }
    ctx.font = "10px sans-serif";
    for (const d of S.drones.values()) {
      const x = d.x0 * k + ox, y = d.y0 * k + oy;
      if (d.role === "cd") {
        const col = d.lost ? LOST : opts.ownerColour(d.id);
        if (d.h0) {
          ctx.strokeStyle = col; ctx.lineWidth = 1.5;
          ctx.beginPath(); ctx.arc(d.h0[0] * k + ox, d.h0[1] * k + oy, 9, 0, 6.283); ctx.stroke();
        }
        ctx.fillStyle = col; ctx.strokeStyle = "#fff"; ctx.lineWidth = 1;
        ctx.fillRect(x - 5, y - 5, 10, 10); ctx.strokeRect(x - 5, y - 5, 10, 10);
      }
      if (d.role === "cd" || d.lost) {
        ctx.fillStyle = d.lost ? "#555" : "#111";
        ctx.fillText(d.lost ? `${d.id} lost @${Math.round(d.lost_at_s)}s` : d.id, x + 7, y - 6);
      }
    }
  }

  const layer = new Layer();
  return {
    layer,
    mark(what) { R[what] = true; }, // "routes" | "evacuees" | "drones"
    markAll() { R.routes = R.evacuees = R.drones = true; },
    /** The pixel layer's pixel of a zoom-0 Mercator position, as the sprites are placed (tests). */
    canvasXY(x0, y0) { return [(x0 * tf.k + tf.ox) | 0, (y0 * tf.k + tf.oy) | 0]; },
    /** Draw what changed; returns the ms spent, or -1 when nothing needed drawing. */
    draw() {
      if (!pix || !(R.routes || R.evacuees || R.drones)) return -1;
      const t0 = performance.now();
      if (R.routes) { S.routesDrawn = drawRoutes(); R.evacuees = true; }
      if (R.evacuees) drawEvacuees();
      if (R.drones) drawDrones();
      R.routes = R.evacuees = R.drones = false;
      return performance.now() - t0;
    },
  };
};
