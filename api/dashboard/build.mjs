// Builds the dashboard into dist/: one ES module entry (the 3D view is split off and loads on the job page only),
// the stylesheet, and index.html, written last so its time stamp says the build is whole (the Makefile reads it).
import { build } from "esbuild";
import { copyFile, mkdir, readFile, rm, writeFile } from "node:fs/promises";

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
const html = await readFile(new URL("index.html", src), "utf8");
await writeFile(new URL("index.html", dist), html);
console.log("dashboard built into", dist.pathname);
