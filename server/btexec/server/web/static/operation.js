// The operation page: the tree live over SSE (Last-Event-ID resumes a dropped stream exactly),
// node details, the blackboard, the world camera, controls and a replay timeline.
import { api, badge, duration, el, post, session, time } from "/static/common.js";
import { Graph, keyOf } from "/static/graph.js";

const id = decodeURIComponent(location.pathname.split("/").pop());
const main = document.getElementById("operation");
// What the browser tests read: latencies (ms from an event's time to its DOM update), camera
// frames shown, the graph's first render time, events applied, their sequences, repeats.
const probe = (window.__btexec = {
  latencies: [], frames: 0, renderMs: null, events: 0, sequences: [], duplicates: 0, scriptMs: 0,
  flushes: 0, // DOM passes that applied events: one per animation frame, not one per event
});

let op = null;            // the operation as first loaded
let graph = null;
const live = new Map();   // node key -> state now
const history = new Map(); // node key -> [{sequence, state, time, reason, message}]
const events = [];        // every event seen, in order
const initial = new Map(); // node key -> state before the first event of this execution
let snapshotSequence = 0; // events up to here are already in the loaded tree
let replayAt = null;      // null: live; else how many events the view shows
let selected = null;
let operationState = "";
let source = null;
let canControl = true; // false for a viewer's token: every control stays disabled

const CONTROLS = {
  start: ["ACCEPTED"],
  suspend: ["RUNNING"],
  resume: ["SUSPENDING", "SUSPENDED"],
  step: ["SUSPENDED"],
  next: ["SUSPENDED"],
  continue: ["SUSPENDING", "SUSPENDED"],
  cancel: ["RUNNING", "SUSPENDING", "SUSPENDED"],
  rerun: ["SUCCEEDED", "FAILED", "CANCELED"],
};

function setOperationState(state) {
  operationState = state;
  main.dataset.operationState = state;
  document.getElementById("op-state").replaceChildren(badge(state));
  for (const [action, states] of Object.entries(CONTROLS)) {
    const button = document.getElementById(`btn-${action}`);
    button.disabled = !canControl || !states.includes(state);
    button.title = canControl ? "" : "a viewer's token: controls are disabled";
  }
}

function nodeDuration(key, upTo = Infinity) {
  const changes = (history.get(key) || []).filter((c) => c.sequence <= upTo);
  const start = changes.find((c) => c.state === "RUNNING" || c.state === "SELECTED");
  if (!start) return "";
  const end = [...changes].reverse().find((c) => ["SUCCEEDED", "FAILED", "CANCELED"].includes(c.state));
  if (!end) return upTo === Infinity ? "…" : "";
  return duration(end.time - start.time);
}

function durations(upTo = Infinity) {
  const map = new Map();
  for (const key of history.keys()) map.set(key, nodeDuration(key, upTo));
  return map;
}

function record(event) {
  const key = keyOf(event.tree_id, event.node_id);
  if (!initial.has(key)) initial.set(key, event.old_state);
  if (!history.has(key)) history.set(key, []);
  history.get(key).push({
    sequence: event.sequence, state: event.new_state, time: event.time,
    reason: event.failure_reason, message: event.failure_message,
  });
  return key;
}

function onEvent(event) {
  events.push(event);
  probe.events = events.length;
  probe.sequences.push(event.sequence);
  if (event.blackboard) {
    // A write, not a state change: the replay reads it from `events`.
  } else if (event.operation_state) {
    // Shown with the frame's node updates, after them: a page that says SUCCEEDED already
    // shows every node's final state.
    if (event.sequence > snapshotSequence) pendingOperations.push(event);
  } else if (event.tree_id || event.node_id) {
    const key = record(event);
    if (event.sequence > snapshotSequence) {
      live.set(key, event.new_state);
      if (replayAt === null) {
        if (!dirty.has(key)) dirty.set(key, []);
        dirty.get(key).push(event.new_state);
        if (event.time) pendingTimes.push(event.time);
      }
    }
    if (selected && keyOf(selected.tree_id, selected.node_id) === key) detailsDirty = true;
  }
  if (replayAt === null && event.sequence > snapshotSequence) refreshBlackboardSoon();
  scheduleFlush();
}

// Events only change the model above; the DOM follows once per animation frame. A burst of
// hundreds of events then costs one style recalculation, not one per event, so the page keeps
// painting and answering clicks while a 2,000-node tree streams thousands of events.
// Node key -> the states it went through since the last frame: each is written in turn, so
// the DOM still shows every state in order (writes only, no layout read between them).
const dirty = new Map();
let pendingTimes = [];    // event times not yet shown: their latency is measured when drawn
let detailsDirty = false;
let pendingOperations = []; // operation-state events not yet shown, in order
let flushQueued = false;

function scheduleFlush() {
  if (flushQueued) return;
  flushQueued = true;
  // A hidden tab gets no animation frames: a timer keeps its DOM current all the same.
  if (document.visibilityState === "visible") requestAnimationFrame(flush);
  else setTimeout(flush, 100);
}

function flush() {
  flushQueued = false;
  if (dirty.size || pendingOperations.length) probe.flushes++;
  if (replayAt === null) {
    for (const [key, states] of dirty) {
      for (const state of states.slice(0, -1)) graph.update(key, state);
      graph.update(key, states[states.length - 1], nodeDuration(key));
    }
    const now = Date.now();
    for (const t of pendingTimes) probe.latencies.push(now - t);
  }
  dirty.clear();
  pendingTimes = [];
  const operations = pendingOperations;
  pendingOperations = [];
  for (const event of operations) {
    setOperationState(event.operation_state);
    document.getElementById("suspended-at").textContent =
      ["SUSPENDING", "SUSPENDED"].includes(event.operation_state) && event.node_name
        ? `${event.operation_state.toLowerCase()} at ${event.node_name}: ${event.failure_message}` : "";
    refreshSummary();
  }
  if (detailsDirty && selected) showDetails(selected);
  detailsDirty = false;
  updateTimeline();
}

// A full redraw (a fold, new breakpoint marks) draws each row at one state. Live, the states
// events brought since the last frame are drawn first, in order: a redraw straight to `live`
// would skip them (a row born RUNNING never showed ACCEPTED -> RUNNING), and the next frame
// would then write them again after the newest one, backwards.
function relayout() {
  if (replayAt === null && (dirty.size || pendingOperations.length)) flush();
  graph.render(replayAt === null ? live : stateAt(replayAt), durations());
}

function listen(after) {
  source?.close();
  const status = document.getElementById("stream-status");
  source = new EventSource(`/api/operations/${id}/events?after=${after}`);
  source.onopen = () => { status.textContent = "live"; };
  source.onmessage = (message) => {
    const sequence = Number(message.lastEventId);
    if (events.length && sequence <= events[events.length - 1].sequence) {
      probe.duplicates++; // the stream resumed too early: never apply an event twice
      return;
    }
    const began = performance.now();
    onEvent(JSON.parse(message.data));
    probe.scriptMs += performance.now() - began;
  };
  source.addEventListener("end", () => {
    source.close();
    status.textContent = "run ended";
    refreshOperation();
  });
  source.addEventListener("failure", (message) => {
    source.close();
    status.textContent = `stream: ${JSON.parse(message.data).error}`;
  });
  source.onerror = () => { status.textContent = "reconnecting…"; };
}

let summaryTimer = null;

// The summary line (execution, times, failure) after an operation-level event.
function refreshSummary() {
  if (summaryTimer) return;
  summaryTimer = setTimeout(async () => {
    summaryTimer = null;
    try {
      showSummary(await api(`/api/operations/${id}/summary`));
    } catch (error) {
      // the next event tries again
    }
  }, 100);
}

async function refreshOperation() {
  try {
    const fresh = await api(`/api/operations/${id}/summary`);
    if (flushQueued) flush(); // the stream's last events first, then the final state
    setOperationState(fresh.state);
    showSummary(fresh);
    refreshBlackboard();
  } catch (error) {
    document.getElementById("stream-status").textContent = error.message;
  }
}

function showSummary(current) {
  document.getElementById("title").textContent = `${current.tree_name || "tree"} · ${current.id}`;
  const parts = [`execution ${current.execution}`];
  if (current.creator) parts.push(`by ${current.creator}`);
  if (current.start_time) parts.push(`started ${time(current.start_time)}`);
  if (current.duration_ms !== null) parts.push(`took ${duration(current.duration_ms)}`);
  document.getElementById("summary").textContent = parts.join(" · ");
  const failure = current.failure;
  document.getElementById("failure").textContent = failure
    ? `${failure.node ? failure.node + " " : ""}${failure.reason ? "(" + failure.reason + "): " : ""}${failure.node_message || failure.message}`
    : "";
}

function showDetails(node) {
  selected = node;
  const key = keyOf(node.tree_id, node.node_id);
  const box = document.getElementById("details");
  const rows = [["kind", node.kind], ["tree", node.tree_id], ["node id", String(node.node_id)]];
  if (node.guard) rows.push(["condition", node.guard]);
  if (node.skill) rows.push(["skill", node.skill]);
  if (node.result_key) rows.push(["result key", node.result_key]);
  if (node.timeout_s !== undefined) rows.push(["timeout", `${node.timeout_s} s`]);
  const list = el("dl", {});
  for (const [term, value] of rows) list.append(el("dt", { text: term }), el("dd", { text: value }));
  const state = replayAt === null ? live.get(key) ?? node.state : stateAt(replayAt).get(key);
  list.append(el("dt", { text: "state" }), el("dd", {}, badge(state ?? node.state)));
  const parts = [el("h2", { text: node.name }), list];
  if (node.parameters) parts.push(el("h2", { text: "Parameters" }), el("pre", { text: JSON.stringify(node.parameters, null, 2) }));
  if (node.assignments?.length) {
    parts.push(el("h2", { text: "Assignments" }),
      el("pre", { text: node.assignments.map((a) => `${a.path} = ${a.cel}`).join("\n") }));
  }
  const upTo = replayAt === null ? Infinity : (events[replayAt - 1]?.sequence ?? 0);
  const changes = (history.get(key) || []).filter((c) => c.sequence <= upTo);
  const table = el("table", {}, el("tr", {}, el("th", { text: "#" }), el("th", { text: "state" }), el("th", { text: "time" })));
  let failure = node.failure_reason ? `${node.failure_reason}: ${node.failure_message}` : "";
  let waiting = ""; // what a WAITING Task waits for, and who holds it (docs/resources.md)
  for (const change of changes) {
    table.append(el("tr", {}, el("td", { text: String(change.sequence) }), el("td", {}, badge(change.state)),
      el("td", { text: change.time ? new Date(change.time).toISOString().slice(11, 23) : "" })));
    if (change.reason) failure = `${change.reason}: ${change.message}`;
    waiting = change.state === "WAITING" ? change.message : "";
  }
  parts.push(breakpointControls(node));
  parts.push(el("h2", { text: "Profile" }), profileOf(node));
  parts.push(el("h2", { text: "State changes" }), table);
  if (waiting) parts.push(el("h2", { text: "Waiting" }), el("pre", { class: "waiting", text: waiting }));
  if (failure) parts.push(el("h2", { text: "Failure" }), el("pre", { class: "error", text: failure }));
  box.replaceChildren(...parts);
}

// ---- per-node profile: durations across the finished runs of this tree ----
let profile = null;

function profileOf(node) {
  const box = el("div", { class: "profile" });
  const show = () => {
    const list = (profile.durations[keyOf(node.tree_id, node.node_id)] || []).slice().sort((a, b) => a - b);
    if (!list.length) {
      box.replaceChildren(el("p", { class: "muted", text: `no finished run among ${profile.runs}` }));
      return;
    }
    const at = (q) => list[Math.min(list.length - 1, Math.floor(q * list.length))];
    box.replaceChildren(el("p", { text:
      `${list.length} runs of ${profile.runs}: median ${duration(at(0.5))}, p90 ${duration(at(0.9))}, ` +
      `min ${duration(list[0])}, max ${duration(list[list.length - 1])}` }), histogram(list));
  };
  const button = el("button", { text: "durations across runs", onclick: async () => {
    button.disabled = true;
    try {
      profile = await api(`/api/operations/${id}/profile`);
      // An event may have redrawn the details meanwhile: then this box is gone, redraw them.
      if (box.isConnected) show();
      else if (selected) showDetails(selected);
    } catch (error) {
      box.replaceChildren(el("p", { class: "error", text: error.message }));
    }
  } });
  if (profile) show();
  else box.append(button);
  return box;
}

function histogram(sorted) {
  const bins = 12, low = sorted[0], high = sorted[sorted.length - 1];
  const width = (high - low) / bins || 1;
  const counts = new Array(bins).fill(0);
  for (const value of sorted) counts[Math.min(bins - 1, Math.floor((value - low) / width))]++;
  const top = Math.max(...counts);
  const bars = counts.map((count, i) =>
    `<rect x="${i * 20}" y="${40 - (count / top) * 40}" width="18" height="${(count / top) * 40}" fill="#3d5a80"><title>${count}</title></rect>`);
  const figure = el("div", { role: "img", "aria-label": `histogram of ${sorted.length} durations` });
  figure.innerHTML = `<svg width="${bins * 20}" height="42">${bars.join("")}</svg>`;
  return figure;
}

// ---- breakpoints ----
let breakpoints = [];

async function refreshBreakpoints() {
  try {
    breakpoints = await api(`/api/operations/${id}/breakpoints`);
  } catch (error) {
    breakpoints = []; // an executive without the debugging API
  }
  graph?.setBreakpoints(breakpoints);
}

function breakpointControls(node) {
  const box = el("fieldset", { class: "breakpoints" }, el("legend", { text: "Breakpoints" }));
  for (const type of ["BEFORE", "AFTER"]) {
    const point = breakpoints.find((b) => b.tree_id === node.tree_id && b.node_id === node.node_id && b.type === type);
    const input = el("input", {
      type: "checkbox", id: `break-${type}`, checked: Boolean(point),
      disabled: !canControl || Boolean(point?.from_decorator),
    });
    input.addEventListener("change", async () => {
      const message = document.getElementById("control-error");
      message.textContent = "";
      try {
        breakpoints = await post(`/api/operations/${id}/breakpoints`, {
          tree_id: node.tree_id, node_id: node.node_id, type, delete: !input.checked,
        });
        graph?.setBreakpoints(breakpoints);
      } catch (error) {
        message.textContent = error.message;
        input.checked = !input.checked;
      }
    });
    box.append(input, el("label", { for: `break-${type}`, text: ` ${type.toLowerCase()} ` }));
  }
  return box;
}

// ---- replay ----
function stateAt(count) {
  const states = new Map();
  for (const node of op.nodes) {
    const key = keyOf(node.tree_id, node.node_id);
    states.set(key, initial.has(key) ? initial.get(key) : node.state);
  }
  for (let i = 0; i < count; i++) {
    const event = events[i];
    if (!event.operation_state && !event.blackboard) {
      states.set(keyOf(event.tree_id, event.node_id), event.new_state);
    }
  }
  return states;
}

function operationStateAt(count) {
  for (let i = count - 1; i >= 0; i--) if (events[i].operation_state) return events[i].operation_state;
  return "ACCEPTED";
}

function blackboardAt(count) {
  const board = new Map();
  for (let i = 0; i < count; i++) {
    const write = events[i].blackboard;
    if (!write) continue;
    if (write.deleted) board.delete(write.key);
    else board.set(write.key, write);
  }
  return board;
}

function updateTimeline() {
  const slider = document.getElementById("replay");
  slider.max = String(events.length);
  if (replayAt === null) slider.value = String(events.length);
  const label = document.getElementById("replay-label");
  if (replayAt === null) {
    label.textContent = `live · ${events.length} events`;
  }
}

function showReplay(count) {
  replayAt = count >= events.length ? null : count;
  dirty.clear(); // a full render below draws every row
  pendingTimes = [];
  document.getElementById("live").disabled = replayAt === null;
  const label = document.getElementById("replay-label");
  if (replayAt === null) {
    graph.render(live, durations());
    main.dataset.replaySequence = "";
    renderBlackboardLive();
    updateTimeline();
    return;
  }
  const last = events[count - 1];
  const upTo = last ? last.sequence : 0;
  main.dataset.replaySequence = String(upTo);
  label.textContent = last
    ? `event ${count} of ${events.length} · #${last.sequence} ${last.node_name || "operation"} → ${last.operation_state || last.new_state} · ${new Date(last.time).toISOString().slice(11, 23)}`
    : `before the first event · ${operationStateAt(0)}`;
  graph.render(stateAt(count), durations(upTo));
  renderBlackboardReplay(count);
  if (selected) showDetails(selected);
}

// ---- blackboard ----
let liveBoard = [];
let boardTimer = null;

function refreshBlackboardSoon() {
  if (boardTimer) return;
  boardTimer = setTimeout(() => { boardTimer = null; refreshBlackboard(); }, 200);
}

async function refreshBlackboard() {
  try {
    liveBoard = await api(`/api/operations/${id}/blackboard`);
  } catch (error) {
    liveBoard = [];
  }
  if (replayAt === null) renderBlackboardLive();
}

function boardTable(entries) {
  if (!entries.length) return el("p", { class: "muted", text: "empty" });
  const table = el("table", {}, el("tr", {}, el("th", { text: "key" }), el("th", { text: "type" }), el("th", { text: "value" })));
  for (const entry of entries) {
    table.append(el("tr", { "data-key": entry.key }, el("td", { text: entry.key }), el("td", { text: entry.type }),
      el("td", {}, el("pre", { text: JSON.stringify(entry.value, null, 1) }))));
  }
  return table;
}

function renderBlackboardLive() {
  document.getElementById("bb-mode").textContent = "(live)";
  document.getElementById("bb-body").replaceChildren(boardTable(liveBoard));
}

function renderBlackboardReplay(count) {
  document.getElementById("bb-mode").textContent = "(at the selected event)";
  document.getElementById("bb-body").replaceChildren(boardTable([...blackboardAt(count).values()]));
}

// ---- world ----
function startWorld() {
  const image = document.getElementById("camera");
  const objects = document.getElementById("objects");
  let frame = 0;
  let shown = null;
  async function next() {
    if (document.visibilityState !== "visible") { setTimeout(next, 500); return; }
    try {
      const answer = await fetch(`/api/world/snapshot.png?after=${frame}`, { credentials: "same-origin" });
      if (answer.status === 204) { // no world: say so, look again now and then
        image.removeAttribute("src");
        image.alt = "no world camera: this executive serves no WorldService";
        setTimeout(next, 10000);
        return;
      }
      if (!answer.ok) throw new Error(`${answer.status}`);
      frame = Number(answer.headers.get("X-Frame"));
      const url = URL.createObjectURL(await answer.blob());
      image.src = url;
      await image.decode();
      if (shown) URL.revokeObjectURL(shown);
      shown = url;
      probe.frames++;
      next();
    } catch (error) {
      image.alt = "no world camera (the executive serves no WorldService)";
      setTimeout(next, 3000);
    }
  }
  async function poses() {
    if (document.visibilityState === "visible") {
      try {
        const world = await api("/api/world/objects");
        if (!world.world) {
          objects.textContent = "";
          setTimeout(poses, 10000);
          return;
        }
        const list = world.objects;
        objects.replaceChildren(el("table", {}, el("tr", {}, el("th", { text: "object" }), el("th", { text: "x, y, z (m)" }), el("th", { text: "" })),
          ...list.map((o) => el("tr", {}, el("td", { text: o.name }),
            el("td", { text: ["x", "y", "z"].map((a) => (o.pose?.[a] ?? 0).toFixed(3)).join(", ") }),
            el("td", { text: o.held ? "held" : o.in_tray ? "in tray" : "" })))));
      } catch (error) {
        objects.textContent = "";
        setTimeout(poses, 5000);
        return;
      }
    }
    setTimeout(poses, 400);
  }
  next();
  poses();
}

// ---- controls ----
for (const button of document.querySelectorAll("button[data-action]")) {
  button.addEventListener("click", async () => {
    const message = document.getElementById("control-error");
    message.textContent = "";
    try {
      await post(`/api/operations/${id}/${button.dataset.action}`);
      // The new state comes in the event stream, in order: an answer that said CANCELING
      // could otherwise arrive after the CANCELED event and undo it.
      if (button.dataset.action === "rerun" || button.dataset.action === "start") location.reload();
    } catch (error) {
      message.textContent = error.message;
    }
  });
}

document.getElementById("replay").addEventListener("input", (event) => showReplay(Number(event.target.value)));
document.getElementById("live").addEventListener("click", () => showReplay(events.length));

async function load() {
  const info = await session();
  if (!info.signed_in) return;
  canControl = info.role !== "viewer";
  try {
    op = await api(`/api/operations/${id}`);
  } catch (error) {
    document.getElementById("failure").textContent = error.message;
    return;
  }
  snapshotSequence = op.last_sequence;
  setOperationState(op.state);
  showSummary(op);
  const started = performance.now();
  graph = new Graph(document.getElementById("graph"), op.nodes, showDetails);
  graph.onRelayout = relayout;
  for (const node of op.nodes) live.set(keyOf(node.tree_id, node.node_id), node.state);
  graph.render(live, new Map());
  probe.renderMs = performance.now() - started;
  main.dataset.ready = "true";
  refreshBlackboard();
  refreshBreakpoints();
  startWorld();
  listen(0);
}

load();
