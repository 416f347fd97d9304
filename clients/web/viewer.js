// The TEDi Stream browser viewer: one session's stream drawn live, and the controls that steer
// it (live steering with the keys or a gamepad, primer, guide, path, and a conditioned model's
// action, style and guidance). Served by tedi-serve at /viewer/; talks to the same origin.
//
// Query parameters: ?autostart=1 starts a session on load; ?session=ID&token=T watches an
// existing session (another client's, e.g. a game's) without owning it.
// window.tediStats holds what the HUD shows, for tests and the console.

import { Api, ApiError, withEarliest } from "./api.js";
import { resample } from "./path.js";
import { Rig } from "./rig.js";
import { Stage } from "./stage.js";
import { Steering } from "./steer.js";
import { FrameStream } from "./stream.js";

const GUIDE_LEAD_S = 3; // a guide plays this long after the frame on screen
// A path starts this many frames after the earliest frame the server would accept (it asks
// GET /sessions/{id} first): the stream moves on while the request travels. A 409 names the
// earliest frame then, and is retried once.
const PATH_SLACK = 3;
const MAX_MESSAGES = 6;
const HUD_INTERVAL_MS = 100;
const ACTUAL_S = 0.5; // the root's actual ground velocity is measured over this much stream time
const $ = (id) => document.getElementById(id);

function describe(label, err) {
  return err instanceof ApiError
    ? `${label}: ${err.status} ${err.code}: ${err.message}`
    : `${label}: ${err.message}`;
}

class Viewer {
  constructor() {
    this.api = new Api(new URL("../", window.location.href));
    this.ready = false;
    this.rig = null;
    this.stage = null;
    this.session = null; // {id, path, owned}
    this.stream = null;
    this.fps = 30;
    this.latest = null; // the newest frame received
    this.drawn = null; // the frame the rig shows
    this.snap = true; // the camera jumps (not glides) to the next frame drawn
    this.jumpAt = null; // seq where a new primer starts: the root jumps there
    this.guides = new Map(); // id -> GuideOut
    this.trajectory = null; // {start, last}
    this.labels = null; // GET /labels: {conditioned, actions, styles, guidance}
    this.switched = null; // the last PUT labels answer: {frame, planned_from, action, style}
    this.control = null; // GET /control: {max_speed, gaits, units, fps}
    this.steering = new Steering(
      (message) => this.stream !== null && this.stream.send(message),
      () => (this.stage ? this.stage.groundForward() : [0, -1]),
    );
    this.track = []; // [seq, x, z] of the root over the last ACTUAL_S of frames
    this.draft = []; // the path being drawn, [[x, z], ...]
    this.drawing = false;
    this.errors = [];
    this.messages = [];
    this.lastTick = performance.now();
    this.hudAt = 0;
    window.tediStats = this.stats();
  }

  async init() {
    this.bindControls();
    let skeleton;
    try {
      skeleton = await this.api.skeleton();
      this.rig = new Rig(skeleton);
      this.stage = new Stage($("stage"), this.rig.size);
    } catch (err) {
      this.report(describe("cannot start the viewer", err));
      return;
    }
    this.fps = skeleton.fps;
    this.rig.group.visible = false;
    this.stage.scene.add(this.rig.group);
    this.stage.onGroundClick = (point) => this.addPathPoint(point);
    $("fps-step").replaceChildren(...skeleton.frames_per_step.map((s) => new Option(String(s), String(s))));
    $("path-speed").value = String(Math.max(1, Math.round((this.rig.size * 0.7) / 10) * 10));
    await this.loadClips();
    await this.loadLabels();
    await this.loadControl();
    this.steering.listen(window);
    this.ready = true;
    this.updateControls();
    requestAnimationFrame((t) => this.tick(t));
    const query = new URLSearchParams(window.location.search);
    if (query.get("session") && query.get("token")) {
      const id = query.get("session");
      this.attach({ id, token: query.get("token"), stream: `/sessions/${id}/stream` }, false);
    } else if (query.has("autostart")) {
      await this.guard("POST /sessions", () => this.startSession());
    }
  }

  bindControls() {
    const on = (id, event, label, fn) => $(id).addEventListener(event, () => this.guard(label, fn));
    on("start", "click", "POST /sessions", () => this.startSession());
    on("end", "click", "DELETE /sessions", () => this.endSession());
    on("primer-send", "click", "PUT primer", () => this.sendPrimer());
    on("guide-send", "click", "POST guides", () => this.scheduleGuide());
    on("path-draw", "click", "path", async () => this.toggleDrawing());
    on("path-send", "click", "POST trajectory", () => this.sendPath());
    on("path-clear", "click", "path", async () => this.clearPath());
    on("labels-send", "click", "PUT labels", () => this.sendLabels());
    on("steer-release", "click", "control", async () => this.steering.release());
    for (const id of ["primer-file", "guide-file", "guide-clip"])
      $(id).addEventListener("change", () => this.updateControls());
    $("follow").addEventListener("change", (e) => this.stage && (this.stage.following = e.target.checked));
    $("messages").addEventListener("click", () => {
      this.messages = [];
      this.showMessages();
    });
  }

  async guard(label, fn) {
    try {
      await fn();
    } catch (err) {
      this.report(describe(label, err));
    }
    this.updateControls();
  }

  async loadClips() {
    let clips = [];
    try {
      clips = await this.api.clips();
    } catch (err) {
      this.report(describe("GET /clips", err));
    }
    const options = clips.map((c) => new Option(`${c.name} (${c.seconds.toFixed(1)} s)`, c.name));
    $("guide-clip").replaceChildren(...options, new Option("BVH file…", ""));
    this.updateControls();
  }

  async loadLabels() {
    try {
      this.labels = await this.api.labels();
    } catch (err) {
      this.report(describe("GET /labels", err));
      this.labels = { conditioned: false, actions: [], styles: [], guidance: 1 };
    }
    const options = (names) => [new Option("(none)", ""), ...names.map((n) => new Option(n, n))];
    $("label-action").replaceChildren(...options(this.labels.actions));
    $("label-style").replaceChildren(...options(this.labels.styles));
    $("label-guidance").value = String(this.labels.guidance);
    $("labels-note").hidden = this.labels.conditioned;
  }

  async loadControl() {
    try {
      this.control = await this.api.control();
    } catch (err) {
      this.report(describe("GET /control", err));
    }
    this.steering.setSpeeds(this.control);
    const { walk, run } = this.steering.speeds;
    const units = this.units();
    $("steer-speeds").textContent = `walk ${Math.round(walk)}, run ${Math.round(run)} ${units}/s`;
  }

  /** The model's length unit ("cm" for the bundled model), as GET /control names it. */
  units() {
    return (this.control && this.control.units) || "units";
  }

  /** The drop-downs' labels and the guidance, as request fields ("(none)" is null). */
  chosenLabels() {
    const guidance = Number($("label-guidance").value);
    if ($("label-guidance").value === "" || !(guidance >= 0 && guidance <= 10))
      throw new Error("the guidance must be a number from 0 to 10");
    return {
      action: $("label-action").value || null,
      style: $("label-style").value || null,
      guidance,
    };
  }

  // -- the session ------------------------------------------------------------------------
  async startSession() {
    await this.endSession();
    const body = { frames_per_step: Number($("fps-step").value) };
    if ($("seed").value !== "") body.seed = Number($("seed").value);
    if (this.labels.conditioned) Object.assign(body, this.chosenLabels());
    this.api.apiKey = $("api-key").value || null;
    this.attach(await this.api.createSession(body), true);
  }

  attach(created, owned) {
    this.api.token = created.token;
    this.session = { id: created.id, path: created.stream, owned };
    this.fps = created.fps || this.fps;
    this.latest = this.drawn = null;
    this.snap = true;
    this.guides.clear();
    this.trajectory = null;
    this.switched = null;
    this.stage.clearTrail();
    this.stage.showSent([]);
    this.track = [];
    this.steering.reset(true);
    this.stream = new FrameStream(this.api, created.stream, {
      onFrame: (frame) => this.onFrame(frame),
      onHello: (hello) => (this.fps = hello.fps),
      onError: (text) => this.report(text),
    });
    this.stream.start();
    this.poll = setInterval(() => this.pollGuides(), 1000);
    this.updateControls();
  }

  async endSession() {
    if (!this.session) return;
    const { id, owned } = this.session;
    this.stream.stop();
    clearInterval(this.poll);
    this.steering.reset(false);
    this.session = null;
    this.updateControls();
    if (owned) await this.api.deleteSession(id);
  }

  onFrame(frame) {
    this.latest = frame;
    if (this.jumpAt !== null && frame.seq >= this.jumpAt) {
      this.jumpAt = null; // the new primer's motion starts here, at its own root position
      this.stage.clearTrail();
      this.track = [];
      this.snap = true;
    }
    this.stage.addTrail(frame.root);
    this.track.push([frame.seq, frame.root[0], frame.root[2]]);
    while (this.track.length > 2 && this.track[0][0] < frame.seq - ACTUAL_S * this.fps) this.track.shift();
  }

  /** The root's ground velocity [vx, vz] over the last ACTUAL_S of the frames received, in
   * units per stream second (seq / fps), so late or bunched arrivals do not change it. */
  actualVelocity() {
    if (this.track.length < 2) return [0, 0];
    const [s0, x0, z0] = this.track[0];
    const [s1, x1, z1] = this.track[this.track.length - 1];
    const dt = (s1 - s0) / this.fps;
    return dt > 0 ? [(x1 - x0) / dt, (z1 - z0) / dt] : [0, 0];
  }

  currentSeq() {
    return this.stream && this.stream.stats.seq >= 0 ? this.stream.stats.seq : 0;
  }

  // -- steering ---------------------------------------------------------------------------
  async sendPrimer() {
    const file = $("primer-file").files[0];
    if (!file) throw new Error("choose a BVH file first");
    const out = await this.api.setPrimer(this.session.id, await file.text());
    this.jumpAt = out.starts_at;
    this.trajectory = null;
    this.stage.showSent([]);
    const cancelled = out.guides_cancelled ? `; ${out.guides_cancelled} guide(s) cancelled` : "";
    this.notice(
      `primer of ${out.primer_frames} frames: the stream continues it from seq ${out.starts_at}${cancelled}`,
    );
    await this.pollGuides(true);
  }

  async scheduleGuide() {
    const name = $("guide-clip").value;
    let motion = { clip: name };
    if (!name) {
      const file = $("guide-file").files[0];
      if (!file) throw new Error("choose a clip or a BVH file first");
      motion = { bvh: await file.text() };
    }
    const frame = this.currentSeq() + Math.round(GUIDE_LEAD_S * this.fps);
    const id = this.session.id;
    const record = await withEarliest((f) => this.api.addGuide(id, f, motion), frame);
    this.guides.set(record.id, record);
    this.notice(`guide #${record.id} ${record.name} scheduled at seq ${record.start}–${record.last}`);
  }

  async pollGuides(force = false) {
    if (!this.session) return;
    const pending = [...this.guides.values()].some((g) => g.state === "scheduled" || g.state === "playing");
    if (!pending && !force) return;
    const session = this.session;
    try {
      const list = await this.api.guides(session.id);
      if (session === this.session) for (const g of list) this.guides.set(g.id, g);
    } catch (err) {
      this.report(describe("GET guides", err));
      for (const g of this.guides.values())
        if (g.state === "scheduled" || g.state === "playing") g.state = "unknown";
    }
  }

  toggleDrawing() {
    this.drawing = !this.drawing;
    this.draft = [];
    if (this.drawing && this.rig.posed) {
      const root = this.rig.rootPosition();
      this.draft.push([root.x, root.z]);
    }
    this.stage.showDraft(this.draft);
  }

  addPathPoint(point) {
    if (!this.drawing) return;
    this.draft.push(point);
    this.stage.showDraft(this.draft);
    this.updateControls();
  }

  async sendPath() {
    const speed = Number($("path-speed").value);
    if (!(speed > 0)) throw new Error("the speed must be positive");
    const xz = resample(this.draft, speed / this.fps);
    const id = this.session.id;
    const earliest = (await this.api.status(id)).earliest_schedulable;
    const out = await withEarliest(
      (start) => this.api.setTrajectory(id, start, xz),
      earliest + PATH_SLACK,
      PATH_SLACK,
    );
    this.trajectory = out;
    this.stage.showSent(xz);
    this.drawing = false;
    this.draft = [];
    this.stage.showDraft([]);
    this.notice(`path of ${xz.length} frames at ${speed} units/s: seq ${out.start}–${out.last}`);
  }

  /** Switch to the drop-downs' labels from the next frame the buffer takes in (the server
   * plans the change over the buffer's frames before it), and the guidance at once. */
  async sendLabels() {
    const out = await this.api.setLabels(this.session.id, this.chosenLabels());
    this.switched = out;
    const name = (v) => v || "(none)";
    const labels = `${name(out.action)} / ${name(out.style)}, guidance ${out.guidance}`;
    this.notice(`labels ${labels}: from seq ${out.frame} (planned from ${out.planned_from})`);
  }

  clearPath() {
    this.drawing = false;
    this.draft = [];
    this.stage.showDraft([]);
    this.stage.showSent([]); // only the drawing: the server keeps a trajectory it accepted
  }

  // -- drawing and the HUD ----------------------------------------------------------------
  tick(now) {
    const dt = Math.min(0.1, (now - this.lastTick) / 1000);
    this.lastTick = now;
    if (this.latest && this.latest !== this.drawn) {
      this.rig.pose(this.latest);
      this.rig.group.visible = true;
      this.drawn = this.latest;
    }
    if (this.rig.posed) {
      this.stage.follow(this.rig.rootPosition(), this.snap ? 10 : dt);
      this.snap = false;
    }
    this.steering.update(); // the gamepad, and a camera that turned under a held key
    this.stage.render();
    window.tediStats = this.stats();
    if (now - this.hudAt > HUD_INTERVAL_MS) {
      this.hudAt = now;
      this.showHud();
    }
    requestAnimationFrame((t) => this.tick(t));
  }

  stats() {
    const s = this.stream ? this.stream.stats : {};
    const canvas = this.stage && this.stage.renderer.domElement;
    return {
      ready: this.ready,
      state: s.state || "idle",
      session: this.session ? this.session.id : null,
      seq: s.seq ?? -1,
      frames: s.frames || 0,
      fps: s.fps || 0,
      latencyMs: s.latencyMs || 0,
      connections: s.connections || 0,
      gaps: s.gaps || 0,
      repeats: s.repeats || 0,
      lastClose: s.lastClose || null,
      guides: [...this.guides.values()],
      trajectory: this.trajectory,
      conditioned: this.labels ? this.labels.conditioned : false,
      labels:
        this.latest && "action" in this.latest
          ? { action: this.latest.action, style: this.latest.style }
          : null,
      switched: this.switched,
      commanded: this.steering.sent && [...this.steering.sent], // the last velocity sent
      actual: this.actualVelocity(),
      controls: this.steering.count, // control messages sent this session
      lastControl: this.steering.last,
      speeds: { ...this.steering.speeds },
      errors: [...this.errors],
      characterBox:
        this.rig && this.rig.posed
          ? this.rig.screenBox(this.stage.camera, canvas.clientWidth, canvas.clientHeight)
          : null,
    };
  }

  showHud() {
    const st = window.tediStats;
    const state = $("stat-state");
    state.textContent = st.state;
    state.className =
      st.state === "open"
        ? "good"
        : st.state.startsWith("closed") || st.state.startsWith("dropped")
          ? "bad"
          : "";
    $("stat-session").textContent = st.session || "none";
    $("stat-seq").textContent = st.seq >= 0 ? `${st.seq}  (t ${(st.seq / this.fps).toFixed(1)} s)` : "-";
    $("stat-fps").textContent = this.stream ? st.fps.toFixed(1) : "-";
    $("stat-latency").textContent = this.stream ? `${st.latencyMs.toFixed(0)} ms` : "-";
    const c = this.latest ? this.latest.contacts.map((v) => (v > 0.5 ? "●" : "○")) : null;
    $("stat-contacts").textContent = c ? `L ${c[0]}${c[1]}  R ${c[2]}${c[3]}` : "-";
    $("stat-guide").textContent = this.guideText(st.seq);
    $("stat-path").textContent = this.pathText(st.seq);
    $("stat-labels").textContent = this.labelsText(st);
    $("stat-steer").textContent = this.steerText(st);
    $("steer-release").disabled = !this.session || (st.commanded === null && this.steering.wanted === null);
  }

  steerText(st) {
    if (!this.stream) return "-";
    const units = this.units();
    const v = (xz) => `${Math.round(Math.hypot(xz[0], xz[1]))} (${xz.map((c) => Math.round(c)).join(", ")})`;
    const asked = st.commanded ? `cmd ${v(st.commanded)}` : "the model's";
    return `${asked} · actual ${v(st.actual)} ${units}/s`;
  }

  labelsText(st) {
    if (!st.labels) return st.conditioned ? "-" : "none (the model takes no labels)";
    const now = `${st.labels.action || "(none)"} / ${st.labels.style || "(none)"}`;
    const next = st.switched;
    if (!next || st.seq >= next.frame) return now;
    return `${now}, switching in ${((next.frame - st.seq) / this.fps).toFixed(1)} s`;
  }

  guideText(seq) {
    const all = [...this.guides.values()];
    const g = all.find((x) => x.state === "scheduled" || x.state === "playing") || all[all.length - 1];
    if (!g) return "none";
    let where = "done";
    if (g.state === "cancelled" || g.state === "unknown") where = g.state;
    else if (seq < g.start) where = `starts in ${((g.start - seq) / this.fps).toFixed(1)} s`;
    else if (seq <= g.last) where = `playing ${seq - g.start + 1}/${g.last - g.start + 1}`;
    return `#${g.id} ${g.name}: ${where} [server: ${g.state}]`;
  }

  pathText(seq) {
    const t = this.trajectory;
    if (!t) return this.drawing ? `drawing, ${this.draft.length} points` : "none";
    if (seq < t.start) return `starts in ${((t.start - seq) / this.fps).toFixed(1)} s`;
    if (seq <= t.last) return `following ${seq - t.start + 1}/${t.last - t.start + 1}`;
    return `done (seq ${t.start}–${t.last})`;
  }

  updateControls() {
    const live = this.session !== null && this.ready;
    const clip = $("guide-clip").value;
    $("start").disabled = !this.ready;
    $("end").disabled = !this.session;
    $("primer-send").disabled = !live || !$("primer-file").files.length;
    $("guide-file").hidden = clip !== "";
    $("guide-send").disabled = !live || (clip === "" && !$("guide-file").files.length);
    $("path-draw").disabled = !live;
    $("path-draw").setAttribute("aria-pressed", String(this.drawing));
    $("path-send").disabled = !live || this.draft.length < 2;
    $("path-hint").hidden = !this.drawing;
    const labelled = this.ready && this.labels.conditioned;
    for (const id of ["label-action", "label-style", "label-guidance"]) $(id).disabled = !labelled;
    $("labels-send").disabled = !live || !labelled;
  }

  report(text) {
    this.errors.push(text);
    if (this.errors.length > 50) this.errors.shift();
    console.warn(`tedi viewer: ${text}`);
    this.message(text, "error");
  }

  notice(text) {
    this.message(text, "info");
  }

  message(text, kind) {
    this.messages.push({ text, kind, at: new Date().toLocaleTimeString() });
    if (this.messages.length > MAX_MESSAGES) this.messages.shift();
    this.showMessages();
  }

  showMessages() {
    $("messages").replaceChildren(
      ...this.messages.map((m) => {
        const p = document.createElement("p");
        p.className = m.kind;
        p.textContent = `${m.at}  ${m.text}`;
        return p;
      }),
    );
    $("messages").title = "click to clear";
  }
}

const viewer = new Viewer();
window.tediViewer = viewer;
viewer.init();
