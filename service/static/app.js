// The demo page: forms generated from the API's own descriptions (/v1/methods,
// /v1/simplifiers, /v1/colormaps), job submission and long polling, and the viewer.
import { schemaForm } from "./schema-form.js";
import { sampleFile } from "./sample.js";

const $ = (selector) => document.querySelector(selector);
const KEY_STORAGE = "salience-api-key";

// --- the API -----------------------------------------------------------------------

class ApiError extends Error {
  constructor(status, error) {
    super(error.message);
    this.status = status;
    this.code = error.code;
    this.field = error.field;
  }
}

let apiKey = sessionStorage.getItem(KEY_STORAGE) || "";
const authHeaders = () => (apiKey ? { "X-API-Key": apiKey } : {});

// Relative paths, so that the page works behind a path prefix too.
async function api(path, { method = "GET", body } = {}) {
  let res;
  try {
    res = await fetch(path, { method, body, headers: authHeaders() });
  } catch (exc) {
    throw new ApiError(0, { code: "network_error", message: `could not reach the service (${exc.message})` });
  }
  const text = await res.text();
  let data = null;
  try {
    data = JSON.parse(text);
  } catch {
    // Not JSON (a proxy's error page, say): shown below as it came.
  }
  if (!res.ok) {
    throw new ApiError(res.status, data?.error ?? {
      code: `http_${res.status}`, message: text.slice(0, 300) || res.statusText });
  }
  return data;
}

// --- messages ----------------------------------------------------------------------

// Errors are shown as the API words them: code, message and the field it names.
function showError(error) {
  const box = $("#error");
  if (!error) {
    box.hidden = true;
    return;
  }
  if (error.status === 401) askForKey(error.message);
  const code = document.createElement("strong");
  code.textContent = error.code || "error";
  const parts = [code, ` ${error.message}`];
  if (error.field) {
    const field = document.createElement("code");
    field.textContent = error.field;
    parts.push(document.createElement("br"), "field: ", field);
  }
  box.replaceChildren(...parts);
  box.dataset.code = error.code || "";
  box.hidden = false;
}

function askForKey(message) {
  $("#key-panel").hidden = false;
  $("#key-message").textContent = message;
  $("#api-key").focus();
}

function notice(html) {
  const box = $("#notice");
  box.innerHTML = html;
  box.hidden = false;
}

// --- the viewer, which needs three.js from node_modules --------------------------------

const viewer = import("./viewer.js").then(
  (module) => {
    try {
      return { module, instance: new module.Viewer($("#viewer"), { onChange: showLevel }) };
    } catch (exc) {
      notice(`The 3D viewer needs WebGL, which this browser did not provide (${exc.message}). ` +
        "Jobs still run, and their results can be downloaded.");
      return null;
    }
  },
  () => {
    notice("The 3D viewer needs three.js, which is not installed on this server: run " +
      "<code>npm ci</code> in the Salience checkout (<code>make serve</code> does) and restart " +
      "the service. Jobs still run, and their results can be downloaded.");
    return null;
  },
);

// --- forms -------------------------------------------------------------------------

const state = { methods: [], methodForms: {}, colormaps: {}, simplifiers: [], simplifierForm: null,
  files: null, jobId: null, watch: 0, job: null };

async function init() {
  showError(null);
  let methods;
  try {
    methods = (await api("v1/methods")).methods;
  } catch (exc) {
    $("#methods").replaceChildren();
    showError(exc);
    return;
  }
  $("#key-panel").hidden = true;
  state.methods = methods;
  buildMethods(methods);
  await Promise.all([loadColormaps(), loadSimplifiers()]);
  for (const id of ["#file", "#sample"]) $(id).disabled = false;
  const fromHash = new URLSearchParams(location.hash.slice(1)).get("job");
  if (fromHash) watch(fromHash);
  document.body.dataset.ready = "1";
}

function buildMethods(methods) {
  const box = $("#methods");
  box.replaceChildren();
  methods.forEach((m, i) => {
    const wrap = document.createElement("div");
    wrap.className = "method";
    const head = document.createElement("label");
    const use = document.createElement("input");
    use.type = "checkbox";
    // One method is enough to start (more cost more time): the product's default,
    // learned, where the server has it, else the first.
    use.checked = methods.some((x) => x.name === "learned") ? m.name === "learned" : i === 0;
    use.dataset.method = m.name;
    head.append(use, ` ${m.title}`);
    const ref = document.createElement("div");
    ref.className = "muted";
    ref.textContent = m.reference;
    const details = document.createElement("details");
    details.innerHTML = "<summary>Parameters</summary>";
    const fields = document.createElement("div");
    details.append(fields);
    const reset = document.createElement("button");
    reset.type = "button";
    reset.textContent = "Reset to the paper's defaults";
    details.append(reset);
    state.methodForms[m.name] = schemaForm(fields, m.parameters, m.defaults, `param-${m.name}`);
    reset.onclick = () => state.methodForms[m.name].reset();
    wrap.append(head, ref, details);
    box.append(wrap);
  });
}

async function loadColormaps() {
  let list;
  try {
    list = await api("v1/colormaps");
  } catch (exc) {
    // An older server without the endpoint: the spec still takes the default map.
    $("#colormap").add(new Option("heat", "heat"));
    return;
  }
  for (const select of [$("#colormap"), $("#view-colormap")]) {
    select.replaceChildren(...list.colormaps.map((c) => new Option(c.name, c.name)));
    select.value = list.default;
  }
  for (const c of list.colormaps) state.colormaps[c.name] = c.srgb;
}

// LODs need a simplifier; while none is registered (404/500 from /v1/simplifiers) the
// LOD controls stay hidden and the rest of the page works.
async function loadSimplifiers() {
  let simplifiers;
  try {
    simplifiers = (await api("v1/simplifiers")).simplifiers;
    if (!simplifiers.length) throw new ApiError(404, { code: "none", message: "no simplifiers registered" });
  } catch (exc) {
    const note = $("#lod-unavailable");
    note.textContent = `LODs are not available on this server (${exc.message}).`;
    note.hidden = false;
    return;
  }
  state.simplifiers = simplifiers;
  const select = $("#simplifier");
  select.replaceChildren(...simplifiers.map((s) => new Option(s.title, s.name)));
  // The spec's default simplifier, when the server has it.
  select.value = simplifiers.some((s) => s.name === "saliency_weighted") ? "saliency_weighted"
    : simplifiers[0].name;
  select.onchange = showSimplifier;
  showSimplifier();
  $("#lod-panel").hidden = false;
}

function showSimplifier() {
  const s = state.simplifiers.find((x) => x.name === $("#simplifier").value);
  $("#simplifier-about").textContent =
    `${s.reference}${s.needs_saliency ? " · guided by the saliency map" : " · ignores saliency (baseline)"}`;
  state.simplifierForm = schemaForm($("#simplifier-params"), s.parameters, s.defaults, `simp-${s.name}`);
}

// The job spec from the forms; parameters only where they differ from the defaults.
function buildSpec() {
  const methods = {};
  for (const box of document.querySelectorAll("#methods input[data-method]")) {
    if (box.checked) methods[box.dataset.method] = state.methodForms[box.dataset.method].changed();
  }
  const spec = { methods, colormap: $("#colormap").value || undefined };
  if ($("#integrate-enabled").checked) {
    // Scan integration computes the segmenting map only and makes a point set.
    const method = $("#segment-method").value;
    return { methods: { [method]: methods[method] || {} }, colormap: spec.colormap,
      segment: { saliency: method }, integrate: {} };
  }
  if (!$("#lod-panel").hidden && $("#lod-enabled").checked) {
    spec.lods = $("#lod-ratios").value.split(/[\s,]+/).filter(Boolean)
      .map((t) => (Number.isFinite(Number(t)) ? Number(t) : t));
    spec.simplifier = { name: $("#simplifier").value, params: state.simplifierForm.changed() };
  }
  if ($("#smooth-enabled").checked) spec.smooth = { s: Number($("#smooth-s").value) };
  if ($("#sample-enabled").checked) spec.sample = { points: Number($("#sample-points").value) };
  if ($("#segment-enabled").checked) {
    const method = $("#segment-method").value;
    if (!(method in methods)) methods[method] = {};
    spec.segment = { saliency: method };
  }
  return spec;
}

// --- jobs --------------------------------------------------------------------------

// One model, or several files in one upload: a .gltf with the .bin and image files it
// names, or the frames of an animation (the API tells them apart).
async function submit(files) {
  files = Array.from(files);
  state.files = files;
  $("#rerun").disabled = false;
  showError(null);
  const more = files.length > 1 ? ` and ${files.length - 1} more` : "";
  setStatus(`Uploading ${files[0].name}${more}…`, 0);
  const form = new FormData();
  for (const file of files) form.append("file", file, file.name);
  form.append("spec", JSON.stringify(buildSpec()));
  let job;
  try {
    job = await api("v1/jobs", { method: "POST", body: form });
  } catch (exc) {
    setStatus("Not submitted.", null);
    showError(exc);
    return;
  }
  history.replaceState(null, "", `#job=${job.id}`); // a reload or a shared link reopens it
  await watch(job.id, job);
}

// Long polling: each GET waits up to a second for the job to finish, so a finished job
// shows at once and a running one updates its progress every second.
async function watch(id, job = null) {
  const token = ++state.watch; // a newer job stops this loop
  state.jobId = id;
  $("#downloads").replaceChildren();
  let failures = 0;
  for (;;) {
    try {
      job = await api(`v1/jobs/${id}?wait=${job ? 1 : 0}`);
      failures = 0;
    } catch (exc) {
      if (token !== state.watch) return;
      if (exc.status === 0 && ++failures < 30) { // the service restarting: keep trying
        setStatus(`Lost the service, retrying… (${exc.message})`, null);
        await new Promise((r) => setTimeout(r, 1000));
        continue;
      }
      setStatus("", null);
      showError(exc);
      return;
    }
    if (token !== state.watch) return;
    showProgress(job);
    if (!["queued", "running"].includes(job.status)) break;
  }
  state.job = job;
  $("#cancel").hidden = true;
  showDownloads(job);
  if (job.status === "succeeded") await showResult(job);
  else if (job.error) showError(job.error);
  document.body.dataset.jobStatus = job.status;
}

function setStatus(text, fraction) {
  $("#job-status").textContent = text;
  const bar = $("#progress");
  bar.hidden = fraction === null;
  if (fraction !== null) bar.value = fraction;
}

function showProgress(job) {
  const pct = Math.round(job.progress.fraction * 100);
  const stage = job.progress.stage ? ` · ${job.progress.stage}` : "";
  const cached = job.cached_from ? " (reused an identical earlier job)" : "";
  const took = job.timings ? ` in ${Object.values(job.timings).reduce((a, b) => a + b, 0).toFixed(1)} s` : "";
  setStatus(`${job.input.name}: ${job.status}${stage} · ${pct} %${job.status === "succeeded" ? took : ""}${cached}`,
    job.status === "succeeded" ? 1 : job.progress.fraction);
  $("#cancel").hidden = !["queued", "running"].includes(job.status);
  document.body.dataset.jobStatus = job.status;
}

async function cancel() {
  try {
    await api(`v1/jobs/${state.jobId}`, { method: "DELETE" });
  } catch (exc) {
    showError(exc);
  }
}

function showDownloads(job) {
  const list = $("#downloads");
  list.replaceChildren(...job.artifacts.map((a) => {
    const li = document.createElement("li");
    const link = document.createElement("a");
    link.href = a.url;
    link.download = a.name;
    link.textContent = a.name;
    // A plain link cannot send the key; fetch it with the header and save the blob.
    link.onclick = (event) => {
      if (!apiKey) return;
      event.preventDefault();
      download(a);
    };
    li.append(link, ` ${(a.size / 1024).toFixed(a.size < 10240 ? 1 : 0)} KiB`);
    return li;
  }));
}

async function download(artifact) {
  const res = await fetch(artifact.url, { headers: authHeaders() });
  if (!res.ok) {
    showError((await res.json().catch(() => null))?.error ?? { code: `http_${res.status}`, message: res.statusText });
    return;
  }
  const url = URL.createObjectURL(await res.blob());
  const a = Object.assign(document.createElement("a"), { href: url, download: artifact.name });
  a.click();
  setTimeout(() => URL.revokeObjectURL(url), 10000);
}

// --- results -----------------------------------------------------------------------

async function showResult(job) {
  const v = await viewer;
  const lods = job.stats?.lods || [];
  showLodTable(job, lods);
  if (!v) return;
  const byName = Object.fromEntries(job.artifacts.map((a) => [a.name, a.url]));
  // The smoothed mesh, when the job made one, is the last level after the LODs.
  // A scan integration job has one model, its integrated point set.
  const urls = [byName["saliency.glb"] || byName["integrated.glb"],
    ...lods.map((_, i) => byName[`lod${i + 1}.glb`]),
    ...(byName["smoothed.glb"] ? [byName["smoothed.glb"]] : [])];
  let attributes;
  try {
    attributes = await v.instance.load(urls, authHeaders());
  } catch (exc) {
    showError({ code: "viewer_error", message: `could not show the model: ${exc.message}` });
    return;
  }
  $("#viewer-empty").hidden = true;
  // Colour-by choices are the methods found in the GLB, labelled by their API names.
  const names = Object.fromEntries(state.methods.map((m) => [v.module.attributeFor(m.name), m.name]));
  names[v.module.attributeFor("salient_regions")] = "salient regions (segment)";
  const pick = $("#view-method");
  pick.replaceChildren(...attributes.map((a) => new Option(names[a] || a.slice(10), a)));
  pick.value = v.module.attributeFor(job.spec.color_by);
  $("#view-colormap").value = job.spec.colormap;
  const slider = $("#lod-slider");
  slider.max = String(urls.length - 1);
  slider.value = "0";
  $("#lod-controls").hidden = urls.length === 1;
  $("#points-control").hidden = !byName["samples.ply"];
  if (byName["samples.ply"]) {
    v.instance.loadPoints(byName["samples.ply"], authHeaders(), $("#points").checked)
      .catch((exc) => showError({ code: "viewer_error", message: `could not show samples.ply: ${exc.message}` }));
  }
  $("#toolbar").hidden = false;
  await v.instance.set({ attribute: pick.value, level: 0, compare: $("#compare").checked,
    wireframe: $("#wireframe").checked, ...colormap(job.spec.colormap, v) });
}

// The viewer's colour table (linear RGB) and the legend, for one map.
function colormap(name, v) {
  const srgb = state.colormaps[name];
  if (!srgb) return { colormap: name, table: null };
  drawLegend(srgb);
  return { colormap: name, table: v.module.linearTable(srgb) };
}

// The legend is drawn from the same 256 entries the model is coloured with.
function drawLegend(srgb) {
  const canvas = $("#legend-bar");
  const ctx = canvas.getContext("2d");
  const img = ctx.createImageData(srgb.length, 1);
  srgb.forEach((rgb, i) => {
    img.data.set([...rgb.map((c) => Math.round(c * 255)), 255], i * 4);
  });
  canvas.width = srgb.length;
  ctx.putImageData(img, 0, 0);
  $("#legend").hidden = false;
}

const percent = (x) => (x === undefined || x === null ? "–" : `${(x * 100).toPrecision(3)} %`);

function showLodTable(job, lods) {
  const table = $("#lod-table");
  table.hidden = lods.length === 0;
  if (!lods.length) return;
  const s = job.stats;
  const rows = [[0, "original", s.surface_faces, s.surface_vertices, null, null, null],
    ...lods.map((l) => [l.level, `LOD ${l.level}`, l.faces, l.vertices, l.hausdorff?.max,
      l.hausdorff?.mean, l.salient_region?.max])];
  table.tBodies[0].replaceChildren(...rows.map(([level, label, faces, vertices, hmax, hmean, smax]) => {
    const tr = document.createElement("tr");
    tr.dataset.level = level;
    for (const text of [label, faces?.toLocaleString("en"), vertices?.toLocaleString("en"),
      percent(hmax), percent(hmean), percent(smax)]) {
      tr.insertCell().textContent = text ?? "–";
    }
    tr.onclick = () => { $("#lod-slider").value = String(level); setLevel(); };
    return tr;
  }));
}

// Labels and the highlighted table row follow whatever the viewer shows.
function showLevel(view) {
  const lods = state.job?.stats?.lods || [];
  const s = state.job.stats;
  const faces = (i) => (i === 0 || i > lods.length ? s.surface_faces
    : lods[i - 1].faces).toLocaleString("en");
  const name = (i) => (i === 0 ? "original" : i > lods.length ? "smoothed" : `LOD ${i}`);
  // A scan integration job shows points, not faces.
  $("#lod-label").textContent = s.surface_faces === undefined
    ? `integrated · ${(s.points ?? 0).toLocaleString("en")} points`
    : `${name(view.level)} · ${faces(view.level)} faces`;
  const side = view.compare && view.level > 0;
  $("#label-left").textContent = side ? `${name(0)} · ${faces(0)} faces` : "";
  $("#label-right").textContent = side ? `${name(view.level)} · ${faces(view.level)} faces` : "";
  for (const tr of $("#lod-table").tBodies[0].rows) {
    tr.classList.toggle("current", Number(tr.dataset.level) === view.level);
  }
  const method = $("#view-method").selectedOptions[0]?.textContent || "";
  $("#legend-title").textContent = `${method} saliency · ${view.colormap}`;
}

async function setLevel() {
  const v = await viewer;
  if (v) await v.instance.set({ level: Number($("#lod-slider").value), compare: $("#compare").checked });
}

// --- wiring ------------------------------------------------------------------------

function wire() {
  const drop = $("#drop");
  $("#file").onchange = (e) => e.target.files.length && submit(e.target.files);
  // The whole page takes a dropped file: a drop that missed the box would otherwise make
  // the browser navigate away to the file.
  document.addEventListener("dragover", (e) => { e.preventDefault(); drop.classList.add("over"); });
  document.addEventListener("dragleave", (e) => { if (!e.relatedTarget) drop.classList.remove("over"); });
  document.addEventListener("drop", (e) => {
    e.preventDefault();
    drop.classList.remove("over");
    if (!$("#file").disabled && e.dataTransfer.files.length) submit(e.dataTransfer.files);
  });
  $("#sample").onclick = () => submit([sampleFile()]);
  $("#rerun").onclick = () => state.files && submit(state.files);
  $("#cancel").onclick = cancel;
  $("#key-form").onsubmit = (e) => {
    e.preventDefault();
    apiKey = $("#api-key").value.trim();
    sessionStorage.setItem(KEY_STORAGE, apiKey);
    init();
  };
  $("#view-method").onchange = async (e) => (await viewer)?.instance.set({ attribute: e.target.value });
  $("#view-colormap").onchange = async (e) => {
    const v = await viewer;
    if (v) await v.instance.set(colormap(e.target.value, v));
  };
  $("#lod-slider").oninput = setLevel;
  $("#compare").onchange = setLevel;
  $("#wireframe").onchange = async (e) => (await viewer)?.instance.set({ wireframe: e.target.checked });
  $("#points").onchange = async (e) => (await viewer)?.instance.set({ points: e.target.checked });
}

wire();
init();
// For the browser test and for curious people in the console.
window.salience = { viewer, state, buildSpec };
