// REST calls of the TEDi Stream protocol (docs/protocol.md, section 3), same origin only.

/** A REST answer that was not 2xx: `message` is the server's sentence for humans. */
export class ApiError extends Error {
  constructor(status, body) {
    const text = body && typeof body.message === "string" ? body.message : `HTTP ${status}`;
    const problems = Array.isArray(body && body.problems)
      ? body.problems.map((p) => `${p.where}: ${p.problem}`).join("; ")
      : "";
    super(problems ? `${text} (${problems})` : text);
    this.name = "ApiError";
    this.status = status;
    this.code = (body && body.error) || "http";
    this.body = body || {};
  }
}

export class Api {
  /** base: the server's root URL. `token` is set from POST /sessions; `apiKey` is sent as
   * X-API-Key on POST /sessions when the server needs one (TEDI_API_KEY). */
  constructor(base) {
    this.base = base;
    this.token = null;
    this.apiKey = null;
  }

  async request(method, path, body, { auth = true, headers = {} } = {}) {
    const init = { method, headers: { ...headers } };
    if (body !== undefined) {
      init.headers["Content-Type"] = "application/json";
      init.body = JSON.stringify(body);
    }
    if (auth && this.token) init.headers.Authorization = `Bearer ${this.token}`;
    let response;
    try {
      response = await fetch(new URL(path.replace(/^\//, ""), this.base), init);
    } catch (err) {
      throw new ApiError(0, { error: "network", message: `server unreachable (${err.message})` });
    }
    if (response.status === 204) return null;
    const text = await response.text();
    let parsed = null;
    try {
      parsed = text ? JSON.parse(text) : null;
    } catch {
      parsed = { message: text.slice(0, 200) };
    }
    if (!response.ok) throw new ApiError(response.status, parsed);
    return parsed;
  }

  skeleton() {
    return this.request("GET", "/skeleton", undefined, { auth: false });
  }

  clips() {
    return this.request("GET", "/clips", undefined, { auth: false });
  }

  labels() {
    return this.request("GET", "/labels", undefined, { auth: false });
  }

  /** Live steering's limits: {max_speed, gaits: {walk, run, ...}, units, fps}. */
  control() {
    return this.request("GET", "/control", undefined, { auth: false });
  }

  createSession(body) {
    const headers = this.apiKey ? { "X-API-Key": this.apiKey } : {};
    return this.request("POST", "/sessions", body, { auth: false, headers });
  }

  status(id) {
    return this.request("GET", `/sessions/${id}`);
  }

  deleteSession(id) {
    return this.request("DELETE", `/sessions/${id}`);
  }

  setPrimer(id, bvh) {
    return this.request("PUT", `/sessions/${id}/primer`, { bvh });
  }

  /** motion: {clip: name} or {bvh: text}. */
  addGuide(id, frame, motion) {
    return this.request("POST", `/sessions/${id}/guides`, { frame, ...motion });
  }

  guides(id) {
    return this.request("GET", `/sessions/${id}/guides`);
  }

  setTrajectory(id, start, xz) {
    return this.request("POST", `/sessions/${id}/trajectory`, { start, xz });
  }

  /** body: {action, style, guidance, frame}, each optional; action/style null: no label. */
  setLabels(id, body) {
    return this.request("PUT", `/sessions/${id}/labels`, body);
  }

  /** The WebSocket URL of a session's stream; the token rides in the query (browsers). */
  streamUrl(streamPath, { resume = null, pace = "realtime" } = {}) {
    const url = new URL(streamPath.replace(/^\//, ""), this.base);
    url.protocol = url.protocol === "https:" ? "wss:" : "ws:";
    url.searchParams.set("token", this.token);
    url.searchParams.set("format", "msgpack");
    url.searchParams.set("pace", pace);
    if (resume !== null) url.searchParams.set("resume", String(resume));
    return url.toString();
  }
}

/**
 * Call `send(start)`; on a 409 that names `earliest_frame` later than `start`, try once more
 * from there (plus `slack` frames, since the stream moves on while the request travels).
 */
export async function withEarliest(send, start, slack = 2) {
  try {
    return await send(start);
  } catch (err) {
    const earliest = err instanceof ApiError ? err.body.earliest_frame : undefined;
    if (err.status !== 409 || typeof earliest !== "number" || earliest <= start) throw err;
    return send(earliest + slack);
  }
}
