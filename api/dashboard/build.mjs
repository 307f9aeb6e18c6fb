// Builds the dashboard into dist/: one ES module entry (the 3D view is split off and loads on the job page only),
// the stylesheet, and index.html, written last so its time stamp says the build is whole (the Makefile reads it).
import { build } from "esbuild";
import { copyFile, mkdir, readdir, readFile, rm, writeFile } from "node:fs/promises";
import { gzipSync } from "node:zlib";

const dist = new URL("./dist/", import.meta.url);
const src = new URL("./src/", import.meta.url);
await rm(dist, { recursive: true, force: true });
await mkdir(dist, { recursive: true });

await build({
  entryPoints: [new URL("main.ts", src).pathname],
  bundle: true,
  splitting: true,
  format: "esm",
  target: ["es2022", "chrome110", "firefox115", "safari16"],
  outdir: dist.pathname,
  entryNames: "[name]",
  chunkNames: "chunks/[name]-[hash]",
  minify: true,
  sourcemap: true,
  legalComments: "linked",
  logLevel: "warning",
});
for (const name of ["styles.css", "favicon.svg"]) await copyFile(new URL(name, src), new URL(name, dist));
// Gzipped copies beside the scripts and styles (three.js is most of the bytes); the server sends them to
// browsers that accept gzip (api/dashboard/serve.py).
for (const entry of await readdir(dist, { recursive: true, withFileTypes: true })) {
  if (!entry.isFile() || !/\.(js|css|svg)$/.test(entry.name)) continue;
  const path = `${entry.parentPath ?? entry.path}/${entry.name}`;
  await writeFile(`${path}.gz`, gzipSync(await readFile(path), { level: 9 }));
}
const html = await readFile(new URL("index.html", src), "utf8");
await writeFile(new URL("index.html", dist), html);
console.log("dashboard built into", dist.pathname);
