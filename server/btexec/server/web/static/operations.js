// The operations page: every operation, newest first, kept current by an SSE stream.
import { badge, duration, el, session, stateFilter, time } from "/static/common.js";

const body = document.getElementById("operations");
const filter = stateFilter(document.getElementById("state-filter"));
const status = document.getElementById("status");
let source = null;

function row(op) {
  const failure = op.failure
    ? `${op.failure.node ? op.failure.node + ": " : ""}${op.failure.node_message || op.failure.message}`
    : "";
  const running = op.start_time && !op.end_time ? Date.now() - op.start_time : op.duration_ms;
  return el("tr", { "data-operation": op.id, "data-state": op.state },
    el("td", {}, el("a", { href: `/operations/${op.id}`, text: op.id })),
    el("td", { text: op.tree_name }),
    el("td", {}, badge(op.state)),
    el("td", { text: op.creator || "" }),
    el("td", { text: op.start_time ? time(op.start_time) : `created ${time(op.create_time)}` }),
    el("td", { text: duration(running) }),
    el("td", { text: failure }));
}

function listen() {
  source?.close();
  const query = filter.value ? `?state=${filter.value}` : "";
  source = new EventSource(`/api/operations-stream${query}`);
  source.onmessage = (message) => {
    const listing = JSON.parse(message.data);
    if (listing.error !== undefined) {
      status.textContent = `executive: ${listing.error}`;
      return;
    }
    status.textContent = `${listing.length} operations`;
    body.replaceChildren(...listing.map(row));
  };
  source.onerror = () => { status.textContent = "reconnecting…"; };
}

filter.addEventListener("change", listen);
session().then((info) => { if (info.signed_in) listen(); });
