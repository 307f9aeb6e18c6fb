// The "New bake" form: drop zones for the meshes, the settings from the server's schema, and the API's problem
// messages shown next to the field they are about.
import { ApiError, type Bake, type Problem, upload } from "./api";
import { announce, clear, h, id } from "./dom";
import { bytes, fromDrop, fromInput, pack, type Picked } from "./files";
import {
  describeDefault, type FieldSchema, LABELS, MAIN_FIELDS, MAP_GROUPS, PRESET_GREEN, SIZES,
} from "./settings";

const ROLES = [
  { role: "low", title: "Low-poly mesh", required: true, help: "Its UVs get the maps." },
  { role: "high", title: "High-poly mesh", required: true,
    help: "The detail the rays find. With bake groups by name, leave it empty when the low file holds the "
      + "<name>_high parts too." },
  { role: "cage", title: "Cage", required: false, help: "Limits the rays instead of the distances." },
] as const;
/** The settings the form starts from: the last ones submitted, or a bake's ("Use these settings"). */
export const STORE = "meshbake.lastSettings";

interface Control {
  field: FieldSchema;
  element: HTMLElement;       // the .field wrapper
  error: HTMLElement;
  focus: () => void;
  read: () => unknown;        // the value, as the API takes it
  write: (value: unknown) => void;
}

export class SubmitForm {
  readonly element: HTMLFormElement;
  private controls = new Map<string, Control>();
  private picked: Record<string, Picked[]> = { low: [], high: [], cage: [] };
  private dropErrors: Record<string, HTMLElement> = {};
  private dropLists: Record<string, HTMLElement> = {};
  private dropInputs: Record<string, HTMLInputElement> = {};
  private formError: HTMLElement;
  private button: HTMLButtonElement;
  private progress: HTMLElement;

  constructor(private schema: FieldSchema[], private onSubmitted: (bake: Bake) => void) {
    this.formError = h("div", { class: "form-error", role: "alert", hidden: true });
    this.button = h("button", { type: "submit", class: "primary" }, "Bake");
    this.progress = h("div", { class: "upload-progress", hidden: true });
    const byName = new Map(schema.map((f) => [f.name, f]));
    const main = MAIN_FIELDS.filter((n) => byName.has(n)).map((n) => this.fieldFor(byName.get(n)!));
    const more = schema.filter((f) => !MAIN_FIELDS.includes(f.name)).map((f) => this.fieldFor(f));
    this.element = h("form", { class: "bake-form", novalidate: true, "aria-labelledby": "new-bake-title",
      onsubmit: (e: Event) => { e.preventDefault(); void this.submit(); } },
      h("h2", { id: "new-bake-title" }, "New bake"),
      h("div", { class: "drops" }, ROLES.map((r) => this.dropZone(r.role, r.title, r.required, r.help)),
        h("p", { class: "help", id: "drops-help" }, "Each takes an OBJ, glTF, GLB, FBX or USD (.usd, .usda, .usdc, ",
          ".usdz), or a .zip of one with its materials and textures. Drop or choose several files for one mesh ",
          "(OBJ + MTL + textures) and they are zipped for you.")),
      h("div", { class: "fields" }, main),
      h("details", { class: "more" }, h("summary", null, "More settings"), h("div", { class: "fields" }, more)),
      this.formError,
      h("div", { class: "actions" }, this.button,
        h("button", { type: "button", class: "quiet", onclick: () => this.reset() }, "Reset settings"),
        this.progress),
    );
    this.restore();
  }

  // ------------------------------------------------------------------ drop zones
  private dropZone(role: string, title: string, required: boolean, help: string): HTMLElement {
    const inputId = `file-${role}`;
    const errorId = `${inputId}-error`;
    const helpId = `${inputId}-help`;
    const input = h("input", { type: "file", id: inputId, name: role, multiple: true, class: "file-input",
      "aria-describedby": `${helpId} drops-help ${errorId}`,
      onchange: () => { this.setPicked(role, fromInput(input)); } });
    const list = h("ul", { class: "picked", "aria-label": `${title}: chosen files` });
    const error = h("p", { class: "field-error", id: errorId, hidden: true });
    const zone = h("div", { class: "drop", "data-role": role },
      input,
      h("label", { for: inputId, class: "drop-label" },
        h("span", { class: "drop-title" }, title, required ? null : h("span", { class: "optional" }, " (optional)")),
        h("span", { class: "drop-hint" }, "Drop files here or ", h("span", { class: "linkish" }, "choose…"))),
      list,
      h("p", { class: "help", id: helpId }, help),
      error);
    zone.addEventListener("dragover", (e) => { e.preventDefault(); zone.classList.add("over"); });
    zone.addEventListener("dragleave", () => zone.classList.remove("over"));
    zone.addEventListener("drop", async (e) => {
      e.preventDefault();
      zone.classList.remove("over");
      if (e.dataTransfer) this.setPicked(role, await fromDrop(e.dataTransfer));
    });
    this.dropErrors[role] = error;
    this.dropLists[role] = list;
    this.dropInputs[role] = input;
    return zone;
  }

  private setPicked(role: string, picked: Picked[]): void {
    this.picked[role] = picked;
    this.showError(role, null);
    const list = this.dropLists[role];
    list.replaceChildren();
    for (const p of picked) list.append(h("li", null, h("span", { class: "name" }, p.path), " ",
      h("span", { class: "size" }, bytes(p.file.size))));
    if (picked.length > 1) list.append(h("li", { class: "note" }, `${picked.length} files: sent as one .zip`));
    if (picked.length) {
      list.append(h("li", null, h("button", { type: "button", class: "link", onclick: () => {
        this.dropInputs[role].value = "";
        this.setPicked(role, []);
      } }, "Clear")));
    }
    this.dropInputs[role].closest(".drop")!.classList.toggle("has-files", picked.length > 0);
  }

  // ------------------------------------------------------------------ settings fields
  private fieldFor(field: FieldSchema): HTMLElement {
    const info = LABELS[field.name] ?? { label: field.name.replace(/_/g, " ").replace(/^./, (c) => c.toUpperCase()) };
    const cid = id(`set-${field.name}`);
    const helpId = `${cid}-help`;
    const errorId = `${cid}-error`;
    const described = `${helpId} ${errorId}`;
    const error = h("p", { class: "field-error", id: errorId, hidden: true });
    // The schema's description, and the default unless the description gives it already.
    const help = h("p", { class: "help", id: helpId }, field.description, " ",
      info.help ? h("span", { class: "artist-help" }, info.help, " ") : null,
      /Default:/.test(field.description) ? null : h("span", { class: "default" }, `Default: ${describeDefault(field)}.`));
    const label = (forId: string | null) => forId
      ? h("label", { for: forId }, info.label, " ", h("code", null, field.name))
      : h("span", { class: "label", id: `${cid}-label` }, info.label, " ", h("code", null, field.name));
    let control: Omit<Control, "field" | "element" | "error">;
    let body: HTMLElement;

    if (field.name === "maps") {
      const boxes: HTMLInputElement[] = [];
      body = h("fieldset", { class: "maps", "aria-describedby": described },
        h("legend", null, info.label, " ", h("code", null, field.name)),
        MAP_GROUPS.map((g) => h("div", { class: "map-group" }, h("span", { class: "group-title" }, g.title),
          g.maps.map((m) => {
            const box = h("input", { type: "checkbox", value: m.name, id: `${cid}-${m.name}`,
              onchange: () => this.showError("maps", null) });
            boxes.push(box);
            return h("label", { class: "check", for: box.id, title: m.help }, box, " ", m.label);
          }))),
        help, error);
      control = {
        focus: () => boxes[0].focus(),
        read: () => boxes.filter((b) => b.checked).map((b) => b.value),
        write: (v) => { const set = new Set(v as string[]); boxes.forEach((b) => { b.checked = set.has(b.value); }); },
      };
    } else if (field.name === "preset" || field.name === "green") {
      const values = field.name === "preset" ? ["", ...(field.enum as string[])] : (field.enum as string[]);
      const radios = values.map((v) => h("input", { type: "radio", name: `${cid}`, value: v, id: `${cid}-${v || "none"}`,
        onchange: () => this.onChoice(field.name, v) }));
      body = h("fieldset", { class: "choice", "aria-describedby": described },
        h("legend", null, info.label, " ", h("code", null, field.name)),
        h("div", { class: "segmented" }, radios.map((r) => h("label", { for: r.id }, r,
          h("span", null, r.value ? info.choices?.[r.value] ?? r.value : "None")))),
        help, error);
      control = {
        focus: () => (radios.find((r) => r.checked) ?? radios[0]).focus(),
        read: () => radios.find((r) => r.checked)?.value || null,
        write: (v) => radios.forEach((r) => { r.checked = r.value === (v ?? ""); }),
      };
    } else if (field.type === "size") {
      const select = h("select", { id: cid, "aria-describedby": described,
        onchange: () => { custom.hidden = select.value !== "custom"; this.showError("size", null); } },
        SIZES.map((s) => h("option", { value: String(s) }, `${s} × ${s}`)), h("option", { value: "custom" }, "Other…"));
      const custom = h("input", { type: "text", id: `${cid}-custom`, class: "short", placeholder: "2048x1024",
        "aria-label": "Size as N or WxH", hidden: true, inputmode: "numeric", pattern: "\\d+(x\\d+)?" });
      body = h("div", null, label(cid), h("div", { class: "row" }, select, custom), help, error);
      control = {
        focus: () => select.focus(),
        read: () => {
          if (select.value !== "custom") return [Number(select.value), Number(select.value)];
          const text = custom.value.trim().toLowerCase();
          const m = /^(\d+)(?:\s*[x×]\s*(\d+))?$/.exec(text);
          return m ? [Number(m[1]), Number(m[2] ?? m[1])] : text;
        },
        write: (v) => {
          const [w, hgt] = Array.isArray(v) ? v as number[] : [1024, 1024];
          if (w === hgt && SIZES.includes(w)) { select.value = String(w); custom.hidden = true; }
          else { select.value = "custom"; custom.hidden = false; custom.value = `${w}x${hgt}`; }
        },
      };
    } else if (field.enum) {
      const options = field.nullable ? [null, ...field.enum] : field.enum;
      const select = h("select", { id: cid, "aria-describedby": described, onchange: () => this.showError(field.name, null) },
        options.map((v) => h("option", { value: v === null ? "" : String(v) },
          v === null ? `Default (${field.name === "format" ? "per map" : "auto"})` : info.choices?.[String(v)] ?? String(v))));
      body = h("div", null, label(cid), select, help, error);
      control = {
        focus: () => select.focus(),
        read: () => select.value === "" ? null : (field.type === "integer" ? Number(select.value) : select.value),
        write: (v) => { select.value = v === null || v === undefined ? "" : String(v); },
      };
    } else if (field.type === "boolean") {
      const box = h("input", { type: "checkbox", id: cid, "aria-describedby": described,
        onchange: () => this.showError(field.name, null) });
      body = h("div", { class: "boolean" }, h("label", { for: cid, class: "check" }, box, " ", info.label, " ",
        h("code", null, field.name)), help, error);
      control = { focus: () => box.focus(), read: () => box.checked, write: (v) => { box.checked = Boolean(v); } };
    } else if (field.type === "integer" || field.type === "number") {
      const input = h("input", { type: "number", id: cid, class: "short", "aria-describedby": described,
        step: field.type === "integer" ? "1" : "any", min: field.minimum ?? field.exclusiveMinimum,
        max: field.maximum, placeholder: field.default === null ? "auto" : "",
        oninput: () => this.showError(field.name, null) });
      const unit = info.unit ? h("span", { class: "unit" }, info.unit) : null;
      body = h("div", null, label(cid), h("div", { class: "row" }, input, unit), help, error);
      control = {
        focus: () => input.focus(),
        read: () => {
          const text = input.value.trim();
          if (text === "") return input.validity.badInput ? input.value : (field.nullable ? null : field.default);
          return Number(text);
        },
        write: (v) => { input.value = v === null || v === undefined ? "" : String(v); },
      };
    } else {
      // Free text, for a string or for a field that takes several kinds (a UV set's name or number; tiles as
      // 'auto' or 1001,1002): digits go as a number where a number is allowed, the rest as typed.
      const input = h("input", { type: "text", id: cid, "aria-describedby": described, placeholder: "auto",
        oninput: () => this.showError(field.name, null) });
      body = h("div", null, label(cid), input, help, error);
      const numeric = field.kinds.includes("integer") || field.kinds.includes("number");
      control = {
        focus: () => input.focus(),
        read: () => {
          const text = input.value.trim();
          if (!text) return field.nullable ? null : field.default ?? "";
          return numeric && /^\d+$/.test(text) ? Number(text) : text;
        },
        write: (v) => { input.value = v === null || v === undefined ? "" : Array.isArray(v) ? v.join(",") : String(v); },
      };
    }
    const element = h("div", { class: "field", "data-field": field.name }, body);
    this.controls.set(field.name, { field, element, error, ...control });
    return element;
  }

  private onChoice(name: string, value: string): void {
    this.showError(name, null);
    // A target sets green, as presets do in every baker; green can be changed after it.
    if (name === "preset") this.controls.get("green")?.write(PRESET_GREEN[value || "blender"]);
  }

  /** The settings JSON: only what differs from the defaults, so equal bakes share the result cache. */
  settings(): Record<string, unknown> {
    const out: Record<string, unknown> = {};
    for (const [name, c] of this.controls) {
      const value = c.read();
      if (name === "green") continue;
      if (JSON.stringify(value) !== JSON.stringify(c.field.default ?? null)) out[name] = value;
    }
    const green = this.controls.get("green")?.read();
    if (green && green !== PRESET_GREEN[(out.preset as string) || "blender"]) out.green = green;
    return out;
  }

  /** "Reset settings": the defaults, and forget the last ones. */
  private reset(): void {
    this.defaults();
    localStorage.removeItem(STORE);
  }

  private defaults(): void {
    for (const c of this.controls.values()) c.write(c.field.default ?? null);
    this.controls.get("green")?.write("up");
    this.clearErrors();
  }

  private restore(): void {
    this.defaults();
    let saved: Record<string, unknown> = {};
    try { saved = JSON.parse(localStorage.getItem(STORE) ?? "{}"); } catch { /* ignore */ }
    for (const [name, value] of Object.entries(saved)) this.controls.get(name)?.write(value);
    if (saved.preset) this.controls.get("green")?.write(PRESET_GREEN[saved.preset as string]);
    if (saved.green) this.controls.get("green")?.write(saved.green);
  }

  // ------------------------------------------------------------------ errors
  private clearErrors(): void {
    this.formError.hidden = true;
    for (const role of Object.keys(this.dropErrors)) this.showError(role, null);
    for (const name of this.controls.keys()) this.showError(name, null);
  }

  private showError(name: string, message: string | null): void {
    const target = this.dropErrors[name] ?? this.controls.get(name)?.error;
    if (!target) return;
    target.textContent = message ?? "";
    target.hidden = !message;
    const wrapper = target.closest(".drop, .field");
    wrapper?.classList.toggle("invalid", Boolean(message));
    const input = this.dropInputs[name] ?? wrapper?.querySelector("input, select");
    if (input) input.toggleAttribute("aria-invalid", Boolean(message));
  }

  /** Put each message of a problem next to its field; what belongs to no field goes above the button. */
  private showProblem(problem: Problem): void {
    const items = problem.errors?.length ? problem.errors : [{ field: problem.field ?? "", message: problem.detail }];
    let first: (() => void) | null = null;
    const loose: string[] = [];
    for (const item of items) {
      const name = (item.field ?? "").replace(/^settings\./, "").split(".")[0];
      const known = this.dropErrors[name] || this.controls.has(name);
      if (known) {
        this.showError(name, problem.errors?.length ? item.message : problem.detail);
        first ??= this.dropErrors[name] ? () => this.dropInputs[name].focus() : () => this.controls.get(name)!.focus();
      } else {
        loose.push(problem.errors?.length ? `${item.field}: ${item.message}` : problem.detail);
      }
    }
    if (loose.length) {
      this.formError.replaceChildren(h("strong", null, problem.title), ": ", loose.join("; "));
      this.formError.hidden = false;
    }
    if (first) first(); else this.formError.focus?.();
    announce(`Not submitted: ${problem.detail}`);
  }

  // ------------------------------------------------------------------ submit
  async submit(): Promise<void> {
    this.clearErrors();
    let missing = false;
    // With bake groups by name, one low file may hold the high parts too: the API says if it does not.
    const oneFile = this.controls.get("match")?.read() === "name";
    for (const r of ROLES) {
      if (r.required && this.picked[r.role].length === 0 && !(r.role === "high" && oneFile)) {
        this.showError(r.role, `Choose the ${r.title.toLowerCase()}.`);
        if (!missing) this.dropInputs[r.role].focus();
        missing = true;
      }
    }
    if (missing) return;
    const settings = this.settings();
    const form = new FormData();
    this.button.disabled = true;
    this.progress.hidden = false;
    this.progress.replaceChildren(h("progress", { max: 1, value: 0, "aria-label": "Upload" }), h("span", null, "Packing…"));
    try {
      for (const r of ROLES) {
        const packed = await pack(this.picked[r.role]);
        if (packed) form.append(r.role, packed.blob, packed.filename);
      }
      form.append("settings", JSON.stringify(settings));
      const bar = this.progress.querySelector("progress")!;
      const text = this.progress.querySelector("span")!;
      text.textContent = "Uploading…";
      const bake = await upload<Bake>("/v1/bakes", form, (f) => {
        bar.value = f;
        text.textContent = f < 1 ? `Uploading ${Math.round(f * 100)}%` : "Checking the meshes…";
      });
      localStorage.setItem(STORE, JSON.stringify(settings));
      announce(`Bake ${bake.id} submitted`);
      const warnings = Object.values(bake.inputs).flatMap((i) => i.warnings);
      clear(this.progress, h("span", { class: "ok" }, "Submitted. "),
        h("a", { href: `#/bakes/${bake.id}` }, "Open the bake"),
        warnings.length ? h("ul", { class: "submitted-warnings", "aria-label": "Warnings about the files" },
          warnings.map((w) => h("li", null, w))) : null);
      this.onSubmitted(bake);
    } catch (err) {
      this.progress.hidden = true;
      if (err instanceof ApiError) this.showProblem(err.problem);
      else this.showProblem({ type: "about:blank", title: "Error", status: 0, detail: String(err) });
    } finally {
      this.button.disabled = false;
    }
  }
}
