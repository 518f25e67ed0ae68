(function () {
  "use strict";
  var startMs = performance.now();
  var payload = JSON.parse(document.getElementById("dpa-data").textContent);
  /* dpa_edge.io.render's colours: WEIGHT_COLORMAP (w = 0 source .. 1 target), right bones lightened by 0.4 */
  var RAMP = [[31, 95, 168], [123, 63, 152], [209, 70, 30]];
  var RIGHT_LIGHTEN = 0.4, GRID = 0.5, GRID_HALF = 7, FOLLOW_SECONDS = 0.5, TRAIL_SECONDS = 2.0;
  /* the light hangs above the camera's left shoulder: shadows fall to the right of the view and away from it */
  var FOV = 38 * Math.PI / 180, NEAR = 0.05, LIGHT_RIGHT = 0.42, LIGHT_AWAY = 0.3;
  var DEFAULT = { el: 13, azOffset: -38, dist: 3.7 };
  var D2R = Math.PI / 180;

  function clamp(v, lo, hi) { return Math.min(hi, Math.max(lo, v)); }
  function rampRgb(w, lighten) {
    w = clamp(isFinite(w) ? w : 0.5, 0, 1);
    var s = w * 2, i = Math.min(1, Math.floor(s)), f = s - i, out = [];
    for (var k = 0; k < 3; k++) {
      var v = RAMP[i][k] + (RAMP[i + 1][k] - RAMP[i][k]) * f;
      out.push(Math.round(v + (255 - v) * lighten));
    }
    return out;
  }
  function css(rgb, a) {
    return "rgba(" + rgb[0] + "," + rgb[1] + "," + rgb[2] + "," + (a === undefined ? 1 : a) + ")";
  }

  function decodeJoints(spec) {
    var bin = atob(spec.data.replace(/-/g, "+").replace(/_/g, "\x2f"));
    var bytes = new Uint8Array(bin.length);
    for (var i = 0; i < bin.length; i++) bytes[i] = bin.charCodeAt(i);
    var view = new DataView(bytes.buffer), n = spec.shape[0] * spec.shape[1] * 3, out = new Float32Array(n);
    var wide = spec.dtype !== "uint16";
    for (var j = 0; j < n; j++) {
      var v = wide ? view.getInt32(j * 4, true) : view.getUint16(j * 2, true);
      out[j] = (v + spec.origin[j % 3]) * spec.scale;
    }
    return out;
  }

  function prepare(m) {
    var T = m.frames, J = m.parents.length, P = decodeJoints(m.joints);
    m.P = P; m.J = J;
    m.duration = T / m.fps;
    m.side = m.names.map(function (n) { return n !== "root" && (n[0] === "l" || n[0] === "r") ? n[0] : "c"; });
    m.head = m.names.indexOf("head"); m.neck = m.names.indexOf("neck");
    var lhip = m.names.indexOf("lhip"), rhip = m.names.indexOf("rhip");
    /* the camera's follow point: a moving average of the root over FOLLOW_SECONDS */
    var half = Math.max(0, Math.round(FOLLOW_SECONDS * m.fps / 2));
    var sx = new Float64Array(T + 1), sy = new Float64Array(T + 1), zmid = 0;
    var minX = Infinity, maxX = -Infinity, minY = Infinity, maxY = -Infinity;
    for (var t = 0; t < T; t++) {
      var b = t * J * 3;
      sx[t + 1] = sx[t] + P[b]; sy[t + 1] = sy[t] + P[b + 1];
      var lo = Infinity, hi = -Infinity;
      for (var j = 0; j < J; j++) {
        var z = P[b + j * 3 + 2];
        lo = Math.min(lo, z); hi = Math.max(hi, z);
        minX = Math.min(minX, P[b + j * 3]); maxX = Math.max(maxX, P[b + j * 3]);
        minY = Math.min(minY, P[b + j * 3 + 1]); maxY = Math.max(maxY, P[b + j * 3 + 1]);
      }
      zmid += (Math.max(lo, 0) + hi) / 2;
    }
    m.cx = new Float32Array(T); m.cy = new Float32Array(T);
    for (var u = 0; u < T; u++) {
      var a0 = Math.max(0, u - half), a1 = Math.min(T, u + half + 1);
      m.cx[u] = (sx[a1] - sx[a0]) / (a1 - a0); m.cy[u] = (sy[a1] - sy[a0]) / (a1 - a0);
    }
    m.midZ = zmid / T;
    m.box = [(minX + maxX) / 2, (minY + maxY) / 2, Math.hypot(maxX - minX, maxY - minY) / 2];
    /* facing at the start: forward = left x up, left = lhip - rhip */
    m.facing = 0;
    if (lhip >= 0 && rhip >= 0) {
      var lx = P[lhip * 3] - P[rhip * 3], ly = P[lhip * 3 + 1] - P[rhip * 3 + 1];
      if (Math.hypot(lx, ly) > 1e-6) m.facing = Math.atan2(-lx, ly) / D2R;
    }
    /* segment seams: frame_segments = min(max(f - overlap, 0) div hop, K - 1) */
    m.seams = [];
    var K = m.segmentWeights ? m.segmentWeights.length : 0;
    if (m.segmentLength && m.overlap !== null && m.segmentLength > m.overlap && K > 1) {
      var hop = m.segmentLength - m.overlap;
      for (var k = 1; k < K; k++) m.seams.push(m.overlap + k * hop);
      m.hop = hop; m.K = K;
    }
    return m;
  }

  var motions = payload.motions.map(prepare);
  var maxFrames = payload.frames, ref = motions[0];
  motions.forEach(function (m) { if (m.frames > ref.frames) ref = m; });
  var maxDuration = Math.max.apply(null, motions.map(function (m) { return m.duration; }));

  var state = { time: 0, playing: true, speed: 1, last: null };
  var cam = { az: motions[0].facing + DEFAULT.azOffset, el: DEFAULT.el, dist: DEFAULT.dist, follow: true };
  var initialAz = cam.az;

  function frameOf(m) { return Math.min(m.frames - 1, Math.max(0, Math.floor(state.time * m.fps + 1e-6))); }
  function segmentOf(m, f) { return m.K ? Math.min(Math.floor(Math.max(f - m.overlap, 0) / m.hop), m.K - 1) : -1; }

  /* ------------------------------------------------------------------ DOM */
  function el(tag, cls, text) {
    var e = document.createElement(tag);
    if (cls) e.className = cls;
    if (text !== undefined) e.textContent = text;
    return e;
  }
  function swatch(color, label) {
    var s = el("span"), b = el("span", "sw");
    b.style.background = color; s.appendChild(b); s.appendChild(document.createTextNode(label));
    return s;
  }
  var panelsEl = document.getElementById("panels"), panels = [];
  motions.forEach(function (m) {
    var root = el("section", "panel"), head = el("div", "head");
    head.appendChild(el("span", "title", m.title));
    if (m.subtitle) head.appendChild(el("span", "sub", m.subtitle));
    var facts = [m.frames + " frames", (m.duration).toFixed(1) + " s at " + m.fps + " fps"];
    if (m.K) facts.push(m.K + " segments");
    facts = facts.concat(m.notes);
    var info = el("span", "file", (m.file ? m.file + " \u00b7 " : "") + facts.join(" \u00b7 "));
    info.title = info.textContent;
    head.appendChild(info);
    var view = el("canvas", "view"), status = el("div", "status mono"), chart = el("canvas", "chart");
    var legend = el("div", "legend");
    if (m.frameWeights) {
      legend.appendChild(swatch("linear-gradient(90deg," + css(rampRgb(0, 0)) + "," + css(rampRgb(1, 0)) + ")",
        "mixing weight w per frame (0 source, 1 target)"));
    }
    if (m.segmentWeights) legend.appendChild(swatch("#f1f5f9", "segment's final-step weight"));
    if (m.probability) legend.appendChild(swatch("#facc15", m.probabilityLabel + " read by the classifier"));
    if (m.knownFrames) legend.appendChild(swatch("rgba(148,163,184,0.35)", "known frames (continued clip)"));
    legend.appendChild(swatch("#ff4d6d", "current frame"));
    root.appendChild(head); root.appendChild(view); root.appendChild(status);
    root.appendChild(chart); root.appendChild(legend);
    panelsEl.appendChild(root);
    var panel = { m: m, view: view, chart: chart, status: status, vctx: view.getContext("2d"),
                  cctx: chart.getContext("2d") };
    panels.push(panel);
    attachOrbit(view);
    attachSeek(chart);
  });

  var playBtn = document.getElementById("play"), scrub = document.getElementById("scrub");
  var clockEl = document.getElementById("clock"), speedSel = document.getElementById("speed");
  var followBox = document.getElementById("follow");
  scrub.max = String(maxFrames - 1);

  /* ------------------------------------------------------------------ interaction */
  function capture(canvas, e) {
    try { canvas.setPointerCapture(e.pointerId); } catch (error) { /* a synthetic or finished pointer */ }
  }
  function attachOrbit(canvas) {
    var drag = null;
    canvas.addEventListener("pointerdown", function (e) {
      drag = { x: e.clientX, y: e.clientY }; capture(canvas, e);
    });
    canvas.addEventListener("pointermove", function (e) {
      if (!drag) return;
      cam.az -= (e.clientX - drag.x) * 0.35;
      cam.el = clamp(cam.el + (e.clientY - drag.y) * 0.3, 1, 85);
      drag = { x: e.clientX, y: e.clientY };
      requestDraw();
    });
    function end() { drag = null; }
    canvas.addEventListener("pointerup", end);
    canvas.addEventListener("pointercancel", end);
    canvas.addEventListener("wheel", function (e) {
      e.preventDefault();
      cam.dist = clamp(cam.dist * Math.exp(e.deltaY * 0.0012), 1.2, 40);
      requestDraw();
    }, { passive: false });
    canvas.addEventListener("dblclick", function () {
      cam.az = initialAz; cam.el = DEFAULT.el; cam.dist = DEFAULT.dist; requestDraw();
    });
  }
  function attachSeek(canvas) {
    var down = false;
    function seek(e) {
      var r = canvas.getBoundingClientRect(), left = 40, right = 14;
      var x = clamp((e.clientX - r.left - left) / Math.max(1, r.width - left - right), 0, 1);
      setTime(x * maxDuration);
    }
    canvas.addEventListener("pointerdown", function (e) {
      down = true; capture(canvas, e); seek(e);
    });
    canvas.addEventListener("pointermove", function (e) { if (down) seek(e); });
    canvas.addEventListener("pointerup", function () { down = false; });
  }
  function setTime(t) {
    state.time = clamp(t, 0, Math.max(0, (maxFrames - 1) / ref.fps));
    requestDraw();
  }
  function setPlaying(p) {
    state.playing = p; state.last = null;
    playBtn.textContent = p ? "Pause" : "Play";
    if (p) requestDraw();
  }
  playBtn.addEventListener("click", function () { setPlaying(!state.playing); });
  scrub.addEventListener("input", function () { setPlaying(false); setTime(Number(scrub.value) / ref.fps); });
  speedSel.addEventListener("change", function () { state.speed = Number(speedSel.value); });
  followBox.addEventListener("change", function () { cam.follow = followBox.checked; requestDraw(); });
  document.getElementById("reset").addEventListener("click", function () {
    cam.az = initialAz; cam.el = DEFAULT.el; cam.dist = DEFAULT.dist; requestDraw();
  });
  document.addEventListener("keydown", function (e) {
    var tag = e.target && e.target.tagName;
    if (tag === "SELECT" || tag === "BUTTON" && e.key === " ") return;
    if (tag === "INPUT" && (e.key !== " " || e.target.type !== "range")) return;  /* the range steps itself */
    if (e.key === " ") { e.preventDefault(); setPlaying(!state.playing); }
    else if (e.key === "ArrowRight" || e.key === "ArrowLeft") {
      e.preventDefault(); setPlaying(false);
      var f = Math.round(state.time * ref.fps) + (e.key === "ArrowRight" ? 1 : -1);
      setTime(((f % maxFrames) + maxFrames) % maxFrames / ref.fps);
    } else if (e.key === "Home") { setTime(0); }
  });

  /* ------------------------------------------------------------------ 3D view */
  function sizeCanvas(c, cssHeight) {
    var dpr = window.devicePixelRatio || 1, w = Math.max(1, c.clientWidth);
    if (cssHeight) c.style.height = cssHeight + "px";
    var h = Math.max(1, cssHeight || c.clientHeight);
    if (c.width !== Math.round(w * dpr) || c.height !== Math.round(h * dpr)) {
      c.width = Math.round(w * dpr); c.height = Math.round(h * dpr);
    }
    return dpr;
  }

  function camera(m, f, W, H) {
    var tx, ty;
    if (cam.follow) { tx = m.cx[f]; ty = m.cy[f]; } else { tx = m.box[0]; ty = m.box[1]; }
    var tz = m.midZ, dist = cam.dist + (cam.follow ? 0 : m.box[2]);
    var az = cam.az * D2R, elv = cam.el * D2R;
    var eye = [tx + dist * Math.cos(elv) * Math.cos(az), ty + dist * Math.cos(elv) * Math.sin(az),
               tz + dist * Math.sin(elv)];
    var fw = [tx - eye[0], ty - eye[1], tz - eye[2]], n = Math.hypot(fw[0], fw[1], fw[2]);
    fw = [fw[0] / n, fw[1] / n, fw[2] / n];
    var r = [fw[1], -fw[0], 0], rn = Math.hypot(r[0], r[1]) || 1;
    r = [r[0] / rn, r[1] / rn, 0];
    var up = [r[1] * fw[2] - r[2] * fw[1], r[2] * fw[0] - r[0] * fw[2], r[0] * fw[1] - r[1] * fw[0]];
    var focal = (H / 2) / Math.tan(FOV / 2);
    return {
      target: [tx, ty, tz], eye: eye, focal: focal, W: W, H: H,
      toCam: function (x, y, z) {
        var dx = x - eye[0], dy = y - eye[1], dz = z - eye[2];
        return [dx * r[0] + dy * r[1] + dz * r[2], dx * up[0] + dy * up[1] + dz * up[2],
                dx * fw[0] + dy * fw[1] + dz * fw[2]];
      },
      proj: function (c) { return [W / 2 + focal * c[0] / c[2], H / 2 - focal * c[1] / c[2]]; }
    };
  }
  function clipSegment(a, b) {
    if (a[2] < NEAR && b[2] < NEAR) return null;
    function cut(p, q) {
      var s = (NEAR - p[2]) / (q[2] - p[2]);
      return [p[0] + (q[0] - p[0]) * s, p[1] + (q[1] - p[1]) * s, NEAR];
    }
    if (a[2] < NEAR) a = cut(a, b);
    else if (b[2] < NEAR) b = cut(b, a);
    return [a, b];
  }
  function clipPolygon(pts) {
    var out = [];
    for (var i = 0; i < pts.length; i++) {
      var a = pts[i], b = pts[(i + 1) % pts.length], ina = a[2] >= NEAR, inb = b[2] >= NEAR;
      if (ina) out.push(a);
      if (ina !== inb) {
        var s = (NEAR - a[2]) / (b[2] - a[2]);
        out.push([a[0] + (b[0] - a[0]) * s, a[1] + (b[1] - a[1]) * s, NEAR]);
      }
    }
    return out;
  }

  function drawView(p, f) {
    var m = p.m, c = p.vctx, W = p.view.width, H = p.view.height, dpr = p.dpr, J = m.J, P = m.P;
    var cm = camera(m, f, W, H), base = f * J * 3;
    /* sky */
    var sky = c.createLinearGradient(0, 0, 0, H);
    sky.addColorStop(0, "#1b2740"); sky.addColorStop(0.55, "#111a2c"); sky.addColorStop(1, "#0a101d");
    c.fillStyle = sky; c.fillRect(0, 0, W, H);
    /* ground: a square under the follow point, fading out */
    var gx = Math.round(cm.target[0] / GRID) * GRID, gy = Math.round(cm.target[1] / GRID) * GRID, R = GRID_HALF;
    var quad = clipPolygon([[gx - R, gy - R], [gx + R, gy - R], [gx + R, gy + R], [gx - R, gy + R]].map(function (q) {
      return cm.toCam(q[0], q[1], 0);
    }));
    if (quad.length > 2) {
      var centre = cm.toCam(cm.target[0], cm.target[1], 0), cc = centre[2] > NEAR ? cm.proj(centre) : [W / 2, H];
      var floor = c.createRadialGradient(cc[0], cc[1], 0, cc[0], cc[1], Math.max(W, H) * 0.6);
      floor.addColorStop(0, "rgba(58,74,104,0.85)"); floor.addColorStop(1, "rgba(20,28,46,0)");
      c.fillStyle = floor; c.beginPath();
      quad.forEach(function (q, i) { var s = cm.proj(q); if (i) c.lineTo(s[0], s[1]); else c.moveTo(s[0], s[1]); });
      c.closePath(); c.fill();
    }
    /* grid lines, in pieces whose opacity fades with the distance from the follow point */
    var buckets = [];
    for (var k = 0; k <= 8; k++) buckets.push([]);
    for (var line = -R; line <= R + 1e-9; line += GRID) {
      for (var s0 = -R; s0 < R - 1e-9; s0 += GRID) {
        for (var axis = 0; axis < 2; axis++) {
          var ax = axis ? gx + s0 : gx + line, ay = axis ? gy + line : gy + s0;
          var bx = axis ? ax + GRID : ax, by = axis ? ay : ay + GRID;
          var d = Math.hypot((ax + bx) / 2 - cm.target[0], (ay + by) / 2 - cm.target[1]) / R;
          var level = Math.round(8 * Math.pow(clamp(1 - d, 0, 1), 1.3));
          if (level > 0) buckets[level].push([ax, ay, bx, by]);
        }
      }
    }
    c.lineWidth = Math.max(1, dpr);
    buckets.forEach(function (list, level) {
      if (!list.length) return;
      c.strokeStyle = "rgba(148,170,210," + (0.55 * level / 8).toFixed(3) + ")";
      c.beginPath();
      list.forEach(function (g) {
        var seg = clipSegment(cm.toCam(g[0], g[1], 0), cm.toCam(g[2], g[3], 0));
        if (!seg) return;
        var a = cm.proj(seg[0]), b = cm.proj(seg[1]);
        c.moveTo(a[0], a[1]); c.lineTo(b[0], b[1]);
      });
      c.stroke();
    });
    /* root path over the last TRAIL_SECONDS */
    var t0 = Math.max(0, f - Math.round(TRAIL_SECONDS * m.fps));
    if (f > t0) {
      c.beginPath(); var started = false;
      for (var t = t0; t <= f; t++) {
        var q = cm.toCam(P[t * J * 3], P[t * J * 3 + 1], 0);
        if (q[2] < NEAR) { started = false; continue; }
        var sp = cm.proj(q);
        if (started) c.lineTo(sp[0], sp[1]); else { c.moveTo(sp[0], sp[1]); started = true; }
      }
      c.strokeStyle = "rgba(250,204,21,0.45)"; c.lineWidth = 2 * dpr; c.lineCap = "round"; c.stroke();
    }
    /* shadow: the joints projected onto the ground along the light */
    var shadow = [], camPts = [], caz = Math.cos(cam.az * D2R), saz = Math.sin(cam.az * D2R);
    var lx = -saz * LIGHT_RIGHT - caz * LIGHT_AWAY, ly = caz * LIGHT_RIGHT - saz * LIGHT_AWAY;
    for (var j = 0; j < J; j++) {
      var x = P[base + j * 3], y = P[base + j * 3 + 1], z = P[base + j * 3 + 2], h = Math.max(z, 0);
      shadow.push(cm.toCam(x + lx * h, y + ly * h, 0));
      camPts.push(cm.toCam(x, y, z));
    }
    var rootDepth = Math.max(NEAR, shadow[0][2]);
    c.strokeStyle = "rgba(0,0,0,0.42)"; c.lineCap = "round"; c.lineJoin = "round";
    c.lineWidth = Math.max(2 * dpr, cm.focal * 0.07 / rootDepth);
    c.beginPath();
    for (var b1 = 1; b1 < J; b1++) {
      var sh = clipSegment(shadow[m.parents[b1]], shadow[b1]);
      if (!sh) continue;
      var sa = cm.proj(sh[0]), sb = cm.proj(sh[1]);
      c.moveTo(sa[0], sa[1]); c.lineTo(sb[0], sb[1]);
    }
    c.stroke();
    if (m.head >= 0 && shadow[m.head][2] > NEAR) {
      var hs = cm.proj(shadow[m.head]);
      c.fillStyle = "rgba(0,0,0,0.42)"; c.beginPath();
      c.ellipse(hs[0], hs[1], cm.focal * 0.1 / shadow[m.head][2], cm.focal * 0.05 / shadow[m.head][2], 0, 0, 7);
      c.fill();
    }
    /* bones, far to near, coloured by the frame's weight */
    var w = m.frameWeights ? m.frameWeights[f] : NaN, plain = [150, 165, 190];  /* plain: no weights to show */
    var leftRgb = m.frameWeights ? rampRgb(w, 0) : plain, centreRgb = leftRgb;
    var rightRgb = leftRgb.map(function (v) { return Math.round(v + (255 - v) * RIGHT_LIGHTEN); });
    var items = [];
    for (var b2 = 1; b2 < J; b2++) {
      var pa = camPts[m.parents[b2]], pb = camPts[b2];
      items.push({ kind: 0, j: b2, depth: (pa[2] + pb[2]) / 2 });
    }
    if (m.head >= 0) items.push({ kind: 1, j: m.head, depth: camPts[m.head][2] });
    items.sort(function (a, b) { return b.depth - a.depth; });
    items.forEach(function (it) {
      var col = m.side[it.j] === "r" ? rightRgb : m.side[it.j] === "l" ? leftRgb : centreRgb;
      if (it.kind === 1) {
        var hc = camPts[it.j], nk = m.neck >= 0 ? camPts[m.neck] : hc;
        var dx = hc[0] - nk[0], dy = hc[1] - nk[1], dz = hc[2] - nk[2], dn = Math.hypot(dx, dy, dz) || 1;
        var centre3 = [hc[0] + dx / dn * 0.07, hc[1] + dy / dn * 0.07, hc[2] + dz / dn * 0.07];
        if (centre3[2] < NEAR) return;
        var sc = cm.proj(centre3), rad = cm.focal * 0.105 / centre3[2];
        c.beginPath(); c.arc(sc[0], sc[1], rad, 0, 7);
        c.fillStyle = css(col); c.fill();
        c.lineWidth = Math.max(1, 1.5 * dpr); c.strokeStyle = "rgba(8,12,22,0.85)"; c.stroke();
        return;
      }
      var seg = clipSegment(camPts[m.parents[it.j]], camPts[it.j]);
      if (!seg) return;
      var a = cm.proj(seg[0]), bb = cm.proj(seg[1]);
      var width = Math.max(2 * dpr, cm.focal * 0.05 / it.depth);
      c.lineCap = "round";
      c.strokeStyle = "rgba(8,12,22,0.9)"; c.lineWidth = width + 2.5 * dpr;
      c.beginPath(); c.moveTo(a[0], a[1]); c.lineTo(bb[0], bb[1]); c.stroke();
      c.strokeStyle = css(col); c.lineWidth = width;
      c.beginPath(); c.moveTo(a[0], a[1]); c.lineTo(bb[0], bb[1]); c.stroke();
    });
    /* joints */
    c.fillStyle = "rgba(241,245,249,0.9)";
    for (var j2 = 0; j2 < J; j2++) {
      if (j2 === m.head || camPts[j2][2] < NEAR) continue;
      var jp = cm.proj(camPts[j2]);
      c.beginPath(); c.arc(jp[0], jp[1], Math.max(1.2 * dpr, cm.focal * 0.014 / camPts[j2][2]), 0, 7); c.fill();
    }
    /* corner caption: time and weight */
    c.font = Math.round(12 * dpr) + "px DejaVu Sans Mono, monospace";
    c.fillStyle = "rgba(229,233,240,0.85)"; c.textBaseline = "top";
    var ended = Math.floor(state.time * m.fps + 1e-6) > m.frames - 1;
    c.fillText((f / m.fps).toFixed(2) + " s" + (m.frameWeights ? "   w = " + w.toFixed(2) : "") +
               (ended ? "   (ended: last frame)" : ""), 10 * dpr, 8 * dpr);
  }

  /* ------------------------------------------------------------------ strip chart */
  function niceStep(span, count) {
    var raw = span / count, steps = [0.1, 0.2, 0.5, 1, 2, 5, 10, 15, 30, 60, 120, 300];
    for (var i = 0; i < steps.length; i++) if (steps[i] >= raw) return steps[i];
    return steps[steps.length - 1];
  }
  function drawChart(p, f) {
    var m = p.m, c = p.cctx, W = p.chart.width, H = p.chart.height, dpr = p.dpr;
    var L = 40 * dpr, Rm = 14 * dpr, Tp = 8 * dpr, B = 18 * dpr, pw = W - L - Rm, ph = H - Tp - B;
    function X(frame) { return L + (frame / m.fps) / maxDuration * pw; }
    function Y(v) { return Tp + (1 - v) * ph; }
    c.fillStyle = "#0f1729"; c.fillRect(0, 0, W, H);
    c.font = Math.round(10.5 * dpr) + "px DejaVu Sans, sans-serif"; c.textBaseline = "middle";
    c.lineWidth = Math.max(1, dpr);
    [0, 0.5, 1].forEach(function (v) {
      c.strokeStyle = v === 0.5 ? "rgba(148,163,184,0.18)" : "rgba(148,163,184,0.35)";
      c.beginPath(); c.moveTo(L, Y(v)); c.lineTo(L + pw, Y(v)); c.stroke();
      c.fillStyle = "#93a1b8"; c.textAlign = "right"; c.fillText(String(v), L - 6 * dpr, Y(v));
    });
    var step = niceStep(maxDuration, Math.max(2, pw / (70 * dpr)));
    c.textAlign = "center"; c.textBaseline = "top"; c.fillStyle = "#93a1b8";
    for (var s = 0; s <= maxDuration + 1e-9; s += step) {
      var xs = L + s / maxDuration * pw;
      c.strokeStyle = "rgba(148,163,184,0.35)"; c.beginPath(); c.moveTo(xs, Tp + ph); c.lineTo(xs, Tp + ph + 4 * dpr);
      c.stroke();
      var label = (step < 1 ? s.toFixed(1) : String(Math.round(s))) + " s", tw = c.measureText(label).width;
      c.fillText(label, Math.min(xs, W - tw / 2 - 2 * dpr), Tp + ph + 5 * dpr);
    }
    if (m.duration < maxDuration - 1e-9) {
      c.fillStyle = "rgba(148,163,184,0.08)"; c.fillRect(X(m.frames), Tp, L + pw - X(m.frames), ph);
      c.fillStyle = "#93a1b8"; c.textAlign = "left"; c.textBaseline = "middle";
      c.fillText("past its end: holds the last frame", X(m.frames) + 6 * dpr, Tp + ph * 0.5);
    }
    if (m.knownFrames) {
      c.fillStyle = "rgba(148,163,184,0.16)"; c.fillRect(L, Tp, X(m.knownFrames) - L, ph);
    }
    c.strokeStyle = "rgba(148,163,184,0.22)";
    var seamGap = m.hop ? pw * m.hop / m.fps / maxDuration : 0;
    m.seams.forEach(function (sf) {
      if (sf >= m.frames || seamGap < 14 * dpr) return;
      c.beginPath(); c.moveTo(X(sf), Tp); c.lineTo(X(sf), Tp + ph); c.stroke();
    });
    if (m.frameWeights) {
      var fill = c.createLinearGradient(0, Y(0), 0, Y(1));
      fill.addColorStop(0, css(rampRgb(0, 0), 0.55)); fill.addColorStop(0.5, css(rampRgb(0.5, 0), 0.55));
      fill.addColorStop(1, css(rampRgb(1, 0), 0.55));
      c.beginPath(); c.moveTo(X(0), Y(0));
      for (var t = 0; t < m.frames; t++) {
        c.lineTo(X(t), Y(m.frameWeights[t])); c.lineTo(X(t + 1), Y(m.frameWeights[t]));
      }
      c.lineTo(X(m.frames), Y(0)); c.closePath(); c.fillStyle = fill; c.fill();
      c.beginPath();
      for (var t2 = 0; t2 < m.frames; t2++) {
        var yy = Y(m.frameWeights[t2]);
        if (t2) c.lineTo(X(t2), yy); else c.moveTo(X(t2), yy);
        c.lineTo(X(t2 + 1), yy);
      }
      c.strokeStyle = "rgba(226,232,240,0.75)"; c.lineWidth = 1.3 * dpr; c.stroke();
    }
    if (m.segmentWeights && m.K) {
      c.fillStyle = "#f1f5f9"; c.strokeStyle = "#0f1729"; c.lineWidth = dpr;
      var r = Math.max(1.5 * dpr, Math.min(3.5 * dpr, pw / m.frames * m.hop / 5));
      m.segmentWeights.forEach(function (v, k) {
        var a = k === 0 ? 0 : m.overlap + k * m.hop, b = k === m.K - 1 ? m.frames : m.overlap + (k + 1) * m.hop;
        c.beginPath(); c.arc(X((a + Math.min(b, m.frames)) / 2), Y(v), r, 0, 7); c.fill(); c.stroke();
      });
    }
    if (m.probability) {
      c.beginPath();
      for (var t3 = 0; t3 < m.frames; t3++) {
        if (t3) c.lineTo(X(t3 + 0.5), Y(m.probability[t3])); else c.moveTo(X(t3 + 0.5), Y(m.probability[t3]));
      }
      c.strokeStyle = "#facc15"; c.lineWidth = 1.6 * dpr; c.setLineDash([5 * dpr, 3 * dpr]); c.stroke();
      c.setLineDash([]);
    }
    var xc = L + clamp(state.time / maxDuration, 0, 1) * pw;
    c.strokeStyle = "#ff4d6d"; c.lineWidth = 2 * dpr;
    c.beginPath(); c.moveTo(xc, Tp - 2 * dpr); c.lineTo(xc, Tp + ph); c.stroke();
    c.fillStyle = "#ff4d6d"; c.beginPath();
    c.moveTo(xc - 5 * dpr, Tp - 6 * dpr); c.lineTo(xc + 5 * dpr, Tp - 6 * dpr); c.lineTo(xc, Tp); c.fill();
  }

  function statusText(m, f) {
    var parts = ["frame " + String(f + 1).padStart(String(m.frames).length) + " / " + m.frames];
    var seg = segmentOf(m, f);
    if (seg >= 0) parts.push("segment " + (seg + 1) + " / " + m.K);
    if (m.frameWeights) parts.push("w = " + m.frameWeights[f].toFixed(3));
    if (m.probability) parts.push(m.probabilityLabel + " = " + m.probability[f].toFixed(2));
    if (m.reads) parts.push("classifier reads " + m.reads.classes[m.reads.index[f]] + " (" +
                            m.reads.confidence[f].toFixed(2) + ")");
    if (f < m.knownFrames) parts.push("known frame");
    return parts.join("  \u00b7  ");
  }

  /* ------------------------------------------------------------------ loop */
  var drawQueued = false;
  function layout() {
    var h = Math.round(clamp(window.innerHeight * 0.5, 240, 620));
    panels.forEach(function (p) { p.dpr = sizeCanvas(p.view, h); sizeCanvas(p.chart, 0); });
  }
  function render() {
    panels.forEach(function (p) {
      var f = frameOf(p.m);
      drawView(p, f); drawChart(p, f);
      p.status.textContent = statusText(p.m, f);
    });
    var rf = Math.min(maxFrames - 1, Math.floor(state.time * ref.fps + 1e-6));
    scrub.value = String(rf);
    clockEl.textContent = "frame " + String(rf + 1).padStart(String(maxFrames).length) + " / " + maxFrames + "   " +
      (rf / ref.fps).toFixed(2).padStart(6) + " s / " + maxDuration.toFixed(2) + " s";
  }
  function tick(now) {
    drawQueued = false;
    if (state.playing) {
      if (state.last !== null) {
        state.time += Math.min(0.25, (now - state.last) / 1000) * state.speed;
        if (state.time >= maxFrames / ref.fps) state.time = state.time % (maxFrames / ref.fps);
      }
      state.last = now;
    }
    render();
    if (state.playing) requestDraw();
  }
  function requestDraw() {  /* playing: on the next animation frame; paused: now (scrubbing, orbiting) */
    if (!state.playing) render();
    else if (!drawQueued) { drawQueued = true; requestAnimationFrame(tick); }
  }
  window.addEventListener("resize", function () { layout(); render(); });
  /* view.html#t=12.5 starts at 12.5 s; #t=12.5&pause starts paused there */
  var hash = {};
  location.hash.replace(/^#/, "").split("&").forEach(function (kv) {
    var i = kv.indexOf("="); if (kv) hash[i < 0 ? kv : kv.slice(0, i)] = i < 0 ? "" : kv.slice(i + 1);
  });
  if (isFinite(parseFloat(hash.t))) setTime(parseFloat(hash.t));
  if ("pause" in hash) setPlaying(false);
  layout();
  render();
  document.body.setAttribute("data-frames", String(maxFrames));
  document.body.setAttribute("data-motions", String(motions.length));
  /* milliseconds since navigation start (parsing included), and in this script (decoding + first drawing) */
  document.body.setAttribute("data-load-ms", performance.now().toFixed(1));
  document.body.setAttribute("data-script-ms", (performance.now() - startMs).toFixed(1));
  requestDraw();
})();
