// Files chosen for one side of a bake: one mesh file or .zip goes as it is; several files (an OBJ with its MTL
// and textures, or a dropped folder) are zipped here, since the API takes one file per side.
import { zip, type AsyncZippable } from "fflate";

export interface Picked { file: File; path: string }

export const MESH_EXTENSIONS = [".obj", ".gltf", ".glb", ".fbx", ".usd", ".usda", ".usdc", ".usdz"];
/** What the 3D view can show of an upload (three.js reads these; FBX and USD are baked, not shown). */
export const VIEWABLE_FORMATS = ["obj", "gltf", "glb"];
const STORED = /\.(png|jpe?g|webp|exr|zip|glb|ktx2?|basis|tga|tiff?)$/i;  // compressed already: store, don't deflate

export function extension(name: string): string {
  const dot = name.lastIndexOf(".");
  return dot < 0 ? "" : name.slice(dot).toLowerCase();
}

export async function pack(picked: Picked[]): Promise<{ blob: Blob; filename: string } | null> {
  if (picked.length === 0) return null;
  if (picked.length === 1) return { blob: picked[0].file, filename: picked[0].file.name };
  const entries: AsyncZippable = {};
  for (const p of picked) {
    const data = new Uint8Array(await p.file.arrayBuffer());
    entries[p.path] = [data, { level: STORED.test(p.path) ? 0 : 6 }];
  }
  const mesh = picked.find((p) => MESH_EXTENSIONS.includes(extension(p.path)));
  const stem = (mesh ?? picked[0]).file.name.replace(/\.[^.]*$/, "") || "mesh";
  // Off the main thread (fflate's workers), so a large OBJ does not freeze the page while it is packed.
  const zipped = await new Promise<Uint8Array>((resolve, reject) =>
    zip(entries, (err, data) => (err ? reject(err) : resolve(data))));
  return { blob: new Blob([zipped as BlobPart], { type: "application/zip" }), filename: `${stem}.zip` };
}

/** Files and folders from a drop, with their paths inside any dropped folder. */
export async function fromDrop(data: DataTransfer): Promise<Picked[]> {
  const items = Array.from(data.items ?? []).filter((i) => i.kind === "file");
  const entries = items.map((i) => (i as any).webkitGetAsEntry?.() as FileSystemEntry | null);
  if (entries.length && entries.every((e) => e)) {
    const out: Picked[] = [];
    for (const entry of entries) await walk(entry!, "", out);
    return out;
  }
  return Array.from(data.files).map((file) => ({ file, path: file.name }));
}

async function walk(entry: FileSystemEntry, prefix: string, out: Picked[]): Promise<void> {
  if (entry.isFile) {
    const file = await new Promise<File>((res, rej) => (entry as FileSystemFileEntry).file(res, rej));
    out.push({ file, path: prefix + file.name });
  } else if (entry.isDirectory) {
    const reader = (entry as FileSystemDirectoryEntry).createReader();
    for (;;) {
      const batch = await new Promise<FileSystemEntry[]>((res, rej) => reader.readEntries(res, rej));
      if (!batch.length) break;
      for (const child of batch) await walk(child, `${prefix}${entry.name}/`, out);
    }
  }
}

export function fromInput(input: HTMLInputElement): Picked[] {
  return Array.from(input.files ?? []).map((file) => ({ file, path: (file as any).webkitRelativePath || file.name }));
}

export function bytes(n: number): string {
  if (n < 1024) return `${n} B`;
  if (n < 1024 ** 2) return `${(n / 1024).toFixed(1)} KB`;
  if (n < 1024 ** 3) return `${(n / 1024 ** 2).toFixed(1)} MB`;
  return `${(n / 1024 ** 3).toFixed(2)} GB`;
}

