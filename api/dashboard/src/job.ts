// One bake: status and progress, every map as a preview, the 3D view, the profile, grid or cast statistics, the
// downloads, and the settings as JSON for a build-farm call.
import { zipSync, type Zippable } from "fflate";
import {
  ApiError, type Bake, followEvents, getBlob, getJson, getKey, type Output, request, saveBlob, TERMINAL,
} from "./api";
import { announce, clear, h } from "./dom";
import { count, number, percent, progressBar, seconds, shortId, sizeText, statusBadge, when } from "./format";
import { actions } from "./jobs";
import { STORE } from "./submit";
import type { Viewer } from "./viewer";

const MAP_ORDER = ["normal", "basecolor", "roughness", "metallic", "opacity", "emissive", "id", "height", "ao",
  "bentnormal", "curvature", "thickness", "position", "objectnormal", "miss", "fragments"];

export class JobPage {
  readonly element: HTMLElement;
  private job: Bake | null = null;
  private stream = new AbortController();
  private urls: string[] = [];
  private viewer: Viewer | null = null;
  private alive = true;
  private header = h("div", { class: "job-header" });
  private actionsEl: HTMLElement | null = null;
  private actionsKey = "";
  private body = h("div", { class: "job-body" });

  constructor(private jobId: string) {
    this.element = h("div", { class: "job-page" },
      h("p", { class: "crumbs" }, h("a", { href: "#/" }, "← All bakes")), this.header, this.body);
    void this.load();
  }

  destroy(): void {
    this.alive = false;
    this.stream.abort();
    this.viewer?.dispose();
    this.urls.forEach((u) => URL.revokeObjectURL(u));
  }

  private async load(): Promise<void> {
    try {
      this.job = await getJson<Bake>(`/v1/bakes/${encodeURIComponent(this.jobId)}`);
    } catch (err) {
      this.header.replaceChildren(h("h1", null, `Bake ${shortId(this.jobId)}`),
        h("p", { class: "form-error", role: "alert" }, err instanceof ApiError ? err.message : String(err)));
      return;
    }
    document.title = `Bake ${shortId(this.job.id)} · meshbake`;
    this.renderHeader();
    this.renderBody();
    if (!TERMINAL.has(this.job.status)) void this.follow();
  }

  private async follow(): Promise<void> {
    try {
      await followEvents(this.jobId, (kind, data) => {
        if (!this.job || kind === "deleted") return;
        if (kind === "progress" || kind === "status") {
          this.job = { ...this.job, status: data.status,
            progress: { stage: data.stage ?? this.job.progress.stage, fraction: data.fraction ?? this.job.progress.fraction } };
          this.renderHeader();
        }
      }, this.stream.signal);
    } catch { /* deleted */ }
    if (!this.alive) return;
    const before = this.job?.status;
    await this.load();
    if (this.job && this.job.status !== before) announce(`Bake ${shortId(this.job.id)} ${this.job.status}`);
  }

  private renderHeader(): void {
    const job = this.job!;
    const took = job.started_at && job.finished_at
      ? (Date.parse(job.finished_at) - Date.parse(job.started_at)) / 1000 : null;
    if (!this.header.querySelector(".slot-status")) {  // built once, then patched: focus on a button survives
      this.header.replaceChildren(
        h("div", { class: "title-row" },
          h("h1", null, "Bake ", h("span", { class: "mono", title: job.id }, shortId(job.id))),
          h("span", { class: "slot-status" }), h("span", { class: "slot-actions" })),
        h("p", { class: "meta muted" }), h("div", { class: "slot-error" }));
    }
    const slot = (name: string) => this.header.querySelector(`.slot-${name}`)!;
    clear(slot("status"), statusBadge(job.status), progressBar(job));
    const acts = this.actionsFor(job);
    if (slot("actions").firstChild !== acts) clear(slot("actions"), acts);
    clear(this.header.querySelector(".meta")!,
      `Submitted `, when(job.created_at),
      job.finished_at ? [" · finished ", when(job.finished_at)] : null,
      took !== null ? ` · took ${seconds(took)}` : null,
      job.report?.cache_hit ? " · from the result cache" : null,
      job.attempts > 1 ? ` · attempt ${job.attempts}` : null,
      job.expires_at ? [" · files kept until ", h("time", { datetime: job.expires_at },
        new Date(job.expires_at).toLocaleString())] : null);
    clear(slot("error"),
      job.error ? h("div", { class: "form-error", role: "alert" }, h("strong", null, job.error.title), ": ",
        job.error.detail) : null,
      job.expired ? h("p", { class: "form-error" }, "The outputs of this bake have expired and were removed.") : null);
  }

  /** Kept across progress updates (rebuilt only when what they offer changes), so focus stays on them. */
  private actionsFor(job: Bake): HTMLElement {
    const key = `${job.status}|${job.cancel_requested}`;
    if (!this.actionsEl || this.actionsKey !== key) {
      this.actionsKey = key;
      this.actionsEl = actions(job, {
        changed: () => void this.load(),
        created: (bake) => { location.hash = `#/bakes/${bake.id}`; },
        removed: () => { location.hash = "#/"; },
      }, false);
    }
    return this.actionsEl;
  }

  private renderBody(): void {
    const job = this.job!;
    this.viewer?.dispose();
    this.viewer = null;
    const images = job.outputs.filter((o) => /^(png|exr)/.test(o.format))
      .sort((a, b) => MAP_ORDER.indexOf(a.map) - MAP_ORDER.indexOf(b.map));
    const sections: HTMLElement[] = [];
    if (job.status === "succeeded" && !job.expired) {
      const view = h("section", { class: "panel view-panel", "aria-labelledby": "view-title" },
        h("h2", { id: "view-title" }, "On the model"), h("div", { class: "viewer-slot" }, "Loading the 3D view…"));
      const maps = h("section", { class: "panel maps-panel", "aria-labelledby": "maps-title" },
        h("div", { class: "panel-head" }, h("h2", { id: "maps-title" }, "Maps"), this.downloadAll(job)),
        h("div", { class: "map-grid" }, images.map((o) => this.preview(job, o))),
        this.otherDownloads(job));
      sections.push(h("div", { class: "job-grid" }, view, maps));
      void this.startViewer(view.querySelector(".viewer-slot")!);
    }
    if (job.report) sections.push(h("div", { class: "report-grid" }, this.profile(job.report), this.grid(job.report),
      this.rays(job.report)));
    sections.push(this.inputs(job), this.settings(job));
    this.body.replaceChildren(...sections);
  }

  private async startViewer(slot: HTMLElement): Promise<void> {
    try {
      const { createViewer } = await import("./viewer");
      if (!this.alive) return;
      this.viewer = await createViewer(slot, this.job!);
    } catch (err) {
      slot.replaceChildren(h("p", { class: "form-error" }, `The 3D view failed to start: ${String(err)}`));
    }
  }

  // ------------------------------------------------------------------ sections
  private inputs(job: Bake): HTMLElement {
    const rows = ["low", "high", "cage"].filter((r) => job.inputs[r]).map((role) => {
      const f = job.inputs[role];
      return h("tr", null, h("th", { scope: "row" }, role),
        h("td", null, f.filename, f.archive && f.member ? h("span", { class: "muted" }, ` → ${f.member}`) : null),
        h("td", { class: "num" }, count(f.triangles)), h("td", null, f.format.toUpperCase()),
        h("td", null, f.warnings.length ? h("ul", { class: "warnings" }, f.warnings.map((w) => h("li", null, w))) : "–"));
    });
    return h("section", { class: "panel", "aria-labelledby": "inputs-title" }, h("h2", { id: "inputs-title" }, "Inputs"),
      h("table", { class: "data" }, h("thead", null, h("tr", null,
        ["Mesh", "File", "Triangles", "Format", "Warnings"].map((t) => h("th", { scope: "col" }, t)))), h("tbody", null, rows)));
  }

  private preview(job: Bake, o: Output): HTMLElement {
    const img = h("img", { alt: `${o.map} map preview`, width: 256, height: 256, decoding: "async" });
    const scale = h("span", { class: "muted small meta" });
    const card = h("figure", { class: "map-card", "data-map": o.map, "data-state": "loading" },
      h("button", { type: "button", class: "thumb", "aria-label": `View the ${o.map} map larger`,
        onclick: () => void this.enlarge(job, o) }, img),
      h("figcaption", null, h("span", { class: "map-name" }, o.map),
        this.download(o, "Download", `Download ${o.filename}`),
        h("span", { class: "muted small meta" }, `${o.format.toUpperCase()} · ${sizeText(job.settings.size)}`), scale));
    void (async () => {
      try {
        const res = await fetchPreview(job.id, o.filename, 512);
        img.src = this.track(URL.createObjectURL(res.blob));
        if (res.scale) scale.textContent = `shown over ${res.scale}`;
        await img.decode();
        card.dataset.state = "loaded";
      } catch (err) {
        card.dataset.state = "error";
        img.replaceWith(h("span", { class: "thumb-error" }, err instanceof ApiError ? err.message : "no preview"));
      }
    })();
    return card;
  }

  private async enlarge(job: Bake, o: Output): Promise<void> {
    const img = h("img", { alt: `${o.map} map`, class: "large" });
    const close = h("button", { type: "button", class: "quiet", onclick: () => dialog.close() }, "Close");
    const dialog = h("dialog", { class: "lightbox", "aria-label": `${o.map} map`,
      onclose: () => dialog.remove() },
      h("div", { class: "panel-head" }, h("h2", null, `${o.map} · ${o.filename}`), close), img);
    document.body.append(dialog);
    dialog.showModal();
    try {
      const res = await fetchPreview(job.id, o.filename, 2048);
      img.src = this.track(URL.createObjectURL(res.blob));
    } catch (err) {
      img.replaceWith(h("p", { class: "form-error" }, String(err instanceof ApiError ? err.message : err)));
    }
  }

  private download(o: Output, text: string, label: string): HTMLElement {
    // A plain link when there is no key; with a key, fetch with the Authorization header and save the blob.
    return h("a", { href: o.url, download: o.filename, class: "button quiet small", "aria-label": label,
      onclick: (e: Event) => {
        if (!getKey()) return;
        e.preventDefault();
        void getBlob(o.url).then((b) => saveBlob(b, o.filename));
      } }, text);
  }

  private downloadAll(job: Bake): HTMLElement {
    const status = h("span", { class: "muted small", role: "status" });
    const button = h("button", { type: "button", class: "primary small", onclick: async () => {
      button.disabled = true;
      try {
        const entries: Zippable = {};
        let done = 0;
        for (const o of job.outputs) {
          status.textContent = `Fetching ${o.filename} (${++done} of ${job.outputs.length})…`;
          const data = new Uint8Array(await (await getBlob(o.url)).arrayBuffer());
          entries[o.filename] = [data, { level: o.format === "json" ? 6 : 0 }];
        }
        saveBlob(new Blob([zipSync(entries) as BlobPart], { type: "application/zip" }), `meshbake-${job.id}.zip`);
        status.textContent = "";
      } catch (err) {
        status.textContent = `Could not make the zip: ${err instanceof ApiError ? err.message : String(err)}`;
      } finally {
        button.disabled = false;
      }
    } }, "Download all (.zip)");
    return h("div", { class: "row" }, status, button);
  }

  private otherDownloads(job: Bake): HTMLElement | null {
    const others = job.outputs.filter((o) => !/^(png|exr)/.test(o.format));
    if (!others.length) return null;
    return h("p", { class: "other-downloads" }, "Also: ", others.map((o) =>
      [this.download(o, o.filename, `Download ${o.filename}`), " "]));
  }

  private profile(report: Record<string, any>): HTMLElement {
    const stages: any[] = report.stages ?? [];
    const total = report.total_s ?? stages.filter((s) => s.depth === 0).reduce((a, s) => a + s.total_s, 0);
    return h("section", { class: "panel", "aria-labelledby": "profile-title" },
      h("h2", { id: "profile-title" }, "Profile"),
      h("table", { class: "data profile" },
        h("caption", { class: "muted" }, `Stages of the bake as the seed’s profiler counts them; total ${seconds(total)}.`),
        h("thead", null, h("tr", null, ["Stage", "Count", "Self", "Total", "Share of bake"]
          .map((t) => h("th", { scope: "col" }, t)))),
        h("tbody", null, stages.map((s) => {
          const share = total > 0 ? s.self_s / total : 0;
          const bar = h("span", { class: "bar" });
          bar.style.width = `${Math.min(100, share * 100).toFixed(1)}%`;
          const name = h("th", { scope: "row" }, s.stage);
          name.style.paddingLeft = `${0.5 + 1.25 * (s.depth ?? 0)}rem`;
          return h("tr", { "data-depth": s.depth }, name, h("td", { class: "num" }, count(s.count)),
            h("td", { class: "num" }, seconds(s.self_s)), h("td", { class: "num" }, seconds(s.total_s)),
            h("td", { class: "share" }, h("span", { class: "bar-track" }, bar), h("span", { class: "num" }, percent(share))));
        }))));
  }

  private grid(report: Record<string, any>): HTMLElement {
    const cast = report.cast ?? {};
    if (!report.grid && cast.method === "footprint") {
      // Cast by footprint: no voxel grid was built (baker/footprint.py).
      const rows: [string, string, string][] = [
        ["Cast", "by footprint", "each high triangle tested against the samples whose rays can reach it"],
        ["Pairs", count(cast.pairs), "(low, high) triangle pairs"],
        ["Low triangles walked", count(cast.low_triangles_walked), "cast through a voxel grid instead"],
      ];
      return h("section", { class: "panel", "aria-labelledby": "grid-title" }, h("h2", { id: "grid-title" }, "Cast"),
        h("table", { class: "data" }, h("tbody", null, rows.map(([k, v, note]) => h("tr", null,
          h("th", { scope: "row" }, k, note ? h("span", { class: "note muted small" }, note) : null),
          h("td", { class: "num" }, v))))));
    }
    const g = report.grid ?? {};
    const cells = Array.isArray(g.dims) ? g.dims.reduce((a: number, b: number) => a * b, 1) : null;
    const rows: [string, string, string][] = [
      ["Dimensions", Array.isArray(g.dims) ? g.dims.join(" × ") : "–", "voxels along x, y, z"],
      ["Voxel size", number(g.cell, 5), "object-space units"],
      ["Records", count(g.records), "triangle-in-voxel entries"],
      ["Occupied voxels", count(g.occupied_voxels), cells ? `${percent(g.occupied_voxels / cells)} of ${count(cells)}` : ""],
      ["Triangles per voxel", number(g.avg_tris_per_voxel, 3), "average over all voxels"],
      ["Triangles per occupied voxel", number(g.avg_tris_per_occupied, 3), "average over the occupied ones"],
      ["Most triangles in a voxel", count(g.max_tris_per_voxel), ""],
    ];
    return h("section", { class: "panel", "aria-labelledby": "grid-title" }, h("h2", { id: "grid-title" }, "Voxel grid"),
      h("table", { class: "data" }, h("tbody", null, rows.map(([k, v, note]) => h("tr", null,
        h("th", { scope: "row" }, k, note ? h("span", { class: "note muted small" }, note) : null),
        h("td", { class: "num" }, v))))));
  }

  private rays(report: Record<string, any>): HTMLElement {
    const r = report.rays ?? {};
    const f = r.fractions ?? {};
    const cov = report.coverage ?? {};
    const rows: [string, string][] = [
      ["Rays cast", count(r.cast)], ["Hits", count(r.hits)], ["Misses", `${count(r.misses)} (${percent(f.missed, 2)})`],
      ["Hit in front", percent(f.front)], ["Hit behind", percent(f.back)],
      ["Fallback to nearest", `${count(r.fallback)} (${percent(f.fallback, 2)})`],
      ["Largest hit distance", number(r.largest_distance, 4)],
      ["Front / rear distance used", `${number(report.front, 4)} / ${number(report.back, 4)}`],
      ["Texels covered / missed", `${count(cov.texels_covered)} / ${count(cov.texels_missed)}`],
    ];
    const hist = r.distance_histogram;
    let chart: HTMLElement | null = null;
    if (hist?.counts?.length) {
      const max = Math.max(...hist.counts, 1);
      chart = h("figure", { class: "histogram" },
        h("div", { class: "bars", role: "img", "aria-label": `Hit distances from ${hist.edges[0]} to ${hist.edges.at(-1)}: `
          + hist.counts.map((c: number, i: number) => `${number(hist.edges[i], 3)}: ${c}`).join(", ") },
        hist.counts.map((c: number, i: number) => {
          const bar = h("span", { class: hist.edges[i] < 0 ? "behind" : "front",
            title: `${number(hist.edges[i], 3)} to ${number(hist.edges[i + 1], 3)}: ${count(c)} rays` });
          bar.style.height = `${c > 0 ? Math.max(2, Math.sqrt(c / max) * 100) : 0}%`;
          return bar;
        })),
        h("figcaption", { class: "muted small" }, h("span", null, `${number(hist.edges[0], 3)} (behind)`),
          h("span", null, "0"), h("span", null, `${number(hist.edges.at(-1), 3)} (in front)`)),
        h("p", { class: "muted small" }, "Signed hit distance along the low normal (bar height: square root of the count)."));
    }
    return h("section", { class: "panel", "aria-labelledby": "rays-title" }, h("h2", { id: "rays-title" }, "Rays"),
      r.hint ? h("p", { class: "hint" }, r.hint) : null,
      h("table", { class: "data" }, h("tbody", null, rows.map(([k, v]) => h("tr", null, h("th", { scope: "row" }, k),
        h("td", { class: "num" }, v))))), chart);
  }

  private settings(job: Bake): HTMLElement {
    const json = prettyJson(job.settings);
    const files = ["low", "high", "cage"].filter((r) => job.inputs[r])
      .map((r) => `-F ${r}=@${shellQuote(job.inputs[r].filename)}`).join(" ");
    const curl = `curl -sS ${getKey() ? '-H "Authorization: Bearer $MESHBAKE_API_KEY" ' : ""}${files} \\\n  -F settings=${
      shellQuote(JSON.stringify(job.settings))} \\\n  ${location.origin}/v1/bakes`;
    return h("section", { class: "panel", "aria-labelledby": "settings-title" },
      h("h2", { id: "settings-title" }, "Settings"),
      h("p", { class: "muted" }, "Every setting of this bake, resolved: send it as the ", h("code", null, "settings"),
        " field of ", h("code", null, "POST /v1/bakes"), " (or to ", h("code", null, "meshbake bake"),
        ") to get the same maps."),
      h("div", { class: "row" }, h("button", { type: "button", class: "quiet small", onclick: () => {
        localStorage.setItem(STORE, JSON.stringify(job.settings));
        location.hash = "#/";
      } }, "Use these settings for a new bake")),
      codeBlock("settings-json", json, "Copy JSON"),
      h("h3", null, "As a request"),
      codeBlock("settings-curl", curl, "Copy command"));
  }

  private track(url: string): string {
    this.urls.push(url);
    return url;
  }
}

async function fetchPreview(jobId: string, filename: string, side: number): Promise<{ blob: Blob; scale: string | null }> {
  const res = await request(`/v1/bakes/${jobId}/previews/${encodeURIComponent(filename)}?max_side=${side}`);
  return { blob: await res.blob(), scale: res.headers.get("X-Preview-Scale") };
}

/** JSON with two-space indents, but short arrays of numbers or strings on one line. */
function prettyJson(value: unknown): string {
  return JSON.stringify(value, null, 2).replace(/\[\s*\n([^\[\]{}]*?)\n\s*\]/g, (whole, inner: string) => {
    const items = inner.split(",").map((x) => x.trim());
    const line = `[${items.join(", ")}]`;
    return line.length < 60 ? line : whole;
  });
}

function shellQuote(s: string): string {
  return `'${s.replace(/'/g, `'\\''`)}'`;
}

function codeBlock(id: string, text: string, label: string): HTMLElement {
  const pre = h("pre", { id, class: "code", tabindex: 0 }, text);
  const state = h("span", { class: "muted small", role: "status" });
  const button = h("button", { type: "button", class: "quiet small", "aria-controls": id, onclick: async () => {
    try {
      await navigator.clipboard.writeText(text);
    } catch {  // not a secure context (plain http on a LAN address): select it for Ctrl+C
      const range = document.createRange();
      range.selectNodeContents(pre);
      getSelection()?.removeAllRanges();
      getSelection()?.addRange(range);
      document.execCommand?.("copy");
    }
    state.textContent = "Copied.";
    setTimeout(() => { state.textContent = ""; }, 2000);
  } }, label);
  return h("div", { class: "code-wrap" }, h("div", { class: "code-tools" }, button, state), pre);
}
