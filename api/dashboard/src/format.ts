import type { Bake, Status } from "./api";
import { h } from "./dom";

const STATUS_TEXT: Record<Status, string> = {
  queued: "Queued", running: "Running", succeeded: "Succeeded", failed: "Failed", canceled: "Canceled",
};
const STATUS_MARK: Record<Status, string> = { queued: "○", running: "◐", succeeded: "✓", failed: "✕", canceled: "–" };

export function statusBadge(status: Status): HTMLElement {
  return h("span", { class: `badge status-${status}`, "data-status": status },
    h("span", { "aria-hidden": "true" }, STATUS_MARK[status]), " ", STATUS_TEXT[status]);
}

export function progressBar(bake: Bake): HTMLElement | null {
  if (bake.status !== "running" && bake.status !== "queued") return null;
  const fraction = bake.status === "queued" ? 0 : bake.progress.fraction;
  const label = bake.status === "queued" ? "waiting for a worker"
    : `${Math.round(fraction * 100)}%${bake.progress.stage ? ` · ${bake.progress.stage}` : ""}`;
  return h("div", { class: "progress" },
    h("progress", { max: 1, value: fraction, "aria-label": `Progress of bake ${bake.id}` }),
    h("span", { class: "progress-text" }, bake.cancel_requested ? "canceling…" : label));
}

export function ago(iso: string | null): string {
  if (!iso) return "";
  const s = (Date.now() - Date.parse(iso)) / 1000;
  if (s < 45) return "just now";
  if (s < 90 * 60) return `${Math.round(s / 60)} min ago`;
  if (s < 36 * 3600) return `${Math.round(s / 3600)} h ago`;
  return new Date(iso).toLocaleDateString();
}

export function when(iso: string | null): HTMLElement | string {
  if (!iso) return "";
  return h("time", { datetime: iso, title: new Date(iso).toLocaleString() }, ago(iso));
}

export function seconds(s: number | null | undefined): string {
  if (s === null || s === undefined || !Number.isFinite(s)) return "–";
  if (s < 0.001) return `${(s * 1e6).toFixed(0)} µs`;
  if (s < 1) return `${(s * 1000).toFixed(1)} ms`;
  if (s < 120) return `${s.toFixed(2)} s`;
  return `${Math.floor(s / 60)} min ${Math.round(s % 60)} s`;
}

export function count(n: number | null | undefined): string {
  return n === null || n === undefined ? "–" : Number(n).toLocaleString("en-US");
}

export function number(x: number | null | undefined, digits = 3): string {
  if (x === null || x === undefined || !Number.isFinite(x)) return "–";
  return Number(x).toLocaleString("en-US", { maximumFractionDigits: digits });
}

export function percent(x: number | null | undefined, digits = 1): string {
  return x === null || x === undefined ? "–" : `${(x * 100).toFixed(digits)}%`;
}

export function sizeText(size: unknown): string {
  return Array.isArray(size) ? (size[0] === size[1] ? `${size[0]}²` : `${size[0]}×${size[1]}`) : String(size ?? "");
}

export function shortId(id: string): string {
  return id.slice(0, 8);
}
