// AcousticFusion fleet viewer: polls the API once a second and draws one merged map top-down (its
// points, every robot's trajectory, ground truth dashed through the map's joint ATE alignment, loops),
// plus the robot status and ATE tables. What it drew is counted in #viewer-status's data attributes.
"use strict";

const PALETTE = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#17becf"];
const LOOP_STYLE = {
  accepted: { color: "#2a9d3a", dash: [] },
  pending: { color: "#e09b18", dash: [4, 3] },
  rejected_consistency: { color: "#c0392b", dash: [2, 3] },
  rejected_graph: { color: "#c0392b", dash: [2, 3] },
};

const groundTruth = {}; // robot -> { key, poses: [[x, y, z]] }
let updates = 0;

function $(id) { return document.getElementById(id); }

async function getJSON(url) {
  const r = await fetch(url, { cache: "no-store" });
  if (!r.ok) {
    let detail = r.statusText;
    try { detail = (await r.json()).detail; } catch (_) { /* not JSON */ }
    throw new Error(url + ": " + r.status + " " + detail);
  }
  return r.json();
}

function colorOf(robots, id) {
  const i = robots.indexOf(id);
  return PALETTE[(i < 0 ? 0 : i) % PALETTE.length];
}

function fmt(x) { return x === null || x === undefined ? "-" : x.toFixed(4); }

function ago(ms, now) {
  if (!ms) return "never";
  const s = Math.max(0, (now - ms) / 1000);
  if (s < 120) return s.toFixed(0) + " s ago";
  if (s < 7200) return (s / 60).toFixed(0) + " min ago";
  if (s < 172800) return (s / 3600).toFixed(1) + " h ago";
  return new Date(ms).toISOString().slice(0, 16).replace("T", " ");
}

// p_est = R^T (p_gt - t) / s for the alignment p_gt = s R p_est + t (q = [x, y, z, w]).
function unalign(a, p) {
  const d = [p[0] - a.translation[0], p[1] - a.translation[1], p[2] - a.translation[2]];
  const [x, y, z, w] = a.rotation;
  // Rotate by the conjugate quaternion.
  const qx = -x, qy = -y, qz = -z;
  const tx = 2 * (qy * d[2] - qz * d[1]);
  const ty = 2 * (qz * d[0] - qx * d[2]);
  const tz = 2 * (qx * d[1] - qy * d[0]);
  const r = [
    d[0] + w * tx + (qy * tz - qz * ty),
    d[1] + w * ty + (qz * tx - qx * tz),
    d[2] + w * tz + (qx * ty - qy * tx),
  ];
  return [r[0] / a.scale, r[1] / a.scale, r[2] / a.scale];
}

function axesFor(plane, samples) {
  if (plane === "xy") return [0, 1];
  if (plane === "xz") return [0, 2];
  if (plane === "yz") return [1, 2];
  // Auto: the axis along which everything varies least is "up".
  const n = samples.length;
  if (n < 2) return [0, 2];
  const mean = [0, 0, 0], v = [0, 0, 0];
  for (const p of samples) for (let k = 0; k < 3; k++) mean[k] += p[k] / n;
  for (const p of samples) for (let k = 0; k < 3; k++) v[k] += (p[k] - mean[k]) ** 2;
  const up = v.indexOf(Math.min(...v));
  return [[1, 2], [0, 2], [0, 1]][up];
}

async function refresh() {
  const [robots, graph, loops, ate] = await Promise.all([
    getJSON("api/v1/robots"), getJSON("api/v1/graph"), getJSON("api/v1/loops"), getJSON("api/v1/ate"),
  ]);
  const ids = robots.robots.map(r => r.id);

  // Merged map: the chosen one if it still exists, else the one with most keyframes.
  const sel = $("merged-select");
  const labels = graph.merged_maps.map(m => m.id.label);
  const chosen = sel.value;
  sel.innerHTML = '<option value="">largest</option>' +
    labels.map(l => `<option value="${l}"${l === chosen ? " selected" : ""}>${l}</option>`).join("");
  let merged = labels.includes(chosen) ? chosen : null;
  if (!merged && graph.merged_maps.length) {
    merged = graph.merged_maps.slice().sort((a, b) => b.keyframes - a.keyframes)[0].id.label;
  }

  const mapUrl = "api/v1/map?format=json&max_points=60000" + (merged ? "&merged=" + encodeURIComponent(merged) : "");
  const withPoses = robots.robots.filter(r => r.keyframes > 0 || r.epochs.length > 0);
  const [map, ...trajectories] = await Promise.all([
    merged ? getJSON(mapUrl) : Promise.resolve({ points: [], robot: [], robots: [] }),
    ...withPoses.map(r => getJSON("api/v1/robots/" + encodeURIComponent(r.id) + "/trajectory?frame=world")),
  ]);

  // Ground truth changes rarely: fetch it again only when its size or source changed.
  for (const r of robots.robots) {
    if (!r.ground_truth) { delete groundTruth[r.id]; continue; }
    const key = r.ground_truth.poses + "|" + r.ground_truth.source;
    if (!groundTruth[r.id] || groundTruth[r.id].key !== key) {
      const gt = await getJSON("api/v1/robots/" + encodeURIComponent(r.id) + "/groundtruth");
      groundTruth[r.id] = { key, poses: gt.poses.map(p => p.t) };
    }
  }

  // Ground truth is drawn in the merged map's frame through the inverse of its joint alignment.
  const joint = ate.merged.find(j => j.merged.robot + ":" + j.merged.epoch === merged && j.alignment);
  draw(ids, merged, map, trajectories, loops, ate, joint);
  tables(robots, ate, ids);
  const g = graph.stats;
  $("graph-line").textContent = `graph v${graph.graph_version}: ${g.nodes} nodes, ${g.edges} edges, loops ` +
    `${graph.loops.accepted} accepted / ${graph.loops.pending} pending / ` +
    `${graph.loops.rejected_consistency + graph.loops.rejected_graph} rejected, last optimisation ` +
    `${g.last_optimise_ms.toFixed(1)} ms`;
}

function draw(ids, merged, map, trajectories, loops, ate, joint) {
  const canvas = $("map");
  const ctx = canvas.getContext("2d");
  ctx.clearRect(0, 0, canvas.width, canvas.height);

  const tracks = trajectories.map(t => ({
    robot: t.robot,
    poses: t.poses.filter(p => p.merged_map === merged).map(p => p.t),
  })).filter(t => t.poses.length > 0);
  const gts = [];
  if (joint) {
    for (const robot of joint.robots) {
      const g = groundTruth[robot];
      if (g && g.poses.length) gts.push({ robot, poses: g.poses.map(p => unalign(joint.alignment, p)) });
    }
  }
  const loopLines = loops.loops.filter(l => l.merged_map === merged && l.from_position && l.to_position);

  const samples = [];
  for (const t of tracks) samples.push(...t.poses);
  if (samples.length < 2) samples.push(...map.points);
  const [a, b] = axesFor($("plane-select").value, samples);

  let minU = Infinity, maxU = -Infinity, minV = Infinity, maxV = -Infinity;
  const grow = p => {
    minU = Math.min(minU, p[a]); maxU = Math.max(maxU, p[a]);
    minV = Math.min(minV, p[b]); maxV = Math.max(maxV, p[b]);
  };
  map.points.forEach(grow);
  tracks.forEach(t => t.poses.forEach(grow));
  gts.forEach(t => t.poses.forEach(grow));

  let drawnPoints = 0, drawnPoses = 0, drawnLoops = 0;
  if (Number.isFinite(minU)) {
    const margin = 20;
    const scale = Math.min((canvas.width - 2 * margin) / Math.max(maxU - minU, 1e-3),
                           (canvas.height - 2 * margin) / Math.max(maxV - minV, 1e-3));
    const cu = (minU + maxU) / 2, cv = (minV + maxV) / 2;
    const X = p => canvas.width / 2 + (p[a] - cu) * scale;
    const Y = p => canvas.height / 2 - (p[b] - cv) * scale;

    // Points, lightly, in their robot's colour.
    ctx.globalAlpha = 0.5;
    map.points.forEach((p, i) => {
      ctx.fillStyle = colorOf(ids, map.robots[map.robot[i]]);
      ctx.fillRect(X(p) - 1, Y(p) - 1, 2, 2);
      drawnPoints++;
    });
    ctx.globalAlpha = 1;

    const line = (poses, color, dash, width) => {
      ctx.strokeStyle = color; ctx.setLineDash(dash); ctx.lineWidth = width;
      ctx.beginPath();
      poses.forEach((p, i) => (i ? ctx.lineTo(X(p), Y(p)) : ctx.moveTo(X(p), Y(p))));
      ctx.stroke();
    };
    gts.forEach(t => line(t.poses, colorOf(ids, t.robot), [6, 4], 1.5));
    tracks.forEach(t => {
      line(t.poses, colorOf(ids, t.robot), [], 2);
      drawnPoses += t.poses.length;
      const last = t.poses[t.poses.length - 1];
      ctx.fillStyle = colorOf(ids, t.robot);
      ctx.beginPath(); ctx.arc(X(last), Y(last), 5, 0, 2 * Math.PI); ctx.fill();
    });
    loopLines.forEach(l => {
      const s = LOOP_STYLE[l.status] || LOOP_STYLE.pending;
      line([l.from_position, l.to_position], s.color, s.dash, 1);
      drawnLoops++;
    });
    ctx.setLineDash([]);
    // Scale bar of 1, 2 or 5 times a power of ten metres, 50 to 125 pixels long.
    const decade = Math.pow(10, Math.floor(Math.log10(50 / scale)));
    const meters = [1, 2, 5, 10].map(f => f * decade).find(m => m * scale >= 50);
    ctx.strokeStyle = "#333"; ctx.lineWidth = 2;
    ctx.beginPath(); ctx.moveTo(10, canvas.height - 10); ctx.lineTo(10 + meters * scale, canvas.height - 10); ctx.stroke();
    ctx.fillStyle = "#333"; ctx.fillText(+meters.toPrecision(3) + " m", 14, canvas.height - 14);
  } else {
    ctx.fillStyle = "#888";
    ctx.fillText("no merged map yet", canvas.width / 2 - 40, canvas.height / 2);
  }

  $("legend").innerHTML = ids.map(id => `<span><i style="background:${colorOf(ids, id)}"></i>${id}</span>`).join("") +
    '<span>solid: estimate, dashed: ground truth; loops: green accepted, orange pending, red rejected</span>';
  const st = $("viewer-status").dataset;
  st.points = drawnPoints;
  st.trajectories = tracks.length;
  st.trajectoryPoses = drawnPoses;
  st.groundTruth = gts.length;
  st.loops = drawnLoops;
  st.merged = merged || "";
}

function tables(robots, ate, ids) {
  const now = robots.server_time_ms;
  $("robots").tBodies[0].innerHTML = robots.robots.map(r =>
    `<tr><td><i style="display:inline-block;width:10px;height:10px;background:${colorOf(ids, r.id)}"></i> ${r.id}</td>` +
    `<td class="${r.status} l">${r.status}</td><td>${ago(r.last_seen_ms, now)}</td><td>${r.epochs.length}</td>` +
    `<td>${r.keyframes}</td><td class="l">${r.merged_map ? r.merged_map.label : "-"}</td></tr>`).join("");
  const row = (cls, name, map, s, err) => s
    ? `<tr class="${cls}"><td>${name}</td><td class="l">${map}</td><td>${s.pairs}</td><td>${fmt(s.rmse)}</td>` +
      `<td>${fmt(s.mean)}</td><td>${fmt(s.median)}</td><td>${fmt(s.std)}</td><td>${fmt(s.min)}</td><td>${fmt(s.max)}</td></tr>`
    : `<tr class="${cls}"><td>${name}</td><td class="l">${map}</td><td colspan="7" class="l">${err || "-"}</td></tr>`;
  const label = m => (m ? m.robot + ":" + m.epoch : "-");
  const rows = ate.rows.map(r => row("", r.robot, label(r.merged), r.stats, r.error))
    .concat(ate.merged.map(j => row("joint", "joint " + j.robots.join(","), label(j.merged), j.stats, j.error)))
    .concat(ate.fleet ? [row("fleet", "fleet", label(ate.fleet.merged), ate.fleet.stats, ate.fleet.error)] : []);
  $("ate").tBodies[0].innerHTML = rows.join("");
  $("ate-note").textContent = `alignment ${ate.align}, association within ${ate.max_diff} s` +
    (ate.fleet_note ? "; fleet: " + ate.fleet_note : "");
  const st = $("viewer-status").dataset;
  st.robots = robots.robots.length;
  st.ateRows = rows.length;
}

async function loop() {
  const st = $("viewer-status").dataset;
  try {
    await refresh();
    st.error = "";
  } catch (e) {
    st.error = String(e.message || e);
    $("graph-line").textContent = "error: " + st.error;
  }
  st.updates = ++updates;
  setTimeout(loop, 1000);
}

$("merged-select").addEventListener("change", () => refresh().catch(() => {}));
$("plane-select").addEventListener("change", () => refresh().catch(() => {}));
loop();
