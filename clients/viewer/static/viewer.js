// luvd viewer: one WebSocket, binary updates, no polling.
//
// An update is a 4-byte big-endian header length, a JSON header, then the
// pictures the header lists (clients/viewer/updates.py). Every text shown
// goes through textContent: names and reasons come off the network.
"use strict";

const RECONNECT_MIN_MS = 500;
const RECONNECT_MAX_MS = 5000;

const view = {
  cameras: new Map(),   // name -> article element
  pairOf: new Map(),    // camera -> pair_id shown in its latest-pair panel
  strip: new Map(),     // pair_id -> strip element
  stripLen: 12,
};

function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [key, value] of Object.entries(attrs)) {
    if (key === "class") node.className = value;
    else if (key === "style") node.style.cssText = value;
    else node.setAttribute(key, value);
  }
  for (const child of children) node.append(child);
  return node;
}

function unpack(buffer) {
  const data = new DataView(buffer);
  const length = data.getUint32(0);
  const header = JSON.parse(new TextDecoder().decode(new Uint8Array(buffer, 4, length)));
  const blobs = {};
  let at = 4 + length;
  for (const b of header.blobs) {
    blobs[b.name] = new Blob([new Uint8Array(buffer, at, b.size)], { type: b.mime });
    at += b.size;
  }
  return [header, blobs];
}

function showPicture(img, blob) {
  const old = img.dataset.url;
  const url = URL.createObjectURL(blob);
  img.src = url;
  img.dataset.url = url;
  if (old) URL.revokeObjectURL(old);
}

function time(t) {
  return new Date(t * 1000).toLocaleTimeString();
}

function fmt(value, digits = 3) {
  return value === null || value === undefined ? "–" : Number(value).toFixed(digits);
}

// -- connection ------------------------------------------------------------

let backoff = RECONNECT_MIN_MS;

function setConnection(state, text) {
  document.body.dataset.connection = state;
  const badge = document.getElementById("connection");
  badge.dataset.state = state;
  badge.textContent = text || state;
  updateBanner();
}

function updateBanner() {
  const banner = document.getElementById("banner");
  const connection = document.body.dataset.connection;
  const rig = document.body.dataset.rig;
  let text = "";
  if (connection === "disconnected") {
    text = `Lost the connection to the viewer; reconnecting by itself (next try in ${(backoff / 1000).toFixed(1)} s).`;
  } else if (rig === "offline") {
    text = `The rig is offline: ${document.getElementById("rig-state").title}. The page recovers when the daemon returns.`;
  } else if (rig === "stale") {
    text = `The rig is stale: ${document.getElementById("rig-state").title}.`;
  }
  banner.textContent = text;
  banner.hidden = !text;
}

function connect() {
  const scheme = location.protocol === "https:" ? "wss" : "ws";
  const ws = new WebSocket(`${scheme}://${location.host}/ws`);
  ws.binaryType = "arraybuffer";
  ws.onopen = () => {
    backoff = RECONNECT_MIN_MS;
    setConnection("connected");
  };
  ws.onmessage = (event) => {
    const [header, blobs] = unpack(event.data);
    const handle = handlers[header.type];
    if (handle) handle(header, blobs);
  };
  ws.onclose = () => {
    setConnection("disconnected");
    setRig("offline", "no connection to the viewer", true);
    setTimeout(connect, backoff);
    backoff = Math.min(backoff * 2, RECONNECT_MAX_MS);
  };
}

function setRig(state, why, unknown = false) {
  document.body.dataset.rig = unknown ? "unknown" : state;
  const badge = document.getElementById("rig-state");
  badge.dataset.state = unknown ? "connecting" : state;
  badge.textContent = unknown ? "rig: unknown" : `rig: ${state}`;
  badge.title = why;
  updateBanner();
}

// -- cameras -----------------------------------------------------------------

function camera(name) {
  let article = view.cameras.get(name);
  if (!article) {
    article = document.getElementById("camera-template").content.firstElementChild.cloneNode(true);
    article.dataset.camera = name;
    article.dataset.overlay = "on";
    article.querySelector(".camera-name").textContent = name;
    const toggle = article.querySelector(".overlay-toggle");
    toggle.addEventListener("change", () => { article.dataset.overlay = toggle.checked ? "on" : "off"; });
    document.getElementById("cameras").append(article);
    view.cameras.set(name, article);
  }
  return article;
}

function legend(node, classes) {
  node.replaceChildren(...Object.entries(classes).map(([name, c]) =>
    el("span", {}, el("span", { class: "swatch", style: `background:${c.colour}` }), `${name} ${c.area} px`)));
}

function forget(node) {
  for (const img of node.querySelectorAll("img")) {
    if (img.dataset.url) URL.revokeObjectURL(img.dataset.url);
  }
  node.remove();
}

const handlers = {
  // The first update on every connection: what follows is the viewer's
  // snapshot, so whatever an earlier connection left on the page goes.
  hello(h) {
    document.getElementById("rig-name").textContent = `rig ${h.rig}`;
    document.title = `luvd viewer: ${h.rig}`;
    view.stripLen = h.strip;
    for (const item of view.strip.values()) forget(item);
    view.strip.clear();
    view.pairOf.clear();
    const names = new Set(h.cameras.map((c) => c.name));
    for (const [name, article] of view.cameras) {
      if (!names.has(name)) { forget(article); view.cameras.delete(name); }
    }
    for (const c of h.cameras) {
      const article = camera(c.name);
      article.querySelector(".live").style.aspectRatio = `${c.width} / ${c.height}`;
      for (const img of article.querySelectorAll("img")) {
        if (img.dataset.url) URL.revokeObjectURL(img.dataset.url);
        img.removeAttribute("src");
        delete img.dataset.url;
        delete img.dataset.seq;
        delete img.dataset.pair;
      }
      for (const info of article.querySelectorAll(".pred-info, .live-info, .pair-info, .label-legend")) info.replaceChildren();
    }
    document.getElementById("daemon").replaceChildren();
    for (const rows of ["#lamps tbody", "#robots tbody", "#failures tbody"]) document.querySelector(rows).replaceChildren();
  },

  rig(h) {
    setRig(h.state, h.why);
  },

  live(h, blobs) {
    const article = camera(h.camera);
    const img = article.querySelector(".live-frame");
    showPicture(img, blobs.frame);
    img.dataset.seq = h.seq;
    article.querySelector(".live-info").textContent =
      `#${h.seq} · ${h.width}×${h.height} · exposure ${fmt(h.exposure, 0)} · ${time(h.t)}`;
  },

  pred(h, blobs) {
    const article = camera(h.camera);
    const img = article.querySelector(".pred-overlay");
    showPicture(img, blobs.overlay);
    img.dataset.seq = h.seq;
    const classes = Object.entries(h.classes).map(([n, c]) => `${n} ${c.area}`).join(", ");
    article.querySelector(".pred-info").textContent =
      `${h.model} on #${h.seq}: ${classes || "nothing"} · ${fmt(h.latency_ms, 0)} ms behind`;
  },

  pair(h, blobs) {
    const article = camera(h.camera);
    showPicture(article.querySelector(".pair-std"), blobs.std);
    showPicture(article.querySelector(".pair-uv"), blobs.uv);
    const pair = article.querySelector(".pair");
    if (view.pairOf.get(h.camera) !== h.pair_id) {
      const label = article.querySelector(".pair-label");
      label.removeAttribute("src");
      label.dataset.pair = "";
      article.querySelector(".label-caption").textContent = "labels: waiting for the labeller";
      article.querySelector(".label-legend").replaceChildren();
    }
    view.pairOf.set(h.camera, h.pair_id);
    pair.dataset.pair = h.pair_id;
    article.querySelector(".pair-info").textContent =
      `${h.robot} #${h.seq} · ${time(h.t)} · motion ${fmt(h.motion * 100, 2)} %`;
  },

  label(h, blobs) {
    if (view.pairOf.get(h.camera) !== h.pair_id) return; // an older pair's labels
    const article = camera(h.camera);
    const img = article.querySelector(".pair-label");
    showPicture(img, blobs.label);
    img.dataset.pair = h.pair_id;
    article.querySelector(".label-caption").textContent = `labels by ${h.worker} (${fmt(h.label_ms, 0)} ms)`;
    legend(article.querySelector(".label-legend"), h.classes);
  },

  strip(h, blobs) {
    let item = view.strip.get(h.pair_id);
    if (!item) {
      item = el("figure", { class: "strip-item" }, el("img", { alt: "pair" }), el("figcaption", { class: "meta" }));
      item.dataset.pair = h.pair_id;
      item.dataset.t = h.t;
      view.strip.set(h.pair_id, item);
      const strip = document.getElementById("strip");
      const later = [...strip.children].find((other) => Number(other.dataset.t) < h.t);
      strip.insertBefore(item, later || null);
      while (strip.children.length > view.stripLen) {
        const last = strip.lastElementChild;
        view.strip.delete(last.dataset.pair);
        forget(last);
      }
      if (!item.isConnected) return; // older than every pair shown: not worth a picture
    }
    item.dataset.labelled = h.labelled;
    showPicture(item.querySelector("img"), blobs.thumb);
    const iou = h.miou === null || h.miou === undefined ? "" : ` · IoU ${fmt(h.miou, 2)}`;
    item.querySelector(".meta").replaceChildren(
      el("span", {}, `${h.robot} #${h.seq}`), el("span", {}, `${h.labelled ? "labelled" : "unlabelled"}${iou}`));
  },

  status(h) {
    const s = h.status;
    const uv = document.getElementById("uv");
    uv.dataset.on = s.uv_on;
    uv.textContent = s.uv_on ? "UV ON" : "UV off";
    document.getElementById("daemon").replaceChildren(
      ...[["state", s.state], ["version", s.version], ["uptime", `${fmt(s.uptime_s, 0)} s`],
          ["pairs", s.pairs_published], ["last cycle", s.last_cycle_ms === null ? "–" : `${fmt(s.last_cycle_ms, 0)} ms`],
          ["light changes", s.light_changes]]
        .flatMap(([k, v]) => [el("dt", {}, k), el("dd", { "data-key": k }, String(v))]));
    document.querySelector("#lamps tbody").replaceChildren(...Object.entries(s.lights).map(([name, l]) => {
      const state = l.on === null ? "unknown" : l.on ? "on" : "off";
      return el("tr", { "data-light": name, "data-on": String(l.on) },
        el("td", {}, name), el("td", {}, l.role),
        el("td", { class: state }, state),
        el("td", { class: l.reachable ? "" : "unreachable" }, l.reachable ? "reachable" : "unreachable"));
    }));
    document.getElementById("queue").textContent = s.queue.length;
    const robots = new Set([...Object.keys(s.pairs_per_robot || {}), ...Object.keys(s.queue.per_robot)]);
    document.querySelector("#robots tbody").replaceChildren(...[...robots].sort().map((r) =>
      el("tr", { "data-robot": r },
        el("td", {}, r), el("td", { class: "pairs" }, String((s.pairs_per_robot || {})[r] || 0)),
        el("td", {}, String(s.queue.per_robot[r] || 0)))));
    const failures = s.verification_failures || {};
    const total = Object.values(failures).reduce((a, b) => a + b, 0);
    document.getElementById("failures-total").textContent = total;
    const rows = [...Object.entries(failures).map(([code, n]) => ["attempts " + code, n]),
                  ...Object.entries(s.errors).map(([code, n]) => ["replies " + code, n])];
    document.querySelector("#failures tbody").replaceChildren(...rows.map(([k, n]) =>
      el("tr", {}, el("td", {}, k), el("td", {}, String(n)))));
  },

  workers(h) {
    const rows = [];
    const models = [];
    for (const kind of h.kinds) {
      const mine = h.workers.filter((w) => w.kind === kind);
      if (!mine.length) rows.push(el("tr", { "data-kind": kind }, el("td", {}, kind), el("td", { class: "dead" }, "none running")));
      for (const w of mine) {
        rows.push(el("tr", { "data-kind": kind, "data-worker": w.name, "data-alive": String(w.alive) },
          el("td", {}, kind), el("td", {}, w.name), el("td", { class: w.alive ? "on" : "dead" }, w.alive ? "alive" : "gone")));
        if (kind === "infer" && w.status) models.push([w, w.status]);
      }
    }
    document.querySelector("#workers tbody").replaceChildren(...rows);
    const model = document.getElementById("model");
    if (!models.length) {
      model.replaceChildren(el("p", { class: "none" }, "no inference worker"));
      return;
    }
    model.replaceChildren(...models.map(([w, s]) => el("div", { class: "model", "data-worker": w.name },
      el("div", {}, `${s.model} on ${s.camera}${w.alive ? "" : " (gone)"}`),
      el("div", { class: "miou" }, `mean IoU ${fmt(s.miou)} over ${s.quality_n} pairs`),
      el("div", { class: "none" }, Object.entries(s.iou).map(([n, v]) => `${n} ${fmt(v, 2)}`).join(" · ")),
      el("div", { class: "none" }, `${s.frames_predicted} frames · ${fmt(s.last_infer_ms, 0)} ms per frame`))));
  },
};

connect();
