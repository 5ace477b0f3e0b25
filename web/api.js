// REST and WebSocket access with the optional bearer token (kept in localStorage).

const TOKEN_KEY = "teleop.token";

export function token() {
  return localStorage.getItem(TOKEN_KEY) || "";
}

export function setToken(value) {
  if (value) localStorage.setItem(TOKEN_KEY, value);
  else localStorage.removeItem(TOKEN_KEY);
}

export class ApiError extends Error {
  constructor(status, detail) {
    super(describe(status, detail));
    this.status = status;
    this.detail = detail;
  }

  // [{field, msg}] from a 422's detail (loc without "body", joined with "."), else [].
  fieldErrors() {
    if (this.status !== 422 || !Array.isArray(this.detail)) return [];
    return this.detail.map((d) => ({
      field: (d.loc || []).filter((p) => p !== "body").join("."),
      msg: d.msg,
    }));
  }
}

function describe(status, detail) {
  if (status === 401) return "401: the station needs its token (enter it at the top right)";
  if (typeof detail === "string") return `${status}: ${detail}`;
  if (Array.isArray(detail)) return `${status}: ${detail.map((d) => d.msg).join("; ")}`;
  return `HTTP ${status}`;
}

export async function request(method, path, body) {
  const headers = {};
  const t = token();
  if (t) headers.Authorization = `Bearer ${t}`;
  if (body !== undefined) headers["Content-Type"] = "application/json";
  let res;
  try {
    res = await fetch(path, {
      method,
      headers,
      body: body === undefined ? undefined : JSON.stringify(body),
      cache: "no-store",
    });
  } catch (e) {
    throw new ApiError(0, `station unreachable (${e.message})`);
  }
  const text = await res.text();
  let data = null;
  if (text) {
    try {
      data = JSON.parse(text);
    } catch {
      data = text;
    }
  }
  if (!res.ok) throw new ApiError(res.status, data && data.detail !== undefined ? data.detail : data);
  return data;
}

export const get = (path) => request("GET", path);
export const post = (path, body) => request("POST", path, body);
export const patch = (path, body) => request("PATCH", path, body);

export function wsUrl(path) {
  const proto = location.protocol === "https:" ? "wss:" : "ws:";
  const t = token();
  return `${proto}//${location.host}${path}${t ? `?token=${encodeURIComponent(t)}` : ""}`;
}

// A WebSocket that reconnects with exponential backoff (0.25 s doubling to 5 s).
export class Socket {
  constructor(path, { onMessage, onState } = {}) {
    this.path = path;
    this.onMessage = onMessage || (() => {});
    this.onState = onState || (() => {});
    this.ws = null;
    this.delay = 250;
    this.opened = false;
    this.timer = null;
    this.connect();
  }

  connect() {
    this.timer = null;
    const ws = new WebSocket(wsUrl(this.path));
    this.ws = ws;
    this.opened = false;
    ws.onopen = () => {
      this.opened = true;
      this.delay = 250;
      this.onState("open");
    };
    ws.onmessage = (ev) => this.onMessage(ev.data);
    ws.onclose = () => {
      this.onState(this.opened ? "closed" : "refused");
      this.ws = null;
      this.timer = setTimeout(() => this.connect(), this.delay);
      this.delay = Math.min(this.delay * 2, 5000);
    };
  }

  // At once, e.g. with a new token (a refused socket may be waiting out a long backoff).
  reconnect() {
    this.delay = 250;
    if (this.ws) this.ws.close();
    else {
      clearTimeout(this.timer);
      this.connect();
    }
  }

  get open() {
    return this.ws !== null && this.ws.readyState === WebSocket.OPEN;
  }

  send(text) {
    if (this.open) this.ws.send(text);
  }
}
