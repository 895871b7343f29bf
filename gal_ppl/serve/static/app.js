// gal serve: the page. Plain script, no build step. Talks to the JSON API of gal_ppl/serve/app.py.
"use strict";

const $ = (sel) => document.querySelector(sel);
const state = { scene: null, objects: [], clicked: new Set(), selected: [], labels: null,
                base: null, question: null, token: null,
                readingHistory: [] };  // per lesson still in the history: {sentence, readings}

function fmt(x, d = 3) { return (x === null || x === undefined) ? "-" : Number(x).toFixed(d); }
function esc(s) { return String(s).replace(/[&<>"]/g, (c) => ({"&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;"}[c])); }

function say(text, kind) {
  const m = $("#message");
  m.textContent = text || "";
  m.className = kind || "";
}

async function api(path, body, opts = {}) {
  document.body.dataset.busy = "1";
  try {
    // uploads carry the session's token (read from /api/state, which only this origin can read);
    // every other POST is JSON, which a page of another origin cannot send without a preflight
    const init = body === undefined ? {} : (body instanceof FormData ?
      { method: "POST", headers: { "X-Gal-Token": state.token || "" }, body } :
      { method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body) });
    const r = await fetch(path, init);
    let data;
    try { data = await r.json(); } catch (e) { data = { error: `${r.status} ${r.statusText}` }; }
    if (!r.ok || data.error) { throw new Error(data.error || `${r.status} ${r.statusText}`); }
    return data;
  } finally {
    document.body.dataset.busy = "0";
    document.body.dataset.done = String(Number(document.body.dataset.done) + 1);
  }
}

// Every button runs through this: errors land on the page, never in the console only.
function action(fn) {
  return async (ev) => {
    if (ev) ev.preventDefault();
    try { await fn(); } catch (e) { say(e.message, "error"); }
    // a finished action (its pictures drawn too): tests and scripts wait on this counter
    document.body.dataset.actions = String(Number(document.body.dataset.actions || 0) + 1);
  };
}

function loadImage(src) {
  return new Promise((resolve, reject) => {
    const img = new Image();
    img.onload = () => resolve(img);
    img.onerror = () => reject(new Error(`could not load ${src}`));
    img.src = src;
  });
}

// ------------------------------------------------------------------ the scene picture
async function showScene(sid) {
  const info = await api(`/api/scene/${encodeURIComponent(sid)}`);
  state.scene = sid; state.objects = info.objects; state.clicked.clear(); state.selected = [];
  state.question = null; $("#question").hidden = true;
  hideLesson();  // the panel describes a lesson on the scene shown before
  const lab = await loadImage(`/api/scene/${encodeURIComponent(sid)}/labels.png`);
  const c = document.createElement("canvas");
  c.width = lab.width; c.height = lab.height;
  const ctx = c.getContext("2d");
  ctx.drawImage(lab, 0, 0);
  state.labels = ctx.getImageData(0, 0, c.width, c.height);
  await redraw();
  renderClicked();
}

async function redraw() {
  if (!state.scene) return;
  const hl = state.selected.join(",");
  state.base = await loadImage(`/api/scene/${encodeURIComponent(state.scene)}/image.png?highlight=${encodeURIComponent(hl)}&t=${Date.now()}`);
  paint();
}

function paint() {
  const cv = $("#canvas");
  cv.width = state.base.width; cv.height = state.base.height;
  const ctx = cv.getContext("2d");
  ctx.drawImage(state.base, 0, 0);
  const tint = new Map();
  state.objects.forEach((o, i) => {
    if (state.question && state.question.object === o.id) tint.set(i + 1, [255, 140, 0]);
    else if (state.clicked.has(o.id)) tint.set(i + 1, [30, 111, 255]);
  });
  if (!tint.size || !state.labels || state.labels.width !== cv.width) return;
  const img = ctx.getImageData(0, 0, cv.width, cv.height);
  const L = state.labels.data, D = img.data;
  for (let p = 0; p < L.length; p += 4) {
    const t = tint.get(L[p]);
    if (t) { D[p] = (D[p] + t[0]) >> 1; D[p + 1] = (D[p + 1] + t[1]) >> 1; D[p + 2] = (D[p + 2] + t[2]) >> 1; }
  }
  ctx.putImageData(img, 0, 0);
}

function objectAt(ev) {
  const cv = $("#canvas"), r = cv.getBoundingClientRect();
  const x = Math.floor((ev.clientX - r.left) * cv.width / r.width);
  const y = Math.floor((ev.clientY - r.top) * cv.height / r.height);
  if (!state.labels || x < 0 || y < 0 || x >= state.labels.width || y >= state.labels.height) return null;
  const k = state.labels.data[(y * state.labels.width + x) * 4];
  return k > 0 ? state.objects[k - 1] : null;
}

function renderClicked() {
  const ids = state.objects.map((o) => o.id).filter((id) => state.clicked.has(id));
  $("#clicked-ids").textContent = ids.length ? ids.join(", ") : "none";
  document.querySelectorAll("#objects tbody tr").forEach((tr) =>
    tr.classList.toggle("clicked", state.clicked.has(tr.dataset.object)));
}

// ------------------------------------------------------------------ looking
function renderLook(r) {
  state.selected = r.selected || [];
  $("#selected-ids").textContent = state.selected.length ? state.selected.join(", ") : "(nothing)";
  $("#selected-ids").dataset.ids = state.selected.join(",");
  $("#selection-prob").textContent = r.prob === null || r.prob === undefined ? (r.note || "") :
    `P(G|x,O) = ${fmt(r.prob)} (${r.method})`;
  $("#objects tbody").innerHTML = (r.objects || []).map((o) =>
    `<tr data-object="${esc(o.id)}" data-selected="${o.selected}" class="${o.selected ? "selected" : ""}">` +
    `<td>${esc(o.id)}</td><td>${fmt(o.p_in_G)}</td><td>${o.selected ? "yes" : ""}</td></tr>`).join("");
  $("#beam tbody").innerHTML = (r.beam || []).map((b) =>
    `<tr><td>${esc(b.logical_form)}</td><td>${fmt(b.p_z_given_x)}</td><td>${fmt(b.p_z_given_selection)}</td></tr>`).join("");
  $("#derivation").textContent = r.derivation || r.note || "";
  const names = Object.keys(Object.values(r.classifiers || {})[0] || {});
  $("#classifiers thead").innerHTML = `<tr><th>object</th>${names.map((n) => `<th>${esc(n)}</th>`).join("")}</tr>`;
  $("#classifiers tbody").innerHTML = Object.entries(r.classifiers || {}).map(([oid, ps]) =>
    `<tr><td>${esc(oid)}</td>${names.map((n) => `<td>${fmt(ps[n], 2)}</td>`).join("")}</tr>`).join("");
  renderClicked();
}

async function look() {
  const r = await api("/api/look", { sentence: $("#sentence").value, scene: state.scene });
  renderLook(r);
  await redraw();
  say(r.note ? r.note : `selected ${state.selected.join(", ") || "nothing"}`, r.note ? "error" : "ok");
}

// ------------------------------------------------------------------ teaching
function hideLesson() {
  $("#lesson").hidden = true;
  $("#lesson-selection").innerHTML = ""; $("#lexemes").innerHTML = ""; $("#readings").innerHTML = "";
}

// the competing readings of the taught sentence, P(z) after this lesson, and how they moved
// over the lessons of that sentence still in the history (a small chart: one line a reading)
function readingsView(sentence) {
  const hist = state.readingHistory.filter((h) => h.sentence === sentence && h.readings.length);
  if (!hist.length) return "";
  const now = hist[hist.length - 1].readings;
  const rows = now.map((r) => `<tr data-form="${esc(r.form)}" data-p="${r.p}"><td>${esc(r.form)}</td>` +
    `<td>${fmt(r.p)}</td><td><span class="bar" style="width:${Math.round(100 * r.p)}px"></span></td></tr>`).join("");
  const forms = now.slice(0, 4).map((r) => r.form);
  const W = 260, H = 90, n = hist.length, colours = ["#1e6fff", "#d9480f", "#2b8a3e", "#862e9c"];
  const x = (i) => (n === 1 ? W / 2 : 10 + (i * (W - 20)) / (n - 1));
  const lines = forms.map((f, k) => {
    const pts = hist.map((h, i) => {
      const r = h.readings.find((q) => q.form === f);
      return `${x(i).toFixed(1)},${(H - 5 - (H - 10) * (r ? r.p : 0)).toFixed(1)}`;
    }).join(" ");
    return `<polyline data-form="${esc(f)}" data-points="${n}" points="${pts}" fill="none" ` +
      `stroke="${colours[k]}" stroke-width="2"></polyline>`;
  }).join("");
  const legend = forms.map((f, k) => `<span style="color:${colours[k]}">&#9632; ${esc(f)}</span>`).join(" ");
  return `<h3>Readings of "${esc(sentence)}"</h3><table id="readings-table"><thead><tr><th>reading</th>` +
    `<th>P</th><th></th></tr></thead><tbody>${rows}</tbody></table>` +
    `<svg id="readings-chart" width="${W}" height="${H}" viewBox="0 0 ${W} ${H}">` +
    `<rect x="0" y="0" width="${W}" height="${H}" fill="#fff" stroke="#ccc"></rect>${lines}</svg>` +
    `<p class="hint">P(reading) after each lesson of this sentence: ${legend}</p>`;
}

function lexemeTable(before, after) {
  const words = Object.keys(after);
  if (!words.length) return "<p>(no lexemes for these words)</p>";
  return words.map((w) => {
    const old = new Map((before[w] || []).map((l) => [l.constants.join(" "), l.weight]));
    const rows = after[w].slice(0, 8).map((l) => {
      const key = l.constants.join(" ") || "(nothing)";
      const b = old.get(l.constants.join(" "));
      const width = Math.min(100, Math.abs(l.weight) * 40);
      return `<span>${esc(w)} → ${esc(key)}</span><span>${fmt(b, 2)}</span><span>${fmt(l.weight, 2)}</span>` +
        `<span><span class="bar ${l.weight < 0 ? "neg" : ""}" style="width:${width}%"></span></span>`;
    }).join("");
    return `<div class="lexeme"><b>lexeme</b><b>before</b><b>after</b><b></b>${rows}</div>`;
  }).join("");
}

function renderLesson(r) {
  $("#lesson").hidden = false;
  const b = r.before.selected || [], a = r.after.selected || [];
  $("#lesson-selection").innerHTML = `selection before: <b>${esc(b.join(", ") || "nothing")}</b> ` +
    `(P = ${fmt(r.before.prob)}), after: <b id="after-ids">${esc(a.join(", ") || "nothing")}</b> (P = ${fmt(r.after.prob)})` +
    (r.lesson.new_words.length ? `; new words: ${esc(r.lesson.new_words.join(", "))} with classifiers ${esc(r.lesson.new_classifiers.join(", "))}` : "");
  $("#lexemes").innerHTML = lexemeTable(r.lexemes_before, r.lexemes_after);
  state.readingHistory.push({ sentence: r.lesson.sentence, readings: r.readings || [] });
  $("#readings").innerHTML = readingsView(r.lesson.sentence);
  $("#lesson-count").textContent = r.lessons;
  $("#taught-words").textContent = (r.taught_words || []).length ? r.taught_words.join(", ") : "none";
  renderLook(r.after);
}

async function teach() {
  const objects = state.objects.map((o) => o.id).filter((id) => state.clicked.has(id));
  const r = await api("/api/teach", { sentence: $("#sentence").value, scene: state.scene, objects });
  renderLesson(r);
  await redraw();
  say(`lesson ${r.lessons} taught: "${r.lesson.sentence}" is ${objects.join(", ") || "nothing"} in ${r.lesson.scene}`, "ok");
}

// how many other scenes "ask me" may propose with "any scene" ticked (the setting measured in
// docs/serve.md, "The model asks")
const ASK_POOL = 4;

async function ask() {
  const pool = $("#ask-any-scene").checked ? ASK_POOL : 0;
  const q = await api("/api/ask", { sentence: $("#sentence").value, scene: state.scene, pool });
  if (q.scene !== state.scene) {  // the model proposes another scene: show it
    $("#scene-select").value = q.scene;
    await showScene(q.scene);
  }
  state.question = q;
  $("#question").dataset.scene = q.scene;
  $("#question").hidden = false;
  $("#question-text").textContent = q.question;
  $("#question").dataset.object = q.object;
  $("#question-gain").textContent = `(expected gain ${fmt(q.gain_bits)} bits of ${fmt(q.prior_entropy_bits)} ` +
    `about the meaning; P(yes) = ${fmt(q.p_yes)})`;
  paint();
  say(`the model asks about ${q.object}${q.proposed_scene ? ` of scene ${q.scene}, shown now` : ""}`, "ok");
}

async function answer(yes) {
  const q = state.question;
  if (!q) throw new Error("no question asked yet");
  const r = await api("/api/answer", { sentence: q.sentence, scene: q.scene, object: q.object, answer: yes });
  state.question = null; $("#question").hidden = true;
  renderLesson(r);
  await redraw();
  say(`answered ${yes ? "yes" : "no"} about ${q.object}: lesson ${r.lessons}`, "ok");
}

// ------------------------------------------------------------------ comparing
function plot(curve) {
  const pts = curve.filter((c) => c.error_max !== undefined && c.error_max !== null);
  if (!pts.length) { $("#compare-plot").innerHTML = ""; return; }
  const W = 420, H = 220, P = 40;
  const xs = pts.map((c) => Math.log10(c.num_samples)), ys = pts.map((c) => c.error_max);
  const x0 = Math.min(...xs), x1 = Math.max(...xs) + 1e-9, y1 = Math.max(...ys, 1e-6) * 1.1;
  const X = (x) => P + (x - x0) / (x1 - x0) * (W - 2 * P), Y = (y) => H - P - y / y1 * (H - 2 * P);
  const path = pts.map((c, i) => `${i ? "L" : "M"}${X(xs[i]).toFixed(1)},${Y(ys[i]).toFixed(1)}`).join(" ");
  const dots = pts.map((c, i) => `<circle cx="${X(xs[i])}" cy="${Y(ys[i])}" r="3"><title>${c.num_samples}: ${fmt(ys[i], 4)}</title></circle>` +
    `<text x="${X(xs[i])}" y="${H - P + 14}" font-size="10" text-anchor="middle">${c.num_samples}</text>`).join("");
  $("#compare-plot").innerHTML = `<svg width="${W}" height="${H}" role="img" aria-label="MC-SAT error against samples">` +
    `<line x1="${P}" y1="${H - P}" x2="${W - P}" y2="${H - P}" stroke="#555"/><line x1="${P}" y1="${P}" x2="${P}" y2="${H - P}" stroke="#555"/>` +
    `<text x="${W / 2}" y="${H - 6}" font-size="11" text-anchor="middle">MC-SAT samples (log scale)</text>` +
    `<text x="4" y="${P - 8}" font-size="11">max |error| vs exact (top ${fmt(y1, 3)})</text>` +
    `<path d="${path}" fill="none" stroke="#1e6fff" stroke-width="2"/>${dots}</svg>`;
}

function wTable(w, objects, classifiers) {
  if (!w || !w.length) return "";
  const head = `<tr><th></th>${classifiers.map((c) => `<th>${esc(c)}</th>`).join("")}</tr>`;
  const rows = w.map((row, j) => `<tr><td>${esc(objects[j])}</td>${row.map((v) => `<td>${fmt(v, 2)}</td>`).join("")}</tr>`);
  return `<details><summary>P(w=1|x,O,G)</summary><table>${head}${rows.join("")}</table></details>`;
}

async function compare() {
  const specs = [...document.querySelectorAll("#compare .spec")].map((i) => i.value.trim()).filter(Boolean);
  const samples = $("#samples").value.split(",").map((s) => s.trim()).filter(Boolean).map(Number);
  const objects = state.objects.map((o) => o.id).filter((id) => state.clicked.has(id));
  const r = await api("/api/compare", { sentence: $("#sentence").value, scene: state.scene, objects, specs, samples });
  $("#compare-table tbody").innerHTML = r.results.map((x) =>
    `<tr data-spec="${esc(x.spec)}"><td>${esc(x.spec)}${x.reference ? " (reference)" : ""}</td><td>${fmt(x.seconds)}</td>` +
    `<td>${fmt(x.prob, 4)}</td><td>${fmt(x.z_error_max, 4)}</td><td>${fmt(x.w_error_max, 4)}</td><td>${fmt(x.error_mean, 4)}</td>` +
    `<td>${fmt(x.ess, 0)}</td><td>${fmt(x.rhat, 3)}</td><td>${(x.z || []).map((v) => fmt(v, 2)).join(" ")}</td>` +
    `<td>${wTable(x.w, r.object_ids, r.classifiers)}</td><td>${esc(x.error || "")}</td></tr>`).join("");
  plot(r.curve || []);
  say(`compared on G = {${r.target.join(", ")}}`, "ok");
}

// ------------------------------------------------------------------ strategy panel (issue 22)
async function strategyPanel() {
  const specs = [...document.querySelectorAll("#strategy-panel .panel-spec")].map((i) => i.value.trim()).filter(Boolean);
  const r = await api("/api/strategy_panel", { num_objects: Number($("#panel-objects").value),
    pointed: Number($("#panel-pointed").value), seed: Number($("#panel-seed").value), specs });
  $("#panel-form").textContent = `${r.form} over ${r.num_objects} objects, G = {${r.pointed.join(", ")}}; errors against ${r.reference}.`;
  $("#panel-table tbody").innerHTML = r.results.map((x) =>
    `<tr data-spec="${esc(x.spec)}"><td>${esc(x.spec)}${x.reference ? " (reference)" : ""}</td>` +
    `<td>${esc(x.method || "")}</td><td>${fmt(x.seconds)}</td>` +
    `<td>${esc(x.status)}</td><td>${esc(x.plan)}</td><td>${x.cost == null ? (x.refused ? "inf" : "-") : Number(x.cost).toExponential(1)}</td>` +
    `<td>${x.log_bound == null ? "-" : Number(x.log_bound).toExponential(1)}</td><td>${fmt(x.log_likelihood, 4)}</td><td>${fmt(x.log_likelihood_se, 2)}</td>` +
    `<td>${x.top_witnesses.map(([o, p]) => `${esc(o)} ${fmt(p, 3)}`).join(", ")}</td>` +
    `<td>${fmt(x.error_max, 4)}</td><td>${esc(x.error || "")}</td></tr>`).join("");
  say(`ran ${r.results.length} strategies on ${r.num_objects} objects`, "ok");
}
// ------------------------------------------------------------------ end strategy panel

// ------------------------------------------------------------------ the rest
async function refreshState(selectScene) {
  const s = await api("/api/state");
  state.token = s.upload_token;
  $("#model-info").textContent = s.source;
  $("#taught-words").textContent = s.taught_words.length ? s.taught_words.join(", ") : "none";
  $("#lesson-count").textContent = s.lessons.length;
  const sel = $("#scene-select");
  const cur = selectScene || sel.value;
  sel.innerHTML = s.scenes.map((x) => `<option value="${esc(x.id)}">${esc(x.id)} (${x.objects} objects)</option>`).join("");
  if (cur && s.scenes.some((x) => x.id === cur)) sel.value = cur;
  return s;
}

async function upload() {
  const form = new FormData($("#upload-form"));
  for (const [k, v] of [...form.entries()]) { if (v instanceof File && !v.name) form.delete(k); }
  const info = await api("/api/upload", form);
  await refreshState(info.id);
  await showScene(info.id);
  say(`uploaded as ${info.id}: ${info.objects.length} objects`, "ok");
}

function wire() {
  $("#canvas").addEventListener("click", (ev) => {
    const o = objectAt(ev);
    if (!o) return;
    if (state.clicked.has(o.id)) state.clicked.delete(o.id); else state.clicked.add(o.id);
    renderClicked(); paint();
  });
  $("#scene-select").addEventListener("change", action(() => showScene($("#scene-select").value)));
  $("#look-btn").addEventListener("click", action(look));
  $("#sentence").addEventListener("keydown", (ev) => { if (ev.key === "Enter") action(look)(ev); });
  $("#teach-btn").addEventListener("click", action(teach));
  $("#ask-btn").addEventListener("click", action(ask));
  $("#answer-yes").addEventListener("click", action(() => answer(true)));
  $("#answer-no").addEventListener("click", action(() => answer(false)));
  $("#compare-btn").addEventListener("click", action(compare));
  $("#panel-btn").addEventListener("click", action(strategyPanel));   // strategy panel (issue 22)
  $("#upload-form").addEventListener("submit", action(upload));
  $("#undo-btn").addEventListener("click", action(async () => {
    const r = await api("/api/undo", {});
    state.readingHistory.pop();
    $("#lesson-count").textContent = r.lessons;
    $("#taught-words").textContent = r.taught_words.length ? r.taught_words.join(", ") : "none";
    hideLesson();  // the lesson it showed is gone
    say(`undid the lesson "${r.undone.sentence}" on ${r.undone.scene}`, "ok");
    if ($("#sentence").value.trim()) await look();
  }));
  $("#reset-btn").addEventListener("click", action(async () => {
    await api("/api/reset", {});
    state.readingHistory = [];
    $("#lesson-count").textContent = "0"; $("#taught-words").textContent = "none"; hideLesson();
    if ($("#sentence").value.trim() && state.scene) await look();
    say("every lesson forgotten", "ok");
  }));
  $("#save-btn").addEventListener("click", action(async () => {
    const r = await api("/api/save", { name: $("#save-name").value.trim() });
    say(`saved the taught model (${r.lessons} lessons) to ${r.path}`, "ok");
  }));
}

wire();
action(async () => {
  const s = await refreshState();
  if (s.scenes.length) await showScene($("#scene-select").value);
  document.body.dataset.ready = "1";
})();
