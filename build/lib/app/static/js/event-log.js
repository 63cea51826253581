/* The event log and the error box. A message repeated back to back is counted on its first line
 * ("× 12") instead of flooding the list. */
import { el, setText } from "./dom.js";

const KEEP = 80;

export class EventLog {
  constructor(list, box) {
    this.list = list;
    this.box = box;
    this.boxTimer = null;
    this.last = null; // { level, text, li, count }
  }

  add(level, text) {
    const stamp = new Date().toTimeString().slice(0, 8);
    if (this.last && this.last.level === level && this.last.text === text && this.list
        && this.last.li.parentNode === this.list) {
      this.last.count += 1;
      setText(this.last.li.querySelector("time"), stamp);
      setText(this.last.li.querySelector(".count"), `× ${this.last.count}`);
    } else if (this.list) {
      const li = el("li", { class: level }, el("time", { text: stamp }), el("span", { text }),
        el("span", { class: "count" }));
      this.list.prepend(li);
      while (this.list.children.length > KEEP) this.list.lastChild.remove();
      this.last = { level, text, li, count: 1 };
    }
    if (level === "error") this.showError(text);
  }

  /** The error box stays until cleared or replaced, or for 12 s. */
  showError(text, sticky = false) {
    if (!this.box) return;
    this.box.replaceChildren(el("b", { text: "Error: " }), document.createTextNode(text));
    this.box.classList.add("show");
    clearTimeout(this.boxTimer);
    if (!sticky) this.boxTimer = setTimeout(() => this.box.classList.remove("show"), 12000);
  }

  clearBox() {
    if (this.box) this.box.classList.remove("show");
  }

  clear() {
    if (this.list) this.list.replaceChildren();
    this.last = null;
  }
}
