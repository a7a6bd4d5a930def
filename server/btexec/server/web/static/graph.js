// The tree as an SVG graph: one row per node, indented by depth, elbow edges to children.
// Rows scale to thousands of nodes (a 2,000-node tree is one innerHTML), and subtrees fold.
import { ICONS } from "/static/common.js";

const ROW = 34, INDENT = 22, WIDTH = 470, HEIGHT = 28, STATE_X = WIDTH - 150;

function escape(text) {
  return String(text).replace(/[&<>"']/g, (c) => `&#${c.charCodeAt(0)};`);
}

function clip(text, length) {
  return text.length > length ? `${text.slice(0, length - 1)}…` : text;
}

export function keyOf(treeId, nodeId) {
  return `${treeId}/${nodeId}`;
}

// nodes: the API's list (parents first, each naming its parent's index).
export class Graph {
  constructor(container, nodes, onSelect) {
    this.container = container;
    this.nodes = nodes;
    this.onSelect = onSelect;
    this.children = nodes.map(() => []);
    nodes.forEach((node, i) => { if (node.parent >= 0) this.children[node.parent].push(i); });
    this.folded = new Set();
    this.marks = new Map(); // node key -> Set of breakpoint types ("BEFORE", "AFTER")
    this.elements = new Map();
    this.selected = null;
    container.addEventListener("click", (event) => this.click(event));
    container.addEventListener("keydown", (event) => this.key(event));
  }

  visible() {
    const rows = [];
    const stack = [[0, 0]];
    while (stack.length) {
      const [index, depth] = stack.pop();
      rows.push([index, depth]);
      if (this.folded.has(index)) continue;
      const kids = this.children[index];
      for (let k = kids.length - 1; k >= 0; k--) stack.push([kids[k], depth + 1]);
    }
    return rows;
  }

  render(states, durations) {
    const rows = this.visible();
    const row = new Map();
    rows.forEach(([index], i) => row.set(index, i));
    const parts = [];
    let maxDepth = 0;
    rows.forEach(([index, depth], i) => {
      maxDepth = Math.max(maxDepth, depth);
      const node = this.nodes[index];
      if (node.parent >= 0 && row.has(node.parent)) {
        const p = row.get(node.parent);
        const x0 = (depth - 1) * INDENT + 8, y0 = p * ROW + HEIGHT;
        const x1 = depth * INDENT, y1 = i * ROW + HEIGHT / 2;
        parts.push(`<path class="edge${node.condition ? " cond" : ""}" d="M${x0} ${y0} V${y1} H${x1}"/>`);
      }
    });
    rows.forEach(([index, depth], i) => {
      const node = this.nodes[index];
      const key = keyOf(node.tree_id, node.node_id);
      const state = states.get(key) ?? node.state;
      const x = depth * INDENT, y = i * ROW;
      const kids = this.children[index].length;
      const fold = kids
        ? `<text class="fold" x="${WIDTH - 14}" y="17" role="button" aria-label="${this.folded.has(index) ? "unfold" : "fold"}">${this.folded.has(index) ? `▸${kids}` : "▾"}</text>`
        : "";
      const label = node.label ? `${node.label}: ` : "";
      const sub = [node.kind, node.detail].filter(Boolean).join(" · ");
      parts.push(
        `<g class="node state-${state}" transform="translate(${x} ${y})" tabindex="0" role="button" ` +
        `data-index="${index}" data-tree-id="${escape(node.tree_id)}" data-node-id="${node.node_id}" ` +
        `data-state="${state}" aria-label="${escape(node.name)}, ${state}">` +
        `<rect class="box" width="${WIDTH}" height="${HEIGHT}" rx="4"/>` +
        `<text x="6" y="12">${escape(clip(label + node.name, 50))}</text>` +
        `<text x="6" y="24" class="sub">${escape(clip(sub, 44))}</text>` +
        `<text class="state" x="${STATE_X}" y="12">${ICONS[state] ?? ""} ${state}</text>` +
        `<text class="duration" x="${STATE_X}" y="24">${durations.get(key) ?? ""}</text>` +
        this.markOf(key) + fold + `</g>`);
    });
    const width = maxDepth * INDENT + WIDTH + 10, height = rows.length * ROW + 4;
    this.container.innerHTML =
      `<svg xmlns="http://www.w3.org/2000/svg" width="${width}" height="${height}" role="tree">${parts.join("")}</svg>`;
    this.elements.clear();
    for (const g of this.container.querySelectorAll("g.node")) {
      this.elements.set(keyOf(g.dataset.treeId, g.dataset.nodeId), g);
      if (this.selected !== null && Number(g.dataset.index) === this.selected) g.classList.add("selected");
    }
  }

  // Breakpoints on the node's box: a red dot at its left edge stops BEFORE, one at its
  // right edge AFTER (a decorator's is hollow: it cannot be deleted at run time).
  markOf(key) {
    const types = this.marks.get(key);
    if (!types) return "";
    let svg = "";
    for (const [type, x] of [["BEFORE", 0], ["AFTER", WIDTH]]) {
      const point = types.get(type);
      if (!point) continue;
      const kind = point.from_decorator ? " decorator" : "";
      svg += `<circle class="bp bp-${type.toLowerCase()}${kind}" cx="${x}" cy="${HEIGHT / 2}" r="4">` +
        `<title>breakpoint ${type.toLowerCase()}${kind ? " (decorator)" : ""}</title></circle>`;
    }
    return svg;
  }

  // The operation's breakpoints ([{tree_id, node_id, type, from_decorator}]): redraws the marks.
  setBreakpoints(points) {
    this.marks = new Map();
    for (const point of points) {
      const key = keyOf(point.tree_id, point.node_id);
      if (!this.marks.has(key)) this.marks.set(key, new Map());
      this.marks.get(key).set(point.type, point);
    }
    this.onRelayout?.();
  }

  // One node's state changed: touch only its element, and only what differs (writes, never
  // reads of layout, so a frame's batch of updates costs one style pass).
  update(key, state, durationText) {
    const g = this.elements.get(key);
    if (!g) return;
    if (g.dataset.state !== state) {
      g.setAttribute("class", `node state-${state}${g.classList.contains("selected") ? " selected" : ""}`);
      g.dataset.state = state;
      g.querySelector("text.state").textContent = `${ICONS[state] ?? ""} ${state}`;
      const name = this.nodes[Number(g.dataset.index)].name;
      g.setAttribute("aria-label", `${name}, ${state}`);
    }
    if (durationText !== undefined) {
      const text = g.querySelector("text.duration");
      if (text.textContent !== durationText) text.textContent = durationText;
    }
  }

  click(event) {
    const g = event.target.closest("g.node");
    if (!g) return;
    const index = Number(g.dataset.index);
    if (event.target.classList.contains("fold")) {
      this.toggle(index);
      return;
    }
    this.select(index);
  }

  key(event) {
    const g = event.target.closest?.("g.node");
    if (!g) return;
    const index = Number(g.dataset.index);
    if (event.key === "Enter" || event.key === " ") {
      event.preventDefault();
      this.select(index);
    } else if (event.key === "ArrowLeft" || event.key === "ArrowRight") {
      if (this.children[index].length && this.folded.has(index) === (event.key === "ArrowRight")) {
        this.toggle(index);
        this.container.querySelector(`g.node[data-index="${index}"]`)?.focus();
      }
    }
  }

  toggle(index) {
    if (this.folded.has(index)) this.folded.delete(index);
    else this.folded.add(index);
    this.onRelayout?.();
  }

  select(index) {
    this.selected = index;
    for (const g of this.container.querySelectorAll("g.node.selected")) g.classList.remove("selected");
    this.container.querySelector(`g.node[data-index="${index}"]`)?.classList.add("selected");
    this.onSelect(this.nodes[index]);
  }
}
