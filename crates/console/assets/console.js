// Keeps the console's pages live. Plain JavaScript, no build step: every page works without it
// (forms post and come back), this only adds live updates.
"use strict";

const main = document.querySelector("main");
const csrf = main.dataset.csrf;

function text(field, value) {
  for (const element of document.querySelectorAll(`[data-field="${field}"]`)) {
    element.textContent = value;
  }
}

function inView(view) {
  const seen = view.in_view;
  if (seen.person) return `${seen.person} (${seen.trust})`;
  return seen.face ? `someone (${seen.trust})` : "nobody";
}

function cell(row, value) {
  const td = document.createElement("td");
  td.textContent = value;
  row.appendChild(td);
}

function live() {
  const oled = document.getElementById("oled");
  let screen = null;
  const stream = new EventSource("/live/stream");
  stream.addEventListener("live", (message) => {
    const view = JSON.parse(message.data);
    if (view.screen !== screen) {
      screen = view.screen;
      oled.src = `/display.png?screen=${screen}`;
    }
    const yesNo = (on) => (on ? "yes" : "no");
    text("emotion", view.emotion);
    text("subtitle", view.subtitle);
    text("mic_on", view.mic_on ? "open" : "closed");
    text("in_view", inView(view));
    text("mode", view.mode);
    text("listening", yesNo(view.listening));
    text("speaking", yesNo(view.speaking));
    text("thinking", yesNo(view.thinking));
    text("moving", view.moving ? "moving" : "still");
    text("range", view.range);
    text("health", view.health.length ? view.health.join("; ") : "fine");
    text("degraded", view.degraded.length ? view.degraded.join("; ") : "none");
    const body = document.querySelector("#children tbody");
    body.replaceChildren();
    for (const child of view.children) {
      const row = document.createElement("tr");
      for (const value of [child.name, yesNo(child.running), child.restarts, child.failure || ""]) cell(row, value);
      body.appendChild(row);
    }
  });
}

// STOP without leaving the page; the form still works without this.
const stopForm = document.getElementById("stop-form");
if (stopForm) {
  stopForm.addEventListener("submit", async (submit) => {
    submit.preventDefault();
    const status = document.getElementById("stop-status");
    try {
      const response = await fetch("/stop", {
        method: "POST",
        headers: { "Content-Type": "application/x-www-form-urlencoded" },
        body: new URLSearchParams({ csrf }),
      });
      status.textContent = response.ok ? `Stop sent at ${new Date().toLocaleTimeString()}.` : `Not sent: ${response.status}`;
    } catch (error) {
      status.textContent = `Not sent: ${error}`;
    }
  });
}

for (const form of document.querySelectorAll("form[data-confirm]")) {
  form.addEventListener("submit", (submit) => {
    if (!window.confirm(form.dataset.confirm)) submit.preventDefault();
  });
}

const trustColour = { UNKNOWN: "#d62728", GUEST: "#ff9f1c", FRIEND: "#2ca02c", OWNER: "#1f77b4" };

function camera() {
  const image = document.getElementById("snapshot");
  const boxes = document.getElementById("boxes");
  let shown = null;
  async function poll() {
    try {
      const latest = await (await fetch("/camera/latest.json")).json();
      if (latest.snapshot !== null && latest.snapshot !== shown) {
        shown = latest.snapshot;
        image.src = `/camera/latest.jpg?snapshot=${shown}`;
        boxes.setAttribute("viewBox", `0 0 ${latest.width} ${latest.height}`);
        boxes.replaceChildren();
        for (const face of latest.faces) {
          const [x, y, w, h] = face.bbox;
          const colour = trustColour[face.trust] || "#d62728";
          const rect = document.createElementNS("http://www.w3.org/2000/svg", "rect");
          Object.entries({ x, y, width: w, height: h, fill: "none", stroke: colour, "stroke-width": 3, class: "face" })
            .forEach(([name, value]) => rect.setAttribute(name, value));
          const label = document.createElementNS("http://www.w3.org/2000/svg", "text");
          Object.entries({ x, y: Math.max(12, y - 4), fill: colour, "font-size": 14, class: "label" })
            .forEach(([name, value]) => label.setAttribute(name, value));
          label.textContent = `${face.name || "unknown"} ${face.trust}`;
          boxes.append(rect, label);
        }
      }
    } catch (error) {
      // The next poll tries again.
    }
  }
  poll();
  setInterval(poll, 500); // at most 2 pictures a second
}

function lines(table) {
  const body = table.querySelector("tbody");
  const stream = new EventSource(table.dataset.stream);
  const add = (cells, kind) => {
    const row = body.insertRow(0);
    if (kind) row.className = kind;
    cells.forEach((value, index) => {
      const td = row.insertCell();
      if (index === 3) {
        const code = document.createElement("code");
        code.textContent = value;
        td.appendChild(code);
      } else {
        td.textContent = value;
      }
    });
    while (body.rows.length > 200) body.deleteRow(-1);
  };
  stream.addEventListener("line", (message) => {
    const line = JSON.parse(message.data);
    add([line.at, line.kind, line.origin, line.what], line.kind);
  });
  stream.addEventListener("missed", (message) => add(["", "missed", "", `${message.data} lines (this page fell behind)`], "warn"));
}

const page = document.querySelector("[data-page]");
if (page) {
  ({ live, camera, events: () => lines(page), logs: () => lines(page) })[page.dataset.page]();
}
