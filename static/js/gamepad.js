/* Reading the operator's inputs: up to two standard-mapping gamepads, or the keyboard as a
 * synthetic pad (Space = deadman, WASD = left stick, ...). A sample is what the server gets:
 * {pad, axes, buttons: [{pressed, value}]} plus a description for the page (and a pad's
 * vibrationActuator, for the rumble). The keyboard's pad
 * follows the server's mapping (the welcome's `mapping`), so it exists only once that is known. */

export const DRIVE_KEYS = new Set(["Space", "KeyW", "KeyA", "KeyS", "KeyD", "KeyR", "KeyF", "KeyQ",
  "KeyE", "ArrowUp", "ArrowDown", "ArrowLeft", "ArrowRight", "ShiftLeft", "ShiftRight", "Escape",
  "Enter", "NumpadEnter", "KeyH", "KeyM", "BracketLeft", "BracketRight"]);

function connectedPads() {
  let list = [];
  try {
    list = Array.from((navigator.getGamepads && navigator.getGamepads()) || []);
  } catch (_) {
    list = [];
  }
  return list.filter((g) => g && g.connected !== false).sort((a, b) => a.index - b.index).slice(0, 2);
}

function padSample(g, slot) {
  const axes = Array.from(g.axes || []).slice(0, 16)
    .map((a) => (Number.isFinite(a) ? Math.max(-1, Math.min(1, a)) : 0));
  const buttons = Array.from(g.buttons || []).slice(0, 32).map((b) => {
    if (typeof b === "number") return { pressed: b > 0.5, value: b };
    const value = Number.isFinite(b && b.value) ? b.value : 0;
    return { pressed: !!(b && b.pressed), value };
  });
  return { pad: slot, axes, buttons, kind: "gamepad", id: g.id || "gamepad", mapping: g.mapping,
    actuator: g.vibrationActuator || null };
}

function keyboardSample(keys, m) {
  const fine = keys.has("ShiftLeft") || keys.has("ShiftRight") ? 0.5 : 1;
  const axis = (neg, pos) => ((keys.has(pos) ? 1 : 0) - (keys.has(neg) ? 1 : 0)) * fine;
  const axes = [0, 0, 0, 0];
  axes[m.axis_x] = axis("KeyA", "KeyD");
  axes[m.axis_y] = axis("KeyW", "KeyS"); // stick up is negative: W moves +y
  axes[m.axis_yaw] = axis("KeyQ", "KeyE");
  axes[m.axis_z] = axis("KeyR", "KeyF"); // R pushes the right stick up: +z
  const held = {
    [m.deadman]: keys.has("Space"), [m.estop]: keys.has("Escape"), [m.home]: keys.has("KeyH"),
    [m.reset]: keys.has("Enter") || keys.has("NumpadEnter"), [m.mode]: keys.has("KeyM"),
    [m.slower]: keys.has("BracketLeft"), [m.faster]: keys.has("BracketRight"),
    [m.pitch_up]: keys.has("ArrowUp"), [m.pitch_down]: keys.has("ArrowDown"),
    [m.roll_left]: keys.has("ArrowLeft"), [m.roll_right]: keys.has("ArrowRight"),
  };
  const n = Math.min(32, Math.max(17, ...Object.keys(held).map((k) => Number(k) + 1)));
  const buttons = [];
  for (let i = 0; i < n; i++) buttons.push({ pressed: !!held[i], value: held[i] ? 1 : 0 });
  return { pad: 0, axes, buttons, kind: "keyboard", id: "keyboard (synthetic standard pad)" };
}

/** The samples to send now: the pads, else the keyboard (source "auto" | "gamepad" | "keyboard");
 * `mapping` is the server's (null before the welcome: no keyboard pad yet). */
export function readInputs(source, keys, mapping) {
  const pads = source === "keyboard" ? [] : connectedPads();
  if (pads.length) return pads.map((g, slot) => padSample(g, slot));
  if (source === "gamepad" || !mapping) return [];
  return [keyboardSample(keys, mapping)];
}

export const pressed = (inp, i) => !!(inp && inp.buttons[i] && inp.buttons[i].pressed);
export const axisOf = (inp, i) => (inp && Number.isFinite(inp.axes[i]) ? inp.axes[i] : 0);
