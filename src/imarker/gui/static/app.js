// imarker live GUI: plain JS, no build step. Controls are generated from /api/schema
// (the configuration model); every edit is validated by the server, whose refusal reason is
// shown next to the control.
"use strict";

const $ = (sel) => document.querySelector(sel);
const el = (tag, attrs = {}, ...children) => {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === "class") e.className = v;
    else if (k in e && typeof v !== "string") e[k] = v;
    else e.setAttribute(k, v);
  }
  for (const c of children) e.append(c);
  return e;
};

// OpenCV 8-bit HSV: H = degrees / 2 in 0-179, S and V in 0-255 (cv2.cvtColor COLOR_BGR2HSV).
function rgbToOpenCvHsv(r, g, b) {
  const v = Math.max(r, g, b), mn = Math.min(r, g, b), d = v - mn;
  const s = v === 0 ? 0 : Math.round((255 * d) / v);
  let h = 0;
  if (d > 0) {
    if (v === r) h = (60 * (g - b)) / d;
    else if (v === g) h = 120 + (60 * (b - r)) / d;
    else h = 240 + (60 * (r - g)) / d;
    if (h < 0) h += 360;
  }
  return [Math.round(h / 2) % 180, s, v];
}
function openCvHsvToCss(h, s, v) {
  return `hsl(${h * 2}, ${Math.round((s / 255) * 100)}%, ${Math.round((v / 255) * 50)}%)`;
}
function hexToRgb(hex) {
  const n = parseInt(hex.slice(1), 16);
  return [(n >> 16) & 255, (n >> 8) & 255, n & 255];
}

const stats = { frames: 0, lastSeq: 0, latencies: [], displayed: [], fps: 0, lastMeta: null, imageSeq: {} };
let schema = null, state = null, ws = null;
const controls = {}; // key -> {spec, set(value), err}
const imgs = {}, boxes = {};
let visible = new Set(), layout = "grid", activeTab = "raw";

function message(text, error = false) {
  const m = $("#message");
  m.textContent = text;
  m.className = error ? "error" : "";
}

async function api(path, body, raw = false) {
  const opts = { method: body === undefined ? "GET" : "POST" };
  if (body !== undefined) {
    opts.body = raw ? body : JSON.stringify(body);
    opts.headers = { "Content-Type": raw ? "text/yaml" : "application/json" };
  }
  const r = await fetch(path, opts);
  const data = await r.json();
  if (!r.ok) throw Object.assign(new Error(data.error || r.statusText), { status: r.status });
  return data;
}

// ---- controls ---------------------------------------------------------------------------------
function numberInput(spec, onChange) {
  const lo = spec.min ?? spec.exclusive_min, hi = spec.max ?? spec.exclusive_max;
  const inp = el("input", { type: "number", step: spec.kind === "int" ? "1" : "any" });
  if (lo !== undefined) inp.min = lo;
  if (hi !== undefined) inp.max = hi;
  let prev = null;
  inp.addEventListener("change", () => {
    let v = spec.kind === "int" ? parseInt(inp.value, 10) : parseFloat(inp.value);
    if (Number.isNaN(v)) return onChange(inp.value);
    // odd-only kernels: step over even values in the direction of travel (0 = off)
    if (spec.odd && v > 0 && v % 2 === 0) v = prev !== null && v < prev ? v - 1 : v + 1;
    inp.value = v;
    onChange(v);
  });
  const set = (v) => { inp.value = v ?? ""; prev = v; };
  return { node: inp, set };
}

function buildControl(spec) {
  const err = el("div", { class: "err" });
  const send = (value) => setParam(spec.key, value, err);
  let node, set;
  switch (spec.kind) {
    case "enum": {
      node = el("select");
      for (const c of spec.choices) node.append(el("option", { value: c }, c));
      node.addEventListener("change", () => send(node.value));
      set = (v) => { node.value = v; };
      break;
    }
    case "bool": {
      node = el("input", { type: "checkbox" });
      node.addEventListener("change", () => send(node.checked));
      set = (v) => { node.checked = !!v; };
      break;
    }
    case "int": case "float": {
      const n = numberInput(spec, send);
      const bounded = spec.min !== undefined && spec.max !== undefined;
      if (bounded) {
        const r = el("input", { type: "range", min: spec.min, max: spec.max, step: spec.kind === "int" ? 1 : (spec.max - spec.min) / 100 });
        r.addEventListener("input", () => { n.node.value = r.value; });
        r.addEventListener("change", () => send(spec.kind === "int" ? parseInt(r.value, 10) : parseFloat(r.value)));
        node = el("div", { class: "row" }, r, n.node);
        set = (v) => { n.set(v); r.value = v; };
      } else { node = n.node; set = n.set; }
      break;
    }
    case "str": {
      node = el("input", { type: "text" });
      const list = schema.suggestions[spec.key];
      if (list) {
        const id = "dl-" + spec.key.replace(/\W/g, "-");
        node.setAttribute("list", id);
        document.body.append(el("datalist", { id }, ...list.map((x) => el("option", { value: x }))));
      }
      node.addEventListener("change", () => send(node.value));
      set = (v) => { node.value = v ?? ""; };
      break;
    }
    case "path": {
      node = el("input", { type: "text", readOnly: true, title: "set on the command line (--camera / --rig)" });
      set = (v) => { node.value = v ?? "(none)"; };
      break;
    }
    case "tuple": {
      const on = el("input", { type: "checkbox", title: "use a fixed range" });
      const parts = Array.from({ length: spec.length }, () => numberInput({ ...spec, kind: "int" }, () => commit()));
      const commit = () => send(on.checked ? parts.map((p) => parseInt(p.node.value || "0", 10)) : null);
      on.addEventListener("change", () => {
        if (on.checked && parts.every((p) => p.node.value === "")) parts.forEach((p, i) => p.set(i === 0 ? spec.min ?? 0 : spec.max ?? 255));
        commit();
      });
      node = el("div", { class: "row" }, on, ...parts.map((p) => p.node));
      set = (v) => { on.checked = v !== null && v !== undefined; parts.forEach((p, i) => p.set(v ? v[i] : "")); };
      break;
    }
    case "json": {
      node = el("input", { type: "text", title: "JSON, e.g. [1, 2] or {\"7\": 0.05}" });
      node.addEventListener("change", () => {
        let v;
        try { v = JSON.parse(node.value || "null"); } catch (e) { err.textContent = "not valid JSON: " + e.message; return; }
        send(v);
      });
      set = (v) => { node.value = JSON.stringify(v); };
      break;
    }
    case "group": {
      node = el("input", { type: "checkbox", title: spec.description });
      node.addEventListener("change", () => {
        const m = stats.lastMeta || {};
        send(node.checked ? { shape: "rect", x: 0, y: 0, width: m.width || 640, height: m.height || 480 } : null);
      });
      set = (v) => { node.checked = v !== null && v !== undefined; };
      break;
    }
    default: return null;
  }
  const row = el("div", { class: "ctl", title: spec.description, "data-key": spec.key }, el("span", { class: "name" }, spec.label), node, err);
  return { row, set, err, spec };
}

// hsv_lower + hsv_upper as one range widget with a picker in the OpenCV scale
function buildHsvRange(lowerSpec, upperSpec) {
  const err = el("div", { class: "err" });
  const names = ["H", "S", "V"], maxes = [179, 255, 255];
  const lo = names.map((n, i) => el("input", { type: "number", min: 0, max: maxes[i], step: 1 }));
  const hi = names.map((n, i) => el("input", { type: "number", min: 0, max: maxes[i], step: 1 }));
  const bar = el("canvas", { class: "hsvbar", width: 180, height: 10, title: "hue 0-179 (OpenCV); the selected span is bright" });
  const picker = el("input", { type: "color", title: "pick a colour: sets a range around it, in OpenCV HSV (H 0-179)" });
  const swLo = el("span", { class: "swatch" }), swHi = el("span", { class: "swatch" });
  const clear = el("button", { title: "use the named color preset instead" }, "use preset");
  const commit = (l, u) => setParams({ [lowerSpec.key]: l, [upperSpec.key]: u }, err);
  const read = (arr) => arr.map((x) => parseInt(x.value || "0", 10));
  [...lo, ...hi].forEach((x) => x.addEventListener("change", () => commit(read(lo), read(hi))));
  picker.addEventListener("input", () => {
    const [h, s, v] = rgbToOpenCvHsv(...hexToRgb(picker.value));
    picker.dataset.hsv = [h, s, v].join(",");
    commit([(h + 170) % 180, Math.max(0, s - 60), Math.max(0, v - 60)], [(h + 10) % 180, Math.min(255, s + 60), Math.min(255, v + 60)]);
  });
  clear.addEventListener("click", () => commit(null, null));
  const draw = (l, u) => {
    const g = bar.getContext("2d");
    for (let h = 0; h < 180; h++) {
      const inside = l[0] <= u[0] ? h >= l[0] && h <= u[0] : h >= l[0] || h <= u[0];
      g.fillStyle = `hsla(${h * 2}, 90%, 50%, ${inside ? 1 : 0.18})`;
      g.fillRect(h, 0, 1, 10);
    }
    swLo.style.background = openCvHsvToCss(...l);
    swHi.style.background = openCvHsvToCss(...u);
  };
  const rows = names.map((n, i) => el("div", { class: "row" }, el("label", {}, n), lo[i], el("span", { class: "muted" }, "to"), hi[i]));
  const node = el("div", { class: "hsv" }, bar, ...rows, el("div", { class: "row" }, swLo, swHi, picker, clear));
  const set = (flat) => {
    let l = flat[lowerSpec.key], u = flat[upperSpec.key];
    const preset = !l;
    if (preset) [l, u] = schema.presets[flat["reveal.masking.color"]] || [[0, 0, 0], [179, 255, 255]];
    lo.forEach((x, i) => { x.value = l[i]; }); hi.forEach((x, i) => { x.value = u[i]; });
    clear.disabled = preset;
    draw(l, u);
  };
  const row = el("div", { class: "ctl", "data-key": "hsv-range", title: "Target colour range, OpenCV HSV (H 0-179, S/V 0-255). In masking mode the CSR cells, dark through the polarizer, fall OUT of the range: use the eyedropper (click or drag on the raw view) on the board/background colour around the marker, not on the marker cells. Lower H > upper H wraps around red." },
    el("span", { class: "name" }, "hsv range"), node, err);
  return { row, set, err, spec: lowerSpec, hsv: true };
}

// a section's advanced knobs (ControlSpec.level) fold into a closed "advanced" box of their own
function advancedBox(section, sections, advanced) {
  if (!advanced[section]) {
    const n = schema.controls.filter((s) => s.section === section && s.level === "advanced").length;
    advanced[section] = el("details", { class: "advanced", "data-advanced": section }, el("summary", {}, `advanced (${n})`));
    sections[section].append(advanced[section]);
  }
  return advanced[section];
}

function buildControls() {
  const box = $("#controls");
  box.textContent = "";
  const sections = {}, advanced = {};
  const specs = schema.controls;
  for (const spec of specs) {
    if (!sections[spec.section]) {
      const reset = el("button", { class: "reset", title: `put the defaults of ${spec.section} back` }, "reset section");
      reset.addEventListener("click", () => resetDefaults(spec.section));
      const d = el("details", { open: true, "data-section": spec.section }, el("summary", {}, spec.section), reset);
      sections[spec.section] = d;
      box.append(d);
    }
    if (spec.kind === "hsv") {
      if (!spec.key.endsWith("hsv_lower")) continue;
      const upper = specs.find((s) => s.key === spec.key.replace("hsv_lower", "hsv_upper"));
      controls[spec.key] = buildHsvRange(spec, upper);
    } else {
      const c = buildControl(spec);
      if (!c) continue;
      controls[spec.key] = c;
    }
    const parent = spec.key.split(".").slice(0, -1).join(".");
    const target = controls[parent] && controls[parent].spec.kind === "group" ? controls[parent].sub ??= (() => {
      const s = el("div", { class: "sub" }); controls[parent].row.after(s); return s;
    })() : spec.level === "advanced" ? advancedBox(spec.section, sections, advanced) : sections[spec.section];
    target.append(controls[spec.key].row);
  }
}

function syncControls() {
  const flat = state.flat;
  for (const [key, c] of Object.entries(controls)) {
    if (c.hsv) { c.set(flat); continue; }
    if (c.spec.kind === "group") {
      const on = flat[key] !== null && flat[key] !== undefined;
      c.set(on ? {} : null);
      if (c.sub) c.sub.style.display = on ? "" : "none";
      continue;
    }
    // no camera file: say where the poses' camera model comes from (a simulator's own), if any
    if (key === "camera" && !flat[key] && state.intrinsics) { c.set(state.intrinsics); continue; }
    c.set(flat[key]);
  }
  for (const d of document.querySelectorAll("#controls details[data-section]")) {
    d.style.display = state.sections.includes(d.dataset.section) ? "" : "none";
  }
  $("#source").textContent = `${state.source}${state.is_pair ? " (pair)" : ""} | out: ${state.out_dir}`;
  $("#pause").textContent = state.paused ? "Resume" : "Pause";
}

// an inline refusal belongs to the value that was refused: once the configuration changes (any
// accepted edit, a mode switch, the eyedropper, a loaded file) the control shows an accepted value
function clearErrors() {
  for (const c of Object.values(controls)) c.err.textContent = "";
}

async function setParams(changes, errNode) {
  if (errNode) errNode.textContent = "";
  try {
    state = await api("/api/set", { changes });
    clearErrors();
    message(`set ${Object.keys(changes).join(", ")}`);
  } catch (e) {
    if (errNode) errNode.textContent = `${e.message} (kept the previous value)`;
    message(e.message, true);
  }
  syncControls();
}
const setParam = (key, value, errNode) => setParams({ [key]: value }, errNode);

// the model's defaults back (all, or one section); the mode and the file keys stay
async function resetDefaults(section) {
  const before = state.flat;
  try {
    state = await api("/api/reset", section ? { section } : {});
    clearErrors();
    const n = Object.keys(state.flat).filter((k) => JSON.stringify(state.flat[k]) !== JSON.stringify(before[k])).length;
    message(`reset ${section || "all settings"} to the defaults (${n} value${n === 1 ? "" : "s"} changed)`);
  } catch (e) { message(e.message, true); }
  syncControls();
}

// ---- views --------------------------------------------------------------------------------------
// labels name what a view holds: the reveal output and the detector input are 0/255 masks or
// grey images depending on the mode (FrameResult.revealed_is_binary / detector_input_is_binary)
const VIEW_LABELS = { raw: "raw", revealed: "reveal mask", detector_input: "post-processed binary", detections: "detections" };
const GREY_LABELS = { revealed: "revealed (grey)", detector_input: "detector input (grey)" };
function viewLabel(v, binaryViews) {
  if (binaryViews && v in GREY_LABELS && binaryViews[v] === false) return GREY_LABELS[v];
  return VIEW_LABELS[v] || v;
}
function updateLabels(m) {
  for (const v of schema.views) {
    const text = viewLabel(v, m.binary_views);
    const label = boxes[v].querySelector(".label");
    if (label.textContent !== text) label.textContent = text;
    const b = document.querySelector(`#tabs button[data-view="${v}"]`);
    if (b && b.textContent !== text) b.textContent = text;
  }
}

function buildViews() {
  const grid = $("#grid"), tabs = $("#tabs");
  for (const v of schema.views) {
    const img = el("canvas", { width: 0, height: 0, "data-view": v });
    const empty = el("div", { class: "empty" }, "waiting for frames");
    const band = el("div", { class: "band" });
    const box = el("div", { class: `view ${v}`, "data-view": v }, img, el("span", { class: "label" }, VIEW_LABELS[v] || v), empty, band);
    grid.append(box);
    imgs[v] = img; boxes[v] = box;
    const b = el("button", { "data-view": v }, VIEW_LABELS[v] || v);
    b.addEventListener("click", () => { activeTab = v; applyLayout(); });
    tabs.append(b);
  }
  setupRawTools(boxes.raw, imgs.raw);
  applyLayout();
}

function applyLayout() {
  const tabs = layout === "tabs";
  $("#grid").classList.toggle("tabs", tabs);
  $("#tabs").classList.toggle("on", tabs);
  visible = new Set(tabs ? [activeTab] : schema.views);
  for (const v of schema.views) boxes[v].classList.toggle("hidden", !visible.has(v));
  for (const b of document.querySelectorAll("#tabs button")) b.classList.toggle("active", b.dataset.view === activeTab);
  sendViews();
}

function shownWidth() {
  // the widest view on screen, in device pixels: the server encodes no larger than this
  let w = 0;
  for (const v of visible) w = Math.max(w, boxes[v].getBoundingClientRect().width);
  return Math.ceil(w * (window.devicePixelRatio || 1)) || null;
}

function sendViews() {
  if (ws && ws.readyState === WebSocket.OPEN) ws.send(JSON.stringify({ type: "views", views: [...visible], width: shownWidth() }));
}
let resizeTimer = null;
window.addEventListener("resize", () => { clearTimeout(resizeTimer); resizeTimer = setTimeout(sendViews, 200); });

function imageCoords(img, ev) {
  const r = img.getBoundingClientRect();
  const m = stats.lastMeta || {};
  const sx = (m.width || img.width) / r.width, sy = (m.height || img.height) / r.height;
  return [(ev.clientX - r.left) * sx, (ev.clientY - r.top) * sy, ev.clientX - r.left, ev.clientY - r.top];
}

function setupRawTools(box, img) {
  const band = box.querySelector(".band");
  let start = null;
  img.addEventListener("mousedown", (ev) => {
    if ($("#tool").value === "none" || !img.width) return;
    ev.preventDefault();
    start = imageCoords(img, ev);
    start.push(stats.imageSeq.raw || null);
  });
  img.addEventListener("mousemove", (ev) => {
    if (!start) return;
    const p = imageCoords(img, ev);
    Object.assign(band.style, { display: "block", left: Math.min(start[2], p[2]) + "px", top: Math.min(start[3], p[3]) + "px",
      width: Math.abs(p[2] - start[2]) + "px", height: Math.abs(p[3] - start[3]) + "px" });
  });
  window.addEventListener("mouseup", async (ev) => {
    if (!start) return;
    const p = imageCoords(img, ev), s = start;
    start = null;
    band.style.display = "none";
    const moved = Math.abs(p[2] - s[2]) + Math.abs(p[3] - s[3]) > 4;
    const region = moved ? [s[0], s[1], p[0], p[1]].map(Math.round) : [Math.round(s[0]), Math.round(s[1])];
    if ($("#tool").value === "eyedropper") await eyedropper(region, s[4]);
    else if (moved) {
      const [x0, y0, x1, y1] = region;
      await setParam("postprocess.roi", { shape: "rect", x: Math.min(x0, x1), y: Math.min(y0, y1), width: Math.abs(x1 - x0) + 1, height: Math.abs(y1 - y0) + 1 });
    }
  });
}

async function eyedropper(region, seq) {
  try {
    state = await api("/api/eyedropper", { region, seq });
    clearErrors();
    const f = state.flat;
    const range = `eyedropper: HSV ${f["reveal.masking.hsv_lower"]} to ${f["reveal.masking.hsv_upper"]}`;
    if (state.hint) message(`${range}; hint: ${state.hint}`, true);
    else message(range);
  } catch (e) { message(e.message, true); }
  syncControls();
}

// ---- stream -------------------------------------------------------------------------------------
function fmt(x, d = 1) { return x === null || x === undefined ? "-" : Number(x).toFixed(d); }

function showMeta(m) {
  stats.lastMeta = m;
  if (m.binary_views) updateLabels(m);
  const t = m.timings_ms || {};
  const lat = stats.latencies.slice(-30);
  const latency = lat.length ? lat.reduce((a, b) => a + b, 0) / lat.length : null;
  const now = performance.now();
  stats.displayed = stats.displayed.filter((x) => now - x < 2000);
  stats.fps = stats.displayed.length / 2;
  const cells = [
    ["frame", m.frame ?? "-"], ["fps (pipeline)", fmt(m.fps)], ["fps (display)", fmt(stats.fps)], ["latency ms", fmt(latency)],
    ["acquisition", fmt(t.acquisition, 2)], ["preprocessing", fmt(t.preprocessing, 2)], ["processing", fmt(t.processing, 2)], ["postprocessing", fmt(t.postprocessing, 2)],
    ["recognition", fmt(t.recognition, 2)], ["total ms", fmt(t.total, 2)], ["encode ms", fmt(m.encode_ms, 2)], ["mode", m.mode],
    ["tracking", (m.tracking || "-").replace(/^stream tracking /, "")],
  ];
  $("#stats").replaceChildren(...cells.map(([k, v]) => el("div", {}, el("span", {}, k + " "), String(v))));
  // rows by dictionary and id (then left to right), so a marker keeps its row from frame to frame
  const markers = [...(m.markers || [])].sort((a, b) => (a.dictionary || "").localeCompare(b.dictionary || "") || a.id - b.id
    || a.corners[0][0] - b.corners[0][0]);
  const rows = markers.map((d) => {
    const p = d.pose;
    const rdeg = p ? p.rvec.map((x) => fmt((x * 180) / Math.PI, 1)).join(", ") : "-";
    // the dictionary as the CLI labels it: DICT_ dropped, a custom file by its name
    const dict = (d.dictionary || "").replace(/^DICT_/, "").split(/[\\/]/).pop();
    return el("tr", {}, el("td", {}, String(d.id) + (d.mirrored ? " (m)" : "")), el("td", {}, dict),
      el("td", { class: "corners" }, d.corners.map((c) => `${fmt(c[0], 0)},${fmt(c[1], 0)}`).join(" ")),
      el("td", {}, fmt(d.distance, 3)), el("td", {}, p ? p.tvec.map((x) => fmt(x, 3)).join(", ") : "-"),
      el("td", {}, rdeg), el("td", {}, p ? fmt(p.reprojection_error_px, 2) : "-"), el("td", {}, p ? fmt(p.ambiguity, 2) : "-"));
  });
  $("#detections tbody").replaceChildren(...rows);
  if (m.error) message(m.error, true);
  else if (m.skipped) message(`frame ${m.frame}: skipped (${m.skipped})`);
  if (m.paused !== state.paused) { state.paused = m.paused; $("#pause").textContent = m.paused ? "Resume" : "Pause"; }
}

function draw(view, bitmap, seq) {
  const c = imgs[view];
  if (c.width !== bitmap.width || c.height !== bitmap.height) { c.width = bitmap.width; c.height = bitmap.height; }
  c.getContext("2d").drawImage(bitmap, 0, 0);
  bitmap.close();
  boxes[view].querySelector(".empty").style.display = "none";
  stats.imageSeq[view] = seq;
}

function connect() {
  ws = new WebSocket(`ws://${location.host}/ws`);
  ws.binaryType = "arraybuffer";
  let frame = null; // {meta, decoded: [promises]}
  const done = async (f) => {
    // decode every view off the main thread, then draw them together: one consistent frame
    const bitmaps = await Promise.all(f.decoded);
    for (const { view, bitmap } of bitmaps) draw(view, bitmap, f.meta.seq);
    const m = f.meta;
    stats.frames += 1;
    stats.lastSeq = m.seq;
    stats.displayed.push(performance.now());
    if (m.t_acquired) stats.latencies.push(Date.now() - m.t_acquired * 1000);
    if (stats.latencies.length > 500) stats.latencies.splice(0, 250);
    showMeta(m);
    if (ws.readyState === WebSocket.OPEN) ws.send(JSON.stringify({ type: "ack", seq: m.seq }));
  };
  ws.onopen = () => { sendViews(); message("connected"); };
  ws.onclose = () => { message("disconnected; reconnecting", true); setTimeout(connect, 1000); };
  ws.onmessage = (ev) => {
    if (typeof ev.data === "string") {
      frame = { meta: JSON.parse(ev.data), decoded: [] };
      if (frame.meta.images.length === 0) done(frame);
      return;
    }
    const buf = new Uint8Array(ev.data);
    const n = buf[0];
    const view = new TextDecoder().decode(buf.subarray(1, 1 + n));
    const data = buf.subarray(1 + n);
    const png = data[0] === 0x89 && data[1] === 0x50; // masks come as lossless PNG, the rest as JPEG
    const blob = new Blob([data], { type: png ? "image/png" : "image/jpeg" });
    frame.decoded.push(createImageBitmap(blob).then((bitmap) => ({ view, bitmap })));
    if (frame.decoded.length === frame.meta.images.length) done(frame);
  };
}

// ---- buttons ------------------------------------------------------------------------------------
function setupButtons() {
  $("#reset").addEventListener("click", () => resetDefaults(null));
  $("#pause").addEventListener("click", async () => { state = await api("/api/pause", { paused: !state.paused }); syncControls(); });
  $("#step").addEventListener("click", async () => { state = await api("/api/step", {}); syncControls(); });
  $("#layout").addEventListener("change", () => { layout = $("#layout").value; applyLayout(); });
  $("#snapshot").addEventListener("click", async () => {
    const name = prompt("snapshot name (letters, digits, . _ -)", "snapshot");
    if (name === null) return;
    try { const r = await api("/api/snapshot", { name }); message(`saved ${r.files.join(", ")} in ${r.out_dir}`); }
    catch (e) { message(e.message, true); }
  });
  $("#export").addEventListener("click", async () => {
    const name = prompt("config name (saved as NAME.yaml in the output folder)", "imarker");
    if (name === null) return;
    try {
      let r;
      try { r = await api("/api/export", { name }); }
      catch (e) {
        if (e.status !== 409) throw e;
        if (!confirm(`${e.message}\n\nOverwrite it?`)) { message(`not exported: ${e.message}`, true); return; }
        r = await api("/api/export", { name, overwrite: true });
      }
      const a = el("a", { href: URL.createObjectURL(new Blob([r.yaml], { type: "text/yaml" })), download: r.file });
      a.click();
      message(`exported ${r.file} in ${r.out_dir}`);
    } catch (e) { message(e.message, true); }
  });
  $("#load").addEventListener("change", async (ev) => {
    const file = ev.target.files[0];
    if (!file) return;
    try { state = await api("/api/config", await file.text(), true); clearErrors(); message(`loaded ${file.name}`); syncControls(); }
    catch (e) { message(e.message, true); }
    ev.target.value = "";
  });
}

async function main() {
  schema = await api("/api/schema");
  state = await api("/api/state");
  buildViews();
  buildControls();
  syncControls();
  setupButtons();
  connect();
}

window.imarker = { stats, rgbToOpenCvHsv, setParams, eyedropper, resetDefaults, get state() { return state; } };
main().catch((e) => message("failed to start: " + e.message, true));
