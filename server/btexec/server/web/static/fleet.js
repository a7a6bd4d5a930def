// The fleet page: every cell's health and every cell's operations, kept current by one SSE
// stream over the shared record; an operation opens on its cell's own web view.
import { badge, duration, el, stateFilter, time } from "/static/common.js";

const HEALTH_ICONS = {
  SERVING: "✔", NOT_SERVING: "✖", UNREACHABLE: "⚠", NO_ADDRESS: "?", SERVICE_UNKNOWN: "?",
  UNKNOWN: "?", connected: "✔", disconnected: "✖",
};
const cellsBody = document.getElementById("cells");
const body = document.getElementById("operations");
const cellFilter = document.getElementById("cell-filter");
const states = stateFilter(document.getElementById("state-filter"));
const status = document.getElementById("status");
const record = document.getElementById("record");
let source = null;

function health(word) {
  return el("span", { class: `badge h-${word}`, text: `${HEALTH_ICONS[word] ?? ""} ${word}` });
}

function cellRow(cell) {
  const live = Object.entries(cell.live).map(([state, n]) => `${n} ${state}`).join(", ") || "none";
  const name = cell.web ? el("a", { href: cell.web, text: cell.name }) : cell.name;
  return el("tr", { "data-cell": cell.name, "data-health": cell.health,
                    "data-connected": String(cell.connected) },
    el("td", {}, name),
    el("td", {}, health(cell.health),
       cell.health_detail ? el("span", { class: "detail muted", text: cell.health_detail }) : ""),
    el("td", {}, health(cell.connected ? "connected" : "disconnected")),
    el("td", { text: live }),
    el("td", { text: [cell.address, cell.host && `${cell.host} pid ${cell.pid}`].filter(Boolean).join(" · ") }),
    el("td", { text: time(cell.started) }));
}

function operationRow(op) {
  const failure = op.failure
    ? `${op.failure.node ? op.failure.node + ": " : ""}${op.failure.message}` : "";
  const running = op.start_time && !op.end_time ? Date.now() - op.start_time : op.duration_ms;
  const link = op.url
    ? el("a", { href: op.url, text: op.id })
    : el("span", { text: op.id, title: `no --cell-web for cell ${op.cell}` });
  return el("tr", { "data-operation": op.id, "data-cell": op.cell, "data-state": op.state },
    el("td", {}, link),
    el("td", { text: op.cell }),
    el("td", { text: op.tree_name }),
    el("td", {}, badge(op.state)),
    el("td", { text: op.creator }),
    el("td", { text: op.start_time ? time(op.start_time) : `created ${time(op.create_time)}` }),
    el("td", { text: duration(running) }),
    el("td", { text: failure }));
}

function keepCellChoices(cells) {
  const have = new Set([...cellFilter.options].map((o) => o.value));
  for (const cell of cells) {
    if (!have.has(cell.name)) cellFilter.append(el("option", { value: cell.name, text: cell.name }));
  }
}

function listen() {
  source?.close();
  const query = new URLSearchParams();
  if (states.value) query.set("state", states.value);
  if (cellFilter.value) query.set("cell", cellFilter.value);
  source = new EventSource(`/api/fleet-stream?${query}`);
  source.onmessage = (message) => {
    const fleet = JSON.parse(message.data);
    if (fleet.error !== undefined) {
      status.textContent = `record: ${fleet.error}`;
      document.body.dataset.ready = "error";
      return;
    }
    record.textContent = fleet.record;
    keepCellChoices(fleet.cells);
    cellsBody.replaceChildren(...fleet.cells.map(cellRow));
    body.replaceChildren(...fleet.operations.map(operationRow));
    status.textContent = `${fleet.operations.length} operations in ${fleet.cells.length} cells`;
    document.body.dataset.ready = "true";
  };
  source.onerror = () => { status.textContent = "reconnecting…"; };
}

states.addEventListener("change", listen);
cellFilter.addEventListener("change", listen);
listen();
