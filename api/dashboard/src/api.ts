// The meshbake API as the dashboard uses it: bearer key from sessionStorage, problem+json errors, XHR uploads
// (for their progress), and Server-Sent Events over fetch (EventSource cannot send the Authorization header).

export type Status = "queued" | "running" | "succeeded" | "failed" | "canceled";
export const TERMINAL: ReadonlySet<Status> = new Set(["succeeded", "failed", "canceled"]);

export interface Problem {
  type: string;
  title: string;
  status: number;
  detail: string;
  field?: string | null;
  errors?: { field: string; message: string }[];
  [key: string]: unknown;
}

export interface InputFile {
  filename: string; sha256: string; size: number; format: string; archive: boolean; member: string | null;
  triangles: number; warnings: string[];
}
export interface Output { map: string; format: string; filename: string; url: string }
export interface Bake {
  id: string;
  status: Status;
  progress: { stage: string | null; fraction: number };
  settings: Record<string, unknown>;
  created_at: string; updated_at: string; started_at: string | null; finished_at: string | null;
  expires_at: string | null; expired: boolean; attempts: number; cancel_requested: boolean;
  inputs: Record<string, InputFile>;
  report: Record<string, any> | null;
  outputs: Output[];
  error: Problem | null;
}
export interface BakeList { items: Bake[]; next_cursor: string | null }
export interface BakeEvent {
  id: number; type: "status" | "progress"; status: Status; stage: string | null; fraction: number | null; at: string;
  detail: Record<string, unknown> | null;
}

const KEY = "meshbake.apiKey";

export function getKey(): string | null {
  try { return sessionStorage.getItem(KEY); } catch { return null; }
}
export function setKey(key: string | null): void {
  if (key) sessionStorage.setItem(KEY, key);
  else sessionStorage.removeItem(KEY);
}

export class ApiError extends Error {
  constructor(public problem: Problem) {
    super(problem.detail || problem.title);
  }
  get status(): number { return this.problem.status; }
}

/** Called when the server answers 401: the page asks for a key. */
export let onUnauthorized: (problem: Problem) => void = () => {};
export function setUnauthorizedHandler(handler: (problem: Problem) => void): void { onUnauthorized = handler; }

export function authHeaders(extra: Record<string, string> = {}): Record<string, string> {
  const key = getKey();
  return key ? { ...extra, Authorization: `Bearer ${key}` } : extra;
}

async function problemOf(response: Response): Promise<Problem> {
  const type = response.headers.get("content-type") ?? "";
  const text = await response.text().catch(() => "");
  if (type.includes("json")) {
    try {
      const body = JSON.parse(text);
      if (body && typeof body.detail === "string") return body as Problem;
    } catch { /* not JSON after all */ }
  }
  return { type: "about:blank", title: response.statusText || "Error", status: response.status,
    detail: text.trim().slice(0, 300) || `the server answered ${response.status} ${response.statusText}` };
}

function networkProblem(err: unknown): Problem {
  return { type: "about:blank", title: "No answer", status: 0,
    detail: `the server did not answer (${err instanceof Error ? err.message : String(err)}); is meshbake running?` };
}

export async function request(path: string, init: RequestInit = {}): Promise<Response> {
  let response: Response;
  try {
    response = await fetch(path, { ...init, headers: authHeaders(init.headers as Record<string, string>) });
  } catch (err) {
    if ((err as Error)?.name === "AbortError") throw err;
    throw new ApiError(networkProblem(err));
  }
  if (!response.ok) {
    const problem = await problemOf(response);
    if (response.status === 401) onUnauthorized(problem);
    throw new ApiError(problem);
  }
  return response;
}

export async function getJson<T>(path: string, init: RequestInit = {}): Promise<T> {
  return (await request(path, init)).json() as Promise<T>;
}

export async function post<T>(path: string): Promise<T | null> {
  const response = await request(path, { method: "POST" });
  return response.status === 204 ? null : response.json() as Promise<T>;
}

export async function del(path: string): Promise<void> {
  await request(path, { method: "DELETE" });
}

export async function getBlob(path: string, init: RequestInit = {}): Promise<Blob> {
  return (await request(path, init)).blob();
}

/** POST multipart with upload progress (fetch has none). Resolves with the JSON body; rejects with ApiError. */
export function upload<T>(path: string, form: FormData, onProgress: (fraction: number) => void,
  signal?: AbortSignal): Promise<T> {
  return new Promise((resolve, reject) => {
    const xhr = new XMLHttpRequest();
    xhr.open("POST", path);
    for (const [k, v] of Object.entries(authHeaders({ Accept: "application/json" }))) xhr.setRequestHeader(k, v);
    xhr.upload.onprogress = (e) => { if (e.lengthComputable) onProgress(e.loaded / e.total); };
    xhr.onload = () => {
      const text = xhr.responseText;
      let body: any = null;
      try { body = JSON.parse(text); } catch { /* handled below */ }
      if (xhr.status >= 200 && xhr.status < 300 && body) return resolve(body as T);
      const problem: Problem = body && typeof body.detail === "string" ? body : {
        type: "about:blank", title: xhr.statusText || "Error", status: xhr.status,
        detail: text.trim().slice(0, 300) || `the server answered ${xhr.status}` };
      if (xhr.status === 401) onUnauthorized(problem);
      reject(new ApiError(problem));
    };
    xhr.onerror = () => reject(new ApiError(networkProblem(new Error("network error"))));
    xhr.onabort = () => reject(new DOMException("upload canceled", "AbortError"));
    signal?.addEventListener("abort", () => xhr.abort());
    xhr.send(form);
  });
}

/**
 * Follow /v1/bakes/{id}/events until the server ends the stream (the bake ended) or `signal` aborts.
 * Reconnects after a dropped connection with Last-Event-ID, as EventSource would.
 */
export async function followEvents(jobId: string, onEvent: (kind: string, data: any) => void,
  signal: AbortSignal): Promise<void> {
  let lastId: string | null = null;
  let retryMs = 2000;
  while (!signal.aborted) {
    let response: Response;
    try {
      const headers: Record<string, string> = { Accept: "text/event-stream" };
      if (lastId) headers["Last-Event-ID"] = lastId;
      response = await request(`/v1/bakes/${encodeURIComponent(jobId)}/events`, { headers, signal });
    } catch (err) {
      if (signal.aborted) return;
      if (err instanceof ApiError && err.status >= 400 && err.status < 500) throw err;  // gone, or not allowed
      await sleep(retryMs, signal);
      continue;
    }
    const reader = response.body!.pipeThrough(new TextDecoderStream()).getReader();
    let buffer = "";
    let event: { id?: string; event?: string; data: string[] } = { data: [] };
    try {
      for (;;) {
        const { value, done } = await reader.read();
        if (done) return;  // the server ends the stream when the bake has ended
        buffer += value;
        let nl: number;
        while ((nl = buffer.search(/\r\n|\n|\r/)) >= 0) {
          const line = buffer.slice(0, nl);
          buffer = buffer.slice(nl + (buffer.startsWith("\r\n", nl) ? 2 : 1));
          if (line === "") {
            if (event.data.length) {
              if (event.id) lastId = event.id;
              let data: any = event.data.join("\n");
              try { data = JSON.parse(data); } catch { /* keep the text */ }
              onEvent(event.event ?? "message", data);
            }
            event = { data: [] };
          } else if (!line.startsWith(":")) {
            const colon = line.indexOf(":");
            const field = colon < 0 ? line : line.slice(0, colon);
            let value = colon < 0 ? "" : line.slice(colon + 1);
            if (value.startsWith(" ")) value = value.slice(1);
            if (field === "data") event.data.push(value);
            else if (field === "id") event.id = value;
            else if (field === "event") event.event = value;
            else if (field === "retry" && /^\d+$/.test(value)) retryMs = Number(value);
          }
        }
      }
    } catch {
      if (signal.aborted) return;
      await sleep(retryMs, signal);  // dropped: reconnect from the last event
    } finally {
      reader.releaseLock();
    }
  }
}

export function sleep(ms: number, signal?: AbortSignal): Promise<void> {
  return new Promise((resolve) => {
    const t = setTimeout(resolve, ms);
    signal?.addEventListener("abort", () => { clearTimeout(t); resolve(); }, { once: true });
  });
}

/** Save a blob under a name, the way a download link would. */
export function saveBlob(blob: Blob, filename: string): void {
  const url = URL.createObjectURL(blob);
  const a = document.createElement("a");
  a.href = url;
  a.download = filename;
  document.body.appendChild(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 60_000);
}
