// Shared by every page: JSON calls, state badges (icon + text, never colour alone), the session.

export const ICONS = {
  UNSPECIFIED: "·", ACCEPTED: "○", SELECTED: "◎", EVALUATING_CONDITION: "?", RUNNING: "▶",
  SUCCEEDED: "✔", FAILED: "✖", SUSPENDED: "‖", SUSPENDING: "‖…", CANCELING: "⊘", CANCELED: "⊗",
  WAITING: "⧗", // a Task waiting for equipment another Task holds
};

// The operation states a listing filters by (the API's names, in lifecycle order).
export const OPERATION_STATES = [
  "ACCEPTED", "RUNNING", "SUSPENDING", "SUSPENDED", "CANCELING", "SUCCEEDED", "FAILED", "CANCELED",
];

// A listing's state filter: "all", then every operation state (one list for every page).
export function stateFilter(select) {
  select.replaceChildren(el("option", { value: "", text: "all" }),
    ...OPERATION_STATES.map((state) => el("option", { text: state })));
  return select;
}

export async function api(path, options = {}) {
  const answer = await fetch(path, { credentials: "same-origin", ...options });
  const body = answer.headers.get("content-type")?.includes("json") ? await answer.json() : null;
  if (!answer.ok) {
    const error = new Error(body?.error || `${answer.status} ${answer.statusText}`);
    error.status = answer.status;
    throw error;
  }
  return body;
}

export function post(path, json) {
  return api(path, {
    method: "POST",
    headers: { "content-type": "application/json" },
    body: JSON.stringify(json ?? {}),
  });
}

export function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [key, value] of Object.entries(attrs)) {
    if (value === undefined || value === null || value === false) continue;
    if (key === "text") node.textContent = value;
    else if (key.startsWith("on")) node.addEventListener(key.slice(2), value);
    else node.setAttribute(key, value === true ? "" : value);
  }
  for (const child of children) node.append(child);
  return node;
}

export function badge(state) {
  return el("span", { class: `badge s-${state}`, text: `${ICONS[state] ?? ""} ${state}` });
}

export function time(ms) {
  return ms ? new Date(ms).toLocaleString() : "";
}

export function duration(ms) {
  if (ms === null || ms === undefined) return "";
  if (ms < 1000) return `${Math.round(ms)} ms`;
  if (ms < 60000) return `${(ms / 1000).toFixed(1)} s`;
  return `${Math.floor(ms / 60000)} min ${Math.round((ms % 60000) / 1000)} s`;
}

// The header's session box: a token form when the executive asks for one.
export async function session() {
  const box = document.querySelector("header .session");
  let info;
  try {
    info = await api("/api/session");
  } catch (error) {
    box.textContent = `executive: ${error.message}`;
    return { signed_in: false };
  }
  if (info.signed_in) {
    box.textContent = info.token ? `signed in (${info.role})` : "";
    document.body.dataset.role = info.role;
    if (info.token) {
      box.append(" ", el("button", { text: "sign out", onclick: async () => {
        await post("/api/logout"); location.reload();
      } }));
    }
    return info;
  }
  const input = el("input", { type: "password", name: "token", "aria-label": "token", placeholder: "token" });
  const message = el("span", { class: "error" });
  const form = el("form", {}, input, " ", el("button", { type: "submit", text: "sign in" }), " ", message);
  form.addEventListener("submit", async (event) => {
    event.preventDefault();
    try {
      await post("/api/login", { token: input.value });
      location.reload();
    } catch (error) {
      message.textContent = error.message;
    }
  });
  box.replaceChildren(form);
  return info;
}
