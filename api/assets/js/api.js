// Talking to the service: JSON requests with the API token when one is set, the one error
// shape turned into exceptions, and server-sent events read through fetch (EventSource cannot
// send an Authorization header).

const TOKEN_KEY = "kftune-api-token";

export class ApiError extends Error {
  constructor(status, body) {
    const e = (body && body.error) || {};
    super(e.message || `HTTP ${status}`);
    this.status = status;
    this.code = e.code || "http_error";
    this.problems = e.problems || [];
  }
}

export function token() {
  return sessionStorage.getItem(TOKEN_KEY);
}

export function setToken(value) {
  if (value) sessionStorage.setItem(TOKEN_KEY, value);
  else sessionStorage.removeItem(TOKEN_KEY);
}

function headers(extra = {}) {
  const h = { Accept: "application/json", ...extra };
  const t = token();
  if (t) h.Authorization = `Bearer ${t}`;
  return h;
}

async function parse(response) {
  const text = await response.text();
  let body = null;
  try { body = text ? JSON.parse(text) : null; } catch { body = null; }
  if (!response.ok) throw new ApiError(response.status, body);
  return body;
}

export async function get(path, { signal } = {}) {
  return parse(await fetch(path, { headers: headers(), signal }));
}

async function sendJson(method, path, json, signal) {
  const init = { method, headers: headers({ "Content-Type": "application/json" }), signal };
  if (json !== undefined) init.body = JSON.stringify(json);
  return parse(await fetch(path, init));
}

/**
 * Every item of a list endpoint: a plain JSON array, or a page of one — an object with the
 * items in an array field (`items`, `data`, or its only array) and, when more follow, the
 * address of the next page in `next` (or `links.next`), which is followed to the end.
 */
export async function getList(path, { signal } = {}) {
  const all = [];
  let next = path;
  for (let pages = 0; next && pages < 1000; pages++) {
    const body = await get(next, { signal });
    if (Array.isArray(body)) return all.concat(body);
    const arrays = Object.values(body || {}).filter(Array.isArray);
    const items = Array.isArray(body?.items) ? body.items : Array.isArray(body?.data) ? body.data : arrays.length === 1 ? arrays[0] : [];
    all.push(...items);
    next = typeof body?.next === "string" ? body.next : typeof body?.links?.next === "string" ? body.links.next : null;
  }
  return all;
}

export async function post(path, json, { signal } = {}) {
  return sendJson("POST", path, json, signal);
}

export async function patch(path, json, { signal } = {}) {
  return sendJson("PATCH", path, json, signal);
}

export async function del(path, { signal } = {}) {
  return parse(await fetch(path, { method: "DELETE", headers: headers(), signal }));
}

export async function postForm(path, form, { signal } = {}) {
  return parse(await fetch(path, { method: "POST", headers: headers(), body: form, signal }));
}

/** A file download that carries the token (a plain link cannot). */
export async function download(path, filename) {
  const response = await fetch(path, { headers: headers({ Accept: "*/*" }) });
  if (!response.ok) throw new ApiError(response.status, await response.json().catch(() => null));
  const url = URL.createObjectURL(await response.blob());
  const a = document.createElement("a");
  a.href = url;
  a.download = filename;
  a.click();
  setTimeout(() => URL.revokeObjectURL(url), 1000);
}

/**
 * Follow a study's event stream until it ends or `signal` aborts. `onEvent(name, data)` is
 * called for each event; resolves when the server closes the stream.
 */
export async function followEvents(studyId, onEvent, signal) {
  const response = await fetch(`/api/studies/${studyId}/events`, {
    headers: headers({ Accept: "text/event-stream" }),
    signal,
  });
  if (!response.ok) throw new ApiError(response.status, await response.json().catch(() => null));
  const reader = response.body.pipeThrough(new TextDecoderStream()).getReader();
  let buffer = "";
  for (;;) {
    const { value, done } = await reader.read();
    if (done) break;
    buffer += value;
    let end;
    while ((end = buffer.search(/\r?\n\r?\n/)) >= 0) {
      const block = buffer.slice(0, end);
      buffer = buffer.slice(end).replace(/^\r?\n\r?\n/, "");
      let name = "message";
      const data = [];
      for (const line of block.split(/\r?\n/)) {
        if (line.startsWith("event:")) name = line.slice(6).trim();
        else if (line.startsWith("data:")) data.push(line.slice(5).replace(/^ /, ""));
      }
      if (data.length) {
        let parsed;
        try { parsed = JSON.parse(data.join("\n")); } catch { parsed = data.join("\n"); }
        onEvent(name, parsed);
      }
    }
  }
}
