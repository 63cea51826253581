/* A live error plot on a canvas (the dashboard's Figs. 5-6): the last WINDOW seconds, the y axis
 * autoscaled to a 1-2-5 step above the largest value shown, the newest value in the heading. */
import { fmt, setText } from "./dom.js";

const WINDOW = 30; // s

function niceCeil(x) {
  if (!(x > 0)) return 0.01;
  const p = 10 ** Math.floor(Math.log10(x));
  for (const m of [1, 2, 5, 10]) if (m * p >= x) return m * p;
  return 10 * p;
}

export class ErrorPlot {
  constructor(canvas, valueNode, { color, digits = 3 }) {
    this.canvas = canvas;
    this.valueNode = valueNode;
    this.color = color;
    this.digits = digits;
    this.points = []; // [t (s), value]
  }

  push(t, value) {
    this.points.push([t, value]);
    while (this.points.length && t - this.points[0][0] > WINDOW) this.points.shift();
  }

  draw() {
    const c = this.canvas;
    const w = c.clientWidth;
    const h = c.clientHeight;
    if (!w || !h) return;
    const dpr = Math.min(window.devicePixelRatio || 1, 2);
    if (c.width !== Math.round(w * dpr)) c.width = Math.round(w * dpr);
    if (c.height !== Math.round(h * dpr)) c.height = Math.round(h * dpr);
    const g = c.getContext("2d");
    g.setTransform(dpr, 0, 0, dpr, 0, 0);
    g.clearRect(0, 0, w, h);
    const last = this.points[this.points.length - 1];
    setText(this.valueNode, last ? fmt(last[1], this.digits) : "–");
    const top = niceCeil(Math.max(0, ...this.points.map((p) => p[1])) * 1.1);
    this.canvas.dataset.top = String(top);
    const left = 52;
    const plotW = w - left - 6;
    const plotH = h - 18;
    g.font = "11px ui-monospace, monospace";
    g.fillStyle = "#8694a7";
    g.strokeStyle = "#273243";
    g.lineWidth = 1;
    g.textAlign = "right";
    g.textBaseline = "middle";
    for (const f of [0, 0.5, 1]) {
      const y = 4 + plotH * (1 - f);
      g.beginPath();
      g.moveTo(left, y);
      g.lineTo(left + plotW, y);
      g.stroke();
      g.fillText(fmt(top * f, top < 0.1 ? 3 : top < 10 ? 2 : 0), left - 6, y);
    }
    g.textAlign = "center";
    g.textBaseline = "bottom";
    g.fillText(`last ${WINDOW} s`, left + plotW / 2, h);
    if (!last) return;
    g.strokeStyle = this.color;
    g.lineWidth = 2;
    g.beginPath();
    this.points.forEach(([t, v], i) => {
      const x = left + plotW * (1 - (last[0] - t) / WINDOW);
      const y = 4 + plotH * (1 - Math.min(1, v / top));
      if (i) g.lineTo(x, y);
      else g.moveTo(x, y);
    });
    g.stroke();
  }
}
