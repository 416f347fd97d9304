// One session's frame stream over a WebSocket (docs/protocol.md, section 4), with resume; the
// same socket carries the viewer's control messages the other way (steer.js).
//
// Policy: a socket that drops for any reason but the final ones below is reopened after a
// back-off (0.5 s doubling to 5 s) with resume=<last seq received>, so no frame is lost or
// repeated while the frames are in the server's history. 4410 (the resume frame is no longer
// kept) reconnects without resume and counts the frames skipped as a gap.

/* global MessagePack */

const FINAL = new Map([
  [1001, "the session ended"],
  [1009, "message too large"],
  [4401, "no token"],
  [4403, "wrong token"],
  [4404, "unknown session"],
  [4422, "bad stream parameter"],
  [4429, "too many watchers"],
]);
const GONE = 4410;
const WINDOW_MS = 1000; // the span over which fps is counted
const LATENCY_SAMPLES = 30; // frames averaged for the latency shown

export class FrameStream {
  /**
   * api: an Api holding the session's token; path: the session's stream path.
   * handlers: onFrame(frame), onState(text), onError(text), onHello(hello), all optional.
   */
  constructor(api, path, handlers = {}) {
    this.api = api;
    this.path = path;
    this.handlers = handlers;
    this.socket = null;
    this.stopped = false;
    this.backoffMs = 500;
    this.retry = null;
    this.resumable = true; // false after a 4410: the next socket starts at the live point
    this.anchor = Infinity; // min over this connection of (arrival - stream time), ms
    this.latencies = [];
    this.arrivals = [];
    this.stats = {
      state: "idle",
      seq: -1, // the last seq received
      frames: 0, // frames received, all connections
      fps: 0,
      latencyMs: 0,
      connections: 0,
      gaps: 0, // frames skipped (only after a 4410)
      repeats: 0, // frames received twice or out of order (never, by the protocol)
      lastClose: null,
    };
  }

  start() {
    this.stopped = false;
    this.open();
  }

  stop() {
    this.stopped = true;
    clearTimeout(this.retry);
    if (this.socket) this.socket.close(1000, "viewer closed");
    this.socket = null;
    this.setState("closed");
  }

  /** Send one message (a control message) as JSON text; false unless the socket is open. */
  send(message) {
    if (!this.socket || this.socket.readyState !== WebSocket.OPEN) return false;
    this.socket.send(JSON.stringify(message));
    return true;
  }

  open() {
    const resume = this.resumable && this.stats.seq >= 0 ? this.stats.seq : null;
    this.resumable = true;
    const socket = new WebSocket(this.api.streamUrl(this.path, { resume }));
    socket.binaryType = "arraybuffer";
    this.socket = socket;
    this.anchor = Infinity;
    this.latencies = [];
    this.setState(resume === null ? "connecting" : `resuming after seq ${resume}`);
    socket.onopen = () => {
      this.stats.connections += 1;
      this.backoffMs = 500;
      this.setState("open");
    };
    socket.onmessage = (event) => this.receive(event.data);
    socket.onclose = (event) => {
      if (socket !== this.socket) return; // an old socket closing late
      this.closed(event.code, event.reason);
    };
  }

  receive(data) {
    let message;
    try {
      message = typeof data === "string" ? JSON.parse(data) : MessagePack.decode(new Uint8Array(data));
    } catch (err) {
      this.error(`undecodable stream message: ${err.message}`);
      return;
    }
    if (message.type === "hello") {
      if (this.handlers.onHello) this.handlers.onHello(message);
      return;
    }
    if (message.type === "error") {
      // A message of ours the server refused (a control message); the stream goes on.
      this.error(`${message.for || "stream"} refused: ${message.message}`);
      return;
    }
    if (message.type !== "frame") return;
    this.count(message);
    if (this.handlers.onFrame) this.handlers.onFrame(message);
  }

  count(frame) {
    const now = performance.now();
    const s = this.stats;
    if (s.seq >= 0 && frame.seq > s.seq + 1) s.gaps += frame.seq - s.seq - 1;
    if (s.seq >= 0 && frame.seq <= s.seq) s.repeats += 1;
    s.seq = frame.seq;
    s.frames += 1;
    this.arrivals.push(now);
    while (this.arrivals[0] < now - WINDOW_MS) this.arrivals.shift();
    s.fps = this.arrivals.length / (WINDOW_MS / 1000);
    // No shared clock with the server: latency is how late a frame is against the best
    // arrival of this connection, each frame being due at its stream time t = seq / fps.
    const late = now - frame.t * 1000;
    this.anchor = Math.min(this.anchor, late);
    this.latencies.push(late - this.anchor);
    if (this.latencies.length > LATENCY_SAMPLES) this.latencies.shift();
    s.latencyMs = this.latencies.reduce((a, b) => a + b, 0) / this.latencies.length;
  }

  closed(code, reason) {
    this.socket = null;
    this.stats.lastClose = { code, reason };
    if (this.stopped) return;
    const why = `${code}${reason ? ` ${reason}` : ""}`;
    if (FINAL.has(code)) {
      this.stopped = true;
      this.setState(`closed: ${FINAL.get(code)}`);
      this.error(`stream closed ${why}`);
      return;
    }
    if (code === GONE) {
      this.error(`stream closed ${why}; reconnecting at the live point`);
      this.resumable = false; // the frames in between are lost: counted as a gap
    }
    const wait = this.backoffMs;
    this.backoffMs = Math.min(5000, this.backoffMs * 2);
    this.setState(`dropped (${why}); reconnecting in ${(wait / 1000).toFixed(1)} s`);
    this.retry = setTimeout(() => {
      if (!this.stopped) this.open();
    }, wait);
  }

  setState(text) {
    this.stats.state = text;
    if (this.handlers.onState) this.handlers.onState(text);
  }

  error(text) {
    if (this.handlers.onError) this.handlers.onError(text);
  }
}
