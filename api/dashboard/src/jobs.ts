// The list of bakes: live status and progress from each running bake's event stream, filters by status, and
// cancel, retry and delete.
import {
  ApiError, type Bake, type BakeList, del, followEvents, getJson, post, type Status, TERMINAL,
} from "./api";
import { announce, h } from "./dom";
import { progressBar, shortId, sizeText, statusBadge, when } from "./format";

const FILTERS: { value: Status | ""; label: string }[] = [
  { value: "", label: "All" }, { value: "queued", label: "Queued" }, { value: "running", label: "Running" },
  { value: "succeeded", label: "Succeeded" }, { value: "failed", label: "Failed" }, { value: "canceled", label: "Canceled" },
];
const MAX_STREAMS = 4;  // a browser gives one server 6 connections; leave room for the page's other requests
const POLL_MS = 4000;
const HEAD_MS = 10_000;  // new bakes from elsewhere (a build farm, another tab) show up this often

export class JobList {
  readonly element: HTMLElement;
  private body: HTMLElement;
  private message: HTMLElement;
  private more: HTMLButtonElement;
  private filter: Status | "" = "";
  private jobs: Bake[] = [];
  private rows = new Map<string, HTMLElement>();
  private cursor: string | null = null;
  private streams = new Map<string, AbortController>();
  private poll: number | null = null;
  private head: number;
  private alive = true;

  constructor() {
    this.body = h("tbody");
    this.message = h("p", { class: "list-message", role: "status" });
    this.more = h("button", { type: "button", class: "quiet", hidden: true, onclick: () => void this.load(true) },
      "Show older bakes");
    const name = "status-filter";
    this.element = h("section", { class: "jobs", "aria-labelledby": "jobs-title" },
      h("div", { class: "jobs-head" },
        h("h2", { id: "jobs-title" }, "Bakes"),
        h("fieldset", { class: "segmented filter" }, h("legend", { class: "visually-hidden" }, "Show bakes that are"),
          FILTERS.map((f) => {
            const radio = h("input", { type: "radio", name, value: f.value, id: `filter-${f.value || "all"}`,
              checked: f.value === "", onchange: () => { this.filter = f.value; void this.load(); } });
            return h("label", { for: radio.id }, radio, h("span", null, f.label));
          }))),
      h("div", { class: "table-wrap" }, h("table", { class: "job-table" },
        h("thead", null, h("tr", null, ["Status", "Bake", "Meshes", "Size · maps", "Submitted", "Actions"]
          .map((t) => h("th", { scope: "col" }, t)))),
        this.body)),
      this.message, this.more);
    void this.load();
    this.head = window.setInterval(() => { if (document.visibilityState === "visible") void this.refreshHead(); },
      HEAD_MS);
  }

  /** The newest page again, merged in: bakes submitted elsewhere appear, finished ones update. */
  private async refreshHead(): Promise<void> {
    const params = new URLSearchParams({ limit: "25" });
    if (this.filter) params.set("status", this.filter);
    let page: BakeList;
    try { page = await getJson<BakeList>(`/v1/bakes?${params}`); } catch { return; }
    if (!this.alive) return;
    const known = new Map(this.jobs.map((j) => [j.id, j]));
    const fresh = page.items.filter((j) => !known.has(j.id));
    for (const j of page.items) {
      const old = known.get(j.id);
      if (old && old.updated_at !== j.updated_at && !this.streams.has(j.id)) known.set(j.id, j);
    }
    this.jobs = [...fresh, ...this.jobs.map((j) => known.get(j.id)!)];
    this.render();
    this.follow();
  }

  destroy(): void {
    this.alive = false;
    clearInterval(this.head);
    for (const c of this.streams.values()) c.abort();
    this.streams.clear();
    if (this.poll !== null) clearTimeout(this.poll);
  }

  /** A bake submitted from the form: show it at once, then follow it. */
  add(bake: Bake): void {
    if (this.filter && bake.status !== this.filter) return;
    this.jobs = [bake, ...this.jobs.filter((j) => j.id !== bake.id)];
    this.render();
    this.follow();
  }

  async load(older = false): Promise<void> {
    const params = new URLSearchParams({ limit: "25" });
    if (this.filter) params.set("status", this.filter);
    if (older && this.cursor) params.set("cursor", this.cursor);
    try {
      const page = await getJson<BakeList>(`/v1/bakes?${params}`);
      this.jobs = older ? [...this.jobs, ...page.items] : page.items;
      if (!older || this.cursor) this.cursor = page.next_cursor;
      this.message.textContent = "";
    } catch (err) {
      this.message.textContent = err instanceof ApiError ? `Could not load the bakes: ${err.message}` : String(err);
    }
    this.render();
    this.follow();
  }

  private update(bake: Bake): void {
    const i = this.jobs.findIndex((j) => j.id === bake.id);
    if (i < 0) return;
    const before = this.jobs[i].status;
    this.jobs[i] = bake;
    if (this.filter && bake.status !== this.filter) this.jobs.splice(i, 1);
    this.render();
    if (before !== bake.status) announce(`Bake ${shortId(bake.id)} ${bake.status}`);
  }

  /** Event streams for the running bakes first, then queued ones; a slow poll covers the rest. */
  private follow(): void {
    if (!this.alive) return;
    const active = this.jobs.filter((j) => !TERMINAL.has(j.status))
      .sort((a, b) => Number(b.status === "running") - Number(a.status === "running"));
    for (const job of active.slice(0, MAX_STREAMS)) {
      if (this.streams.has(job.id) || this.streams.size >= MAX_STREAMS) continue;
      const ctrl = new AbortController();
      this.streams.set(job.id, ctrl);
      void followEvents(job.id, (kind, data) => {
        const current = this.jobs.find((j) => j.id === job.id);
        if (!current) return;
        if (kind === "deleted") { this.jobs = this.jobs.filter((j) => j.id !== job.id); this.render(); return; }
        if (kind === "progress" || kind === "status") {
          const next: Bake = { ...current, status: data.status,
            progress: { stage: data.stage ?? current.progress.stage, fraction: data.fraction ?? current.progress.fraction } };
          if (kind === "status" && TERMINAL.has(data.status)) return;  // fetched whole below, with its outputs
          this.update(next);
        }
      }, ctrl.signal).catch(() => { /* the bake is gone */ }).finally(async () => {
        this.streams.delete(job.id);
        if (!this.alive || ctrl.signal.aborted) return;
        try { this.update(await getJson<Bake>(`/v1/bakes/${job.id}`)); } catch { /* deleted meanwhile */ }
        this.follow();
      });
    }
    if (this.poll !== null) clearTimeout(this.poll);
    this.poll = null;
    if (active.length > this.streams.size) {
      this.poll = window.setTimeout(() => void this.refreshActive(), POLL_MS);
    }
  }

  private async refreshActive(): Promise<void> {
    const waiting = this.jobs.filter((j) => !TERMINAL.has(j.status) && !this.streams.has(j.id));
    for (const job of waiting) {
      try { this.update(await getJson<Bake>(`/v1/bakes/${job.id}`)); } catch { /* deleted */ }
    }
    this.follow();
  }

  /** Rows are kept and patched, not rebuilt, so progress updates do not take the keyboard focus away. */
  private render(): void {
    const rows = this.jobs.map((job) => {
      const old = this.rows.get(job.id);
      const key = `${job.status}|${job.cancel_requested}|${job.outputs.length}`;
      if (old && old.dataset.key === key) {
        old.firstElementChild!.replaceWith(this.statusCell(job));
        return old;
      }
      const fresh = this.row(job);
      fresh.dataset.key = key;
      if (old && old.contains(document.activeElement)) {
        queueMicrotask(() => (fresh.querySelector<HTMLElement>("button, a") ?? fresh).focus());
      }
      return fresh;
    });
    this.rows = new Map(rows.map((r) => [r.dataset.job!, r]));
    if (this.jobs.length === 0) {
      rows.push(h("tr", null, h("td", { colspan: 6, class: "empty" }, this.message.textContent ? "" : this.filter
        ? `No ${this.filter} bakes.` : "No bakes yet: drop a low and a high mesh into the form, then Bake.")));
    }
    const same = rows.length === this.body.children.length && rows.every((r, i) => this.body.children[i] === r);
    if (!same) this.body.replaceChildren(...rows);
    this.more.hidden = !this.cursor;
  }

  private statusCell(job: Bake): HTMLElement {
    return h("td", null, statusBadge(job.status), progressBar(job),
      job.status === "failed" && job.error ? h("div", { class: "row-error", title: job.error.detail }, job.error.detail)
        : null);
  }

  private row(job: Bake): HTMLElement {
    const low = job.inputs.low?.filename ?? "?";
    const high = job.inputs.high?.filename ?? (job.inputs.low ? "its own _high parts" : "?");  // one file, both sides
    const maps = (job.settings.maps as string[] | undefined)?.join(", ") ?? "";
    return h("tr", { "data-job": job.id, "data-status": job.status },
      this.statusCell(job),
      h("td", null, h("a", { href: `#/bakes/${job.id}`, class: "job-link", title: job.id }, shortId(job.id))),
      h("td", { class: "meshes" }, h("div", { title: low }, h("span", { class: "visually-hidden" }, "low: "), low),
        h("div", { class: "muted", title: high }, "from ", h("span", { class: "visually-hidden" }, "high: "), high)),
      h("td", null, sizeText(job.settings.size), h("div", { class: "muted" }, maps)),
      h("td", null, when(job.created_at)),
      h("td", { class: "row-actions" }, actions(job, {
        changed: (bake) => bake ? this.update(bake) : void this.load(),
        created: (bake) => this.add(bake),
        removed: () => { this.jobs = this.jobs.filter((j) => j.id !== job.id); this.render(); },
      })));
  }
}

export interface ActionHooks {
  changed: (bake: Bake | null) => void;
  created: (bake: Bake) => void;
  removed: () => void;
}

/** Cancel, Retry and Delete for one bake; a refusal shows the API's detail beside the buttons. */
export function actions(job: Bake, hooks: ActionHooks, labelled = true): HTMLElement {
  const out = h("div", { class: "actions-inline" });
  const error = h("p", { class: "field-error", role: "alert", hidden: true });
  const name = labelled ? ` bake ${shortId(job.id)}` : "";
  const run = async (button: HTMLButtonElement, work: () => Promise<void>) => {
    button.disabled = true;
    error.hidden = true;
    try { await work(); } catch (err) {
      error.textContent = err instanceof ApiError ? err.message : String(err);
      error.hidden = false;
    } finally { button.disabled = false; }
  };
  const button = (text: string, cls: string, work: () => Promise<void>, title: string) => {
    const b: HTMLButtonElement = h("button", { type: "button", class: cls, title,
      "aria-label": `${text}${name}`, onclick: () => void run(b, work) }, text);
    return b;
  };
  if (!TERMINAL.has(job.status)) {
    out.append(button("Cancel", "quiet", async () => {
      hooks.changed(await post<Bake>(`/v1/bakes/${job.id}/cancel`));
      announce(`Canceling bake ${shortId(job.id)}`);
    }, job.cancel_requested ? "Cancel asked for; the worker is stopping" : "Stop this bake"));
  }
  if (job.status === "failed" || job.status === "canceled") {
    out.append(button("Retry", "quiet", async () => {
      const bake = (await post<Bake>(`/v1/bakes/${job.id}/retry`))!;
      announce(`Retrying as bake ${shortId(bake.id)}`);
      hooks.created(bake);
    }, "Bake the same files with the same settings again"));
  }
  if (job.status !== "running") {
    out.append(button("Delete", "quiet danger", async () => {
      if (!window.confirm(`Delete bake ${shortId(job.id)} and its maps? This cannot be undone.`)) return;
      await del(`/v1/bakes/${job.id}`);
      announce(`Bake ${shortId(job.id)} deleted`);
      hooks.removed();
    }, "Delete the bake and its files"));
  }
  out.append(error);
  return out;
}
