// gazegrasp dashboard page: one WebSocket of updates (full or delta) from the dashboard peer, drawn once per
// animation frame. No external resources: uPlot is shipped next to this file.
"use strict";

const $ = (id) => document.getElementById(id);
const CONTOUR = "#00ffff";  // the segmentation contour (a colour the scenes do not have; the browser test looks for it)
const gg = (window.__gg = { updates: 0, fulls: 0, draws: 0, lastEmgT: null, emgPoints: 0, contourDrawn: null,
  graspSeq: null, drawn: [], connected: false, closes: 0 });
const S = { state: null, emg: { t: [], lo: [], hi: [] }, onset: { t: [], avg: [], boll: [] }, marks: [],
  timeline: [], scene: null, fixation: null, sceneImg: null, fixImg: null, window: 10, dirty: false,
  statusDrawn: -1e9 };
let token = new URLSearchParams(location.hash.slice(1)).get("token") || localStorage.getItem("gg-token") || "";
let ws = null, backoff = 500, onsetPlot = null;

// ------------------------------------------------------------------------------------------- connection
async function start() {
  let r;
  try {
    r = await fetch("/api/auth", { headers: token ? { Authorization: "Bearer " + token } : {} });
  } catch (e) {
    return retry("dashboard unreachable");
  }
  if (r.status === 401) {
    $("token-form").hidden = false;
    $("token-error").textContent = token ? "wrong token" : "";
    setConn("token needed", "warn");
    return;
  }
  $("token-form").hidden = true;
  connect();
}

$("token-form").addEventListener("submit", (ev) => {
  ev.preventDefault();
  token = $("token-input").value.trim();
  localStorage.setItem("gg-token", token);
  start();
});

function connect() {
  const proto = location.protocol === "https:" ? "wss:" : "ws:";
  ws = new WebSocket(`${proto}//${location.host}/ws` + (token ? "?token=" + encodeURIComponent(token) : ""));
  ws.onopen = () => { backoff = 500; gg.connected = true; setConn("live", "ok"); };
  ws.onmessage = (ev) => {
    const m = JSON.parse(ev.data);
    apply(m);
    if (ws.readyState === WebSocket.OPEN) ws.send(`{"ack":${m.seq}}`);  // the dashboard sends ahead only so far
  };
  ws.onclose = () => { gg.connected = false; gg.closes += 1; retry("connection to the dashboard lost"); };
}

function retry(why) {
  setConn(why + ", reconnecting…", "bad");
  showMissing(why + " — reconnecting");
  setTimeout(start, backoff);
  backoff = Math.min(backoff * 2, 5000);
}

function setConn(text, cls) { const c = $("conn"); c.textContent = text; c.className = "badge " + cls; }

// ------------------------------------------------------------------------------------------- model
function append(dst, src, keys) { for (const k of keys) for (const v of src[k]) dst[k].push(v); }

function trim(obj, keys, tmin) {
  let n = 0;
  while (n < obj.t.length && obj.t[n] < tmin) n++;
  if (n) for (const k of keys) obj[k].splice(0, n);
}

function apply(m) {
  gg.updates += 1;
  if (m.type === "full") {
    gg.fulls += 1;
    S.emg = m.emg; S.onset = m.onset; S.marks = m.marks; S.timeline = m.timeline;
  } else {
    append(S.emg, m.emg, ["t", "lo", "hi"]);
    append(S.onset, m.onset, ["t", "avg", "boll"]);
    for (const x of m.marks) S.marks.push(x);
    for (const x of m.timeline) S.timeline.push(x);
  }
  S.state = m.state;
  S.window = m.state.dashboard.window_s;
  const tmin = m.state.now - S.window;
  trim(S.emg, ["t", "lo", "hi"], tmin);
  trim(S.onset, ["t", "avg", "boll"], tmin);
  while (S.marks.length && S.marks[0][0] < tmin) S.marks.shift();
  while (S.timeline.length > 1 && S.timeline[1][0] < m.state.now - 3 * S.window) S.timeline.shift();
  if (m.scene) { S.scene = m.scene; S.sceneImg = image(m.scene.jpeg); }
  if (m.fixation) { S.fixation = m.fixation; S.fixImg = m.fixation.jpeg ? image(m.fixation.jpeg) : null; }
  if (!S.dirty) { S.dirty = true; requestAnimationFrame(draw); }
}

function image(b64) {
  const img = new Image();
  img.onload = () => { if (!S.dirty) { S.dirty = true; requestAnimationFrame(draw); } };
  img.src = "data:image/jpeg;base64," + b64;
  return img;
}

// ------------------------------------------------------------------------------------------- drawing
function draw() {
  S.dirty = false;
  const st = S.state;
  if (!st) return;
  $("base").textContent = st.base;
  $("clock").textContent = `t = ${st.now.toFixed(1)} s`;
  const t = performance.now();
  if (t - S.statusDrawn > 500) { S.statusDrawn = t; drawStatus(st); }  // tables: 2 Hz is plenty, and DOM is dear
  drawGrasp(st);
  drawCue(st);
  drawEmg(st);
  drawOnsets(st);
  drawScene(st);
  drawFixation();
  drawHand(st);
  gg.draws += 1;
  if (st.grasp) {
    gg.graspSeq = st.grasp.seq;
    gg.drawn.push([st.grasp.seq, Date.now()]);
    if (gg.drawn.length > 20000) gg.drawn.splice(0, 10000);
  }
}

function esc(s) { return String(s ?? "").replace(/[&<>"]/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;" }[c])); }
function fmt(x, d = 1) { return x === null || x === undefined ? "–" : Number(x).toFixed(d); }

function showMissing(text) { const b = $("missing"); b.hidden = !text; b.textContent = text || ""; }

function drawStatus(st) {
  const names = Object.keys(st.peers).sort();
  if (!names.some((d) => d !== "dashboard" && st.peers[d].present)) showMissing("No peers seen yet: waiting for " + st.missing.join(", ") + ` on ${st.base}/…`);
  else if (st.missing.length) showMissing("Missing: " + st.missing.join(", ") + " (not present on the network)");
  else showMissing("");
  const mode = $("mode");
  mode.textContent = st.mode ? "fusion mode: " + st.mode : "";
  mode.className = "badge " + (st.mode === "fusion" ? "ok" : st.mode ? "warn" : "");
  $("peers").tBodies[0].innerHTML = names.map((d) => {
    const p = st.peers[d];
    const here = p.present ? '<span class="up">up</span>' : p.present === false ? '<span class="down">DOWN</span>' : "?";
    return `<tr data-device="${esc(d)}"><td>${esc(d)}</td><td>${here}</td><td class="${esc(p.status)}">${esc(p.status ?? "–")}</td>` +
      `<td>${fmt(p.uptime_s, 0)}</td><td class="msg">${esc(p.message)}</td></tr>`;
  }).join("");
  $("clocks").tBodies[0].innerHTML = Object.entries(st.clocks).map(([d, c]) => c.ready
    ? `<tr><td>${esc(d)}</td><td>offset ${fmt(c.offset_ms, 3)} ms</td><td>drift ${fmt(c.drift_ppm)} ppm</td><td>rtt ${fmt(c.rtt_ms, 2)} ms</td></tr>`
    : `<tr><td>${esc(d)}</td><td colspan="3" class="down">no reply</td></tr>`).join("");
  $("streams").tBodies[0].innerHTML = Object.entries(st.streams).sort().map(([k, s]) =>
    `<tr><td>${esc(k)}</td><td>${fmt(s.msg_hz)}</td><td>${s.received}</td><td>${s.gaps}</td><td>${s.missing}</td>` +
    `<td class="${s.rejected ? "error" : ""}">${s.rejected}</td></tr>`).join("");
  const rej = Object.entries(st.rejected);
  $("rejected").innerHTML = rej.length ? rej.map(([k, v]) =>
    `<li class="warn">${esc(k)}: ${v.rejected}${v.last_error ? " — " + esc(v.last_error) : ""}</li>`).join("") : "<li>none</li>";
  const d = st.dashboard;
  const alerts = st.alerts.slice().reverse().map((a) => `<li class="${esc(a.level)}">${fmt(a.t)} s ${esc(a.text)}</li>`);
  if (d.emg_dropped) alerts.unshift(`<li class="warn">dashboard dropped ${d.emg_dropped} EMG chunks (behind)</li>`);
  $("alerts").innerHTML = alerts.join("") || "<li>none</li>";
  $("safety").innerHTML = st.safety.slice().reverse().map((e) => `<li class="warn">${fmt(e.t)} s ${esc(e.text)}</li>`).join("")
    || "<li>no safety events</li>";
  $("safety-counters").tBodies[0].innerHTML = Object.entries(st.safety_counters).sort().map(([k, v]) =>
    `<tr><td>${esc(k)}</td><td>${v}</td></tr>`).join("");
}

function hue(g) { return g < 0 ? "#30363d" : g === 0 ? "#4a5563" : `hsl(${(g * 47) % 360} 60% 50%)`; }

function drawGrasp(st) {
  const g = st.grasp, L = st.latency;
  const name = $("grasp-name");
  name.textContent = g ? g.name : "–";
  name.dataset.seq = g ? g.seq : "";
  $("truth-name").textContent = g && g.truth_name ? g.truth_name : "–";
  $("truth-name").className = "big " + (g && g.truth >= 0 ? (g.truth === g.grasp ? "up" : "degraded") : "muted");
  $("posture-name").textContent = st.posture ? `${st.posture.name}` : "–";
  $("grasp-cues").textContent = g ? g.cues.join(" + ") || "none" : "–";
  $("model-id").textContent = g ? g.model_id || "–" : "–";
  $("lat-fusion").textContent = L.fusion_ms_p50 !== undefined ? `${fmt(L.fusion_ms_p50, 2)} / ${fmt(L.fusion_ms_p99, 2)} ms` : "–";
  $("lat-age").textContent = `${fmt(L.age_ms_p50, 1)} / ${fmt(L.age_ms_p99, 1)} ms`;
  $("lat-vision").textContent = L.vision_ms ? `${fmt(L.vision_ms, 0)} ms` : "–";
  const key = g ? g.seq : null;
  if (key !== S.scoresKey) {  // (the DOM only when the command changes)
    S.scoresKey = key;
    const max = g && g.scores.length ? Math.max(...g.scores.map(Math.abs), 1e-9) : 1;
    $("scores").innerHTML = !g ? "" : g.scores.map((s, i) =>
      `<div class="score ${i === g.grasp ? "top" : ""}"><span>${esc(g.classes[i])}</span>` +
      `<div class="bar" style="width:${Math.max(1, 80 * Math.max(s, 0) / max)}px"></div>${fmt(s, 2)}</div>`).join("");
  }
  // timeline
  const c = sized($("timeline")), ctx = c.getContext("2d"), W = c.width, H = c.height;
  const span = 3 * S.window, t1 = st.now, t0 = t1 - span;
  $("tl-window").textContent = span.toFixed(0);
  ctx.clearRect(0, 0, W, H);
  const tl = S.timeline;
  for (let i = 0; i < tl.length; i++) {
    const a = Math.max(tl[i][0], t0), b = i + 1 < tl.length ? tl[i + 1][0] : t1;
    if (b < t0) continue;
    const x0 = ((a - t0) / span) * W, x1 = ((b - t0) / span) * W;
    ctx.fillStyle = hue(tl[i][1]); ctx.fillRect(x0, 2, Math.max(1, x1 - x0), H / 2 - 4);
    ctx.fillStyle = hue(tl[i][3]); ctx.fillRect(x0, H / 2 + 2, Math.max(1, x1 - x0), H / 2 - 4);
  }
}

const FINGERS = ["index", "middle", "ring", "pinky", "thumb"];

function drawHand(st) {  // joint bars and touch map from the actuator's hand_feedback (DOM only on a new message)
  const h = st.hand;
  if (!h || h.seq === S.handSeq) return;
  S.handSeq = h.seq;
  gg.handSeq = h.seq;
  $("hand-info").textContent = `${h.hand} · ${h.grasp_name} · #${h.seq}` + (h.hot_cold ? " · HOT" : "");
  $("hand-joints").innerHTML = h.joints.map((j, i) => {
    const p = h.position[i], tg = h.target[i], held = (h.limited >> i) & 1;
    const w = Math.min(100, Math.abs(p ?? 0)), tick = tg === null ? "" : `<div class="tick" style="left:${Math.min(100, Math.abs(tg))}%"></div>`;
    return `<div class="joint${held ? " held" : ""}" data-joint="${esc(j)}" data-pos="${p}"><span>${esc(j)}</span>` +
      `<div class="track"><div class="fill" style="width:${w}%"></div>${tick}</div>` +
      `<span>${fmt(p, 1)}° ${h.current[i] === null ? "" : fmt(h.current[i], 2) + " A"}</span></div>`;
  }).join("");
  const cells = [];
  for (let f = 0; f < h.touch.length / 6; f++) {
    cells.push(`<div>${FINGERS[f] ?? f}</div>`);
    for (let k = 0; k < 6; k++) {
      const n = h.touch[6 * f + k] ?? 0, a = Math.min(1, n / 7);
      cells.push(`<div class="cell" data-n="${n}" style="background:hsl(${30 - 30 * a} 90% ${20 + 45 * a}%)">${fmt(n, 1)}</div>`);
    }
  }
  $("hand-touch").innerHTML = cells.join("") || "<div>no touch data in this reply variant</div>";
}

function drawCue(st) {
  const cue = st.cue, box = $("cue");
  if (!cue) { box.hidden = true; return; }
  const elapsed = st.now - cue.t, left = Math.max(0, cue.duration - elapsed);
  if (cue.event === "end" || cue.phase === "end") { if (elapsed > 10) { box.hidden = true; return; } }
  box.hidden = false;
  box.className = cue.phase;
  $("cue-phase").textContent = cue.event === "cue" ? cue.phase : `${cue.phase} (${cue.event})`;
  $("cue-grasp").textContent = cue.phase === "grasp" ? cue.grasp_name.replace(/_/g, " ") : cue.phase === "rest" ? "rest" : "done";
  $("cue-detail").textContent = [cue.object, cue.repetition ? `repetition ${cue.repetition}` : ""].filter(Boolean).join(" · ");
  $("cue-remaining").textContent = cue.event === "pause" ? "paused" : `${left.toFixed(1)} s`;
}

function sized(c) {
  const w = Math.max(100, Math.floor(c.clientWidth * (window.devicePixelRatio || 1)));
  if (c.width !== w) c.width = w;
  return c;
}

function drawEmg(st) {
  const c = sized($("emg")), ctx = c.getContext("2d"), W = c.width, H = c.height, E = S.emg;
  ctx.clearRect(0, 0, W, H);
  const C = E.lo.length ? E.lo[0].length : 0;
  $("emg-info").textContent = C ? `${C} channels, ${fmt(st.dashboard.fs, 0)} Hz, min/max per point, powerline-filtered` : "no EMG";
  if (!C) return;
  const t1 = st.now, t0 = t1 - S.window, lane = H / C;
  ctx.lineWidth = 1;
  for (let ch = 0; ch < C; ch++) {
    let amp = 1e-3;
    for (let i = 0; i < E.t.length; i++) amp = Math.max(amp, Math.abs(E.lo[i][ch]), Math.abs(E.hi[i][ch]));
    const mid = lane * (ch + 0.5), k = (lane * 0.48) / amp;
    ctx.strokeStyle = `hsl(${(ch * 30) % 360} 70% 65%)`;
    ctx.beginPath();
    for (let i = 0; i < E.t.length; i++) {
      const x = ((E.t[i] - t0) / S.window) * W;
      ctx.moveTo(x, mid - E.hi[i][ch] * k);
      ctx.lineTo(x, mid - E.lo[i][ch] * k + 0.5);
    }
    ctx.stroke();
    ctx.fillStyle = "#8b949e";
    ctx.fillText(`ch${ch + 1} ±${amp.toFixed(0)} µV`, 4, lane * ch + 11);
  }
  gg.lastEmgT = E.t.length ? E.t[E.t.length - 1] : null;
  gg.emgPoints = E.t.length;
}

function drawOnsets(st) {
  const el = $("onset-plot"), w = Math.max(200, el.clientWidth);
  const O = S.onset;
  if (!onsetPlot) {
    onsetPlot = new uPlot({
      width: w, height: 180, legend: { show: true },
      scales: { x: { time: false }, uv: { auto: true }, b: { range: [-4, 6] } },
      axes: [{ stroke: "#8b949e", grid: { stroke: "#262c33" } },
        { scale: "uv", stroke: "#8b949e", grid: { stroke: "#262c33" }, label: "µV" },
        { scale: "b", side: 1, stroke: "#8b949e", grid: { show: false }, label: "b" }],
      series: [{}, { label: "AvgRmsEmg µV", scale: "uv", stroke: "#58a6ff", width: 1.5 },
        { label: "Bollinger b", scale: "b", stroke: "#e3b341", width: 1 }],
      hooks: { draw: [(u) => {
        const ctx = u.ctx, top = u.bbox.top, h = u.bbox.height;
        ctx.save();
        ctx.strokeStyle = "#f85149"; ctx.lineWidth = 2;
        for (const [t] of S.marks) {
          const x = u.valToPos(t, "x", true);
          ctx.beginPath(); ctx.moveTo(x, top); ctx.lineTo(x, top + h); ctx.stroke();
        }
        const y = u.valToPos(2, "b", true);  // eta
        ctx.strokeStyle = "#e3b34188"; ctx.setLineDash([4, 4]);
        ctx.beginPath(); ctx.moveTo(u.bbox.left, y); ctx.lineTo(u.bbox.left + u.bbox.width, y); ctx.stroke();
        ctx.restore();
      }] },
    }, [[], [], []], el);
  }
  if (onsetPlot.width !== w) onsetPlot.setSize({ width: w, height: 180 });
  onsetPlot.batch(() => {
    onsetPlot.setData([O.t, O.avg, O.boll], false);
    onsetPlot.setScale("x", { min: st.now - S.window, max: st.now });
  });
}

function fitImage(c, ctx, img, w, h) {
  const W = c.width, H = c.height, s = Math.min(W / w, H / h), dw = w * s, dh = h * s;
  const ox = (W - dw) / 2, oy = (H - dh) / 2;
  ctx.fillStyle = "#0b0e11"; ctx.fillRect(0, 0, W, H);
  if (img && img.complete && img.naturalWidth) ctx.drawImage(img, ox, oy, dw, dh);
  else { ctx.fillStyle = "#1a2027"; ctx.fillRect(ox, oy, dw, dh); }
  return (x, y) => [ox + x * dw, oy + y * dh];
}

function dot(ctx, p, r, color, ring) {
  ctx.beginPath(); ctx.arc(p[0], p[1], r, 0, 2 * Math.PI);
  if (ring) { ctx.strokeStyle = color; ctx.lineWidth = 3; ctx.stroke(); } else { ctx.fillStyle = color; ctx.fill(); }
}

function drawScene(st) {
  const c = $("scene"), ctx = c.getContext("2d"), sc = S.scene;
  const map = fitImage(c, ctx, S.sceneImg, sc ? sc.w : 16, sc ? sc.h : 9);
  if (!sc) { ctx.fillStyle = "#8b949e"; ctx.fillText(st.peers.glasses?.present ? "waiting for a frame…" : "no glasses: no scene frames", 12, 20); }
  if (st.fixation && st.now - st.fixation.t < 2) dot(ctx, map(st.fixation.x, st.fixation.y), 16, "#3fb950", true);
  if (st.gaze && st.now - st.gaze.t < 1) dot(ctx, map(st.gaze.x, st.gaze.y), 6, "#f85149");
}

function drawFixation() {
  const c = $("fixation"), ctx = c.getContext("2d"), f = S.fixation;
  const map = fitImage(c, ctx, S.fixImg, f ? f.w : 16, f ? f.h : 9);
  if (!f) { ctx.fillStyle = "#8b949e"; ctx.fillText("no segmented fixation yet", 12, 20); return; }
  $("fix-info").textContent = `fixation ${f.fixation_id}` + (f.jpeg ? "" : " (frame not available)");
  const b = f.box, p0 = map(b[0], b[1]), p1 = map(b[2], b[3]);
  ctx.setLineDash([6, 4]); ctx.strokeStyle = "#e3b341"; ctx.lineWidth = 2;
  ctx.strokeRect(p0[0], p0[1], p1[0] - p0[0], p1[1] - p0[1]);
  ctx.setLineDash([]);
  ctx.strokeStyle = CONTOUR; ctx.lineWidth = 3; ctx.beginPath();
  f.contour.forEach(([x, y], i) => { const p = map(x, y); if (i) ctx.lineTo(p[0], p[1]); else ctx.moveTo(p[0], p[1]); });
  ctx.closePath(); ctx.stroke();
  if (f.gaze) dot(ctx, map(f.gaze[0], f.gaze[1]), 6, "#f85149");
  gg.contourDrawn = f.fixation_id;
}

start();
