// Loading the bake's meshes into three.js: low_baked.glb (the low mesh with its exact tangents and the normal map
// bound), or an uploaded input as it was sent (OBJ, glTF, GLB, or a .zip of one with its files; FBX and USD are
// baked, not shown).
import * as THREE from "three";
import { GLTFLoader } from "three/addons/loaders/GLTFLoader.js";
import { MTLLoader } from "three/addons/loaders/MTLLoader.js";
import { OBJLoader } from "three/addons/loaders/OBJLoader.js";
import { unzipSync } from "fflate";
import type { InputFile } from "./api";
import { VIEWABLE_FORMATS } from "./files";

export interface Loaded {
  root: THREE.Object3D;
  /** glTF puts the texture origin at the top left: textures for it load unflipped. */
  gltfUVs: boolean;
}

export async function loadGlb(buffer: ArrayBuffer): Promise<Loaded> {
  const gltf = await new GLTFLoader().parseAsync(buffer, "");
  return { root: gltf.scene, gltfUVs: true };
}

/** An uploaded input: the file itself, or the mesh member of its .zip with the files it references. */
export async function loadInput(spec: InputFile, blob: Blob): Promise<Loaded> {
  const bytes = new Uint8Array(await blob.arrayBuffer());
  let files: Record<string, Uint8Array> = {};
  let meshPath = spec.filename;
  if (spec.archive) {
    files = unzipSync(bytes);
    meshPath = spec.member ?? Object.keys(files).find((n) => /\.(obj|gltf|glb)$/i.test(n)) ?? "";
  } else {
    files[meshPath] = bytes;
  }
  const data = files[meshPath];
  if (!data) throw new Error(`${meshPath} is not in ${spec.filename}`);
  if (!VIEWABLE_FORMATS.includes(spec.format)) {
    throw new Error(`the view shows OBJ, glTF and GLB files; ${spec.filename} is ${spec.format.toUpperCase()}`);
  }
  const folder = meshPath.includes("/") ? meshPath.slice(0, meshPath.lastIndexOf("/") + 1) : "";
  const urls: string[] = [];
  const manager = new THREE.LoadingManager();
  manager.setURLModifier((url) => {
    if (/^(blob|data):/.test(url)) return url;
    const name = resolve(url.replace(/^zip:\/*/, ""));
    const hit = files[name] ?? files[Object.keys(files).find((k) => k.toLowerCase() === name.toLowerCase()) ?? ""];
    if (!hit) return "data:,";  // a missing texture: the mesh still shows
    const u = URL.createObjectURL(new Blob([hit as BlobPart]));
    urls.push(u);
    return u;
  });
  try {
    if (spec.format === "obj") {
      const text = new TextDecoder().decode(data);
      const loader = new OBJLoader(manager);
      const lib = /^mtllib\s+(.+?)\s*$/m.exec(text)?.[1];
      if (lib && spec.archive) {
        const mtl = files[resolve(folder + lib)];
        if (mtl) {
          const materials = new MTLLoader(manager).setResourcePath(`zip:/${folder}`)
            .parse(new TextDecoder().decode(mtl), `zip:/${folder}`);
          materials.preload();
          loader.setMaterials(materials);
        }
      }
      const root = loader.parse(text);
      // Without `vn` lines OBJLoader makes flat normals; the baker smooths them, and so does this view.
      if (!/^vn\s/m.test(text)) {
        root.traverse((o) => { if ((o as THREE.Mesh).isMesh) smoothNormals((o as THREE.Mesh).geometry); });
      }
      await settle(manager);
      return { root, gltfUVs: false };
    }
    const buffer = data.buffer.slice(data.byteOffset, data.byteOffset + data.byteLength) as ArrayBuffer;
    const gltf = await new GLTFLoader(manager).parseAsync(spec.format === "glb" ? buffer : new TextDecoder().decode(data),
      `zip:/${folder}`);
    return { root: gltf.scene, gltfUVs: true };
  } finally {
    setTimeout(() => urls.forEach((u) => URL.revokeObjectURL(u)), 10_000);
  }
}

function settle(manager: THREE.LoadingManager): Promise<void> {
  return new Promise((done) => {
    let pending = false;
    manager.onStart = () => { pending = true; };
    manager.onLoad = () => done();
    setTimeout(() => { if (!pending) done(); }, 0);
    setTimeout(done, 10_000);
  });
}

function resolve(path: string): string {
  const out: string[] = [];
  for (const part of decodeURIComponent(path).replace(/\\/g, "/").split("/")) {
    if (part === "..") out.pop();
    else if (part && part !== ".") out.push(part);
  }
  return out.join("/");
}

/**
 * Smooth normals for an OBJ without `vn`, as the baker makes them (baker/mesh.py smooth_normals): face normals
 * weighted by corner angle, shared by corners at the same position, so UV seams do not split them.
 */
export function smoothNormals(geometry: THREE.BufferGeometry): void {
  if (geometry.index) { geometry.computeVertexNormals(); return; }  // OBJLoader's geometry is never indexed
  const pos = geometry.getAttribute("position") as THREE.BufferAttribute;
  const n = pos.count;
  const sums = new Map<string, [number, number, number]>();
  const keys: string[] = new Array(n);
  const a = new THREE.Vector3(), b = new THREE.Vector3(), c = new THREE.Vector3();
  const e1 = new THREE.Vector3(), e2 = new THREE.Vector3(), fn = new THREE.Vector3();
  const corner = [a, b, c];
  for (let i = 0; i < n; i += 3) {
    a.fromBufferAttribute(pos, i); b.fromBufferAttribute(pos, i + 1); c.fromBufferAttribute(pos, i + 2);
    fn.subVectors(b, a).cross(e2.subVectors(c, a));
    if (fn.lengthSq() > 0) fn.normalize();
    for (let k = 0; k < 3; k++) {
      const p = corner[k];
      e1.subVectors(corner[(k + 1) % 3], p);
      e2.subVectors(corner[(k + 2) % 3], p);
      const denom = e1.length() * e2.length();
      const angle = denom > 0 ? Math.acos(Math.min(1, Math.max(-1, e1.dot(e2) / denom))) : 0;
      const key = `${p.x},${p.y},${p.z}`;
      keys[i + k] = key;
      const s = sums.get(key) ?? [0, 0, 0];
      s[0] += fn.x * angle; s[1] += fn.y * angle; s[2] += fn.z * angle;
      sums.set(key, s);
    }
  }
  const normals = new Float32Array(n * 3);
  for (let i = 0; i < n; i++) {
    const [x, y, z] = sums.get(keys[i])!;
    const len = Math.hypot(x, y, z) || 1;
    normals[i * 3] = x / len; normals[i * 3 + 1] = y / len; normals[i * 3 + 2] = z / len;
  }
  geometry.setAttribute("normal", new THREE.BufferAttribute(normals, 3));
}
