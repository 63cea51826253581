/* The teleop websocket: hello, reconnect with backoff, ping, and what the server's error codes
 * mean for the link. Callbacks: onConn(phase, detail), onWelcome(msg), onState(msg),
 * onError(msg), onPong(rttMs). */
import { finite } from "./dom.js";

const PING_EVERY = 2000; // ms
const MAX_BACKOFF = 8000; // ms

export class TeleopLink {
  constructor(handlers) {
    this.h = handlers || {};
    this.ws = null;
    this.role = null; // granted by the server's welcome
    this.wantRole = "observer";
    this.token = "";
    this.name = ""; // the display name the hello gives (people.js), "" for none
    this.clientId = null;
    this.manual = true; // no automatic reconnect (never connected, or stopped on purpose)
    this.attempt = 0;
    this.timer = null;
    this.pingTimer = null;
    this.lastPongAt = 0;
    this.welcomed = false;
    this.fastRetry = false;
    this.refusedAs = null; // the role of the last hello the server refused
  }

  get url() {
    const proto = location.protocol === "https:" ? "wss:" : "ws:";
    return `${proto}//${location.host}/ws/teleop`;
  }

  isOpen() {
    return !!this.ws && this.ws.readyState === WebSocket.OPEN && this.welcomed;
  }

  isOperator() {
    return this.isOpen() && this.role === "operator";
  }

  connect(role, token) {
    this.wantRole = role;
    if (token !== undefined) this.token = token;
    this.manual = false;
    this.attempt = 0;
    this._open();
  }

  send(msg) {
    if (!this.ws || this.ws.readyState !== WebSocket.OPEN) return false;
    this.ws.send(JSON.stringify(msg));
    return true;
  }

  command(action, extra) {
    return this.send(Object.assign({ type: "command", action }, extra || {}));
  }

  buffered() {
    return this.ws ? this.ws.bufferedAmount : 0;
  }

  _emit(name, ...args) {
    const fn = this.h[name];
    if (!fn) return;
    try {
      fn(...args);
    } catch (err) {
      console.error(err);
    }
  }

  _drop() {
    clearInterval(this.pingTimer);
    const ws = this.ws;
    this.ws = null;
    this.role = null;
    this.welcomed = false;
    if (ws) {
      ws.onopen = ws.onmessage = ws.onclose = ws.onerror = null;
      try {
        ws.close(1000);
      } catch (_) {
        /* already closed */
      }
    }
  }

  _open() {
    clearTimeout(this.timer);
    this._drop();
    this._emit("onConn", "connecting", this.wantRole);
    const ws = new WebSocket(this.url);
    this.ws = ws;
    ws.onopen = () => {
      const hello = { type: "hello", role: this.wantRole };
      if (this.token) hello.token = this.token; // observers too: some sites require one
      if (this.name) hello.name = this.name;
      ws.send(JSON.stringify(hello));
    };
    ws.onmessage = (ev) => {
      let msg;
      try {
        msg = JSON.parse(ev.data);
      } catch (_) {
        return;
      }
      this._message(msg);
    };
    ws.onclose = (ev) => {
      if (this.ws !== ws) return;
      const why = ev.code === 1008 ? "refused by the server" : `closed (code ${ev.code})`;
      this._drop();
      if (this.manual) this._emit("onConn", "closed", why);
      else this._schedule(why);
    };
  }

  _schedule(why) {
    const base = Math.min(MAX_BACKOFF, 500 * 2 ** this.attempt);
    const delay = this.attempt === 0 && this.fastRetry ? 50 : base * (0.8 + 0.4 * Math.random());
    this.fastRetry = false;
    this.attempt += 1;
    this._emit("onConn", "retry", { why: why || "connection lost", delay });
    this.timer = setTimeout(() => this._open(), delay);
  }

  _message(msg) {
    switch (msg.type) {
      case "welcome":
        this.welcomed = true;
        this.attempt = 0;
        this.role = msg.role;
        this.wantRole = msg.role; // a reconnect asks again for what we were granted
        this.clientId = msg.client_id;
        clearInterval(this.pingTimer);
        this.pingTimer = setInterval(() => this.send({ type: "ping", t: performance.now() }), PING_EVERY);
        this.send({ type: "ping", t: performance.now() });
        this._emit("onConn", "open", msg.role);
        this._emit("onWelcome", msg);
        if (msg.state) this._emit("onState", msg.state);
        break;
      case "state":
        this._emit("onState", msg);
        break;
      case "pong":
        if (finite(msg.t)) {
          this.lastPongAt = performance.now();
          this._emit("onPong", this.lastPongAt - msg.t);
        }
        break;
      case "error":
        this._refused(msg.code);
        this._emit("onError", msg);
        break;
      default:
        break;
    }
  }

  /** What an error code means for reconnecting (the server closes after a refused hello). */
  _refused(code) {
    if (this.welcomed) return;
    this.refusedAs = this.wantRole;
    if (code === "bad_name") {
      this.name = ""; // come back at once without it: the page asks again
      this.fastRetry = true;
    } else if (code === "bad_token" && this.wantRole === "operator") {
      this.wantRole = "observer"; // come back at once, read only
      this.token = "";
      this.fastRetry = true;
    } else if (code === "bad_token" || code === "origin_not_allowed") {
      this.manual = true; // retrying cannot help: wait for the person (a token, another page)
    } else if (code === "too_many_attempts" || code === "too_many_clients") {
      this.attempt = Math.max(this.attempt, 4); // the server asks us to back off
    }
  }
}
