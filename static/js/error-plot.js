/* A live error plot on a canvas (the dashboard's Figs. 5-6): the last WINDOW seconds, the y axis
 * scaled to a 1-2-5 step above the largest value shown and labelled with as many digits as its
 * ticks need to differ (a plot of microns never reads "0.000" three times), the unit on the top
 * tick, the time axis in seconds before now below the plot, the newest value in the heading. */
import { fmt, setText } from "./dom.js";

const WINDOW = 30; // s
const TIME_TICKS = [-30, -20, -10, 0]; // s before now
const PAD_TOP = 9; // px: the top tick's label fits inside the canvas
const PAD_BOTTOM = 16; // px: the time labels, under the axis
const FONT = "11px ui-monospace, monospace";

export function niceCeil(x) {
  if (!(x > 0)) return 0.01;
  const p = 10 ** Math.floor(Math.log10(x));
  for (const m of [1, 2, 5, 10]) if (m * p >= x) return m * p;
  return 10 * p;
}

/** Decimals that write `step` exactly (0.0025 -> 4, 2.5 -> 1, 50 -> 0): ticks 0, step, 2 step
 * then read as three different numbers. */
export function tickDigits(step) {
  for (let d = 0; d < 10; d++) {
    const scaled = step * 10 ** d;
    if (Math.abs(scaled - Math.round(scaled)) < 1e-6 * Math.max(1, scaled)) return d;
  }
  return 10;
}

export class ErrorPlot {
  constructor(canvas, valueNode, { color, digits = 3, unit = "" }) {
    this.canvas = canvas;
    this.valueNode = valueNode;
    this.color = color;
    this.digits = digits;
    this.unit = unit;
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
    const top = niceCeil(Math.max(0, ...this.points.map((p) => p[1])) * 1.1);
    const digits = tickDigits(top / 2);
    setText(this.valueNode, last ? fmt(last[1], Math.max(this.digits, digits + 1)) : "–");
    const labels = [0, 0.5, 1].map((f) => fmt(top * f, digits) + (f === 1 && this.unit ? ` ${this.unit}` : ""));
    c.dataset.top = String(top);
    c.dataset.ticks = JSON.stringify(labels);
    g.font = FONT;
    const left = Math.ceil(Math.max(...labels.map((s) => g.measureText(s).width))) + 10;
    const plotW = w - left - 8;
    const plotH = h - PAD_TOP - PAD_BOTTOM;
    g.fillStyle = "#8694a7";
    g.strokeStyle = "#273243";
    g.lineWidth = 1;
    g.textAlign = "right";
    g.textBaseline = "middle";
    labels.forEach((label, i) => {
      const y = PAD_TOP + plotH * (1 - i / 2);
      g.beginPath();
      g.moveTo(left, y);
      g.lineTo(left + plotW, y);
      g.stroke();
      g.fillText(label, left - 6, y);
    });
    g.textBaseline = "bottom";
    for (const s of TIME_TICKS) {
      g.textAlign = s === 0 ? "right" : s === TIME_TICKS[0] ? "left" : "center";
      g.fillText(s === 0 ? "now" : `${s} s`, left + plotW * (1 + s / WINDOW), h);
    }
    if (!last) return;
    g.strokeStyle = this.color;
    g.lineWidth = 2;
    g.beginPath();
    this.points.forEach(([t, v], i) => {
      const x = left + plotW * (1 - (last[0] - t) / WINDOW);
      const y = PAD_TOP + plotH * (1 - Math.min(1, v / top));
      if (i) g.lineTo(x, y);
      else g.moveTo(x, y);
    });
    g.stroke();
  }
}
