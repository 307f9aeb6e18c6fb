// The 3D view: the low mesh with the baked maps under a light the user drags, orbit controls, the high mesh
// beside it, and the miss mask on the model. Loaded on the job page only (a separate chunk: three.js is large).
import * as THREE from "three";
import { OrbitControls } from "three/addons/controls/OrbitControls.js";
import { ApiError, type Bake, getBlob } from "./api";
import { h } from "./dom";
import { VIEWABLE_FORMATS } from "./files";
import { count } from "./format";
import { loadGlb, loadInput, type Loaded } from "./meshes";

/** Maps MeshStandardMaterial has a slot for, and the slot. */
const SLOTS: Record<string, { slot: "map" | "aoMap" | "roughnessMap" | "metalnessMap" | "emissiveMap" | "alphaMap";
  label: string }> = {
  basecolor: { slot: "map", label: "Base color" },
  ao: { slot: "aoMap", label: "AO" },
  roughness: { slot: "roughnessMap", label: "Roughness" },
  metallic: { slot: "metalnessMap", label: "Metallic" },
  emissive: { slot: "emissiveMap", label: "Emissive" },
  opacity: { slot: "alphaMap", label: "Opacity" },
};
const COLOR_MAPS = new Set(["basecolor", "emissive", "id"]);
const MAX_HIGH_TRIANGLES = 3_000_000;
const CLAY = 0xb4b4b4;
const BACKGROUND = 0x26282d;
const MISS_COLOR = new THREE.Color(1.0, 0.05, 0.35);
const STEP = THREE.MathUtils.degToRad(5);

type Source = "glb" | "input";

export class Viewer {
  readonly element: HTMLElement;
  private canvas: HTMLCanvasElement;
  private status: HTMLElement;
  private tools: HTMLElement;
  private note: HTMLElement;
  private lightPad: HTMLCanvasElement;
  private legend: HTMLElement;
  private renderer: THREE.WebGLRenderer | null = null;
  private scene = new THREE.Scene();
  private camera = new THREE.PerspectiveCamera(30, 1.5, 0.01, 100);
  private controls: OrbitControls | null = null;
  private sun = new THREE.DirectionalLight(0xffffff, 3.2);
  // Fill: a sky/ground ambient and a weak light from the camera, so a model lit from behind still reads.
  private fill = new THREE.HemisphereLight(0xdde4f0, 0x3a342e, 0.35);
  private headlight = new THREE.DirectionalLight(0xffffff, 0.35);
  private lightDir = new THREE.Vector3(-0.45, 0.6, 0.66).normalize();  // world space, towards the light
  private lowMeshes: THREE.Mesh[] = [];
  private low = new THREE.Group();
  private high: THREE.Object3D | null = null;
  private highShown = false;
  private material = new THREE.MeshStandardMaterial({ color: CLAY, roughness: 0.55, metalness: 0 });
  private flat = new THREE.MeshBasicMaterial({ toneMapped: false });
  private textures = new Map<string, THREE.Texture>();
  private normalMap: THREE.Texture | null = null;
  private enabled = new Set<string>();
  private showMap = "";
  private miss = false;
  private spinning = false;
  private lastSpin = 0;
  private pending = false;
  private frames = 0;
  private source: Source = "input";
  private resize: ResizeObserver | null = null;
  private disposed = false;

  constructor(private job: Bake) {
    const helpId = `viewer-help-${job.id}`;
    this.canvas = h("canvas", { class: "viewport", tabindex: 0, "aria-describedby": helpId,
      "aria-label": "3D view of the low-poly mesh with the baked maps" });
    this.status = h("div", { class: "viewer-status", role: "status" }, "Loading the 3D view…");
    this.lightPad = h("canvas", { class: "light-pad", width: 96, height: 96, tabindex: 0, role: "application",
      "aria-roledescription": "light direction control",
      "aria-label": "Light direction: drag, or use the arrow keys" });
    this.tools = h("div", { class: "viewer-tools" });
    this.legend = h("p", { class: "legend", hidden: true }, "Left: the low mesh with the maps · Right: the high mesh");
    this.note = h("p", { class: "viewer-note muted" });
    this.element = h("div", { class: "viewer", "data-state": "loading" },
      h("div", { class: "stage" }, this.canvas, this.status, this.legend,
        h("div", { class: "pad-wrap" }, this.lightPad, h("span", { class: "pad-label", "aria-hidden": "true" }, "Light"))),
      h("p", { class: "help", id: helpId }, "Drag to orbit, scroll to zoom, Shift+drag (or the light ball) to move the ",
        "light. Keys on the view: arrows orbit, Shift+arrows move the light, + and − zoom."),
      this.tools, this.note);
  }

  // ------------------------------------------------------------------ start
  async start(): Promise<void> {
    try {
      this.renderer = new THREE.WebGLRenderer({ canvas: this.canvas, antialias: true });
    } catch {
      return this.fail("WebGL is not available in this browser, so the 3D view cannot be shown. The maps and "
        + "downloads below still work.");
    }
    const r = this.renderer;
    r.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
    r.toneMapping = THREE.NeutralToneMapping;
    this.scene.background = new THREE.Color(BACKGROUND);
    this.camera.add(this.headlight);  // shines along the view: (0, 0, 0) towards its default target (0, 0, -1)
    this.headlight.target.position.set(0, 0, -1);
    this.camera.add(this.headlight.target);
    this.scene.add(this.sun, this.sun.target, this.fill, this.low, this.camera);
    this.controls = new OrbitControls(this.camera, this.canvas);
    this.controls.enableDamping = true;
    this.controls.addEventListener("change", () => { this.drawPad(); this.render(); });
    this.resize = new ResizeObserver(() => this.fit());
    this.resize.observe(this.canvas);
    this.bindLight();
    this.bindKeys();
    try {
      await this.loadLow();
      await this.loadMaps();
    } catch (err) {
      return this.fail(`The model could not be loaded: ${err instanceof Error ? err.message : String(err)}`);
    }
    if (this.disposed) return;
    this.buildTools();
    this.apply();
    this.frame();
    this.status.hidden = true;
    this.element.dataset.state = "ready";
    this.element.dataset.source = this.source;
    this.fit();
  }

  private fail(message: string): void {
    this.status.hidden = false;
    this.status.textContent = message;
    this.status.setAttribute("role", "alert");
    this.element.dataset.state = "error";
  }

  private say(text: string): void {
    this.status.hidden = false;
    this.status.textContent = text;
  }

  private async loadLow(): Promise<void> {
    const glb = this.job.outputs.find((o) => o.filename === "low_baked.glb");
    let loaded: Loaded | null = null;
    let why = "";
    if (glb) {
      this.say("Loading low_baked.glb…");
      try {
        loaded = await loadGlb(await (await getBlob(glb.url)).arrayBuffer());
        this.source = "glb";
      } catch (err) {
        why = err instanceof ApiError ? err.message : String(err);
      }
    }
    if (!loaded) {
      const spec = this.job.inputs.low;
      this.say(`Loading ${spec.filename}…`);
      loaded = await loadInput(spec, await getBlob(`/v1/bakes/${this.job.id}/inputs/low`));
      this.source = "input";
    }
    loaded.root.traverse((o) => {
      const mesh = o as THREE.Mesh;
      if (!mesh.isMesh) return;
      const old = mesh.material as THREE.MeshStandardMaterial;
      if (this.source === "glb" && old.normalMap) this.normalMap = old.normalMap;  // exact, green up, with TANGENT
      mesh.material = this.material;
      this.lowMeshes.push(mesh);
    });
    this.low.add(loaded.root);
    this.low.userData.gltfUVs = loaded.gltfUVs;
    const tris = this.job.inputs.low.triangles;
    this.note.textContent = this.source === "glb"
      ? `Low mesh (${count(tris)} triangles) and its tangents from low_baked.glb: the normal map is shaded with the `
        + "bake’s own tangent basis."
      : `Low mesh (${count(tris)} triangles) from the uploaded ${this.job.inputs.low.filename}, with normal.png. `
        + "Tangents are screen-space here, close to but not exactly the bake’s; "
        + (glb ? `low_baked.glb could not be loaded (${why}).` : "this bake has no low_baked.glb.");
  }

  private async loadMaps(): Promise<void> {
    const gltf = Boolean(this.low.userData.gltfUVs);
    const images = this.job.outputs.filter((o) => o.format.startsWith("png") || o.format === "exr");
    const wanted = images.filter((o) => o.map !== "normal" || !this.normalMap);
    this.say("Loading the maps…");
    await Promise.all(wanted.map(async (o) => {
      // EXR is not a browser image: the server's 8-bit preview at full size stands in for it.
      const [w, hgt] = (this.job.settings.size as number[]) ?? [1024, 1024];
      const url = o.format === "exr"
        ? `/v1/bakes/${this.job.id}/previews/${o.filename}?max_side=${Math.min(2048, Math.max(w, hgt))}` : o.url;
      const blob = await getBlob(url);
      const bitmap = await createImageBitmap(blob, { imageOrientation: gltf ? "from-image" : "flipY",
        premultiplyAlpha: "none", colorSpaceConversion: "none" });
      const tex = new THREE.Texture(bitmap);
      tex.flipY = false;
      tex.colorSpace = COLOR_MAPS.has(o.map) ? THREE.SRGBColorSpace : THREE.NoColorSpace;
      tex.anisotropy = this.renderer!.capabilities.getMaxAnisotropy();
      if (o.map === "miss") {  // single texels: keep them crisp, never averaged away by mipmaps
        tex.magFilter = THREE.NearestFilter;
        tex.minFilter = THREE.NearestFilter;
        tex.generateMipmaps = false;
      }
      tex.needsUpdate = true;
      this.textures.set(o.map, tex);
    }));
    if (!this.normalMap) this.normalMap = this.textures.get("normal") ?? null;
    for (const name of Object.keys(SLOTS)) if (this.textures.has(name)) this.enabled.add(name);
    if (this.normalMap) this.enabled.add("normal");
  }

  // ------------------------------------------------------------------ material
  private apply(): void {
    const m = this.material;
    const s = this.job.settings;
    const on = (name: string) => this.enabled.has(name) && !!this.textures.get(name);
    m.normalMap = this.enabled.has("normal") ? this.normalMap : null;
    m.normalMapType = s.space === "object" ? THREE.ObjectSpaceNormalMap : THREE.TangentSpaceNormalMap;
    // low_baked.glb holds the map green up; normal.png is as baked: Y− (DirectX) files are flipped back here.
    const greenDown = this.source === "input" && s.space !== "object" && greenIsDown(s);
    m.normalScale.set(1, greenDown ? -1 : 1);
    for (const [name, { slot }] of Object.entries(SLOTS)) (m as any)[slot] = on(name) ? this.textures.get(name) : null;
    m.color.set(on("basecolor") ? 0xffffff : CLAY);
    m.metalness = on("metallic") ? 1 : 0;
    m.roughness = on("roughness") ? 1 : 0.55;
    m.transparent = on("opacity");
    if (this.miss && this.textures.has("miss")) {
      m.emissiveMap = this.textures.get("miss")!;
      m.emissive.copy(MISS_COLOR);
      m.emissiveIntensity = 1.6;
    } else {
      m.emissive.set(on("emissive") ? 0xffffff : 0x000000);
      m.emissiveIntensity = 1;
    }
    m.needsUpdate = true;
    const shown = this.showMap ? this.textures.get(this.showMap) ?? null : null;
    if (shown) {
      this.flat.map = shown;
      // Show the stored values as they are: decode nothing, encode nothing.
      shown.colorSpace = THREE.SRGBColorSpace;
      shown.needsUpdate = true;
      this.flat.needsUpdate = true;
    } else {
      for (const [name, tex] of this.textures) {
        const space = COLOR_MAPS.has(name) ? THREE.SRGBColorSpace : THREE.NoColorSpace;
        if (tex.colorSpace !== space) { tex.colorSpace = space; tex.needsUpdate = true; }
      }
    }
    for (const mesh of this.lowMeshes) mesh.material = shown ? this.flat : this.material;
    this.element.dataset.normalMap = String(Boolean(m.normalMap) && !shown);
    this.element.dataset.miss = String(this.miss);
    this.render();
  }

  // ------------------------------------------------------------------ controls under the view
  private buildTools(): void {
    const check = (label: string, checked: boolean, onchange: (on: boolean) => void, opts: { disabled?: boolean;
      title?: string; name?: string } = {}) => {
      const box = h("input", { type: "checkbox", checked, disabled: opts.disabled,
        "data-toggle": opts.name ?? label.toLowerCase(), onchange: () => onchange(box.checked) });
      return h("label", { class: `check${opts.disabled ? " disabled" : ""}`, title: opts.title }, box, " ", label);
    };
    const groups: HTMLElement[] = [];
    const maps = [check("Normal map", this.enabled.has("normal"), (on) => this.toggle("normal", on),
      { disabled: !this.normalMap, name: "normal", title: this.normalMap ? "Shade with the baked normal map"
        : "This bake has no normal map" })];
    for (const [name, { label }] of Object.entries(SLOTS)) {
      if (this.textures.has(name)) maps.push(check(label, true, (on) => this.toggle(name, on), { name }));
    }
    groups.push(h("fieldset", { class: "tool-group" }, h("legend", null, "On the model"), maps));

    const hasMiss = this.textures.has("miss");
    const highTris = this.job.inputs.high?.triangles ?? 0;
    const tooHeavy = highTris > MAX_HIGH_TRIANGLES;
    // One file held both sides (no high upload), or the high mesh is a format the view does not read
    const unseen = !this.job.inputs.high ? "The high parts came in the low file: there is no high mesh to show apart"
      : !VIEWABLE_FORMATS.includes(this.job.inputs.high.format)
        ? `The view shows OBJ, glTF and GLB; the high mesh is ${this.job.inputs.high.format.toUpperCase()}` : "";
    groups.push(h("fieldset", { class: "tool-group" }, h("legend", null, "Show"),
      check("Miss mask", false, (on) => { this.miss = on; this.apply(); }, { disabled: !hasMiss, name: "miss",
        title: hasMiss ? "Texels where no ray found the high mesh, in red"
          : "Bake with the “miss” map to see where rays found nothing" }),
      check("High-poly beside", false, (on) => void this.toggleHigh(on), { disabled: tooHeavy || Boolean(unseen),
        name: "high", title: unseen || (tooHeavy ? `The high mesh has ${count(highTris)} triangles, too many to show `
          + "in a browser" : `The uploaded high mesh (${count(highTris)} triangles), beside the low one`) }),
      hasMiss ? null : h("span", { class: "muted small" }, "Miss mask: add the “miss” map to the bake.")));

    const select = h("select", { id: `show-map-${this.job.id}`, onchange: () => { this.showMap = select.value; this.apply(); } },
      h("option", { value: "" }, "Shaded (lit)"),
      [...this.textures.keys()].sort().map((name) => h("option", { value: name }, `${name} only, unlit`)));
    const spin = h("button", { type: "button", class: "quiet", "aria-pressed": "false",
      onclick: () => {
        this.spinning = !this.spinning;
        spin.setAttribute("aria-pressed", String(this.spinning));
        spin.textContent = this.spinning ? "Stop the light" : "Turn the light";
        this.lastSpin = performance.now();
        this.render();
      } }, "Turn the light");
    groups.push(h("div", { class: "tool-group" },
      h("label", { for: select.id }, "View "), select, " ", spin, " ",
      h("button", { type: "button", class: "quiet", onclick: () => this.frame() }, "Reset view")));
    this.tools.replaceChildren(...groups);
  }

  private toggle(name: string, on: boolean): void {
    if (on) this.enabled.add(name); else this.enabled.delete(name);
    this.apply();
  }

  private async toggleHigh(on: boolean): Promise<void> {
    this.highShown = on;
    if (on && !this.high) {
      const spec = this.job.inputs.high;
      this.say(`Loading the high mesh, ${spec.filename} (${count(spec.triangles)} triangles)…`);
      try {
        const loaded = await loadInput(spec, await getBlob(`/v1/bakes/${this.job.id}/inputs/high`));
        const clay = new THREE.MeshStandardMaterial({ color: CLAY, roughness: 0.55, metalness: 0 });
        loaded.root.traverse((o) => { if ((o as THREE.Mesh).isMesh) (o as THREE.Mesh).material = clay; });
        // Beside it as the camera sees it now: along the view's right, level with the ground.
        const size = new THREE.Box3().setFromObject(this.low).getSize(new THREE.Vector3());
        const right = new THREE.Vector3(1, 0, 0).applyQuaternion(this.camera.quaternion).setY(0);
        if (right.lengthSq() < 1e-6) right.set(1, 0, 0);
        right.normalize();
        const extent = Math.abs(right.x) * size.x + Math.abs(right.z) * size.z;
        this.high = new THREE.Group().add(loaded.root);
        this.high.position.copy(right.multiplyScalar(extent * 1.1 + 0.02 * size.length()));
        this.scene.add(this.high);
        this.status.hidden = true;
      } catch (err) {
        this.say(`The high mesh could not be loaded: ${err instanceof Error ? err.message : String(err)}`);
        return;
      }
    }
    if (this.high) this.high.visible = on;
    this.legend.hidden = !on;
    this.element.dataset.high = String(on);
    this.frame();
  }

  // ------------------------------------------------------------------ camera and light
  private frame(): void {
    const box = new THREE.Box3().setFromObject(this.low);
    if (this.high && this.highShown) box.union(new THREE.Box3().setFromObject(this.high));
    if (box.isEmpty()) return;
    const center = box.getCenter(new THREE.Vector3());
    const radius = box.getSize(new THREE.Vector3()).length() / 2;
    const fov = THREE.MathUtils.degToRad(this.camera.fov);
    const fit = radius / Math.sin(Math.min(fov, fov * this.camera.aspect) / 2);
    const viewDir = this.camera.position.clone().sub(this.controls!.target);
    const dir = this.frames === 0 || viewDir.lengthSq() === 0 ? new THREE.Vector3(0.55, 0.25, 1).normalize()
      : viewDir.normalize();
    this.camera.near = radius / 100;
    this.camera.far = radius * 100;
    this.camera.position.copy(center).addScaledVector(dir, fit * 0.82);
    this.camera.updateProjectionMatrix();
    this.controls!.target.copy(center);
    this.controls!.update();
    this.placeLight();
    this.drawPad();
    this.render();
  }

  private fit(): void {
    if (!this.renderer) return;
    const w = this.canvas.clientWidth, hgt = this.canvas.clientHeight;
    if (!w || !hgt) return;
    this.renderer.setSize(w, hgt, false);
    this.camera.aspect = w / hgt;
    this.camera.updateProjectionMatrix();
    this.render();
  }

  private placeLight(): void {
    const target = this.controls?.target ?? new THREE.Vector3();
    const radius = Math.max(1, this.camera.position.distanceTo(target));
    this.sun.position.copy(target).addScaledVector(this.lightDir, radius);
    this.sun.target.position.copy(target);
    this.element.dataset.light = this.lightDir.toArray().map((v) => v.toFixed(3)).join(",");
  }

  /** Turn the light about the view's up and right axes (screen-space drag). */
  private turnLight(dx: number, dy: number): void {
    const up = new THREE.Vector3(0, 1, 0).applyQuaternion(this.camera.quaternion);
    const right = new THREE.Vector3(1, 0, 0).applyQuaternion(this.camera.quaternion);
    this.lightDir.applyAxisAngle(up, dx).applyAxisAngle(right, -dy).normalize();
    this.lightChanged();
  }

  private lightChanged(): void {
    this.placeLight();
    this.drawPad();
    this.render();
  }

  private bindLight(): void {
    // Shift+drag on the view moves the light; caught before OrbitControls (which would pan).
    let drag: { x: number; y: number } | null = null;
    const stage = this.canvas.parentElement!;
    stage.addEventListener("pointerdown", (e) => {
      if (!e.shiftKey || e.target !== this.canvas) return;
      e.stopPropagation();
      drag = { x: e.clientX, y: e.clientY };
      this.canvas.setPointerCapture(e.pointerId);
    }, true);
    stage.addEventListener("pointermove", (e) => {
      if (!drag) return;
      e.stopPropagation();
      const scale = Math.PI / Math.max(200, this.canvas.clientWidth);
      this.turnLight((e.clientX - drag.x) * scale, (e.clientY - drag.y) * scale);
      drag = { x: e.clientX, y: e.clientY };
    }, true);
    const end = (e: PointerEvent) => { if (drag) { e.stopPropagation(); drag = null; } };
    stage.addEventListener("pointerup", end, true);
    stage.addEventListener("pointercancel", end, true);

    // The light ball: the point under the pointer is where the light shines from, seen from the camera.
    const pad = this.lightPad;
    const setFromPad = (e: PointerEvent) => {
      const rect = pad.getBoundingClientRect();
      let x = ((e.clientX - rect.left) / rect.width) * 2 - 1;
      let y = -(((e.clientY - rect.top) / rect.height) * 2 - 1);
      const r = Math.hypot(x, y);
      if (r > 1) { x /= r; y /= r; }
      const z = Math.sqrt(Math.max(0, 1 - x * x - y * y));
      this.lightDir.set(x, y, Math.max(z, 0.02)).normalize().applyQuaternion(this.camera.quaternion);
      this.lightChanged();
    };
    let padDrag = false;
    pad.addEventListener("pointerdown", (e) => { padDrag = true; pad.setPointerCapture(e.pointerId); setFromPad(e); });
    pad.addEventListener("pointermove", (e) => { if (padDrag) setFromPad(e); });
    pad.addEventListener("pointerup", () => { padDrag = false; });
    pad.addEventListener("keydown", (e) => {
      const d = { ArrowLeft: [-STEP, 0], ArrowRight: [STEP, 0], ArrowUp: [0, -STEP], ArrowDown: [0, STEP] }[e.key];
      if (!d) return;
      e.preventDefault();
      this.turnLight(d[0], d[1]);
    });
  }

  private bindKeys(): void {
    this.canvas.addEventListener("keydown", (e) => {
      const d = { ArrowLeft: [-1, 0], ArrowRight: [1, 0], ArrowUp: [0, -1], ArrowDown: [0, 1] }[e.key];
      if (d) {
        e.preventDefault();
        if (e.shiftKey) { this.turnLight(d[0] * STEP, d[1] * STEP); return; }
        const target = this.controls!.target;
        const offset = this.camera.position.clone().sub(target);
        const s = new THREE.Spherical().setFromVector3(offset);
        s.theta -= d[0] * STEP * 2;
        s.phi = THREE.MathUtils.clamp(s.phi + d[1] * STEP * 2, 0.05, Math.PI - 0.05);
        this.camera.position.copy(target).add(new THREE.Vector3().setFromSpherical(s));
        this.camera.lookAt(target);
        this.controls!.update();
      } else if (e.key === "+" || e.key === "=" || e.key === "-") {
        e.preventDefault();
        const target = this.controls!.target;
        const k = e.key === "-" ? 1.15 : 1 / 1.15;
        this.camera.position.sub(target).multiplyScalar(k).add(target);
        this.controls!.update();
      }
    });
  }

  /** The light ball: a sphere lit from the light's direction as the camera sees it, with a dot at the light. */
  private drawPad(): void {
    const pad = this.lightPad;
    const dpr = Math.min(window.devicePixelRatio || 1, 2);
    const size = Math.round(96 * dpr);
    if (pad.width !== size) { pad.width = size; pad.height = size; }
    const ctx = pad.getContext("2d");
    if (!ctx) return;
    const l = this.lightDir.clone().applyQuaternion(this.camera.quaternion.clone().invert());
    const img = ctx.createImageData(size, size);
    const r = size / 2 - 2 * dpr;
    for (let py = 0; py < size; py++) {
      for (let px = 0; px < size; px++) {
        const x = (px + 0.5 - size / 2) / r, y = -(py + 0.5 - size / 2) / r;
        const rr = x * x + y * y;
        const i = (py * size + px) * 4;
        if (rr > 1) { img.data[i + 3] = 0; continue; }
        const z = Math.sqrt(1 - rr);
        const lambert = Math.max(0, x * l.x + y * l.y + z * l.z);
        const v = Math.round(255 * Math.min(1, 0.12 + 0.8 * lambert));
        img.data[i] = v; img.data[i + 1] = v; img.data[i + 2] = Math.min(255, v + 8); img.data[i + 3] = 255;
      }
    }
    ctx.putImageData(img, 0, 0);
    const cx = size / 2 + l.x * r, cy = size / 2 - l.y * r;
    ctx.beginPath();
    ctx.arc(cx, cy, 5 * dpr, 0, Math.PI * 2);
    ctx.lineWidth = 2 * dpr;
    ctx.strokeStyle = "#1a1a1a";
    ctx.fillStyle = "#ffd166";
    if (l.z >= 0) ctx.fill();
    ctx.stroke();
    const side = (v: number, neg: string, pos: string) => (v < -0.3 ? neg : v > 0.3 ? pos : "");
    const where = [side(l.y, "below", "above"), side(l.x, "left", "right")].filter(Boolean).join(" and ") || "ahead";
    pad.setAttribute("aria-valuetext", `light from ${where}, ${l.z >= 0 ? "in front" : "behind"}`);
  }

  // ------------------------------------------------------------------ drawing
  render(): void {
    if (this.pending || !this.renderer || this.disposed) return;
    this.pending = true;
    requestAnimationFrame((now) => {
      this.pending = false;
      if (this.disposed || !this.renderer) return;
      if (this.spinning) {
        const dt = Math.min(0.1, (now - this.lastSpin) / 1000);
        this.lastSpin = now;
        this.lightDir.applyAxisAngle(new THREE.Vector3(0, 1, 0), dt * THREE.MathUtils.degToRad(60));
        this.placeLight();
        this.drawPad();
      }
      const moving = this.controls?.update() ?? false;
      this.renderer.render(this.scene, this.camera);
      this.frames += 1;
      this.element.dataset.frames = String(this.frames);
      if (this.spinning || moving) this.render();
    });
  }

  dispose(): void {
    this.disposed = true;
    this.resize?.disconnect();
    this.controls?.dispose();
    for (const tex of this.textures.values()) tex.dispose();
    this.normalMap?.dispose();
    this.scene.traverse((o) => { (o as THREE.Mesh).geometry?.dispose?.(); });
    this.material.dispose();
    this.flat.dispose();
    this.renderer?.dispose();
    this.renderer?.forceContextLoss();
  }
}

function greenIsDown(settings: Record<string, unknown>): boolean {
  if (settings.green) return settings.green === "down";
  return settings.preset === "unreal";
}

export async function createViewer(container: HTMLElement, job: Bake): Promise<Viewer> {
  const viewer = new Viewer(job);
  container.replaceChildren(viewer.element);
  await viewer.start();
  return viewer;
}
