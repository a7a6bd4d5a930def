// The skills page: every skill and its server's health; start a tree from a file or an example.
import { api, badge, el, post, session } from "/static/common.js";

function fields(list, type) {
  return el("div", {}, el("div", { class: "muted", text: type }),
    ...list.map((f) => el("div", { text: `${f.name}: ${f.repeated ? "repeated " : ""}${f.type}` })));
}

async function show() {
  const data = await api("/api/skills");
  document.getElementById("servers").replaceChildren(...data.servers.map((s) => el("tr", { "data-server": s.address },
    el("td", { text: s.address }), el("td", {}, badge(s.state.replace("SKILL_SERVER_STATE_", ""))),
    el("td", { text: s.since || "" }), el("td", { text: s.last_error || "" }),
    el("td", { text: (s.skill_ids || []).join(", ") }))));
  document.getElementById("skills").replaceChildren(...data.skills.map((s) => el("tr", { "data-skill": s.id },
    el("td", { text: s.id }), el("td", { text: s.description }),
    el("td", {}, fields(s.parameter_fields, s.parameter_type)), el("td", {}, fields(s.return_fields, s.return_type)),
    el("td", {}, el("div", { text: s.server_address }), badge(s.server_state)))));
}

async function start(body) {
  const message = document.getElementById("start-error");
  message.textContent = "";
  try {
    const op = await post("/api/operations", body);
    location.href = `/operations/${op.id}`;
  } catch (error) {
    message.textContent = error.message;
  }
}

document.getElementById("start-file").addEventListener("click", async () => {
  const file = document.getElementById("tree-file").files[0];
  if (!file) { document.getElementById("start-error").textContent = "choose a tree file first"; return; }
  const format = file.name.endsWith(".txtpb") ? "txtpb" : "json";
  start({ text: await file.text(), format, source: file.name });
});
document.getElementById("start-example").addEventListener("click", () => {
  start({ example: document.getElementById("example").value });
});

session().then(async (info) => {
  if (!info.signed_in) return;
  if (info.role === "viewer") {
    for (const id of ["start-file", "start-example"]) document.getElementById(id).disabled = true;
  }
  const names = await api("/api/examples");
  document.getElementById("example").replaceChildren(...names.map((n) => el("option", { text: n })));
  show();
  setInterval(show, 2000);
});
