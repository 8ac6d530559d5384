// The live page: one EventSource on /v1/events (events road, solve, positions; docs/service.md).
// Plain JavaScript and SVG, no build step, nothing fetched from outside this service.
"use strict";

const SVG = "http://www.w3.org/2000/svg";
const state = { road: null, solve: null, positions: null, trace: new Map(), solves: 0 };

// ---- small helpers ----------------------------------------------------------------------------

function el(name, attrs, parent) {
  const e = document.createElementNS(SVG, name);
  for (const [k, v] of Object.entries(attrs || {})) e.setAttribute(k, v);
  if (parent) parent.appendChild(e);
  return e;
}

function text(parent, x, y, s, attrs) {
  const t = el("text", Object.assign({ x: x, y: y }, attrs || {}), parent);
  t.textContent = s;
  return t;
}

function clear(node) {
  while (node.firstChild) node.removeChild(node.firstChild);
}

function fmt(x, digits) {
  if (x === null || x === undefined || !isFinite(x)) return "-";
  const d = digits || 3;
  if (x !== 0 && Math.abs(x) < 1e-3) return x.toExponential(1);
  return Number(x.toPrecision(d)).toString();
}

function duration(s) {
  if (s === null || !isFinite(s)) return "-";
  s = Math.max(0, Math.round(s));
  if (s < 60) return s + " s";
  const m = Math.floor(s / 60);
  if (m < 60) return m + " min " + (s % 60) + " s";
  return Math.floor(m / 60) + " h " + (m % 60) + " min";
}

function mix(a, b, u) {
  const pa = [1, 3, 5].map((i) => parseInt(a.slice(i, i + 2), 16));
  const pb = [1, 3, 5].map((i) => parseInt(b.slice(i, i + 2), 16));
  const c = pa.map((x, i) => Math.round(x + (pb[i] - x) * u));
  return "rgb(" + c.join(",") + ")";
}

function ramp(stops, u) {
  u = Math.min(1, Math.max(0, u));
  for (let i = 1; i < stops.length; i++) {
    if (u <= stops[i][0]) {
      const [u0, c0] = stops[i - 1];
      const [u1, c1] = stops[i];
      return mix(c0, c1, (u - u0) / (u1 - u0 || 1));
    }
  }
  return stops[stops.length - 1][1];
}

// score colour: teal well below the threshold, yellow at it, red at twice it and above
const SCORE_STOPS = [[0, "#1b8a7a"], [0.3, "#7fb77e"], [0.5, "#e9c46a"], [0.75, "#ef8a3c"],
  [1, "#b3122d"]];
function scoreColour(score, threshold) {
  if (score === null || score === undefined) return "#9aa3ad";
  const u = threshold > 0 ? score / (2 * threshold) : (score > 0 ? 1 : 0);
  return ramp(SCORE_STOPS, u);
}

// R_0: light at zero, dark teal for the most rewarding state, brown below zero
const R0_UP = [[0, "#f3f5f7"], [0.4, "#8cc7b8"], [1, "#0f5f6e"]];
const R0_DOWN = [[0, "#f3f5f7"], [1, "#9a4a26"]];
function r0Colour(v, lo, hi) {
  if (v === null) return "#e5e7eb";
  if (v >= 0) return ramp(R0_UP, hi > 0 ? v / hi : 0);
  return ramp(R0_DOWN, lo < 0 ? v / lo : 0);
}

function binText(bin, unit, withUnit) {
  const [lo, hi] = bin;
  const u = withUnit ? " " + unit : "";
  const n = (x) => String(x).replace("-", "\u2212");
  if (lo === null) return "< " + n(hi) + u;
  if (hi === null) return "\u2265 " + n(lo) + u;
  return n(lo) + " to " + n(hi) + u;
}

function niceStep(span, count) {
  const raw = span / Math.max(1, count);
  const p = Math.pow(10, Math.floor(Math.log10(raw)));
  for (const m of [1, 2, 5, 10]) if (m * p >= raw) return m * p;
  return 10 * p;
}

// ---- the road ---------------------------------------------------------------------------------

function roadBounds() {
  const pts = [];
  if (state.road && state.road.lanes.length) {
    for (const lane of state.road.lanes) for (const p of lane.points) pts.push(p);
  } else {
    for (const p of state.trace.values()) pts.push(p);
  }
  if (!pts.length) return null;
  let [x0, y0, x1, y1] = [Infinity, Infinity, -Infinity, -Infinity];
  for (const [x, y] of pts) {
    x0 = Math.min(x0, x); x1 = Math.max(x1, x); y0 = Math.min(y0, y); y1 = Math.max(y1, y);
  }
  const pad = Math.max(20, 0.04 * Math.max(x1 - x0, y1 - y0));
  return { x0: x0 - pad, y0: y0 - pad, x1: x1 + pad, y1: y1 + pad };
}

function xy(row, f) {
  // a vehicle's point in the plane: x, y when sent; else along the road by pos, lanes 3.5 m apart
  const x = row[f.x], y = row[f.y];
  if (x !== null && y !== null) return [x, y];
  if (row[f.pos] !== null) return [row[f.pos], row[f.lane] * 3.5];
  return null;
}

function drawRoad() {
  const svg = document.getElementById("road");
  clear(svg);
  const pos = state.positions;
  const f = pos ? Object.fromEntries(pos.fields.map((k, i) => [k, i])) : null;
  if (pos && !(state.road && state.road.lanes.length)) {
    for (const row of pos.agents) {  // no road geometry: remember where vehicles have been
      const p = xy(row, f);
      if (p) state.trace.set(Math.round(p[0] / 4) + ":" + Math.round(p[1] / 4), p);
    }
    if (state.trace.size > 20000) state.trace.clear();
  }
  const b = roadBounds();
  if (!b) {
    text(el("g", {}, svg), 10, 20, "waiting for positions (observations with x, y or pos)",
      { "font-size": 12, fill: "#6b7280" });
    svg.setAttribute("viewBox", "0 0 400 40");
    return;
  }
  // the view box takes the drawing's aspect ratio, so that one unit is px metres everywhere
  // and sizes below are in screen pixels whatever the road's shape
  const cw = svg.clientWidth || 800, chh = svg.clientHeight || 500;
  let w = b.x1 - b.x0, h = b.y1 - b.y0;
  const px = Math.max(w / cw, h / chh);  // metres per screen pixel
  const cx = (b.x0 + b.x1) / 2, cy = (b.y0 + b.y1) / 2;
  w = cw * px; h = chh * px;
  const x0 = cx - w / 2, y0 = cy - h / 2, y1 = cy + h / 2;
  // SUMO's y points up, the screen's down: draw at (x, -y)
  svg.setAttribute("viewBox", [x0, -y1, w, h].join(" "));
  const lanes = el("g", { "data-testid": "road-lanes" }, svg);
  if (state.road && state.road.lanes.length) {
    for (const lane of state.road.lanes) {
      el("polyline", {
        points: lane.points.map(([x, y]) => x + "," + -y).join(" "),
        fill: "none", stroke: "#c9ced6",
        "stroke-width": Math.max(1.2 * px, lane.width - Math.min(0.35, 0.3 * px)),
        "stroke-linejoin": "round",
      }, lanes);
    }
  } else {
    const d = [...state.trace.values()].map(([x, y]) => "M" + x + " " + -y + "h0").join("");
    el("path", { d: d, stroke: "#c9ced6", "stroke-width": Math.max(6, 8 * px),
      "stroke-linecap": "round" }, lanes);
  }
  // scale bar, bottom left, about a fifth of the width
  const bar = niceStep(w / 5, 1);
  const sx = x0 + 16 * px, sy = -y0 - 14 * px;
  const sb = el("g", { "data-testid": "scale-bar" }, svg);
  el("line", { x1: sx, y1: sy, x2: sx + bar, y2: sy, stroke: "#1f2933",
    "stroke-width": 2 * px }, sb);
  text(sb, sx, sy - 5 * px, bar >= 1000 ? bar / 1000 + " km" : bar + " m",
    { "font-size": 12 * px, fill: "#1f2933" });
  if (!pos) return;
  const thr = state.solve && state.solve.result ? state.solve.result.threshold : null;
  const cars = el("g", { "data-testid": "vehicles" }, svg);
  const labels = el("g", {}, svg);
  const r = 4 * px;
  let flagged = 0;
  // names only for the highest scores: more labels would hide the road
  const named = new Set(pos.agents.filter((row) => row[f.flagged])
    .sort((a, b) => (b[f.score] || 0) - (a[f.score] || 0))
    .slice(0, 10).map((row) => row[f.agent_id]));
  for (const row of pos.agents) {
    const p = xy(row, f);
    if (!p) continue;
    const id = row[f.agent_id], score = row[f.score], isFlagged = row[f.flagged];
    const c = el("circle", {
      cx: p[0], cy: -p[1], r: r, fill: scoreColour(score, thr), stroke: "#ffffff",
      "stroke-width": r / 4, "data-testid": "vehicle", "data-agent-id": id,
      "data-flagged": String(!!isFlagged),
    }, cars);
    el("title", {}, c).textContent = id + ": score " + fmt(score) + ", " +
      fmt(row[f.speed]) + " m/s, lane " + row[f.lane];
    if (isFlagged) {
      flagged++;
      el("circle", { cx: p[0], cy: -p[1], r: 2.3 * r, fill: "none", stroke: "#c0262d",
        "stroke-width": r / 2, "data-testid": "vehicle-flag" }, labels);
      if (named.has(id)) {
        text(labels, p[0] + 2.6 * r, -p[1] + r, id, { "font-size": 11 * px, fill: "#c0262d",
          "font-weight": 600 });
      }
    }
  }
  const lanesN = state.road ? new Set(state.road.lanes.map((l) => l.index)).size : 0;
  document.getElementById("road-scale").textContent = pos.agents.length + " vehicles, " +
    flagged + " flagged (the 10 highest named)" + (lanesN ? "; " + lanesN + " lanes" : "") +
    "; simulation time " + fmt(pos.t, 6) + " s";
}

function drawLegend() {
  const svg = document.getElementById("score-legend");
  clear(svg);
  const defs = el("defs", {}, svg);
  const g = el("linearGradient", { id: "score-grad" }, defs);
  for (const [u, c] of SCORE_STOPS) el("stop", { offset: u, "stop-color": c }, g);
  el("rect", { x: 10, y: 4, width: 240, height: 10, fill: "url(#score-grad)", rx: 2 }, svg);
  el("line", { x1: 130, y1: 1, x2: 130, y2: 17, stroke: "#1f2933", "stroke-width": 1.5 }, svg);
  text(svg, 10, 29, "score 0", { class: "axis" });
  text(svg, 130, 29, "threshold", { class: "axis", "text-anchor": "middle" });
  text(svg, 250, 29, "2\u00d7", { class: "axis", "text-anchor": "end" });
}

// ---- R_0 heatmap ------------------------------------------------------------------------------

function drawHeatmap() {
  const svg = document.getElementById("heatmap");
  clear(svg);
  const s = state.solve;
  if (!s || !s.result) return;
  const [sp, dv, gap] = s.grid.axes;
  const [nv, nd, ng] = s.grid.shape;
  const r0 = s.result.r0, states = s.result.states;
  const finite = r0.filter((x) => x !== null);
  const lo = Math.min(...finite), hi = Math.max(...finite);
  const W = 720, H = 250, left = 92, top = 22, gapX = 26, bottom = 44;
  svg.setAttribute("viewBox", "0 0 " + W + " " + H);
  const pw = (W - left - 10 - gapX * (nv - 1)) / nv, cw = pw / nd, ch = (H - top - bottom) / ng;
  text(svg, 12, top + (H - top - bottom) / 2, gap.name + " [" + gap.unit + "]",
    { class: "axis", transform: "rotate(-90 12 " + (top + (H - top - bottom) / 2) + ")",
      "text-anchor": "middle" });
  for (let iv = 0; iv < nv; iv++) {
    const x0 = left + iv * (pw + gapX);
    // states without a speed cut have one speed bin, open at both ends
    const open = sp.bins[iv][0] === null && sp.bins[iv][1] === null;
    text(svg, x0 + pw / 2, 14, open ? "every " + sp.name : sp.name + " " +
      binText(sp.bins[iv], sp.unit, true),
      { "text-anchor": "middle", "font-size": 12, "font-weight": 600 });
    for (let id = 0; id < nd; id++) {
      for (let ig = 0; ig < ng; ig++) {
        const k = (iv * nd + id) * ng + ig;
        const v = r0[k];
        const dark = v !== null && (v >= 0 ? hi > 0 && v / hi > 0.55 : lo < 0 && v / lo > 0.55);
        const x = x0 + id * cw, y = top + (ng - 1 - ig) * ch;  // large gaps on top
        const fill = r0Colour(v, Math.min(0, lo), Math.max(0, hi));
        const cell = el("rect", { x: x, y: y, width: cw - 1.5, height: ch - 1.5, fill: fill,
          "data-testid": "heatmap-cell", "data-state": states[k], rx: 2 }, svg);
        el("title", {}, cell).textContent = states[k] + ": R_0 = " + fmt(v, 4);
        text(svg, x + cw / 2, y + ch / 2 + 4, fmt(v, 2), { "text-anchor": "middle",
          class: "cell-value", fill: dark ? "#ffffff" : "#1f2933" });
      }
    }
    for (let id = 0; id < nd; id++) {
      text(svg, x0 + (id + 0.5) * cw, H - bottom + 14, binText(dv.bins[id], dv.unit, false),
        { class: "axis", "text-anchor": "middle" });
    }
    if (iv === 0) {
      for (let ig = 0; ig < ng; ig++) {
        text(svg, left - 6, top + (ng - 1 - ig + 0.5) * ch + 4,
          binText(gap.bins[ig], gap.unit, false), { class: "axis", "text-anchor": "end" });
      }
    }
  }
  text(svg, left + (W - left) / 2, H - 8, dv.name + " [" + dv.unit + "]   (no leader: " +
    s.grid.no_leader + ")", { class: "axis", "text-anchor": "middle" });
}

// ---- score distribution -----------------------------------------------------------------------

function drawHistogram() {
  const svg = document.getElementById("histogram");
  clear(svg);
  const s = state.solve;
  if (!s || !s.result) return;
  const thr = s.result.threshold;
  const scores = s.result.agents.map((a) => a.score).filter((x) => x !== null);
  document.getElementById("metric").textContent = "averaged " + s.result.metric +
    " of " + scores.length + " agents; line: the threshold";
  const W = 360, H = 220, L = 40, R = 10, T = 12, B = 34;
  svg.setAttribute("viewBox", "0 0 " + W + " " + H);
  const xmax = Math.max(thr * 1.6, ...scores, 1e-9) * 1.02;
  const nb = 24, counts = new Array(nb).fill(0);
  for (const x of scores) counts[Math.min(nb - 1, Math.floor((x / xmax) * nb))]++;
  const cmax = Math.max(1, ...counts);
  const X = (x) => L + (x / xmax) * (W - L - R), Y = (c) => H - B - (c / cmax) * (H - B - T);
  for (let i = 0; i < nb; i++) {
    if (!counts[i]) continue;
    const mid = ((i + 0.5) / nb) * xmax;
    el("rect", { x: X((i / nb) * xmax) + 0.5, y: Y(counts[i]), width: (W - L - R) / nb - 1,
      height: H - B - Y(counts[i]), fill: scoreColour(mid, thr), "data-testid": "histogram-bar",
      "data-count": counts[i] }, svg);
  }
  el("line", { x1: L, y1: H - B, x2: W - R, y2: H - B, stroke: "#9aa3ad" }, svg);
  const step = niceStep(xmax, 4);
  for (let v = 0; v <= xmax + 1e-12; v += step) {
    text(svg, X(v), H - B + 14, fmt(v, 2), { class: "axis", "text-anchor": "middle" });
  }
  text(svg, L + (W - L - R) / 2, H - 4, "score", { class: "axis", "text-anchor": "middle" });
  const cstep = Math.max(1, niceStep(cmax, 4));
  for (let c = 0; c <= cmax; c += cstep) {
    text(svg, L - 6, Y(c) + 4, String(c), { class: "axis", "text-anchor": "end" });
  }
  el("line", { x1: X(thr), y1: T - 4, x2: X(thr), y2: H - B, stroke: "#c0262d",
    "stroke-width": 2, "stroke-dasharray": "5 3", "data-testid": "threshold-line",
    "data-threshold": thr }, svg);
  text(svg, X(thr) + 4, T + 6, "threshold " + fmt(thr), { "font-size": 11, fill: "#c0262d" });
}

// ---- the flagged list -------------------------------------------------------------------------

function sparkline(history, thr) {
  const W = 130, H = 36;
  const svg = el("svg", { width: W, height: H, viewBox: "0 0 " + W + " " + H,
    class: "fl-spark", "data-testid": "sparkline" });
  const ys = history.map((h) => h[1]).filter((x) => x !== null);
  if (!ys.length) return svg;
  const ymax = Math.max(thr * 1.3, ...ys), n = history.length;
  const X = (i) => 3 + (n > 1 ? (i / (n - 1)) * (W - 6) : (W - 6) / 2);
  const Y = (v) => H - 3 - (v / ymax) * (H - 6);
  el("line", { x1: 0, x2: W, y1: Y(thr), y2: Y(thr), stroke: "#c0262d", "stroke-width": 1,
    "stroke-dasharray": "3 2" }, svg);
  el("polyline", { points: history.map((h, i) => X(i) + "," + Y(h[1] || 0)).join(" "),
    fill: "none", stroke: "#374151", "stroke-width": 1.6 }, svg);
  el("circle", { cx: X(n - 1), cy: Y(history[n - 1][1] || 0), r: 2.6, fill: "#c0262d" }, svg);
  return svg;
}

function drawFlagged() {
  const list = document.getElementById("flagged-list");
  clear(list);
  const s = state.solve;
  const res = s && s.result;
  const flagged = res ? res.agents.filter((a) => a.flagged) : [];
  document.getElementById("flagged-empty").hidden = !res || flagged.length > 0;
  const now = res ? res.window.end : null;
  for (const a of flagged) {
    const li = document.createElement("li");
    li.setAttribute("data-testid", "flagged-item");
    li.setAttribute("data-agent-id", a.agent_id);
    const head = document.createElement("div");
    head.className = "fl-head";
    head.innerHTML = '<span class="id"></span> <span class="fl-meta"></span>';
    head.querySelector(".id").textContent = a.agent_id;
    head.querySelector(".fl-meta").textContent = "score " + fmt(a.score) + " (" +
      fmt(a.score / res.threshold, 2) + "\u00d7 threshold)";
    const meta = document.createElement("div");
    meta.className = "fl-meta";
    meta.setAttribute("data-testid", "flagged-since");
    const since = a.flagged_since === null || now === null ? null : now - a.flagged_since;
    meta.textContent = "flagged for " + duration(since) + " of simulated time; " +
      a.samples + " samples in the window";
    li.appendChild(head);
    li.appendChild(sparkline(a.history, res.threshold));
    li.appendChild(meta);
    const why = document.createElement("div");
    why.className = "fl-why";
    why.setAttribute("data-testid", "explanation");
    const ex = a.explanation;
    if (ex && (ex.summary || (ex.states && ex.states.length))) {
      if (ex.summary) {
        const p = document.createElement("div");
        p.className = "summary";
        p.textContent = ex.summary;
        why.appendChild(p);
      }
      const ul = document.createElement("ul");
      // the chi-square score names the shares that add to it; the others name states
      const items = ex.shares ? ex.shares.filter((e) => e.contribution > 0).slice(0, 3) : ex.states;
      for (const st of items || []) {
        if (!st.text) continue;
        const item = document.createElement("li");
        item.setAttribute("data-testid", "explanation-state");
        item.textContent = st.text;
        ul.appendChild(item);
      }
      if (ul.childNodes.length) why.appendChild(ul);
    } else {
      why.className += " hint";
      why.textContent = "no explanation in this answer";
    }
    li.appendChild(why);
    list.appendChild(li);
  }
}

// ---- the solve timeline -----------------------------------------------------------------------

function drawTimeline() {
  const svg = document.getElementById("timeline");
  clear(svg);
  const s = state.solve;
  if (!s) return;
  const items = s.timeline.slice(-60);
  const W = 480, H = 220, L = 40, R = 10, T = 14, B = 34;
  svg.setAttribute("viewBox", "0 0 " + W + " " + H);
  const secs = items.map((e) => e.seconds || 0);
  const ymax = Math.max(0.1, ...secs) * 1.1;
  const n = Math.max(items.length, 10), bw = (W - L - R) / n;
  const Y = (v) => H - B - (v / ymax) * (H - B - T);
  items.forEach((e, i) => {
    const x = L + i * bw;
    const prev = i > 0 ? items[i - 1] : null;
    // a hole in the stream that the clock jumped over since the previous solve: a gap, not a
    // failure (a solve with no data right after it waits for the resumed traffic)
    const newGap = e.gap && (!prev || !prev.gap || prev.gap[1] !== e.gap[1]);
    const noData = e.status === "no_data";
    if (e.stale && !noData) {
      el("rect", { x: x, y: T, width: bw, height: H - B - T, fill: "#fbe3e4",
        "data-testid": "timeline-stale" }, svg);
    }
    if (newGap && prev) {
      const mark = el("g", { "data-testid": "timeline-gap" }, svg);
      el("line", { x1: x, y1: T, x2: x, y2: H - B, stroke: "#5b6570",
        "stroke-dasharray": "3 3" }, mark);
      text(mark, x + 2, T + 9, "gap " + duration(e.gap[1] - e.gap[0]), { class: "axis" });
      el("title", {}, mark).textContent = "no traffic from t = " + fmt(e.gap[0], 6) +
        " s to " + fmt(e.gap[1], 6) + " s: the window starts again with the new traffic";
    }
    const fill = noData ? "#9aa3ad" : e.status && e.status !== "optimal" ? "#c0262d" :
      (e.warm_start ? "#1b8a7a" : "#d07a16");
    const bar = el("rect", { x: x + 1, y: Y(e.seconds || 0), width: Math.max(1, bw - 2),
      height: H - B - Y(e.seconds || 0), fill: fill, "data-testid": "timeline-bar" }, svg);
    el("title", {}, bar).textContent = "solve " + e.n + ": " + e.status + ", " +
      fmt(e.seconds) + " s, " + (e.warm_start ? "warm" : "cold") + ", " + e.method +
      (e.solver ? "/" + e.solver : "") + ", " + e.agents + " agents" +
      (e.stale ? "; stale: " + e.reason : "");
  });
  el("line", { x1: L, y1: H - B, x2: W - R, y2: H - B, stroke: "#9aa3ad" }, svg);
  const step = niceStep(ymax, 4);
  for (let v = 0; v <= ymax; v += step) {
    text(svg, L - 6, Y(v) + 4, fmt(v, 2), { class: "axis", "text-anchor": "end" });
  }
  text(svg, L - 6, T - 3, "[s]", { class: "axis", "text-anchor": "end" });
  if (items.length) {
    text(svg, L, H - B + 14, "solve " + items[0].n, { class: "axis" });
    text(svg, W - R, H - B + 14, "solve " + items[items.length - 1].n,
      { class: "axis", "text-anchor": "end" });
  }
  const key = el("g", {}, svg);
  [["#1b8a7a", "warm start"], ["#d07a16", "cold start"], ["#c0262d", "failed / stale"],
    ["#9aa3ad", "no data"]]
    .forEach(([c, label], i) => {
      el("rect", { x: L + i * 108, y: H - 14, width: 10, height: 10, fill: c }, key);
      text(key, L + i * 108 + 14, H - 5, label, { class: "axis" });
    });
  const last = items[items.length - 1];
  const done = items.filter((e) => e.seconds !== null);
  const mean = done.reduce((a, e) => a + e.seconds, 0) / Math.max(1, done.length);
  document.getElementById("timeline-text").textContent = last ? "last: " + last.status + " in " +
    fmt(last.seconds) + " s (" + (last.warm_start ? "warm" : "cold") + ", " + last.method +
    (last.solver ? "/" + last.solver : "") + "), " + last.agents + " agents; mean " +
    fmt(mean) + " s over " + done.length + " solves" : "";
}

// ---- header and events ------------------------------------------------------------------------

function drawHeader() {
  const s = state.solve;
  if (!s) return;
  document.getElementById("solve-count").textContent = s.solves;
  document.body.setAttribute("data-solves", s.solves);
  document.body.setAttribute("data-solved-at", s.result ? s.result.solved_at : "");
  const stale = document.getElementById("stale");
  stale.hidden = !s.stale;
  stale.title = s.stale_reason || "";
  const res = s.result;
  if (!res) return;
  const w = res.window;
  document.getElementById("window").textContent = w.start === null ? "-" :
    fmt(w.start, 6) + "\u2013" + fmt(w.end, 6) + " s";
  document.getElementById("agents").textContent = w.agents;
  document.getElementById("flagged-count").textContent =
    res.agents.filter((a) => a.flagged).length;
  document.getElementById("threshold").textContent = fmt(res.threshold);
}

function onSolve(ev) {
  state.solve = JSON.parse(ev.data);
  drawHeader();
  drawHeatmap();
  drawHistogram();
  drawFlagged();
  drawTimeline();
  drawRoad();
}

function onPositions(ev) {
  state.positions = JSON.parse(ev.data);
  const n = Number(document.body.getAttribute("data-positions")) + 1;
  document.body.setAttribute("data-positions", n);
  drawRoad();
}

function onRoad(ev) {
  state.road = JSON.parse(ev.data);
  state.trace.clear();
  document.getElementById("road-hint").textContent = state.road.lanes.length ?
    "the embedded scenario's road to scale; vehicles coloured by score, flagged ones ringed" :
    "where the vehicles have been, to scale; coloured by score, flagged ones ringed";
  drawRoad();
}

function connect() {
  const es = new EventSource("/v1/events");
  const conn = document.getElementById("conn");
  let lost = null;  // the server ends a stream every minute: only a lasting loss is shown
  es.onopen = () => {
    clearTimeout(lost);
    conn.textContent = "live";
    conn.className = "badge on";
  };
  es.onerror = () => {
    clearTimeout(lost);
    lost = setTimeout(() => { conn.textContent = "reconnecting"; conn.className = "badge off"; },
      3000);
  };
  es.addEventListener("road", onRoad);
  es.addEventListener("solve", onSolve);
  es.addEventListener("positions", onPositions);
}

drawLegend();
drawRoad();
window.addEventListener("resize", drawRoad);
connect();
