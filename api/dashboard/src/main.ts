// The dashboard's entry: the API key when the server asks for one, and two pages (#/ and #/bakes/<id>).
import { ApiError, getKey, type Problem, setKey, setUnauthorizedHandler } from "./api";
import { clear, h } from "./dom";
import { JobPage } from "./job";
import { JobList } from "./jobs";
import { type FieldSchema, loadSchema } from "./settings";
import { SubmitForm } from "./submit";

const main = document.getElementById("main")!;
const keyStatus = document.getElementById("key-status")!;
let page: { destroy(): void } | null = null;
let schema: FieldSchema[] | null = null;
let asking = false;

function showKeyStatus(): void {
  clear(keyStatus, getKey() ? [h("span", { class: "muted" }, "API key set for this tab "),
    h("button", { type: "button", class: "quiet small", onclick: () => { setKey(null); location.reload(); } },
      "Forget key")] : null);
}

function askForKey(problem: Problem | null): void {
  if (asking) return;
  asking = true;
  page?.destroy();
  page = null;
  const input = h("input", { type: "password", id: "api-key", autocomplete: "off", required: true,
    "aria-describedby": "api-key-help api-key-error", spellcheck: "false" });
  const error = h("p", { class: "field-error", id: "api-key-error", role: "alert",
    hidden: !(problem && getKey()) }, problem ? `The server refused that key: ${problem.detail}.` : "");
  const form = h("form", { class: "panel key-form", "aria-labelledby": "key-title", onsubmit: (e: Event) => {
    e.preventDefault();
    const key = input.value.trim();
    if (!key) { error.textContent = "Enter the key."; error.hidden = false; input.focus(); return; }
    setKey(key);
    asking = false;
    showKeyStatus();
    void route();
  } },
    h("h1", { id: "key-title" }, "API key"),
    h("p", null, "This meshbake server needs an API key. It is kept for this browser tab only (sessionStorage) ",
      "and sent as ", h("code", null, "Authorization: Bearer"), " with every request."),
    h("div", { class: "field" }, h("label", { for: "api-key" }, "Key"), input,
      h("p", { class: "help", id: "api-key-help" }, "One of the keys in the server’s MESHBAKE_API_KEYS."), error),
    h("button", { type: "submit", class: "primary" }, "Use this key"));
  if (problem && getKey()) setKey(null);
  clear(main, form);
  showKeyStatus();
  input.focus();
}

setUnauthorizedHandler((problem) => askForKey(problem));

async function route(): Promise<void> {
  if (asking) return;
  page?.destroy();
  page = null;
  const match = /^#\/bakes\/([A-Za-z0-9_-]+)/.exec(location.hash);
  try {
    if (match) {
      const jobPage = new JobPage(match[1]);
      page = jobPage;
      clear(main, jobPage.element);
    } else {
      document.title = "meshbake";
      schema ??= await loadSchema();
      const list = new JobList();
      const form = new SubmitForm(schema, (bake) => list.add(bake));
      page = list;
      clear(main, h("div", { class: "home" }, form.element, list.element));
    }
  } catch (err) {
    if (err instanceof ApiError && err.status === 401) return;  // the key form is up
    clear(main, h("div", { class: "form-error", role: "alert" },
      `The dashboard could not start: ${err instanceof Error ? err.message : String(err)}`));
  }
}

window.addEventListener("hashchange", () => {
  void route().then(() => main.focus({ preventScroll: true }));
  window.scrollTo(0, 0);
});
showKeyStatus();
void route();
