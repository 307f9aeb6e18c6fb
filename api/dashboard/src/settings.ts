// The bake settings as the form shows them. Field names, descriptions, defaults and choices come from the
// server's OpenAPI (components.schemas.BakeSettings, i.e. baker/settings.py); this file only adds the names
// artists know from xNormal, Substance, Marmoset and Blender, the order, and the map list (the schema has
// no enum for maps; tests/e2e checks it against baker.settings.ALL_MAPS).
import { getJson } from "./api";

export interface FieldSchema {
  name: string;
  description: string;
  default: unknown;           // undefined when the schema has none (null-able fields default to null)
  type: "integer" | "number" | "string" | "boolean" | "array" | "size";
  enum?: (string | number)[];
  nullable: boolean;
  /** The types of the non-null alternatives; more than one (a name or a number; 'auto' or a list) means free text. */
  kinds: string[];
  minimum?: number;
  maximum?: number;
  exclusiveMinimum?: number;
}

/** Artist-facing label and, for choices, the label of each value. */
export const LABELS: Record<string, { label: string; choices?: Record<string, string>; unit?: string;
  auto?: string; help?: string }> = {
  preset: { label: "Target engine", auto: "none (green up)", choices: { unreal: "Unreal", unity: "Unity", blender: "Blender", gltf: "glTF" } },
  size: { label: "Output size", unit: "px" },
  maps: { label: "Maps" },
  space: { label: "Normal map space", choices: { tangent: "Tangent space", object: "Object space" } },
  front: { label: "Max frontal distance", auto: "auto: 2% of the low mesh’s diagonal" },
  back: { label: "Max rear distance", auto: "auto: as frontal" },
  samples: { label: "Samples per texel (antialiasing)" },
  padding: { label: "Padding (dilation)", unit: "px" },
  format: { label: "File format", choices: { png8: "PNG 8-bit", png16: "PNG 16-bit", exr: "OpenEXR (float)" } },
  green: { label: "Green channel", choices: { up: "Y+ up · OpenGL", down: "Y− down · DirectX" },
    auto: "from the target, up without one" },
  tangents: { label: "Tangent basis", choices: { mikktspace: "MikkTSpace", "per-triangle": "Per triangle (seed)" } },
  bitangent: { label: "Bitangent", choices: { "per-pixel": "Per pixel", "per-vertex": "Per vertex" } },
  rays: { label: "Ray rule", choices: { "outside-in": "Outside-in (first hit)", nearest: "Nearest hit (seed)" } },
  ignore_backfaces: { label: "Ignore backfaces" },
  fallback: { label: "When a ray misses", choices: { none: "Leave a miss", nearest: "Take the nearest surface" } },
  cage_offset: { label: "Cage offset (automatic cage)", auto: "none: use front/back or the cage file" },
  fill: { label: "Fill all empty texels" },
  grid: { label: "Voxel grid resolution", auto: "auto: from the triangle count" },
  ao_rays: { label: "AO rays per sample" },
  ao_distance: { label: "AO max distance", auto: "unlimited" },
  seed: { label: "Random seed" },
  height_range: { label: "Height range", auto: "auto: max(front, back)" },
  match: { label: "Bake groups (match by mesh name)",
    choices: { off: "Off: every low part sees the whole high mesh", name: "By name: <name>_low from <name>_high" },
    help: "As Substance’s “match by mesh name” and Marmoset’s bake groups: parts that touch stop baking into each "
      + "other, with no exploding. One file may hold both sides: leave the high-poly mesh empty." },
  unmatched_high: { label: "High parts named after no low part",
    choices: { all: "Bake them onto every low part", refuse: "Refuse the bake" },
    help: "Only with bake groups by name: a high part such as “bolts” (no _high) goes everywhere, or stops the bake." },
  uv_set: { label: "UV set (FBX, USD)", auto: "the first UV set (in USD, primvars:st)",
    help: "Type the UV set’s name as your DCC shows it (map1, UVMap, st) or its number, 0 for the first." },
  tiles: { label: "UDIM tiles", auto: "none: one image over UV 0 to 1",
    help: "Type auto for every tile the UVs use, or the tiles: 1001,1002. Each map is written per tile." },
};

/** The fields the form shows first; every other field of the schema goes under "More settings". */
export const MAIN_FIELDS = ["preset", "green", "maps", "size", "padding", "front", "back", "samples", "space",
  "format"];

export const SIZES = [256, 512, 1024, 2048, 4096, 8192];

export interface MapInfo { name: string; label: string; help: string }
export const MAP_GROUPS: { title: string; maps: MapInfo[] }[] = [
  { title: "Normal", maps: [{ name: "normal", label: "Normal", help: "the high mesh’s detail as normals" }] },
  { title: "From the high mesh’s materials", maps: [
    { name: "basecolor", label: "Base color", help: "albedo transferred from the high mesh’s texture" },
    { name: "roughness", label: "Roughness", help: "transferred roughness" },
    { name: "metallic", label: "Metallic", help: "transferred metalness" },
    { name: "opacity", label: "Opacity", help: "transferred alpha" },
    { name: "emissive", label: "Emissive", help: "transferred emission" },
    { name: "id", label: "Material ID", help: "a flat colour per high-mesh material" },
  ] },
  { title: "Computed", maps: [
    { name: "height", label: "Height", help: "distance from the low surface to the hit" },
    { name: "ao", label: "Ambient occlusion", help: "how open the surface is (slow: ao_rays per sample)" },
    { name: "bentnormal", label: "Bent normal", help: "the average open direction" },
    { name: "curvature", label: "Curvature", help: "convex bright, concave dark" },
    { name: "thickness", label: "Thickness", help: "how thick the mesh is behind the surface" },
    { name: "position", label: "Position", help: "hit position in the high mesh’s bounding box" },
    { name: "objectnormal", label: "Object-space normal", help: "the high mesh’s normal in object space" },
  ] },
  { title: "Checks", maps: [
    { name: "miss", label: "Miss mask", help: "white where no ray found the high mesh; shown on the model" },
    { name: "fragments", label: "Fragments", help: "debug: the texel fragments" },
  ] },
];
export const ALL_MAPS = MAP_GROUPS.flatMap((g) => g.maps.map((m) => m.name));

/** Green of each target: Unreal is DirectX-style (down), the others OpenGL-style (up). baker/settings.py PRESETS. */
export const PRESET_GREEN: Record<string, "up" | "down"> = { blender: "up", gltf: "up", unity: "up", unreal: "down" };

function fieldOf(name: string, prop: any): FieldSchema {
  let nullable = false;
  let body = prop;
  let kinds: string[] = [prop.type ?? "string"];
  if (Array.isArray(prop.anyOf)) {
    const alternatives = prop.anyOf.filter((p: any) => p.type !== "null");
    nullable = alternatives.length < prop.anyOf.length;
    kinds = alternatives.map((p: any) => p.type ?? "string");
    body = { ...prop, ...alternatives[0] };
    if (alternatives.length > 1) body = { ...prop, type: "string" };  // no single control: typed as text
  }
  let type: FieldSchema["type"] = body.type ?? "string";
  if (type === "array" && Array.isArray(body.prefixItems)) type = "size";
  return {
    name, description: prop.description ?? "", default: "default" in prop ? prop.default : (nullable ? null : undefined),
    type, enum: body.enum, nullable, kinds, minimum: body.minimum, maximum: body.maximum,
    exclusiveMinimum: body.exclusiveMinimum,
  };
}

export async function loadSchema(): Promise<FieldSchema[]> {
  const api = await getJson<any>("/openapi.json");
  const props = api?.components?.schemas?.BakeSettings?.properties;
  if (!props) throw new Error("the server's OpenAPI has no BakeSettings schema");
  return Object.entries(props).map(([name, prop]) => fieldOf(name, prop));
}

/** How a default reads in the form's help text. */
export function describeDefault(field: FieldSchema): string {
  const info = LABELS[field.name];
  const d = field.default;
  if (d === null || d === undefined) return info?.auto ?? "none";
  if (field.type === "size" && Array.isArray(d)) return d[0] === d[1] ? `${d[0]}` : `${d[0]}×${d[1]}`;
  if (Array.isArray(d)) return d.join(", ");
  if (typeof d === "boolean") return d ? "on" : "off";
  return info?.choices?.[String(d)] ?? String(d);
}
