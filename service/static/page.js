// owrt's map page: open any scene, radio map or plan of this service (#scene=<id>, #radiomap=<id>,
// #plan=<id>), read values under the pointer, place a transmitter and compute a radio map.
import * as maplibregl from "./vendor/maplibre-gl.mjs";

const $ = (id) => document.getElementById(id);
// what the page shows now; tests and the browser console read it as window.owrt
const state = { key: localStorage.getItem("owrt.key") || "", scene: null, radiomap: null, site: null, ready: null };
window.owrt = state;

class ApiError extends Error {
  constructor(status, body) {
    const detail = Array.isArray(body?.detail)
      ? body.detail.map((d) => `${d.field}: ${d.message}`).join("; ") : (body?.detail ?? "");
    super(`${status} ${body?.code ?? "error"}: ${detail}`);
    this.status = status;
  }
}

function authHeaders() { return state.key ? { Authorization: `Bearer ${state.key}` } : {}; }

async function api(path, options = {}) {
  const response = await fetch(path, { ...options, headers: { ...authHeaders(), ...(options.headers || {}) } });
  const body = (response.headers.get("content-type") || "").includes("json") ? await response.json() : null;
  if (!response.ok) throw new ApiError(response.status, body);
  return body;
}

function say(text) { $("message").textContent = text || ""; }
const absolute = (path) => location.origin + path; // not new URL(): it would escape the {z}/{x}/{y} of tile templates

const GROUND_COLOURS = { water: "#3b7fc4", vegetation: "#4f9d4a", pavement: "#8d8f94" }; // as the chips in page.css


// --- the map --------------------------------------------------------------------------------
async function createMap() {
  const config = await api("/config.json");
  $("key-field").hidden = !config.auth;
  $("key").value = state.key;
  const style = { version: 8, sources: {}, layers: [{ id: "background", type: "background", paint: { "background-color": "#e6eaee" } }] };
  if (config.basemap_url) {
    style.sources.basemap = { type: "raster", tiles: [config.basemap_url], tileSize: 256, attribution: config.basemap_attribution || "" };
    style.layers.push({ id: "basemap", type: "raster", source: "basemap" });
  }
  const map = new maplibregl.Map({
    container: "map", style, center: [0, 20], zoom: 1, maxPitch: 70,
    // the service's own tiles and GeoJSON carry the API key; nothing else does
    transformRequest: (url) => (new URL(url, location.href).origin === location.origin ? { url, headers: authHeaders() } : { url }),
  });
  map.addControl(new maplibregl.NavigationControl({ visualizePitch: true }));
  map.addControl(new maplibregl.ScaleControl({ unit: "metric" }));
  map.on("error", (event) => { console.error(event.error); say(String(event.error?.message || event.error)); });
  await new Promise((resolve) => map.on("load", resolve));
  return map;
}

function removeLayers(map, ids) {
  for (const id of ids) {
    if (map.getLayer(id)) map.removeLayer(id);
    if (map.getSource(id)) map.removeSource(id);
  }
}

class Superseded extends Error {} // a newer hash was opened while this one loaded

function stillCurrent(generation) { if (generation !== undefined && generation !== opening) throw new Superseded(); }

async function showScene(map, id, generation) {
  if (state.scene?.id === id) return state.scene;
  const view = await api(`/scenes/${id}/map.json`);
  stillCurrent(generation);
  map.setTerrain(null);
  removeLayers(map, ["buildings", "square", "radiomap", "ground", "terrain"]);
  if (view.terrain) { // the meshed ground's heights, terrarium-encoded: the radio map and buildings drape on it
    map.addSource("terrain", { type: "raster-dem", tiles: [absolute(view.terrain)], tileSize: 256, encoding: "terrarium", maxzoom: 18 });
    if ($("show-terrain").checked) map.setTerrain({ source: "terrain" });
  }
  $("terrain-field").hidden = !view.terrain;
  map.addSource("ground", { type: "geojson", data: absolute(view.ground) });
  map.addLayer({
    id: "ground", type: "fill", source: "ground", layout: { visibility: $("show-ground").checked ? "visible" : "none" },
    paint: { "fill-color": ["match", ["get", "class"], ...Object.entries(GROUND_COLOURS).flat(), "#000"], "fill-opacity": 0.65 },
  });
  map.addSource("square", { type: "geojson", data: { type: "Feature", geometry: view.square, properties: {} } });
  map.addLayer({ id: "square", type: "line", source: "square", paint: { "line-color": "#c2185b", "line-width": 2 } });
  map.addSource("buildings", { type: "geojson", data: absolute(view.buildings) });
  map.addLayer({
    id: "buildings", type: "fill-extrusion", source: "buildings",
    layout: { visibility: $("show-buildings").checked ? "visible" : "none" },
    paint: {
      "fill-extrusion-color": "#b9bcc4", "fill-extrusion-opacity": 0.85, "fill-extrusion-base": 0,
      "fill-extrusion-height": ["-", ["get", "top_z_m"], ["get", "base_z_m"]],
    },
  });
  map.fitBounds([view.bounds.slice(0, 2), view.bounds.slice(2)], { padding: 30, duration: 0 });
  forgetScene();
  state.scene = view;
  sceneToggles(true);
  $("new-map").hidden = false;
  $("layers").hidden = false;
  return view;
}

const TITLES = {
  rss: "RSS", path_gain: "path gain", sinr: "SINR", server: "best server", covered: "covered", source: "source of each value",
  rsrp: "RSRP", rsrq: "RSRQ", throughput: "throughput", coverage_probability: "coverage probability",
};

function showLegend(view, band) {
  const legend = view.legends[band];
  const name = TITLES[view.kind === "plan" || legend.palette ? band : view.metric] || band; // a category: its own title
  const units = legend.palette ? "" : ` [${legend.units}]`;
  $("legend-title").textContent = `${name}${units}, ${(view.frequency_hz / 1e9).toPrecision(4)} GHz`;
  const labels = $("legend-labels").children;
  let texts;
  if (legend.palette) { // a colour per value: sectors, or not covered / covered
    const n = legend.palette.length;
    const stops = legend.palette.map((c, i) => `${c} ${(100 * i) / n}% ${(100 * (i + 1)) / n}%`);
    $("legend-bar").style.background = `linear-gradient(to right, ${stops.join(", ")})`;
    texts = [legend.names[0], n > 2 ? "…" : "", legend.names[n - 1]];
  } else {
    const [low, high] = legend.range_db;
    $("legend-bar").style.background = `linear-gradient(to right, ${view.colormap.join(", ")})`;
    texts = [`≤ ${low.toFixed(0)}`, ((low + high) / 2).toFixed(0), high.toFixed(0)]; // values below take its lowest colour
  }
  texts.forEach((text, i) => { labels[i].textContent = text; });
  $("legend").hidden = false;
}

const markers = [];
state.markers = markers;
function showTransmitters(transmitters) {
  markers.splice(0).forEach((m) => m.remove());
  transmitters.forEach((tx, i) => {
    const at = [tx.longitude, tx.latitude];
    const pattern = tx.pattern || "iso";
    if (pattern === "tr38901") { // a sector's boresight: a wedge on the ground, turned with the map (dipoles are round)
      const beam = Object.assign(document.createElement("div"), { className: "beam" });
      markers.push(new maplibregl.Marker({ element: beam, anchor: "center", rotation: tx.azimuth_deg || 0,
        rotationAlignment: "map", pitchAlignment: "map" }).setLngLat(at).addTo(state.map));
    }
    const element = document.createElement("div");
    element.className = "tx-marker";
    const name = tx.name || `tx${i}`;
    element.append(Object.assign(document.createElement("div"), { className: "arrow" }),
      Object.assign(document.createElement("div"), { className: "label", textContent: name }));
    element.title = `${name}: ${tx.height_agl} m above ground, ${tx.power_dbm} dBm, ${pattern}`
      + (pattern === "tr38901" ? `, azimuth ${tx.azimuth_deg || 0}°, downtilt ${tx.downtilt_deg || 0}°` : "");
    markers.push(new maplibregl.Marker({ element, anchor: "bottom" }).setLngLat(at).addTo(state.map));
  });
}

function showLayers(map, view) { // a radio map's or a plan's bands, legend and transmitters
  state.radiomap = view;
  $("readout").hidden = true; // it read another map until the pointer moves
  const bands = $("band");
  bands.replaceChildren(...view.bands.map((name) => new Option(name, name)));
  bands.value = view.band;
  $("band-field").hidden = view.bands.length <= 2; // one transmitter: its band is the strongest
  showBand(map, bands.value);
  showTransmitters(view.transmitters);
  return view;
}

async function showRadiomap(map, id, generation) {
  const view = await api(`/radiomaps/${id}/map.json`);
  stillCurrent(generation);
  await showScene(map, view.scene_id, generation);
  return showLayers(map, view);
}

async function showPlan(map, id, generation) { // a plan spans many scenes: its area's square, no buildings
  const view = await api(`/plans/${id}/map.json`);
  stillCurrent(generation);
  map.setTerrain(null);
  removeLayers(map, ["buildings", "square", "radiomap", "ground", "terrain"]);
  forgetScene();
  $("terrain-field").hidden = true;
  sceneToggles(false);
  map.addSource("square", { type: "geojson", data: { type: "Feature", geometry: view.square, properties: {} } });
  map.addLayer({ id: "square", type: "line", source: "square", paint: { "line-color": "#c2185b", "line-width": 2 } });
  map.fitBounds([view.bounds.slice(0, 2), view.bounds.slice(2)], { padding: 30, duration: 0 });
  $("layers").hidden = false;
  return showLayers(map, view);
}

function sceneToggles(shown) { // the buildings and ground classes belong to a scene, not to a plan
  for (const id of ["show-buildings", "show-ground"]) $(id).parentElement.hidden = !shown;
}

function forgetScene() { // a transmitter placed on another scene does not carry over
  state.scene = null;
  state.site = null;
  siteMarker?.remove();
  siteMarker = null;
  $("site").textContent = "no transmitter placed";
  $("submit").disabled = true;
  $("new-map").hidden = true;
}

function showBand(map, band) {
  const view = state.radiomap;
  if (!view) return;
  state.band = band;
  removeLayers(map, ["radiomap"]);
  map.addSource("radiomap", {
    type: "raster", tiles: [`${absolute(view.tiles)}?band=${encodeURIComponent(band)}`], tileSize: 256, bounds: view.bounds,
    maxzoom: 19,
  });
  map.addLayer({
    id: "radiomap", type: "raster", source: "radiomap",
    paint: { "raster-resampling": "nearest", "raster-opacity": Number($("opacity").value), "raster-fade-duration": 0 },
  }, "square");
  showLegend(view, band);
}

// --- the readout under the pointer ------------------------------------------------------------
let readoutTimer = null;
let readoutAsked = 0;
function readout(lngLat) {
  clearTimeout(readoutTimer);
  readoutTimer = setTimeout(async () => {
    const view = state.radiomap;
    if (!view) return;
    const asked = ++readoutAsked;
    const { lng, lat } = lngLat.wrap(); // the map repeats the world east and west
    const band = encodeURIComponent(state.band);
    let point;
    try {
      point = await api(`${view.value}?longitude=${lng}&latitude=${lat}&band=${band}`);
    } catch (error) {
      say(error.message);
      return;
    }
    if (asked !== readoutAsked || state.radiomap?.id !== view.id) return; // asked again meanwhile, or another map
    const box = $("readout");
    const sigma = point.sigma_db === null ? "" : ` ± ${point.sigma_db.toFixed(2)}`;
    const names = view.legends[point.band].names; // a categorical band reads out the name of its value
    const shown = point.value === null ? "no value"
      : names ? names[point.value] : `${point.value.toFixed(2)} ${point.units}${sigma}`;
    box.textContent = `${shown}  ${lat.toFixed(6)}°, ${lng.toFixed(6)}°`;
    Object.assign(box.dataset, { value: point.value ?? "", latitude: lat, longitude: lng, radiomap: view.id, band: point.band });
    box.hidden = false;
  }, 40);
}

// --- jobs, downloads, opening by hash ------------------------------------------------------------
async function refreshJobs() {
  let listed;
  try {
    listed = (await api("/jobs?limit=50")).jobs;
  } catch (error) {
    say(error.message);
    return [];
  }
  const list = $("jobs");
  list.replaceChildren(...listed.map((job) => {
    const item = document.createElement("li");
    item.dataset.id = job.id;
    item.dataset.kind = job.kind;
    item.dataset.status = job.status;
    const open = state.radiomap?.id === job.id || (!state.radiomap && state.scene?.id === job.id);
    item.className = open ? "open" : "";
    const what = job.kind === "scene" && job.place
      ? `scene ${job.place.latitude.toFixed(4)}, ${job.place.longitude.toFixed(4)} ±${job.place.radius_m} m` : job.kind;
    const progress = job.status === "running" ? ` ${job.stage || ""} ${job.progress || ""}` : "";
    const label = document.createElement("span");
    label.append(`${what} `, Object.assign(document.createElement("span"), { className: "id", textContent: job.id.slice(0, 8) }));
    const status = Object.assign(document.createElement("span"), { className: `status-${job.status}`, textContent: job.status + progress });
    item.append(label, status);
    if (job.status === "succeeded" && job.kind !== "site" && job.kind !== "point") { // points: files only
      item.onclick = () => { location.hash = `${job.kind}=${job.id}`; };
    }
    return item;
  }));
  return listed;
}

async function showDownloads(kind, id) {
  const job = await api(`/${kind}s/${id}`);
  const names = { zip: "scene zip", provenance: "provenance", geotiff: "GeoTIFF", png: "PNG", statistics: "statistics",
    sinr_png: "SINR PNG", summary: "summary" };
  $("downloads").replaceChildren(...Object.entries(job.links).filter(([k]) => names[k]).map(([k, href]) => {
    const item = document.createElement("li");
    const link = document.createElement("a");
    link.href = href;
    link.textContent = names[k];
    link.download = "";
    if (state.key) link.onclick = (event) => { event.preventDefault(); download(href); };
    item.append(link);
    return item;
  }));
}

async function download(href) { // with a key, a plain link cannot send it: fetch, then save the blob
  const response = await fetch(href, { headers: authHeaders() });
  if (!response.ok) {
    say(`${response.status}: ${href} could not be downloaded`);
    return;
  }
  const url = URL.createObjectURL(await response.blob());
  const link = Object.assign(document.createElement("a"), { href: url, download: href.split("/").pop() });
  link.click();
  URL.revokeObjectURL(url);
}

let opening = 0; // the newest openFromHash call: an older one that finishes later draws nothing more
async function openFromHash(map) {
  const generation = ++opening;
  const match = location.hash.match(/^#(scene|radiomap|plan)=([0-9a-f]{20})$/);
  let kind, id;
  if (match) {
    [, kind, id] = match;
  } else { // nothing asked for: the newest finished radio map, else the newest scene
    const done = (await refreshJobs()).filter((j) => j.status === "succeeded");
    const pick = done.find((j) => j.kind === "radiomap") || done.find((j) => j.kind === "scene");
    if (!pick || generation !== opening) return;
    [kind, id] = [pick.kind, pick.id];
  }
  state.ready = null;
  say("");
  try {
    if (kind === "radiomap") await showRadiomap(map, id, generation);
    else if (kind === "plan") await showPlan(map, id, generation);
    else {
      removeLayers(map, ["radiomap"]);
      state.radiomap = null;
      $("legend").hidden = true;
      $("band-field").hidden = true;
      $("readout").hidden = true;
      showTransmitters([]);
      await showScene(map, id, generation);
    }
    if (generation !== opening) return;
    $("current").textContent = `${kind} ${id}`;
    await showDownloads(kind, id);
  } catch (error) {
    if (error instanceof Superseded) return;
    say(error.message);
    return;
  }
  if (generation !== opening) return;
  map.once("idle", () => { state.ready = id; });
  map.triggerRepaint();
  refreshJobs();
}

// --- placing a transmitter and computing a radio map ----------------------------------------
let siteMarker = null;
function placeSite(clicked) {
  if (!state.scene) return;
  const lngLat = clicked.wrap(); // the map repeats the world east and west
  state.site = { longitude: lngLat.lng, latitude: lngLat.lat };
  if (!siteMarker) {
    const element = Object.assign(document.createElement("div"), { className: "site-marker" });
    siteMarker = new maplibregl.Marker({ element }).setLngLat(lngLat).addTo(state.map);
  }
  siteMarker.setLngLat(lngLat);
  $("site").textContent = `transmitter at ${lngLat.lat.toFixed(6)}°, ${lngLat.lng.toFixed(6)}°`;
  $("submit").disabled = false;
}

async function submitRadiomap(event) {
  event.preventDefault();
  const form = new FormData(event.target);
  const number = (name) => Number(form.get(name));
  const body = {
    scene_id: state.scene.id,
    transmitters: [{
      ...state.site, height_agl: number("height_agl"), power_dbm: number("power_dbm"), pattern: form.get("pattern"),
      azimuth_deg: number("azimuth_deg"), downtilt_deg: number("downtilt_deg"),
    }],
    frequency_hz: number("frequency_ghz") * 1e9, cell_size_m: number("cell_size"),
    samples_per_tx: Math.round(number("samples_per_tx")), max_depth: Math.round(number("max_depth")),
    diffraction: form.get("diffraction") === "on", metric: form.get("metric"),
  };
  const status = $("submit-status");
  let job;
  try {
    job = await api("/radiomaps", { method: "POST", body: JSON.stringify(body), headers: { "content-type": "application/json" } });
  } catch (error) {
    status.textContent = error.message;
    return;
  }
  status.dataset.id = job.id;
  while (job.status === "queued" || job.status === "running") {
    status.textContent = `${job.id.slice(0, 8)}: ${job.status} ${job.stage || ""} ${job.progress || ""}`;
    await new Promise((resolve) => setTimeout(resolve, 1000));
    try {
      job = await api(`/radiomaps/${job.id}`);
    } catch (error) {
      status.textContent = error.message; // the store or the network is away for now: keep asking
    }
  }
  status.textContent = job.status === "succeeded" ? `${job.id.slice(0, 8)}: done`
    : `${job.id.slice(0, 8)}: failed: ${job.error?.code}: ${job.error?.detail}`;
  status.dataset.status = job.status;
  if (job.status === "succeeded") location.hash = `radiomap=${job.id}`;
}

// --- start ------------------------------------------------------------------------------
async function main() {
  const map = await createMap();
  state.map = map;
  map.on("mousemove", (event) => readout(event.lngLat));
  map.on("click", (event) => placeSite(event.lngLat));
  $("radiomap-form").addEventListener("submit", submitRadiomap);
  $("key").addEventListener("change", (event) => {
    state.key = event.target.value;
    localStorage.setItem("owrt.key", state.key);
    openFromHash(map);
  });
  const visible = (id, on) => { if (map.getLayer(id)) map.setLayoutProperty(id, "visibility", on ? "visible" : "none"); };
  $("show-buildings").addEventListener("change", (event) => visible("buildings", event.target.checked));
  $("show-ground").addEventListener("change", (event) => visible("ground", event.target.checked));
  $("show-terrain").addEventListener("change", (event) => {
    if (map.getSource("terrain")) map.setTerrain(event.target.checked ? { source: "terrain" } : null);
  });
  $("opacity").addEventListener("input", (event) => {
    if (map.getLayer("radiomap")) map.setPaintProperty("radiomap", "raster-opacity", Number(event.target.value));
  });
  $("band").addEventListener("change", (event) => showBand(map, event.target.value));
  window.addEventListener("hashchange", () => openFromHash(map));
  await openFromHash(map);
  await refreshJobs();
  setInterval(() => { if (document.visibilityState === "visible") refreshJobs(); }, 2000);
}

main().catch((error) => { console.error(error); say(error.message); });
