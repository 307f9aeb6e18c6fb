"""The dashboard end to end, in Debian's headless Chromium against a real server: submit Spot through the form and
follow it live in the list, judge the maps on the job page and on the model under a moving light, see the API's
problems next to the fields, cancel, retry and delete, and work behind an API key.

Screenshots land in tests/artifacts/e2e/ for a person to look at.
"""
from __future__ import annotations

import json
import time
import zipfile

import httpx
import pytest

from baker.settings import ALL_MAPS

from . import pixels
from .conftest import API_KEY, LAPTOP, SPOT, artifact

pytestmark = [pytest.mark.chromium, pytest.mark.slow]

BAKE_TIMEOUT = 240_000  # ms: a first bake on a cold 2-core machine


def fill_spot(page, *, maps=("normal", "miss"), size="256"):
    """The Spot pair through the form: the low OBJ alone, the high OBJ with its MTL and texture (three files for
    one side, which the page zips)."""
    page.set_input_files("#file-low", str(SPOT / "spot_low.obj"))
    page.set_input_files("#file-high", [str(SPOT / n) for n in ("spot_high.obj", "spot_high.mtl", "spot_texture.png")])
    page.select_option("[data-field=size] select", size)
    page.fill("[data-field=front] input", "0.06")
    page.fill("[data-field=back] input", "0.06")
    for name in ALL_MAPS:
        box = page.locator(f"[data-field=maps] input[value={name}]")
        box.set_checked(name in maps)


def watch_statuses(page):
    """Record every status each job row shows, as the page changes it (no reloads)."""
    page.evaluate("""() => {
      window.__seen = {};
      const note = () => document.querySelectorAll('tr[data-job]').forEach((tr) => {
        const s = (window.__seen[tr.dataset.job] ??= []);
        if (s.at(-1) !== tr.dataset.status) s.push(tr.dataset.status);
      });
      note();
      new MutationObserver(note).observe(document.body, { subtree: true, childList: true, attributes: true });
    }""")


def submitted_id(page, before: set[str]) -> str:
    page.wait_for_function("n => document.querySelectorAll('tr[data-job]').length > n", arg=len(before))
    ids = page.eval_on_selector_all("tr[data-job]", "rows => rows.map((r) => r.dataset.job)")
    new = [i for i in ids if i not in before]
    assert new, ids
    return new[0]


def row_ids(page) -> set[str]:
    return set(page.eval_on_selector_all("tr[data-job]", "rows => rows.map((r) => r.dataset.job)"))


# ------------------------------------------------------------------------------------------------ the form
def test_the_form_shows_every_setting_with_its_name_description_and_default(dash_server, page):
    page.goto(dash_server.url + "/")
    page.wait_for_selector("form.bake-form")
    schema = httpx.get(dash_server.url + "/openapi.json").json()["components"]["schemas"]["BakeSettings"]
    page.click("details.more summary")  # the rest of the settings, folded by default
    for name, prop in schema["properties"].items():
        field = page.locator(f".field[data-field={name}]")
        assert field.count() == 1, name
        text = field.inner_text()
        assert name in text and prop["description"] in text, (name, text)
        assert "Default" in text, (name, text)
    # The artists' names for the main ones, and their defaults as the schema has them.
    labels = {"size": "Output size", "front": "Max frontal distance", "back": "Max rear distance",
              "samples": "Samples", "padding": "Padding", "format": "File format", "green": "Green channel",
              "space": "Normal map space", "maps": "Maps", "preset": "Target engine",
              "match": "Bake groups", "unmatched_high": "High parts named after no low part", "uv_set": "UV set",
              "tiles": "UDIM tiles"}
    for name, label in labels.items():
        assert label in page.locator(f".field[data-field={name}]").inner_text()
    assert page.locator("[data-field=size] select").input_value() == "1024"
    assert page.locator("[data-field=padding] input").input_value() == "16"
    assert page.locator("[data-field=samples] select").input_value() == "1"
    # Every map the baker knows, and only normal ticked (the default).
    names = page.eval_on_selector_all("[data-field=maps] input", "xs => xs.map((x) => x.value)")
    assert sorted(names) == sorted(ALL_MAPS)
    ticked = page.eval_on_selector_all("[data-field=maps] input:checked", "xs => xs.map((x) => x.value)")
    assert ticked == ["normal"]
    # Target presets set green: Unreal is DirectX (down); the others OpenGL (up).
    green = page.locator("[data-field=green]")
    for preset, expect in (("Unreal", "down"), ("Unity", "up"), ("Unreal", "down"), ("Blender", "up"), ("glTF", "up")):
        page.locator("[data-field=preset] label", has_text=preset).click()
        assert green.locator("input:checked").get_attribute("value") == expect, preset
    # Every control has a label, and is reachable by the keyboard.
    unlabeled = page.evaluate("""() => [...document.querySelectorAll('form.bake-form input, form.bake-form select')]
      .filter((el) => !el.labels?.length && !el.getAttribute('aria-label')).map((el) => el.outerHTML)""")
    assert not unlabeled
    page.goto(dash_server.url + "/")
    page.wait_for_selector("form.bake-form")
    reached = []
    for _ in range(8):  # from the top: skip link, the menu, then the first drop zone
        page.keyboard.press("Tab")
        reached.append(page.evaluate("document.activeElement.id || document.activeElement.textContent"))
        if reached[-1] == "file-low":
            break
    assert reached[-1] == "file-low", reached
    outline = page.evaluate("getComputedStyle(document.querySelector('.drop[data-role=low]')).outlineStyle")
    assert outline == "solid"  # the zone shows the focus
    page.screenshot(path=str(artifact("form.png")), full_page=True)
    assert page.evaluate(pixels.LOW_CONTRAST_JS, 4.5) == []
    page.errors.check()


def test_a_bad_file_dropped_on_the_form_shows_the_apis_problem_next_to_the_field(dash_server, page):
    page.goto(dash_server.url + "/")
    page.wait_for_selector("form.bake-form")
    bad = b"this is not a mesh\n"
    # What the API answers for it, to compare with what the page shows.
    expected = httpx.post(dash_server.url + "/v1/bakes", files={
        "low": ("broken.obj", bad), "high": ("spot_high.obj", (SPOT / "spot_high.obj").read_bytes())})
    assert expected.status_code == 422 and expected.json()["field"] == "low"
    detail = expected.json()["detail"]
    # A real drop: a DataTransfer with the file, dropped on the low zone.
    page.evaluate("""(text) => {
      const dt = new DataTransfer();
      dt.items.add(new File([text], 'broken.obj', { type: 'text/plain' }));
      const zone = document.querySelector('.drop[data-role=low]');
      zone.dispatchEvent(new DragEvent('dragover', { dataTransfer: dt, bubbles: true, cancelable: true }));
      zone.dispatchEvent(new DragEvent('drop', { dataTransfer: dt, bubbles: true, cancelable: true }));
    }""", bad.decode())
    page.wait_for_selector(".drop[data-role=low] .picked li >> text=broken.obj")
    page.set_input_files("#file-high", str(SPOT / "spot_high.obj"))
    page.click("form.bake-form button[type=submit]")
    error = page.locator("#file-low-error")
    error.wait_for(state="visible")
    assert error.inner_text() == detail
    assert page.locator(".drop[data-role=low]").get_attribute("class").count("invalid") == 1
    assert page.locator("#file-low").get_attribute("aria-invalid") is not None
    assert page.evaluate("document.activeElement.id") == "file-low"  # focus goes to the field at fault
    assert page.locator("#file-high-error").is_hidden()
    page.screenshot(path=str(artifact("bad-file.png")), full_page=False)

    # A file meshbake does not read at all, chosen from the file picker: the API's own words again.
    page.set_input_files("#file-low", {"name": "notes.txt", "mimeType": "text/plain", "buffer": b"hello"})
    page.click("form.bake-form button[type=submit]")
    error.wait_for(state="visible")
    page.wait_for_function("() => document.querySelector('#file-low-error').textContent.includes('notes.txt')")
    assert "is not a file meshbake reads" in error.inner_text()

    # A setting out of range: the message sits at that setting.
    page.set_input_files("#file-low", str(SPOT / "spot_low.obj"))
    page.select_option("[data-field=size] select", "custom")
    page.fill("[data-field=size] input", "99999")
    page.click("form.bake-form button[type=submit]")
    size_error = page.locator("[data-field=size] .field-error")
    size_error.wait_for(state="visible")
    assert "out of range" in size_error.inner_text()
    assert page.locator("#file-low-error").is_hidden()
    assert page.locator("tr[data-job]").count() == 0  # nothing was submitted
    page.errors.check()


# ------------------------------------------------------------------------------------------------ the whole path
def test_submit_spot_watch_it_succeed_and_judge_it_on_the_model(dash_server, page):
    events = []
    page.on("request", lambda r: events.append(r.url) if "/events" in r.url else None)
    page.goto(dash_server.url + "/")
    page.wait_for_selector("form.bake-form")
    watch_statuses(page)
    fill_spot(page)
    before = row_ids(page)
    page.click("form.bake-form button[type=submit]")
    job_id = submitted_id(page, before)
    row = page.locator(f"tr[data-job='{job_id}']")
    row.locator("progress").first.wait_for()  # running (the test hook holds it) with a progress bar
    page.wait_for_selector(f"tr[data-job='{job_id}'][data-status=running]", timeout=60_000)
    page.screenshot(path=str(artifact("list-running.png")))
    page.wait_for_selector(f"tr[data-job='{job_id}'][data-status=succeeded]", timeout=BAKE_TIMEOUT)
    page.screenshot(path=str(artifact("list-succeeded.png")))
    seen = page.evaluate("id => window.__seen[id]", job_id)
    assert seen[-1] == "succeeded" and "running" in seen, seen
    assert any(job_id in url for url in events), "the list did not follow the bake's event stream"

    bake = httpx.get(f"{dash_server.url}/v1/bakes/{job_id}").json()
    assert bake["inputs"]["high"]["archive"] is True  # the OBJ, MTL and PNG went as one zip
    assert bake["inputs"]["high"]["member"].endswith("spot_high.obj")
    assert bake["settings"]["size"] == [256, 256] and bake["settings"]["front"] == 0.06

    # The job page: every map as a preview, the profile and grid tables, downloads, the settings JSON.
    row.locator("a.job-link").click()
    page.wait_for_selector(".job-page .map-card")
    maps = [o["map"] for o in bake["outputs"] if o["format"] in ("png8", "png16", "exr")]
    assert sorted(maps) == ["miss", "normal"]
    page.wait_for_function("n => document.querySelectorAll('.map-card[data-state=loaded]').length === n",
                           arg=len(maps), timeout=60_000)
    for name in maps:
        size = page.eval_on_selector(f".map-card[data-map={name}] img", "i => [i.naturalWidth, i.naturalHeight]")
        assert size == [256, 256], (name, size)
    stages = [s["stage"] for s in bake["report"]["stages"]]
    profile = page.locator("table.profile").inner_text()
    for stage in stages:
        assert stage in profile
    grid = page.locator("[aria-labelledby=grid-title]").inner_text()
    g = bake["report"]["grid"]
    if g is None:  # cast by footprint: the panel gives the pairs instead
        assert bake["report"]["cast"]["method"] == "footprint"
        assert "by footprint" in grid and f"{bake['report']['cast']['pairs']:,}" in grid
    else:
        assert " × ".join(str(d) for d in g["dims"]) in grid and f"{g['records']:,}" in grid
        assert f"{g['max_tris_per_voxel']}" in grid
    shown = json.loads(page.locator("#settings-json").inner_text())
    assert shown == bake["settings"]
    downloads = page.eval_on_selector_all(".job-page a[download]", "as => as.map((a) => a.getAttribute('download'))")
    assert {o["filename"] for o in bake["outputs"]} <= set(downloads)
    with page.expect_download() as dl:
        page.click("text=Download all (.zip)")
    with zipfile.ZipFile(dl.value.path()) as zf:
        assert set(zf.namelist()) == {o["filename"] for o in bake["outputs"]}
        assert zf.read("normal.png") == httpx.get(f"{dash_server.url}/v1/bakes/{job_id}/outputs/normal.png").content

    # The 3D view.
    viewer = page.locator(".viewer")
    page.wait_for_selector(".viewer[data-state=ready]", timeout=60_000)
    expected_source = "glb" if any(o["filename"] == "low_baked.glb" for o in bake["outputs"]) else "input"
    assert viewer.get_attribute("data-source") == expected_source
    page.screenshot(path=str(artifact("job-page.png")), full_page=True)
    assert page.evaluate(pixels.LOW_CONTRAST_JS, 4.5) == []
    canvas = page.locator("canvas.viewport")
    canvas.scroll_into_view_if_needed()
    box = canvas.bounding_box()
    pad = page.locator("canvas.light-pad").bounding_box()
    widgets = [(int(pad["x"] - box["x"]) - 6, int(pad["y"] - box["y"]) - 6, int(pad["width"]) + 12,
                int(pad["height"]) + 28)]

    def shot(name):
        page.wait_for_timeout(150)
        frames = int(viewer.get_attribute("data-frames"))
        page.wait_for_function("n => +document.querySelector('.viewer').dataset.frames >= n", arg=frames)
        page.wait_for_timeout(250)  # let orbit damping settle
        return pixels.load(canvas.screenshot(path=str(artifact(f"view-{name}.png"))))

    page.focus("canvas.viewport")
    for _ in range(15):  # orbit (arrow keys) to the front of the cow
        page.keyboard.press("ArrowLeft")
    light_a = viewer.get_attribute("data-light")
    a = shot("light-a")
    # Drag the light across the light ball, as a user would.
    page.mouse.move(pad["x"] + pad["width"] * 0.2, pad["y"] + pad["height"] * 0.3)
    page.mouse.down()
    page.mouse.move(pad["x"] + pad["width"] * 0.85, pad["y"] + pad["height"] * 0.4, steps=8)
    page.mouse.up()
    assert viewer.get_attribute("data-light") != light_a
    b = shot("light-b")
    mesh = pixels.mesh_mask(a, b, exclude=widgets)
    background = pixels.outside(mesh, widgets)
    assert 0.05 < mesh.mean() < 0.8, f"the mesh covers {mesh.mean():.1%} of the view"
    moved = pixels.mean_diff(a, b, mesh)
    assert moved > 10, f"moving the light changed the mesh by {moved:.1f} levels on average"
    assert pixels.mean_diff(a, b, background) < 1.5  # and nothing else

    # The normal map is on the model: turning it off changes the shading on the mesh, and only there.
    page.uncheck("input[data-toggle=normal]")
    assert viewer.get_attribute("data-normal-map") == "false"
    c = shot("normal-map-off")
    off = pixels.mean_diff(b, c, mesh)
    p95 = pixels.percentile_diff(b, c, mesh, 95)
    assert off > 1.0 and p95 >= 6, f"the normal map changed the mesh by {off:.2f} on average, {p95} at the 95th"
    assert pixels.mean_diff(b, c, background) < 0.5
    page.check("input[data-toggle=normal]")
    # And with the normal map on, the light moving back changes it again (the map responds to the light).
    shot("normal-map-on")

    # Shift+drag on the view moves the light too.
    light_b = viewer.get_attribute("data-light")
    page.keyboard.down("Shift")
    page.mouse.move(box["x"] + box["width"] * 0.3, box["y"] + box["height"] * 0.5)
    page.mouse.down()
    page.mouse.move(box["x"] + box["width"] * 0.6, box["y"] + box["height"] * 0.45, steps=6)
    page.mouse.up()
    page.keyboard.up("Shift")
    assert viewer.get_attribute("data-light") != light_b

    # The miss mask on the model: magenta texels where rays found nothing, from some side of the cow.
    assert bake["report"]["coverage"]["texels_missed"] > 0
    page.check("input[data-toggle=miss]")
    page.focus("canvas.viewport")
    found = 0
    for turn in range(12):
        found = int(pixels.magenta(shot("miss-mask")).sum())
        if found:
            break
        for _ in range(3):
            page.keyboard.press("ArrowLeft")
    assert found > 0, "no miss texel showed on the model from any side"
    page.uncheck("input[data-toggle=miss]")
    assert int(pixels.magenta(shot("miss-mask-off")).sum()) == 0

    # The high-poly mesh beside the low one: the meshes' outline gets wider than it is tall.
    alone = pixels.mesh_mask(shot("low-alone"), exclude=widgets)
    page.check("input[data-toggle=high]")
    page.wait_for_selector(".viewer[data-high=true]")
    page.wait_for_function("() => document.querySelector('.viewer-status').hidden")
    legend = page.locator(".viewer .legend").bounding_box()
    labelled = widgets + [(int(legend["x"] - box["x"]) - 2, int(legend["y"] - box["y"]) - 2, int(legend["width"]) + 4,
                           int(legend["height"]) + 4)]
    both = pixels.mesh_mask(shot("high-beside"), exclude=labelled)
    assert pixels.aspect(both) > 1.5 * pixels.aspect(alone), (pixels.aspect(both), pixels.aspect(alone))

    # "Use these settings for a new bake": the form comes back with this bake's settings.
    page.click("text=Use these settings for a new bake")
    page.wait_for_selector("form.bake-form")
    assert page.locator("[data-field=size] select").input_value() == "256"
    assert page.locator("[data-field=front] input").input_value() == "0.06"
    ticked = page.eval_on_selector_all("[data-field=maps] input:checked", "xs => xs.map((x) => x.value)")
    assert sorted(ticked) == ["miss", "normal"]
    page.errors.check()


def test_exr_maps_preview_in_the_browser(dash_server, page):
    files = {"low": ("spot_low.obj", (SPOT / "spot_low.obj").read_bytes()),
             "high": ("spot_high.obj", (SPOT / "spot_high.obj").read_bytes())}
    settings = {"size": 128, "front": 0.06, "back": 0.06, "format": "exr", "maps": ["normal", "height"]}
    job = httpx.post(dash_server.url + "/v1/bakes", files=files, data={"settings": json.dumps(settings)}).json()
    page.goto(f"{dash_server.url}/#/bakes/{job['id']}")
    page.wait_for_selector(".badge[data-status=succeeded]", timeout=BAKE_TIMEOUT)
    page.wait_for_function("() => document.querySelectorAll('.map-card[data-state=loaded]').length === 2",
                           timeout=60_000)
    assert page.locator(".map-card[data-map=normal]").inner_text().count("EXR") == 1
    page.wait_for_selector(".viewer[data-state=ready]", timeout=60_000)
    page.screenshot(path=str(artifact("exr-job.png")), full_page=True)
    page.errors.check()


def test_without_low_baked_glb_the_view_shades_the_uploaded_mesh_like_the_glb(dash_server, browser, bumpy_sphere):
    """The fallback (the uploaded low OBJ with normal.png, green flipped back for Y− maps, screen-space tangents)
    against the real thing (low_baked.glb with the bake's tangents), on a map with detail along both axes. A wrong
    green channel makes them differ about as much as turning the normal map off does."""
    files = {"low": ("sphere_low.obj", (bumpy_sphere / "sphere_low.obj").read_bytes()),
             "high": ("sphere_high.obj", (bumpy_sphere / "sphere_high.obj").read_bytes())}
    settings = {"size": 256, "front": 0.08, "back": 0.08, "preset": "unreal"}  # green down: DirectX
    job = httpx.post(dash_server.url + "/v1/bakes", files=files, data={"settings": json.dumps(settings)}).json()
    deadline = time.monotonic() + BAKE_TIMEOUT / 1000
    while (job := httpx.get(f"{dash_server.url}/v1/bakes/{job['id']}").json())["status"] != "succeeded":
        assert job["status"] in ("queued", "running") and time.monotonic() < deadline, job
        time.sleep(0.25)
    assert any(o["filename"] == "low_baked.glb" for o in job["outputs"])

    def render(block_glb: bool):
        context = browser.new_context(viewport=LAPTOP, device_scale_factor=1)
        tab = context.new_page()
        if block_glb:  # as a baker without low_baked.glb would answer
            tab.route("**/outputs/low_baked.glb", lambda r: r.fulfill(
                status=404, content_type="application/problem+json",
                body=json.dumps({"type": "about:blank", "title": "Not found", "status": 404, "detail": "none"})))
        tab.goto(f"{dash_server.url}/#/bakes/{job['id']}")
        tab.wait_for_selector(".viewer[data-state=ready]", timeout=60_000)
        source = tab.get_attribute(".viewer", "data-source")
        note = tab.locator(".viewer-note").inner_text()
        tab.wait_for_timeout(800)
        canvas = tab.locator("canvas.viewport")
        pad = tab.locator("canvas.light-pad").bounding_box()
        box = canvas.bounding_box()
        on = pixels.load(canvas.screenshot(path=str(artifact(f"sphere-{source}.png"))))
        tab.uncheck("input[data-toggle=normal]")
        tab.wait_for_timeout(500)
        off = pixels.load(canvas.screenshot())
        context.close()
        widgets = [(int(pad["x"] - box["x"]) - 6, int(pad["y"] - box["y"]) - 6, int(pad["width"]) + 12,
                    int(pad["height"]) + 28)]
        return source, note, on, off, widgets

    source_g, _, glb, glb_off, widgets = render(False)
    source_f, note, fallback, fallback_off, _ = render(True)
    assert (source_g, source_f) == ("glb", "input")
    assert "screen-space" in note and "could not be loaded" in note  # the page says which it shows
    mesh = pixels.mesh_mask(glb, fallback, exclude=widgets)
    assert pixels.mean_diff(glb_off, fallback_off, mesh) < 0.5  # the same mesh, camera and light
    effect = pixels.mean_diff(glb, glb_off, mesh)
    gap = pixels.mean_diff(glb, fallback, mesh)
    assert effect > 5, effect
    assert gap < 0.4 * effect, f"the fallback differs from low_baked.glb by {gap:.2f}; the normal map by {effect:.2f}"


# ------------------------------------------------------------------------------------------------ cancel, retry, delete
def test_cancel_retry_and_delete_from_the_list(dash_server, page):
    page.goto(dash_server.url + "/")
    page.wait_for_selector("form.bake-form")
    fill_spot(page, maps=("normal",))
    page.locator("[data-field=preset] label", has_text="Unreal").click()
    before = row_ids(page)
    page.click("form.bake-form button[type=submit]")
    job_id = submitted_id(page, before)
    page.wait_for_selector(f"tr[data-job='{job_id}'][data-status=running]", timeout=60_000)
    page.click(f"tr[data-job='{job_id}'] button:text-is('Cancel')")
    page.wait_for_selector(f"tr[data-job='{job_id}'][data-status=canceled]", timeout=60_000)
    job = httpx.get(f"{dash_server.url}/v1/bakes/{job_id}").json()
    assert job["status"] == "canceled" and job["settings"]["preset"] == "unreal"

    # Filters: only canceled ones, then all again.
    page.click("label[for=filter-canceled]")
    page.wait_for_function("id => [...document.querySelectorAll('tr[data-job]')].every((r) => "
                           "r.dataset.status === 'canceled') && !!document.querySelector(`tr[data-job='${id}']`)",
                           arg=job_id)
    page.click("label[for=filter-succeeded]")
    page.wait_for_function("id => !document.querySelector(`tr[data-job='${id}']`)", arg=job_id)
    page.click("label[for=filter-all]")
    page.wait_for_selector(f"tr[data-job='{job_id}']")

    # Retry: the same files and settings as a new job, which runs to the end.
    before = row_ids(page)
    page.click(f"tr[data-job='{job_id}'] button:text-is('Retry')")
    retry_id = submitted_id(page, before)
    page.wait_for_selector(f"tr[data-job='{retry_id}'][data-status=succeeded]", timeout=BAKE_TIMEOUT)
    retried = httpx.get(f"{dash_server.url}/v1/bakes/{retry_id}").json()
    assert retried["settings"] == job["settings"]
    assert {r: i["sha256"] for r, i in retried["inputs"].items()} == {r: i["sha256"] for r, i in job["inputs"].items()}
    page.screenshot(path=str(artifact("list-after-retry.png")))

    # Delete the canceled one (after a confirmation).
    page.once("dialog", lambda d: d.accept())
    page.click(f"tr[data-job='{job_id}'] button:text-is('Delete')")
    page.wait_for_function("id => !document.querySelector(`tr[data-job='${id}']`)", arg=job_id)
    assert httpx.get(f"{dash_server.url}/v1/bakes/{job_id}").status_code == 404
    page.errors.check()


# ------------------------------------------------------------------------------------------------ auth
def test_with_auth_on_the_page_asks_for_a_key_and_sends_it(auth_server, page):
    assert httpx.get(auth_server.url + "/").status_code == 200  # the page itself needs no key
    assert httpx.get(auth_server.url + "/v1/bakes").status_code == 401
    page.goto(auth_server.url + "/")
    page.wait_for_selector("form.key-form")
    page.fill("#api-key", "wrong-key")
    page.click("form.key-form button[type=submit]")
    page.wait_for_selector("#api-key-error:not([hidden])")
    assert "not valid" in page.locator("#api-key-error").inner_text()
    page.screenshot(path=str(artifact("auth-wrong-key.png")))
    page.fill("#api-key", API_KEY)
    page.click("form.key-form button[type=submit]")
    page.wait_for_selector("form.bake-form")
    assert page.evaluate("sessionStorage.getItem('meshbake.apiKey')") == API_KEY

    # A bake through the form, followed over the authenticated event stream (fetch, not EventSource).
    auth_headers = []
    page.on("request", lambda r: auth_headers.append(r.headers.get("authorization"))
            if "/events" in r.url else None)
    fill_spot(page, maps=("normal",))
    before = row_ids(page)
    page.click("form.bake-form button[type=submit]")
    job_id = submitted_id(page, before)
    page.wait_for_selector(f"tr[data-job='{job_id}'][data-status=succeeded]", timeout=BAKE_TIMEOUT)
    assert auth_headers and all(h == f"Bearer {API_KEY}" for h in auth_headers), auth_headers

    # The job page: previews are fetched with the key, the 3D view loads.
    page.click(f"tr[data-job='{job_id}'] a.job-link")
    page.wait_for_selector(".map-card[data-state=loaded]", timeout=60_000)
    page.wait_for_selector(".viewer[data-state=ready]", timeout=60_000)

    # A reload keeps the key (same tab); a new tab asks again.
    page.reload()
    page.wait_for_selector(".map-card[data-state=loaded]", timeout=60_000)
    other = page.context.browser.new_page()
    other.goto(auth_server.url + "/")
    other.wait_for_selector("form.key-form")
    other.close()
    page.errors.check()
