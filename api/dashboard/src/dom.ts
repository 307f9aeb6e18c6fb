// A small element builder: h("button", { class: "x", onclick: f }, "Label"). No framework.
export type Child = Node | string | number | null | undefined | false | Child[];
type Attrs = Record<string, unknown>;

const PROPS = new Set(["value", "checked", "disabled", "hidden", "selected", "indeterminate", "multiple", "open"]);

export function h<K extends keyof HTMLElementTagNameMap>(tag: K, attrs: Attrs | null = null,
  ...children: Child[]): HTMLElementTagNameMap[K] {
  const el = document.createElement(tag);
  for (const [name, value] of Object.entries(attrs ?? {})) {
    if (value === undefined || value === null || value === false) {
      if (PROPS.has(name)) (el as any)[name] = false;
      continue;
    }
    if (name.startsWith("on") && typeof value === "function") {
      el.addEventListener(name.slice(2), value as EventListener);
    } else if (PROPS.has(name)) {
      (el as any)[name] = value;
    } else if (name === "class") {
      el.className = String(value);
    } else {
      el.setAttribute(name, value === true ? "" : String(value));
    }
  }
  append(el, children);
  return el;
}

export function append(el: Node, children: Child[]): void {
  for (const child of children) {
    if (child === null || child === undefined || child === false) continue;
    if (Array.isArray(child)) append(el, child);
    else el.appendChild(child instanceof Node ? child : document.createTextNode(String(child)));
  }
}

export function clear(el: Element, ...children: Child[]): void {
  el.replaceChildren();
  append(el, children);
}

let uid = 0;
export function id(prefix: string): string {
  uid += 1;
  return `${prefix}-${uid}`;
}

/** Tell screen-reader users about a change that happened away from their focus. */
export function announce(text: string): void {
  const region = document.getElementById("announce");
  if (region) {
    region.textContent = "";
    setTimeout(() => { region.textContent = text; }, 30);
  }
}
