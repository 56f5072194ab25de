// The REST API, and nothing else: every view talks to the server through these functions.
const TOKEN_KEY = "dualarm.token";

export class ApiError extends Error {
  constructor(status, detail) {
    super(typeof detail === "string" ? detail : JSON.stringify(detail));
    this.status = status;
    this.detail = detail;
  }
  // field name -> message, from a 422's detail list (loc ends with the field)
  fieldErrors() {
    const out = {};
    if (Array.isArray(this.detail)) {
      for (const d of this.detail) {
        const loc = (d.loc || []).filter((p) => p !== "body");
        const field = loc.length ? String(loc[loc.length - 1]) : "_form";
        out[field] = out[field] ? `${out[field]}; ${d.msg}` : d.msg;
      }
    }
    return out;
  }
}

async function request(method, path, body, retried = false) {
  const headers = { Accept: "application/json" };
  const token = sessionStorage.getItem(TOKEN_KEY);
  if (token) headers.Authorization = `Bearer ${token}`;
  if (body !== undefined) headers["Content-Type"] = "application/json";
  const resp = await fetch(path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
  if (resp.status === 401 && !retried) {
    // The server needs a token: ask once, keep it for this browser session.
    const entered = window.prompt("This dualarm server needs an API token:");
    if (entered) {
      sessionStorage.setItem(TOKEN_KEY, entered.trim());
      return request(method, path, body, true);
    }
  }
  const text = await resp.text();
  let data = null;
  try { data = text ? JSON.parse(text) : null; } catch { data = text; }
  if (!resp.ok) throw new ApiError(resp.status, data && data.detail !== undefined ? data.detail : data);
  return data;
}

export const api = {
  get: (path) => request("GET", path),
  post: (path, body = {}) => request("POST", path, body),
  del: (path) => request("DELETE", path),
};

export function query(params) {
  const q = new URLSearchParams();
  for (const [k, v] of Object.entries(params)) {
    if (v === undefined || v === null || v === "") continue;
    if (Array.isArray(v)) v.forEach((x) => q.append(k, x)); else q.append(k, v);
  }
  const s = q.toString();
  return s ? `?${s}` : "";
}
