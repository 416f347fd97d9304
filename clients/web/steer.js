// Live steering (docs/protocol.md, "Live control"): the keyboard and a gamepad make a wanted
// ground velocity of the root, sent as a control message on the stream's WebSocket.
//
//   keys      W A S D or the arrows, relative to the camera: W (up) goes away from it on the
//             ground, D (right) to its right; Shift runs. R or Escape releases.
//   gamepad   the left stick (Gamepad API, standard mapping): its direction and tilt, walk speed
//             at full tilt, run speed with A (south) or the right trigger held; B (east)
//             releases. A dead zone keeps a centred stick at rest.
//
// Policy: nothing is sent until a key or the stick steers. A message goes out when the wanted
// velocity changes, at most SEND_HZ times a second while it keeps changing (a held key sends
// once, nothing is repeated). Letting go sends a stop (velocity [0, 0]): the character stands
// there until Release sends velocity null, which hands the motion back to the model. A message
// that could not go out (the socket was down) goes out once the socket is open again.

const SEND_HZ = 30;
const CHANGE = 0.5; // units/s: a smaller change of the wanted velocity is not sent
const DEAD_ZONE = 0.2; // of the stick's tilt
const TRIGGER = 0.5; // the right trigger counts as held past this
export const FALLBACK_SPEEDS = { walk: 120, run: 260 }; // cm/s, for a model without gaits
const KEYS = new Map([
  ["KeyW", [0, 1]],
  ["ArrowUp", [0, 1]],
  ["KeyS", [0, -1]],
  ["ArrowDown", [0, -1]],
  ["KeyA", [-1, 0]],
  ["ArrowLeft", [-1, 0]],
  ["KeyD", [1, 0]],
  ["ArrowRight", [1, 0]],
]);
const RELEASE_KEYS = new Set(["KeyR", "Escape"]);
const PAD = { run: [0, 7], release: 1 }; // standard mapping: A (south), RT; B (east)

/** A key that is typed into something rather than steering: an input, a select, a text area. */
function typing(target) {
  return (
    target instanceof HTMLElement &&
    (target.isContentEditable || ["INPUT", "SELECT", "TEXTAREA"].includes(target.tagName))
  );
}

function differ(a, b) {
  if (a === null || b === null) return a !== b;
  const zero = (v) => v[0] === 0 && v[1] === 0;
  if (zero(a) !== zero(b)) return true; // a stop is always sent, however slow the last one
  return Math.hypot(a[0] - b[0], a[1] - b[1]) > CHANGE;
}

export class Steering {
  /**
   * send(message): puts one control message on the socket; false when it is not open.
   * forward(): the camera's forward direction on the ground, a unit [x, z].
   */
  constructor(send, forward) {
    this.send = send;
    this.forward = forward;
    this.speeds = { ...FALLBACK_SPEEDS };
    this.held = new Set(); // the steering keys down
    this.running = false; // Shift
    this.padRelease = false; // B was down at the last poll
    this.engaged = false; // a key or the stick has steered since the last release
    this.wanted = null; // the velocity wanted now, [vx, vz]; null: the model's own
    this.sent = null; // the last velocity sent (what the server was told)
    this.sentAt = -Infinity;
    this.count = 0; // control messages sent
    this.last = null; // the last message sent
    this.timer = null;
    this.enabled = false; // a session is streaming
  }

  /** Walk and run speeds from GET /control's gaits (fallbacks where missing), under max_speed. */
  setSpeeds(control) {
    const gaits = (control && control.gaits) || {};
    const limit = control && control.max_speed > 0 ? control.max_speed * 0.99 : Infinity;
    this.speeds = {
      walk: Math.min(gaits.walk || FALLBACK_SPEEDS.walk, limit),
      run: Math.min(gaits.run || FALLBACK_SPEEDS.run, limit),
    };
  }

  /** A new session: its server holds no command; nothing is held. */
  reset(enabled) {
    clearTimeout(this.timer);
    this.timer = null;
    this.enabled = enabled;
    this.held.clear();
    this.engaged = false;
    this.wanted = this.sent = this.last = null;
    this.sentAt = -Infinity;
    this.count = 0;
  }

  listen(target = window) {
    target.addEventListener("keydown", (e) => this.keydown(e));
    target.addEventListener("keyup", (e) => this.keyup(e));
    target.addEventListener("blur", () => {
      this.held.clear(); // keys let go elsewhere send no keyup here
      this.running = false;
      this.update();
    });
  }

  keydown(e) {
    if (e.ctrlKey || e.metaKey || e.altKey || typing(e.target)) return;
    this.running = e.shiftKey;
    if (KEYS.has(e.code)) {
      e.preventDefault();
      if (!e.repeat) this.held.add(e.code);
    } else if (RELEASE_KEYS.has(e.code) && !e.repeat) {
      e.preventDefault();
      this.release();
      return;
    }
    this.update();
  }

  keyup(e) {
    this.running = e.shiftKey; // always: a key let go in a text field still lets go
    this.held.delete(e.code);
    this.update();
  }

  /** Hand the motion back to the model: velocity and facing null. */
  release() {
    this.held.clear();
    this.engaged = false;
    this.wanted = null;
    this.flush();
  }

  /** The input now: [x (right), y (away), tilt 0..1, run], or null when nothing steers. */
  input() {
    let [x, y] = [0, 0];
    for (const code of this.held) {
      x += KEYS.get(code)[0];
      y += KEYS.get(code)[1];
    }
    if (x !== 0 || y !== 0) {
      const n = Math.hypot(x, y);
      return [x / n, y / n, 1, this.running];
    }
    return this.held.size ? null : this.stick(); // opposite keys cancel: no input, no stick
  }

  /** The first gamepad's left stick past the dead zone, its tilt rescaled from the zone's edge. */
  stick() {
    // Some browsers (Firefox) expose gamepads only to a secure context: https or localhost.
    const all = navigator.getGamepads ? [...navigator.getGamepads()] : [];
    const pads = all.filter((p) => p && p.connected);
    const pressed = (pad, i) => {
      const button = pad.buttons[i];
      return Boolean(button && (button.pressed || button.value > TRIGGER));
    };
    const release = pads.some((pad) => pressed(pad, PAD.release));
    if (release && !this.padRelease) this.release();
    this.padRelease = release;
    for (const pad of pads) {
      const [x, y] = [pad.axes[0] || 0, pad.axes[1] || 0];
      const tilt = Math.hypot(x, y);
      if (tilt <= DEAD_ZONE) continue;
      const scaled = Math.min(1, (tilt - DEAD_ZONE) / (1 - DEAD_ZONE));
      return [x / tilt, -y / tilt, scaled, PAD.run.some((i) => pressed(pad, i))]; // y is down
    }
    return null;
  }

  /** Work out the wanted velocity (camera-relative) and send it if it changed. */
  update() {
    if (!this.enabled) return;
    const input = this.input();
    if (input) {
      const [x, y, tilt, run] = input;
      const [fx, fz] = this.forward();
      const [rx, rz] = [-fz, fx]; // the camera's right on the ground (Y up)
      const speed = tilt * (run ? this.speeds.run : this.speeds.walk);
      const round = (v) => Math.round(v * 10) / 10 || 0; // no -0 on the wire
      this.wanted = [round((x * rx + y * fx) * speed), round((x * rz + y * fz) * speed)];
      this.engaged = true;
    } else if (this.engaged) {
      this.wanted = [0, 0];
    }
    this.flush();
  }

  /** Send the wanted velocity if it differs from the last one sent, at most SEND_HZ a second. */
  flush() {
    if (!this.enabled || !differ(this.wanted, this.sent)) return;
    const wait = this.sentAt + 1000 / SEND_HZ - performance.now();
    if (wait > 0) {
      if (this.timer === null)
        this.timer = setTimeout(() => {
          this.timer = null;
          this.flush();
        }, wait);
      return;
    }
    const message = { type: "control", velocity: this.wanted && [...this.wanted], facing: null };
    if (!this.send(message)) return; // not open: update() tries again when it is
    this.sent = this.wanted && [...this.wanted];
    this.sentAt = performance.now();
    this.count += 1;
    this.last = message;
  }
}
