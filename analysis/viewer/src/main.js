// movi's offline viewer: draws one run's day on a canvas from the JSON that
// analysis/viewer/build.py embeds in the page (<script id="movi-data">). No network: the
// page is one file, this bundle inlined. Layers: zone choropleth (reject rate, mean wait,
// requests; with a forecast table the policy's forecast, the idle vehicles and their
// difference at the latest forecast update before the frame), zone outlines, vehicles by state, requests made since the previous frame and
// rejects. A time slider and a play button move through the sampled minutes.
//
// Test hooks (tests/python/check_viewer.py): `#t=I` opens at frame I; `#selftest` draws
// two frames, compares their pixels and writes the result into <body data-selftest=...>;
// every error is counted in <body data-errors>.
import {
  interpolateReds, interpolateViridis, interpolateBlues, interpolateOranges, interpolateGreens,
  interpolateRdBu,
} from "d3-scale-chromatic";

const STATES = ["idle", "dispatched", "en_route", "occupied"];
const STATE_COLOURS = ["#2ca02c", "#1f77b4", "#ff7f0e", "#9467bd"];
const LAYERS = {
  none: null,
  reject_rate: { label: "reject rate", scale: interpolateReds },
  mean_wait_min: { label: "mean wait, min", scale: interpolateViridis },
  requests: { label: "requests", scale: interpolateBlues },
  // Time-varying (data.forecast): one value per zone at each forecast update.
  forecast: { label: "forecast, requests/h", scale: interpolateOranges, timed: "rate" },
  idle: { label: "idle vehicles", scale: interpolateGreens, timed: "idle" },
  imbalance: { label: "idle − forecast/h", scale: interpolateRdBu, timed: "diff" },
};

let errors = 0;
function noteError(msg) {
  errors += 1;
  document.body.dataset.errors = String(errors);
  const box = document.getElementById("errors");
  if (box) box.textContent += msg + "\n";
}
window.addEventListener("error", (e) => noteError(String(e.message)));

function decode(b64, Type) {
  const bin = atob(b64);
  const bytes = new Uint8Array(bin.length);
  for (let i = 0; i < bin.length; i++) bytes[i] = bin.charCodeAt(i);
  return new Type(bytes.buffer);
}

function main() {
  document.body.dataset.errors = "0";
  const data = JSON.parse(document.getElementById("movi-data").textContent);
  const canvas = document.getElementById("map");
  const ctx = canvas.getContext("2d");
  const [lon0, lon1, lat0, lat1] = data.bounds;
  const q = data.quantum; // degrees per position unit
  const vx = data.positions ? decode(data.positions.x, Int16Array) : new Int16Array(0);
  const vy = data.positions ? decode(data.positions.y, Int16Array) : new Int16Array(0);
  const vs = data.positions ? decode(data.positions.state, Uint8Array) : new Uint8Array(0);
  const offsets = data.positions ? data.positions.offsets : [0];
  const times = data.times;
  const req = data.requests; // {t: [...], x: [...], y: [...], rejected: [...]}

  const aspect = Math.cos(((lat0 + lat1) / 2) * Math.PI / 180);
  const W = canvas.width, H = canvas.height;
  const sx = W / ((lon1 - lon0) * aspect), sy = H / (lat1 - lat0);
  const s = Math.min(sx, sy);
  const ox = (W - (lon1 - lon0) * aspect * s) / 2, oy = (H - (lat1 - lat0) * s) / 2;
  const px = (lon) => ox + (lon - lon0) * aspect * s;
  const py = (lat) => H - oy - (lat - lat0) * s;

  const slider = document.getElementById("slider");
  const play = document.getElementById("play");
  const layerSel = document.getElementById("layer");
  const clock = document.getElementById("clock");
  const counts = document.getElementById("counts");
  slider.max = String(Math.max(times.length - 1, 0));

  // The timed layers' values per zone id at update k, and one scale for the whole day
  // (so colours compare across times).
  const fc = data.forecast;
  function timedValues(kind, k) {
    const out = new Map();
    fc.zones.forEach((id, j) => {
      const v = kind === "diff" ? fc.idle[k][j] - fc.rate[k][j] : fc[kind][k][j];
      out.set(id, v);
    });
    return out;
  }
  const timedMax = {};
  if (fc) for (const kind of ["rate", "idle", "diff"]) {
    let m = 0;
    for (let k = 0; k < fc.times.length; k++) for (const v of timedValues(kind, k).values()) m = Math.max(m, Math.abs(v));
    timedMax[kind] = m;
  }
  function updateAt(t) {
    let k = 0;
    while (k + 1 < fc.times.length && fc.times[k + 1] <= t) k++;
    return k;
  }

  function drawZones(layer, t) {
    let spec = LAYERS[layer];
    if (spec && spec.timed && !fc) spec = null;
    let vmax = 0;
    let value = (z) => z[layer];
    let colour = (v) => spec.scale(vmax > 0 ? 0.1 + 0.9 * v / vmax : 0.1);
    if (spec && spec.timed) {
      const k = updateAt(t);
      const vals = timedValues(spec.timed, k);
      value = (z) => (vals.has(z.id) ? vals.get(z.id) : null);
      vmax = timedMax[spec.timed];
      // Diverging: red where the forecast exceeds the idle vehicles, blue where idle exceed it.
      if (spec.timed === "diff") colour = (v) => spec.scale(vmax > 0 ? 0.5 + 0.5 * v / vmax : 0.5);
    } else if (spec) {
      for (const z of data.zones) if (z[layer] != null) vmax = Math.max(vmax, z[layer]);
    }
    for (const z of data.zones) {
      ctx.beginPath();
      for (const ring of z.rings) {
        for (let i = 0; i < ring.length; i += 2) {
          const x = px(ring[i]), y = py(ring[i + 1]);
          if (i === 0) ctx.moveTo(x, y); else ctx.lineTo(x, y);
        }
        ctx.closePath();
      }
      const v = spec ? value(z) : null;
      if (v != null) {
        ctx.fillStyle = colour(v);
        ctx.fill();
      }
      ctx.strokeStyle = "#999";
      ctx.lineWidth = 0.5;
      ctx.stroke();
    }
    const lo = spec && spec.timed === "diff" ? -vmax : 0;
    const when = spec && spec.timed
      ? ` (forecast of ${new Date(data.start_ms + fc.times[updateAt(t)] * 1000).toISOString().slice(11, 16)})`
      : "";
    document.getElementById("legend-layer").textContent = spec
      ? `${spec.label}: ${lo.toFixed(1)} … ${vmax.toFixed(layer === "requests" ? 0 : 2)}${when}`
      : (LAYERS[layer] ? "no forecast in this run (output.forecast = true)" : "");
  }

  function draw(i) {
    ctx.fillStyle = "#ffffff";
    ctx.fillRect(0, 0, W, H);
    const t = times[i] ?? 0;
    drawZones(layerSel.value, t);
    const a = offsets[i] ?? 0, b = offsets[i + 1] ?? a;
    const n = [0, 0, 0, 0];
    for (let k = a; k < b; k++) {
      const st = vs[k];
      n[st] += 1;
      ctx.fillStyle = STATE_COLOURS[st];
      ctx.fillRect(px(lon0 + vx[k] * q) - 1.5, py(lat0 + vy[k] * q) - 1.5, 3, 3);
    }
    const prev = i > 0 ? times[i - 1] : t - data.every_s;
    let shown = 0, rej = 0, reqIn = 0, rejIn = 0;
    for (let k = 0; k < req.t.length; k++) {
      const rt = req.t[k];
      if (rt < t && req.w[k]) { reqIn += 1; rejIn += req.rejected[k]; }
      if (rt < prev || rt >= t) continue;
      const x = px(lon0 + req.x[k] * q), y = py(lat0 + req.y[k] * q);
      if (req.rejected[k]) {
        rej += 1;
        ctx.strokeStyle = "#d62728";
        ctx.lineWidth = 1.5;
        ctx.beginPath();
        ctx.moveTo(x - 4, y - 4); ctx.lineTo(x + 4, y + 4);
        ctx.moveTo(x + 4, y - 4); ctx.lineTo(x - 4, y + 4);
        ctx.stroke();
      } else {
        shown += 1;
        ctx.fillStyle = "#444";
        ctx.fillRect(x - 1, y - 1, 2, 2);
      }
    }
    const when = new Date(data.start_ms + t * 1000);
    clock.textContent = when.toISOString().slice(0, 16).replace("T", " ") +
      `  (frame ${i + 1}/${times.length})`;
    const rate = reqIn ? (100 * rejIn / reqIn).toFixed(1) : "0.0";
    counts.textContent = STATES.map((st, k) => `${st} ${n[k]}`).join(" · ") +
      ` — requests this frame ${shown + rej}, rejected ${rej}; running reject rate ${rate} %`;
    document.body.dataset.frame = String(i);
    document.body.dataset.vehiclesDrawn = String(b - a);
  }

  let timer = null;
  slider.addEventListener("input", () => draw(Number(slider.value)));
  layerSel.addEventListener("change", () => draw(Number(slider.value)));
  play.addEventListener("click", () => {
    if (timer) { clearInterval(timer); timer = null; play.textContent = "▶ play"; return; }
    play.textContent = "❚❚ pause";
    timer = setInterval(() => {
      const next = (Number(slider.value) + 1) % times.length;
      slider.value = String(next);
      draw(next);
    }, 100);
  });

  const hash = window.location.hash;
  const m = /t=(\d+)/.exec(hash);
  if (m) slider.value = String(Math.min(Number(m[1]), times.length - 1));
  const l = /layer=(\w+)/.exec(hash);
  if (l && l[1] in LAYERS) layerSel.value = l[1];
  draw(Number(slider.value));

  if (hash.includes("selftest")) {
    const snap = () => ctx.getImageData(0, 0, W, H).data;
    const moveTo = (i) => {
      slider.value = String(i);
      slider.dispatchEvent(new Event("input"));
    };
    moveTo(0);
    const first = snap();
    moveTo(Math.floor(times.length / 2));
    const second = snap();
    let changed = 0, coloured = 0;
    for (let k = 0; k < first.length; k += 4) {
      if (first[k] !== second[k] || first[k + 1] !== second[k + 1] || first[k + 2] !== second[k + 2]) changed++;
      if (second[k] !== 255 || second[k + 1] !== 255 || second[k + 2] !== 255) coloured++;
    }
    document.body.dataset.selftest = JSON.stringify({
      frames: times.length, changed_pixels: changed, coloured_pixels: coloured,
      vehicles_drawn: Number(document.body.dataset.vehiclesDrawn),
    });
  }
}

try {
  main();
} catch (e) {
  noteError(String(e && e.stack ? e.stack : e));
}
