/* DOM and number helpers shared by every page. */

export const $ = (sel, root) => (root || document).querySelector(sel);
export const $$ = (sel, root) => Array.from((root || document).querySelectorAll(sel));

/** document.createElement with attributes ("class", "text", "data-*", properties) and children. */
export function el(tag, attrs, ...children) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (k === "class") node.className = v;
    else if (k === "text") node.textContent = v;
    else if (k.startsWith("data-")) node.setAttribute(k, v);
    else node[k] = v;
  }
  for (const c of children) node.append(c);
  return node;
}

export const finite = (x) => typeof x === "number" && Number.isFinite(x);

/** Fixed digits, "–" for a missing value, never "-0.0". */
export function fmt(x, digits = 3) {
  if (!finite(x)) return "–";
  const s = x.toFixed(digits);
  return /^-0\.?0*$/.test(s) ? s.slice(1) : s;
}

export const deg = (r) => (r * 180) / Math.PI;

/** A cell's text, with the full-precision number kept in data-value (tests read it). */
export function setNum(node, value, digits, scale = 1) {
  if (!node) return;
  node.textContent = fmt(finite(value) ? value * scale : value, digits);
  node.dataset.value = finite(value) ? String(value) : "";
}

/** Set text only when it changed (a text write costs a layout even when equal). */
export function setText(node, text) {
  if (node && node.textContent !== text) node.textContent = text;
}
