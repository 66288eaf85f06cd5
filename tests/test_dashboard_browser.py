"""The dashboard in Debian's headless Chromium (Playwright for Python, never its downloaded browsers)
against the real service on 127.0.0.1: upload a clip and watch it extract, label it with the mouse
and the keyboard, reload and find the labels, build a dataset, train, evaluate and see the charts,
manage models, and watch live skeletons from a server-side file source.

Screenshots of every page land in out/screens/ (git-ignored) at 1280x800, the Pepper tablet's size.
"""
from __future__ import annotations

import base64
import json
import os
import re
import shutil
import time
from pathlib import Path

import httpx
import pytest

from conftest import FIXTURES, make_avi

pytestmark = pytest.mark.browser

REPO = Path(__file__).resolve().parents[1]
SCREENS = Path(os.environ.get("GESTURE_SCREENSHOTS", REPO / "out" / "screens"))
CHROMIUM = os.environ.get("GESTURE_CHROMIUM") or shutil.which("chromium") or "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
VIEWPORT = {"width": 1280, "height": 800}
CLIP = FIXTURES / "sports2d_4x3.mp4"       # 60 frames, 640x480, two people (BSD-3, see NOTICE)
SOURCE_CLIP = FIXTURES / "pose2sim_multiperson.mp4"


@pytest.fixture(scope="module")
def playwright():
    """One Playwright driver for the module (two sync drivers cannot run at once)."""
    if not Path(CHROMIUM).is_file():
        pytest.skip(f"Debian's chromium is not installed ({CHROMIUM} missing): apt-get install -y chromium")
    sync_api = pytest.importorskip("playwright.sync_api", reason="Playwright for Python is not installed (pip install playwright)")
    sync_api.expect.set_options(timeout=15_000)   # a busy 2-core CI machine: give each check some slack
    with sync_api.sync_playwright() as p:
        yield p


@pytest.fixture(scope="module")
def browser(playwright):
    b = playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
    yield b
    b.close()


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    """The real service (the service helper's start_server), with its own data folder for this module."""
    from service_fixtures import start_server
    srv = start_server(tmp_path_factory.mktemp("dashboard") / "data", GESTURE_SOURCE_ROOTS=str(FIXTURES))
    yield srv
    srv.stop()


@pytest.fixture
def page(browser, server):
    ctx = browser.new_context(viewport=VIEWPORT, accept_downloads=True)
    ctx.add_init_script(f"sessionStorage.setItem('gesturelets.token', {json.dumps(server.token)})")
    ctx.set_default_timeout(15000)
    pg = ctx.new_page()
    errors: list[str] = []
    pg.on("pageerror", lambda e: errors.append(f"page error: {e}"))
    # the dashboard must live within its Content-Security-Policy (Chromium reports a violation on the console)
    pg.on("console", lambda m: errors.append(f"CSP: {m.text}") if "Content Security Policy" in m.text else None)
    pg.server = server
    pg.errors = errors
    pg.goto_hash = lambda h: pg.goto(f"{server.base_url}/#/{h}")
    yield pg
    ctx.close()
    assert not errors, "JavaScript errors in the dashboard:\n" + "\n".join(errors)


def shot(pg, name: str, full_page: bool = False) -> None:
    SCREENS.mkdir(parents=True, exist_ok=True)
    pg.wait_for_timeout(300)  # let a last frame paint
    pg.screenshot(path=str(SCREENS / f"{name}.png"), full_page=full_page)


def api(server) -> httpx.Client:
    return server.client(timeout=30)


def select_by_text(pg, select: str, text: str) -> None:
    """Pick the option whose text contains ``text`` (option texts carry extras such as "(active)")."""
    value = pg.locator(f"{select} option", has_text=text).first.get_attribute("value")
    pg.select_option(select, value=value)


def wait_ready_clip(pg, name: str, timeout_ms: int = 120_000):
    row = pg.locator("tr[data-clip-id]", has_text=name).first
    row.locator(".badge.state-ready").wait_for(timeout=timeout_ms)
    return row


# ---------------------------------------------------------------------------------------------------

def test_the_first_screen_says_where_to_start(page):
    """A fresh server's dashboard opens on the steps (upload, label, train, evaluate, go live), the
    first one marked next, each linking to its page; not on an empty Live box."""
    from playwright.sync_api import expect
    page.goto(page.server.base_url + "/")
    steps = page.locator("[data-testid=steps] li")
    expect(steps).to_have_count(5)
    assert steps.evaluate_all("ls => ls.map(l => l.dataset.step)") == ["upload", "label", "train", "evaluate", "live"]
    expect(page.locator(".step.next")).to_have_attribute("data-step", "upload")
    expect(page.locator(".step.next")).to_contain_text("no clips yet")
    from gesturelets.recognition.model_io import default_model_name
    expect(page.locator("[data-step=live]")).to_contain_text(f"active model: {default_model_name()}")
    expect(page.locator(".tabs a[data-page=start]")).to_have_class("active")
    shot(page, "start")
    page.locator(".step.next").get_by_role("link").click()
    expect(page.locator("main")).to_contain_text("Drop videos")


def test_every_page_renders_and_api_errors_show_next_to_their_cause(page):
    from playwright.sync_api import expect
    for name, marker in [("start", "Upload a clip"), ("live", "Events"), ("clips", "Drop videos"), ("label", "Pick a clip"),
                         ("training", "Train a gesture model"), ("evaluation", "Run an evaluation"),
                         ("models", "Gesture models")]:
        page.goto_hash(name)
        expect(page.locator("main")).to_contain_text(marker)
        expect(page.locator(f".tabs a[data-page={name}]")).to_have_class("active")
    expect(page.locator("#server-status")).to_contain_text("gesturelets")
    # A refused request (wrong token) is explained next to the button that caused it.
    page.goto_hash("live")
    page.fill("#token", "not-the-token")
    page.press("#token", "Enter")
    page.dispatch_event("#token", "change")
    page.get_by_role("button", name="+ Source").click()
    page.fill(".add-source input[placeholder='/path/to/video.mp4']", str(SOURCE_CLIP))
    page.get_by_role("button", name="Add and watch").click()
    msg = page.locator(".add-source .msg.error")
    expect(msg).to_contain_text("token")
    expect(msg).to_contain_text("401")
    # A request the server rejects for its content names the field.
    page.fill("#token", page.server.token)
    page.dispatch_event("#token", "change")
    page.goto_hash("training")
    page.get_by_role("button", name="Start training").click()
    expect(page.locator(".page-training .msg.error").first).to_contain_text("dataset")
    # a 403 for a path outside the import folders says what is wrong, and does not blame the token
    page.fill("input[name=import_path]", "/usr/share/" + "../share/" * 30)
    page.get_by_role("button", name="Import", exact=True).click()
    refused = page.locator(".page-training .msg.error", has_text="outside the folders")
    expect(refused).to_contain_text("403")
    assert "token" not in refused.inner_text()
    box, panel = refused.bounding_box(), refused.locator("xpath=ancestor::div[contains(@class,'panel')]").bounding_box()
    assert box["x"] + box["width"] <= panel["x"] + panel["width"] + 1, "the long path overflows its box"


def test_upload_extract_label_with_mouse_and_keyboard_persists_over_reload(page):
    from playwright.sync_api import expect
    srv = page.server
    page.goto_hash("clips")
    # drag two files onto the drop zone at once (a real DataTransfer with real File objects)
    files = [{"name": f.name, "b64": base64.b64encode(f.read_bytes()).decode()} for f in (CLIP, SOURCE_CLIP)]
    dt = page.evaluate_handle("""files => {
        const dt = new DataTransfer();
        for (const f of files) {
            const bytes = Uint8Array.from(atob(f.b64), c => c.charCodeAt(0));
            dt.items.add(new File([bytes], f.name, { type: "video/mp4" }));
        }
        return dt; }""", files)
    page.dispatch_event(".dropzone", "dragenter", {"dataTransfer": dt})
    expect(page.locator(".dropzone")).to_have_class("dropzone over")
    page.dispatch_event(".dropzone", "drop", {"dataTransfer": dt})
    expect(page.locator(".uploads li")).to_have_count(2)
    for li in page.locator(".uploads li").all():
        expect(li).to_contain_text("uploaded", timeout=30000)
    wait_ready_clip(page, SOURCE_CLIP.stem)
    row = wait_ready_clip(page, CLIP.stem)
    row.click()
    expect(page.locator(".clip-detail")).to_contain_text("2 tracks")
    page.locator(".clip-detail canvas.overlay").wait_for()
    page.keyboard.press("ArrowRight")
    page.keyboard.press("ArrowRight")
    expect(page.locator(".clip-detail .counter")).to_contain_text("frame 2 of 0–59")  # from 0, as the timeline
    shot(page, "clips")

    page.get_by_role("link", name="Label this clip →").click()
    lane0 = page.locator(".tl-body[data-track='0']")
    lane0.wait_for()
    clip_id = page.url.rsplit("/", 1)[1]
    box = lane0.bounding_box()
    frames = 60
    x = lambda f: box["x"] + box["width"] * (f + 0.5) / frames  # noqa: E731
    y = box["y"] + box["height"] / 2
    # mouse: drag frames 10..25 on track 0, then "5" = waving
    page.mouse.move(x(10), y)
    page.mouse.down()
    page.mouse.move(x(18), y, steps=4)
    page.mouse.move(x(25), y, steps=4)
    page.mouse.up()
    page.keyboard.press("5")
    state = page.locator("[data-testid=save-state]")
    expect(state).to_have_text("saved")
    # mouse: drag the segment's right edge to frame 30 (end exclusive 31)
    seg = page.locator(".tl-seg[data-label=waving]")
    sb = seg.bounding_box()
    page.mouse.move(sb["x"] + sb["width"] - 2, sb["y"] + sb["height"] / 2)
    page.mouse.down()
    page.mouse.move(x(30), y, steps=5)
    page.mouse.up()
    # keyboard: track 1, Home, 20 frames on, [ ... 8 frames on ... ], "2" = clapping
    page.keyboard.press("Escape")
    page.keyboard.press("ArrowDown")
    page.keyboard.press("Home")
    page.keyboard.press("Shift+ArrowRight")
    page.keyboard.press("Shift+ArrowRight")
    page.keyboard.press("[")
    for _ in range(8):
        page.keyboard.press("ArrowRight")
    page.keyboard.press("]")
    page.keyboard.press("2")
    # a free-text label on a third segment, then Delete removes it again
    page.keyboard.press("ArrowUp")
    page.keyboard.press("End")
    page.keyboard.press("[")
    for _ in range(4):
        page.keyboard.press("ArrowLeft")
    page.keyboard.press("[")  # moves the mark: frames 55..59
    page.keyboard.press("End")
    page.keyboard.press("]")
    page.fill("input[aria-label=label]", "stretching")
    page.press("input[aria-label=label]", "Enter")
    expect(page.locator(".tl-seg[data-label=stretching]")).to_have_count(1)
    expect(state).to_have_text("saved")
    shot(page, "labelling")
    page.keyboard.press("Delete")
    expect(page.locator(".tl-seg[data-label=stretching]")).to_have_count(0)
    expect(state).to_have_text("saved")

    expected = [{"track": 0, "label": "waving", "start": 10, "end": 31},
                {"track": 1, "label": "clapping", "start": 20, "end": 29}]
    with api(srv) as http:
        assert http.get(f"/api/clips/{clip_id}/labels").json()["segments"] == expected
    page.reload()
    page.locator(".tl-seg").first.wait_for()
    titles = page.locator(".tl-seg").evaluate_all("els => els.map(e => e.title).sort()")
    assert titles == ["clapping: frames 20–28", "waving: frames 10–30"]
    expect(page.locator(".seg-list tbody tr")).to_have_count(2)

    # a save that fails (wrong token) says so; the change survives a reload in this browser and is
    # saved as soon as the server takes it
    page.fill("#token", "wrong-token")
    page.dispatch_event("#token", "change")
    page.locator(".tl-seg[data-label=clapping]").click()
    page.keyboard.press("6")                      # clapping -> neutral
    expect(state).to_contain_text("error")
    expect(page.locator(".page-label .msg.error")).to_contain_text("401")
    page.fill("#token", srv.token)                 # fixing the token and retrying saves it
    page.dispatch_event("#token", "change")
    page.get_by_role("button", name="Retry").click()
    expect(state).to_have_text("saved")
    with api(srv) as http:
        assert [s["label"] for s in http.get(f"/api/clips/{clip_id}/labels").json()["segments"]] == ["waving", "neutral"]
    page.fill("#token", "wrong-token")
    page.dispatch_event("#token", "change")
    page.locator(".tl-seg[data-label=neutral]").click()
    page.keyboard.press("4")                      # neutral -> jumping, not saved
    expect(state).to_contain_text("error")
    page.reload()                                 # (the page fixture puts the right token back)
    expect(page.locator(".tl-seg[data-label=jumping]")).to_have_count(1)   # restored from the draft
    expect(page.locator(".page-label .msg.info")).to_contain_text("Restored")
    expect(state).to_have_text("saved")
    with api(srv) as http:
        assert [s["label"] for s in http.get(f"/api/clips/{clip_id}/labels").json()["segments"]] == ["waving", "jumping"]

    # the labelled clip goes into a dataset through the dataset builder
    page.goto_hash("training")
    page.fill(".page-training input[placeholder='dataset name']", "labelled fixture")
    # the builder ticks labelled clips of the live pose model's joints by default (the other clip has no labels)
    expect(page.locator("input[aria-label='include pose2sim_multiperson']")).not_to_be_checked()
    expect(page.locator("input[aria-label='include pose2sim_multiperson']")).to_be_hidden()   # "labelled" filter
    expect(page.locator("input[aria-label='include sports2d_4x3']")).to_be_checked()
    page.get_by_role("button", name="Create dataset").click()
    expect(page.locator("select[name=dataset] option:checked")).to_have_text("labelled fixture")
    with api(srv) as http:
        ds = [d for d in http.get("/api/datasets").json() if d["name"] == "labelled fixture"]
        assert ds and ds[0]["clips"] == [{"clip_id": clip_id, "split": "train"}]


def _synthetic_folder(server) -> Path:
    from gesturelets.skeletons.sequence_file import write_skeleton_file
    from gesturelets.recognition.synthetic import generate_clips
    folder = server.import_dir / "synthetic"
    folder.mkdir(parents=True, exist_ok=True)
    labels = ["bowing", "clapping", "drinking", "jumping", "waving", "neutral"]
    for i, seq in enumerate(generate_clips(6, seed=3, labels=labels)):
        write_skeleton_file(seq, folder / f"clip{i:03d}.json")
    return folder


def _train(page, name: str, variant: str) -> str:
    from playwright.sync_api import expect
    page.fill("input[name=model_name]", name)
    page.select_option("select[name=variant]", variant)
    page.fill("input[name=codebook_size]", "48")   # small data: a small codebook keeps it seconds
    page.get_by_role("button", name="Start training").click()
    result = page.locator(".training-result")
    expect(result).to_contain_text(f"“{name}” trained", timeout=180_000)
    expect(result).to_contain_text("labels:")
    return result.inner_text()


def test_import_train_evaluate_compare_and_manage_models(page):
    from playwright.sync_api import expect
    srv = page.server
    folder = _synthetic_folder(srv)
    page.goto_hash("training")
    # the form starts at the server's defaults (the estimator's: what gesturelets train uses)
    from gesturelets.recognition.estimator import BagOfGesturelets
    est = BagOfGesturelets().get_params()
    expect(page.locator("[data-testid=defaults-hint]")).to_contain_text("measured")
    for k in ("alpha", "beta", "gamma", "codebook_size", "neighbours", "weight_factor", "arm_weight", "part_histograms",
              "posture_words", "max_false_rate"):
        assert float(page.input_value(f"input[name={k}]")) == float(est[k]), k
    assert page.input_value("select[name=normalisation]") == "rms" and not page.is_checked("input[name=use_angles]")
    page.fill("input[name=import_path]", str(folder))
    page.select_option("select[aria-label='import split']", "random")
    page.get_by_role("button", name="Import", exact=True).click()
    expect(page.locator(".page-training")).to_contain_text("imported 36 clips", timeout=120_000)
    expect(page.locator("select[name=dataset] option:checked")).to_have_text("synthetic")
    # start one at the default K and cancel it while it runs
    page.fill("input[name=model_name]", "cancelled model")
    page.get_by_role("button", name="Start training").click()
    page.locator(".job-box").get_by_role("button", name="Cancel").click()
    expect(page.locator(".job-box")).to_contain_text("Training was cancelled", timeout=60_000)
    expect(page.get_by_role("button", name="Start training")).to_be_enabled()
    # the paper's values are a button away, and every one of them reaches the model
    page.get_by_role("button", name="Paper defaults").click()
    assert page.input_value("input[name=alpha]") == "0.8" and page.input_value("input[name=codebook_size]") == "2000"
    assert page.input_value("select[name=normalisation]") == "paper" and page.is_checked("input[name=use_angles]")
    _train(page, "neutral model", "neutral")
    with api(srv) as http:  # every form field reaches the model, the two detector fields included
        trained = next(m for m in http.get("/api/models").json() if m["name"] == "neutral model")
        params = http.get(f"/api/models/{trained['id']}").json()["params"]
    assert params["arm_weight"] == 0 and params["max_false_rate"] == 0.02 and params["codebook_size"] == 48
    assert params["part_histograms"] == 0 and params["posture_words"] == 0 and params["alpha"] == 0.8
    assert params["normalisation"] == "paper" and params["use_angles"] is True
    # the jobs table follows the job the panel follows: both say it succeeded, at 100 %
    row = page.locator("tr[data-job]").first
    expect(row).to_contain_text("succeeded")
    expect(row).to_contain_text("100 %")
    expect(page.locator("[data-testid=job-progress]")).to_contain_text("100 %")
    page.get_by_role("button", name="Measured defaults").click()
    assert float(page.input_value("input[name=alpha]")) == float(est["alpha"])
    shot(page, "training")
    _train(page, "vanilla model", "vanilla")

    page.goto_hash("evaluation")
    for model in ("neutral model", "vanilla model"):
        select_by_text(page, "select[name=model]", model)
        select_by_text(page, "select[name=dataset]", "synthetic")
        page.fill("input[name=repeats]", "2")
        if model == "vanilla model":  # the third protocol too: each test clip as recorded
            page.check("input[name=continuous]")
        page.get_by_role("button", name="Run evaluation").click()
        page.locator(".eval-view .eval-result").wait_for(timeout=240_000)
        expect(page.locator(".page-evaluation tr[data-evaluation] .badge.state-succeeded")).to_have_count(
            2 if model == "neutral model" else 5, timeout=240_000)
    # the streams result of the last model: Annex 1 table, pies with data, latency
    streams_row = page.locator("tr[data-evaluation]", has_text="vanilla model").filter(has_text="streams").first
    streams_row.click()
    with api(srv) as http:
        ev = http.get(f"/api/evaluations/{streams_row.get_attribute('data-evaluation')}").json()
    classes = sorted(ev["result"]["per_class"])
    assert len(classes) >= 2, ev["result"]
    view = page.locator(".eval-view")
    expect(view).to_contain_text(ev["id"])  # the clicked evaluation is the one shown, not the last run
    expect(view.locator("table.annex tr[data-label]")).to_have_count(len(classes))
    pies = view.locator("[data-testid=pies] .pie-card")
    expect(pies).to_have_count(len(classes))
    assert sorted(pies.evaluate_all("cs => cs.map(c => c.dataset.label)")) == classes
    values = view.locator("[data-testid=pies] canvas").evaluate_all(
        "cs => cs.map(c => [c.width > 0 && c.height > 0, JSON.parse(c.dataset.values)])")
    assert len(values) == 2 * len(classes) and all(ok for ok, _ in values)
    tpr_shown = view.locator(f"table.annex tr[data-label='{classes[0]}'] td").nth(1).inner_text()
    assert tpr_shown == f"{ev['result']['per_class'][classes[0]]['tpr'] * 100:.1f}"
    # the event view beside it: gestures that got an event, of all, per class
    expect(view.locator("[data-testid=events] tr[data-event-label]")).to_have_count(len(classes))
    e0 = ev["result"]["events"][classes[0]]
    expect(view.locator(f"[data-testid=events] tr[data-event-label='{classes[0]}'] td").nth(1)).to_have_text(
        f"{e0['correct']} / {e0['correct'] + e0['missed']}")
    # how sure: the 95 % interval of each class's tpr, as the API gives it
    expect(view.locator("[data-testid=intervals] tr[data-interval-label]")).to_have_count(len(classes))
    lo, hi = ev["result"]["intervals"]["per_class"][classes[0]]["tpr"]
    expect(view.locator(f"[data-testid=intervals] tr[data-interval-label='{classes[0]}'] td").nth(1)).to_have_text(
        f"{lo * 100:.1f} – {hi * 100:.1f}")
    assert all(abs(sum(v) - 1) < 0.02 for _, v in values), values      # each group splits its time
    drawn = view.locator("[data-testid=pies] canvas").first.evaluate(
        "c => { const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;"
        " let n = 0; for (let i = 3; i < d.length; i += 4) if (d[i] > 0) n++; return n; }")
    assert drawn > 500, "the pie chart drew nothing"
    expect(view).to_contain_text("Observational latency")
    shot(page, "evaluation-streams", full_page=True)
    cont_row = page.locator("tr[data-evaluation]", has_text="vanilla model").filter(has_text="continuous").first
    cont_row.click()
    with api(srv) as http:
        cont = http.get(f"/api/evaluations/{cont_row.get_attribute('data-evaluation')}").json()["result"]
    assert cont["protocol"] == "continuous" and cont["tracks"] >= 1
    expect(view).to_contain_text(cont_row.get_attribute("data-evaluation"))
    expect(view.locator("table.annex tr[data-label]")).to_have_count(len(cont["per_class"]))
    # the recognition result: accuracy and the confusion heat-map
    page.locator("tr[data-evaluation]", has_text="neutral model").filter(has_text="recognition").first.click()
    expect(view).to_contain_text("accuracy")
    rec_row = page.locator("tr[data-evaluation]", has_text="neutral model").filter(has_text="recognition").first
    with api(srv) as http:
        rec = http.get(f"/api/evaluations/{rec_row.get_attribute('data-evaluation')}").json()["result"]
    n = len(rec["confusion"]["labels"])
    expect(view.locator("[data-testid=confusion] td")).to_have_count(n * n)
    expect(view.locator(".kpi", has_text="accuracy")).to_contain_text(f"{rec['accuracy'] * 100:.1f}")
    shot(page, "evaluation-recognition", full_page=True)
    # two models side by side
    for model in ("neutral model", "vanilla model"):
        page.locator("tr[data-evaluation]", has_text=model).filter(has_text="streams").first.locator("input[type=checkbox]").check()
    page.get_by_role("button", name="Compare the two ticked").click()
    cols = page.locator(".compare .compare-col")
    expect(cols).to_have_count(2)
    expect(cols.nth(0).locator("table.annex")).to_have_count(1)
    expect(cols.nth(1).locator("[data-testid=pies] canvas")).not_to_have_count(0)
    # every class name under the bars (Chart.js would skip every other one when they do not fit flat)
    shown = page.locator("canvas[aria-label='compare tpr']").evaluate(
        "c => [Chart.getChart(c).scales.x.ticks.length, JSON.parse(c.dataset.classes).length]")
    assert shown[0] == shown[1] >= 2, shown
    shot(page, "evaluation-compare", full_page=True)

    # models: activate, export, import the export, delete the import
    page.goto_hash("models")
    row = page.locator("tr[data-model]", has_text="neutral model")
    row.get_by_role("button", name="Activate").click()
    expect(row.get_by_role("button", name="Active")).to_be_disabled()
    with api(srv) as http:
        assert http.get("/api/info").json()["active_model_name"] == "neutral model"
    with page.expect_download() as dl:
        row.get_by_role("button", name="Export").click()
    archive = Path(dl.value.path())
    assert archive.stat().st_size > 1000
    expect(page.locator("tr[data-model]", has_text="cancelled model")).to_have_count(0)
    before = page.locator("tr[data-model]").count()
    page.set_input_files(".page-models input[type=file]", files=[{"name": "exported.zip", "mimeType": "application/zip", "buffer": archive.read_bytes()}])
    expect(page.locator("tr[data-model]")).to_have_count(before + 1)
    shot(page, "models")
    imported = page.locator("tr[data-model]").filter(has_text="imported").first
    page.once("dialog", lambda d: d.accept())
    imported.get_by_role("button", name="Delete").click()
    expect(page.locator("tr[data-model]")).to_have_count(before)


def test_live_skeletons_from_a_server_side_file_source(page):
    from playwright.sync_api import expect
    page.goto_hash("live")
    page.get_by_role("tab", name="Server source").click()
    page.get_by_role("button", name="+ Source").click()
    page.fill(".add-source input[placeholder='/path/to/video.mp4']", str(SOURCE_CLIP))
    page.fill(".add-source input[placeholder^='name']", "fixture loop")
    page.get_by_role("button", name="Add and watch").click()
    # people with track ids arrive and are drawn over the picture
    page.wait_for_function("() => /[1-9]\\d* (person|people)/.test(document.querySelector('.page-live').innerText)", timeout=60_000)
    expect(page.locator("[data-counter=fps]")).not_to_have_text("–", timeout=10_000)
    canvas = page.locator("[data-testid=live-canvas]")
    expect(canvas).to_have_attribute("data-picture", "1", timeout=10_000)   # the source's frames (?preview=1)
    # pixels in the colour of a drawn track: the skeleton is on the canvas, over the picture
    skeleton_pixels = canvas.evaluate("""async c => {
        const { trackColour } = await import('/js/ui.js');
        const ids = c.dataset.tracks.split(',').filter(Boolean);
        const hex = trackColour(Number(ids[0]));
        const rgb = [1, 3, 5].map(i => parseInt(hex.slice(i, i + 2), 16));
        const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
        let n = 0;
        for (let i = 0; i < d.length; i += 4)
            if (Math.abs(d[i] - rgb[0]) + Math.abs(d[i+1] - rgb[1]) + Math.abs(d[i+2] - rgb[2]) < 30) n++;
        return n; }""")
    assert skeleton_pixels > 50, "no skeleton was drawn on the live canvas"
    shot(page, "live")


def test_the_token_prompt_says_missing_then_wrong_and_goes_once_right(browser, server):
    """A tab without the token: the prompt says the server needs one, then that the one given is wrong,
    and goes away (the page loads) with the right one, which is kept in this tab only and never sent in
    a URL; the clip's video plays through a signed link."""
    from playwright.sync_api import expect
    with api(server) as http:
        r = http.post("/api/clips", files={"file": (CLIP.name, CLIP.read_bytes(), "video/mp4")})
        clip_id = r.json()["clip"]["id"]
    ctx = browser.new_context(viewport=VIEWPORT)
    pg = ctx.new_page()
    errors: list[str] = []
    urls: list[str] = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    pg.on("console", lambda m: errors.append(f"CSP: {m.text}") if "Content Security Policy" in m.text else None)
    pg.on("request", lambda req: urls.append(req.url))
    pg.on("websocket", lambda ws: urls.append(ws.url))
    try:
        pg.goto(f"{server.base_url}/#/clips")
        prompt = pg.locator("#token-prompt")
        expect(prompt).to_be_visible()
        expect(prompt).to_contain_text("This server needs its API token")
        expect(pg.locator("#server-status")).to_contain_text("API token needed")
        shot(pg, "token-missing")
        pg.fill("#token-prompt-input", "not-the-right-token")
        pg.click("#token-prompt button")
        expect(prompt).to_contain_text("The API token is wrong")
        expect(pg.locator("#server-status")).to_contain_text("wrong API token")
        shot(pg, "token-wrong")
        pg.fill("#token-prompt-input", server.token)
        pg.click("#token-prompt button")
        expect(prompt).to_be_hidden()
        expect(pg.locator("#server-status")).to_contain_text("gesturelets")
        wait_ready_clip(pg, CLIP.stem).click()
        video = pg.locator(".player video").first
        expect(video).to_have_attribute("src", re.compile(r"/video\?exp=\d+&sig="))
        pg.wait_for_function("() => { const v = document.querySelector('.player video'); return v && v.readyState >= 2; }",
                             timeout=60_000)
        shot(pg, "token-right")
        assert pg.evaluate("sessionStorage.getItem('gesturelets.token')") == server.token
        assert pg.evaluate("localStorage.getItem('gesturelets.token')") is None
        assert not [u for u in urls if server.token in u or "token=" in u], urls
    finally:
        ctx.close()
    assert not errors, errors


@pytest.fixture(scope="module")
def webcam_browser(playwright):
    """Chromium with its built-in fake camera (a synthetic test pattern) standing in for a webcam."""
    b = playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS + [
        "--use-fake-device-for-media-stream", "--use-fake-ui-for-media-stream"])
    yield b
    b.close()


def test_browser_webcam_streams_through_ws_stream(webcam_browser, server):
    """The browser's own camera goes through /ws/stream: frames out, results back, counters move."""
    from playwright.sync_api import expect
    ctx = webcam_browser.new_context(viewport=VIEWPORT, permissions=["camera"])
    ctx.add_init_script(f"sessionStorage.setItem('gesturelets.token', {json.dumps(server.token)})")
    pg = ctx.new_page()
    errors: list[str] = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    try:
        pg.goto(f"{server.base_url}/#/live")
        pg.get_by_role("tab", name="Webcam").click()
        pg.select_option("select[aria-label='frames per second sent']", "10")
        pg.get_by_role("button", name="Start webcam").click()
        expect(pg.locator(".live-banner")).to_have_text("Connected", timeout=15_000)
        expect(pg.locator("[data-counter=fps]")).not_to_have_text("–", timeout=30_000)
        expect(pg.locator("[data-counter=latency]")).not_to_have_text("–")
        expect(pg.locator(".page-live")).to_contain_text("ready")
        latency = float(pg.inner_text("[data-counter=latency]"))
        assert 0 < latency < 5000
        shot(pg, "live-webcam")
    finally:
        ctx.close()
    assert not errors, errors


def test_lost_stream_reconnects_by_itself_and_says_so(webcam_browser, tmp_path, monkeypatch):
    """The server goes away mid-stream and comes back on the same port: the page says the connection
    was lost, retries with backoff, says it reconnected, and results flow again."""
    from playwright.sync_api import expect

    import service_fixtures
    srv = service_fixtures.start_server(tmp_path / "data")
    ctx = webcam_browser.new_context(viewport=VIEWPORT, permissions=["camera"])
    ctx.add_init_script(f"sessionStorage.setItem('gesturelets.token', {json.dumps(srv.token)})")
    pg = ctx.new_page()
    again = None
    try:
        pg.goto(f"{srv.base_url}/#/live")
        pg.get_by_role("tab", name="Webcam").click()
        pg.select_option("select[aria-label='frames per second sent']", "5")
        pg.get_by_role("button", name="Start webcam").click()
        expect(pg.locator("[data-counter=fps]")).not_to_have_text("–", timeout=30_000)
        srv.stop()
        banner = pg.locator(".live-banner")
        expect(banner).to_contain_text("Connection lost", timeout=10_000)
        expect(banner).to_contain_text("Reconnecting in")
        shot(pg, "live-reconnecting")
        monkeypatch.setattr(service_fixtures, "free_port", lambda: srv.port)
        again = service_fixtures.start_server(srv.data_dir)
        expect(banner).to_have_text("Reconnected", timeout=30_000)
        frames_before = int(pg.locator(".page-live").inner_text().rsplit("frame ", 1)[1].split()[0])
        pg.wait_for_function(
            f"() => Number(document.querySelector('.page-live').innerText.split('frame ').pop()) !== {frames_before}",
            timeout=15_000)
    finally:
        ctx.close()
        if again:
            again.stop()
        srv.stop()


def test_labelling_marks_a_clip_fully_labelled(page):
    """The labelling page's 'fully labelled' checkbox: saved to the clip at once, there after a
    reload, unticked again; a change the server refuses (the clip was deleted meanwhile) puts the
    tick back and says why."""
    from playwright.sync_api import expect
    from gesturelets.recognition.synthetic import generate_clips
    from gesturelets.skeletons.sequence_file import sequence_to_dict

    srv = page.server
    seq = generate_clips(1, seed=9, labels=["waving"])[0]

    def wait_for(http, cid, value):
        for _ in range(100):
            if http.get(f"/api/clips/{cid}").json()["fully_labelled"] is value:
                return True
            time.sleep(0.1)
        return False

    with api(srv) as http:
        r = http.post("/api/clips", files={"file": ("fully.json", json.dumps(sequence_to_dict(seq)).encode(),
                                                    "application/json")})
        assert r.status_code == 202, r.text
        cid = r.json()["clip"]["id"]
        for _ in range(300):
            if http.get(f"/api/clips/{cid}").json()["state"] == "ready":
                break
            time.sleep(0.2)
    page.goto_hash(f"label/{cid}")
    box = page.get_by_label("fully labelled")
    expect(box).not_to_be_checked()
    box.check()
    with api(srv) as http:
        assert wait_for(http, cid, True)
        assert http.get(f"/api/clips/{cid}/fully-labelled").json() == {"fully_labelled": True}
    page.reload()
    expect(page.get_by_label("fully labelled")).to_be_checked()
    shot(page, "labelling-fully-labelled")
    page.get_by_label("fully labelled").uncheck()
    with api(srv) as http:
        assert wait_for(http, cid, False)
        assert http.delete(f"/api/clips/{cid}").status_code == 204
    page.get_by_label("fully labelled").click()
    expect(page.locator(".page-label .msg.error")).to_contain_text("no clip with id")
    expect(page.get_by_label("fully labelled")).not_to_be_checked()     # refused: the tick is gone again
def test_api_docs_render_with_no_network(page):
    """/docs (Swagger UI) and /redoc render from the package's own files: every request that would
    leave this server is refused, and the pages still show the API's operations."""
    from playwright.sync_api import expect
    srv = page.server
    outside: list[str] = []

    def only_here(route):
        if route.request.url.startswith(srv.base_url):
            route.continue_()
        else:
            outside.append(route.request.url)
            route.abort()
    page.context.route("**/*", only_here)
    page.goto(f"{srv.base_url}/docs")
    expect(page.locator(".swagger-ui .opblock-summary-path", has_text="/api/clips").first).to_be_visible(timeout=30_000)
    expect(page.locator(".swagger-ui .title")).to_contain_text("gesturelets")
    shot(page, "api-docs")
    page.goto(f"{srv.base_url}/redoc")
    expect(page.locator("h1", has_text="gesturelets")).to_be_visible(timeout=30_000)
    expect(page.locator("redoc")).to_contain_text("/api/clips")
    shot(page, "api-redoc")
    # ReDoc's "powered by" logo is the one thing its bundle fetches from outside; the dashboard's
    # Content-Security-Policy blocks it (Chromium says so on the console) and ReDoc hides the image
    logo = "https://cdn.redoc.ly/redoc/logo-mini.svg"
    page.errors[:] = [e for e in page.errors if not (e.startswith("CSP: ") and f"'{logo}'" in e)]
    outside[:] = [u for u in outside if u != logo]
    assert not outside, outside


def test_an_avi_upload_plays_under_its_skeletons(page, tmp_path):
    """An MPEG-4 AVI, which Chromium cannot play, shows its picture (the copy made at upload) under the
    skeletons, on the Clips page and the Labelling page."""
    from playwright.sync_api import expect
    from service_fixtures import wait_job
    avi = make_avi(CLIP, tmp_path / "old-camera.avi")
    with api(page.server) as http:
        r = http.post("/api/clips", files={"file": (avi.name, avi.read_bytes(), "video/x-msvideo")})
        assert wait_job(http, r.json()["job"]["id"], timeout=180)["state"] == "succeeded"
        clip_id = r.json()["clip"]["id"]
    for route in (f"clips/{clip_id}", f"label/{clip_id}"):
        page.goto_hash(route)
        page.wait_for_function("() => { const v = document.querySelector('.player video');"
                               " return v && v.readyState >= 2 && v.videoWidth === 640; }", timeout=60_000)
        expect(page.locator(".player .player-note")).to_be_hidden()
        # the picture is there: the video's pixels are not all one colour
        spread = page.locator(".player video").evaluate("""v => { const c = document.createElement('canvas');
            c.width = 64; c.height = 48; const g = c.getContext('2d'); g.drawImage(v, 0, 0, 64, 48);
            const d = g.getImageData(0, 0, 64, 48).data; let lo = 255, hi = 0;
            for (let i = 0; i < d.length; i += 4) { lo = Math.min(lo, d[i]); hi = Math.max(hi, d[i]); }
            return hi - lo; }""")
        assert spread > 40, f"the AVI clip's video shows no picture on {route}"
    shot(page, "label-avi")


def _upload_synthetic(srv, name: str, labels=("waving", "clapping", "neutral"), per_class: int = 1, seed: int = 5,
                      joint_set: str = "coco17", names: dict | None = None) -> list[dict]:
    """Synthetic skeleton clips uploaded over the API (ready, labelled), named name-0, name-1, ..."""
    from gesturelets.recognition.synthetic import generate_clips
    from gesturelets.skeletons.sequence_file import Segment, sequence_to_dict
    from service_fixtures import wait_job
    out = []
    with api(srv) as http:
        for i, seq in enumerate(generate_clips(per_class, seed=seed, labels=list(labels), joint_set=joint_set)):
            if names:
                seq.segments = [Segment(g.track, names.get(g.label, g.label), g.start, g.end) for g in seq.segments]
            r = http.post("/api/clips", files={"file": (f"{name}-{i}.json", json.dumps(sequence_to_dict(seq)).encode())})
            assert wait_job(http, r.json()["job"]["id"])["state"] == "succeeded"
            out.append(http.get(f"/api/clips/{r.json()['clip']['id']}").json())
    return out


def test_labelling_undo_redo_own_labels_kept_and_a_searchable_picker(page):
    from playwright.sync_api import expect
    srv = page.server
    clips = _upload_synthetic(srv, "picker", seed=7)
    clip = clips[0]
    page.goto_hash("label")
    # the chooser is one search field, not a page of buttons
    page.fill(".picker-input", "picker-2")
    expect(page.locator(".picker-item")).to_have_count(1)
    page.keyboard.press("Enter")
    expect(page).to_have_url(f"{srv.base_url}/#/label/{clips[2]['id']}")
    page.goto_hash(f"label/{clip['id']}")
    page.locator(".tl-seg").first.wait_for()
    before = page.locator(".tl-seg").count()
    state = page.locator("[data-testid=save-state]")
    # an own label becomes a button with hotkey 7, and stays one after a reload
    page.locator(".tl-seg").first.click()
    page.fill("input[aria-label=label]", "pointing")
    page.press("input[aria-label=label]", "Enter")
    expect(page.locator(".tl-seg[data-label=pointing]")).to_have_count(1)
    expect(state).to_have_text("saved")
    page.keyboard.press("Delete")
    expect(page.locator(".tl-seg")).to_have_count(before - 1)
    expect(state).to_have_text("saved")
    # undo the delete, undo the relabelling, redo it: the server follows each step
    page.keyboard.press("Control+z")
    expect(page.locator(".tl-seg")).to_have_count(before)
    expect(page.locator(".tl-seg[data-label=pointing]")).to_have_count(1)
    page.get_by_role("button", name="↶ Undo").click()
    expect(page.locator(".tl-seg[data-label=pointing]")).to_have_count(0)
    page.keyboard.press("Control+Shift+z")
    expect(page.locator(".tl-seg[data-label=pointing]")).to_have_count(1)
    expect(state).to_have_text("saved")
    with api(srv) as http:
        assert "pointing" in [s["label"] for s in http.get(f"/api/clips/{clip['id']}/labels").json()["segments"]]
    page.goto_hash(f"label/{clips[1]['id']}")
    page.locator(".tl-seg").first.wait_for()
    button = page.locator(".label-btn[data-label=pointing]")
    expect(button).to_contain_text("7")
    page.locator(".tl-seg").first.click()
    page.keyboard.press("7")
    expect(page.locator(".tl-seg[data-label=pointing]")).to_have_count(1)
    # one frame numbering: the table's first and last frame are the timeline's
    seg = page.locator(".tl-seg[data-label=pointing]")
    first, last = seg.get_attribute("title").split("frames ")[1].split("–")
    row = page.locator(".seg-list tbody tr.selected td")
    assert [row.nth(2).inner_text(), row.nth(3).inner_text()] == [first, last]
    shot(page, "labelling-own-label")


def test_evaluation_warns_for_unknown_labels_refuses_none_shared_and_links_to_its_result(page):
    from playwright.sync_api import expect
    from service_fixtures import wait_job
    srv = page.server
    some = _upload_synthetic(srv, "msr-ish", per_class=2, seed=8, names={"clapping": "hand clap"})
    none = _upload_synthetic(srv, "msr-only", labels=("waving", "clapping"), per_class=1, seed=9,
                             names={"waving": "high arm wave", "clapping": "hand clap"})
    with api(srv) as http:
        default = next(m for m in http.get("/api/models").json() if m["origin"] == "default" and m["name"] == "synthetic")
        ds_some = http.post("/api/datasets", json={"name": "some shared", "clips": [{"clip_id": c["id"], "split": "test"} for c in some]}).json()
        http.post("/api/datasets", json={"name": "none shared", "clips": [{"clip_id": c["id"], "split": "test"} for c in none]})
        r = http.post("/api/evaluations", json={"model_id": default["id"], "dataset_id": ds_some["id"], "protocol": "recognition"})
        job = wait_job(http, r.json()["id"], timeout=120)
        ev_id = job["result"]["evaluation_id"]
    # a link to the result opens it, with its warnings above the numbers
    page.goto_hash(f"evaluation/{ev_id}")
    view = page.locator(".eval-view")
    expect(view).to_contain_text(ev_id)
    warn = view.locator("[data-testid=eval-warnings]")
    expect(warn).to_contain_text("hand clap (2)")
    expect(warn).to_contain_text("Scored on waving only")
    shot(page, "evaluation-warnings", full_page=True)
    # a dataset that shares no gesture with the model is refused, and says why
    select_by_text(page, "select[name=model]", "synthetic")
    select_by_text(page, "select[name=dataset]", "none shared")
    page.get_by_role("button", name="Run evaluation").click()
    expect(page.locator(".page-evaluation .msg.error").first).to_contain_text("shares no gesture with the model")


def test_models_show_joints_and_training_data_and_refuse_one_the_camera_cannot_feed(page):
    from playwright.sync_api import expect
    from service_fixtures import wait_job
    srv = page.server
    clips = _upload_synthetic(srv, "op18", per_class=3, seed=10, joint_set="openpose18")
    with api(srv) as http:
        ds = http.post("/api/datasets", json={"name": "openpose joints", "clips": [{"clip_id": c["id"], "split": "train"} for c in clips]}).json()
        r = http.post("/api/training", json={"dataset_id": ds["id"], "name": "openpose model", "codebook_size": 40, "part_histograms": 0})
        assert wait_job(http, r.json()["id"], timeout=180)["state"] == "succeeded"
    page.goto_hash("models")
    row = page.locator("tr[data-model]", has_text="openpose model")
    expect(row).to_contain_text("openpose18")
    expect(row).to_contain_text("not live")
    expect(row.locator("[data-testid=trained-on]")).to_contain_text("9 clips, 9 examples")
    synthetic = page.locator("tr[data-model]", has_text="synthetic")   # the shipped synthetic model: COCO joints
    expect(synthetic).to_contain_text("coco17")
    row.get_by_role("button", name="Activate").click()
    expect(row.locator(".msg.error")).to_contain_text("cannot run on the camera")
    expect(row.get_by_role("button", name="Activate anyway")).to_be_visible()
    row.click()
    expect(page.locator("[data-testid=live-problem]")).to_contain_text("lack neck")
    synthetic.click()   # no live problem, no warnings: nothing says "null"
    expect(page.locator(".model-detail h2")).to_have_text("synthetic")
    from gesturelets.recognition.model_io import shipped_models
    if "research" in shipped_models():   # the research model says under which terms it may be used
        page.locator("tr[data-model]", has_text="research").click()
        expect(page.locator("[data-testid=model-terms]")).to_contain_text("research use only")
        expect(page.locator("tr[data-model]", has_text="research")).not_to_contain_text("? clips")
        synthetic.click()
    assert page.locator(".model-detail").evaluate(
        "d => [...d.childNodes].filter(n => n.nodeType === 3 && n.textContent.trim() === 'null').length") == 0
    row.click()
    shot(page, "models-not-live")
    with api(srv) as http:
        assert http.get("/api/info").json()["active_model_name"] != "openpose model"


def test_training_says_what_a_tiny_training_set_lacks(page):
    from playwright.sync_api import expect
    srv = page.server
    clips = _upload_synthetic(srv, "tiny", labels=("waving", "clapping"), per_class=1, seed=11)
    with api(srv) as http:
        http.post("/api/datasets", json={"name": "tiny set", "clips": [{"clip_id": c["id"], "split": "train"} for c in clips]})
    page.goto_hash("training")
    select_by_text(page, "select[name=dataset]", "tiny set")
    page.fill("input[name=model_name]", "tiny model")
    page.fill("input[name=codebook_size]", "300")
    page.fill("input[name=part_histograms]", "0")
    page.get_by_role("button", name="Start training").click()
    warnings = page.locator("[data-testid=training-warnings]")
    expect(warnings).to_contain_text("few training examples: clapping (1), waving (1)", timeout=180_000)
    expect(warnings).to_contain_text("not the 300 asked")
    expect(warnings).to_contain_text("without 'neutral' examples")
    shot(page, "training-warnings")


def test_live_source_stops_and_starts_with_its_gesture_settings(page):
    from playwright.sync_api import expect
    srv = page.server
    page.goto_hash("live")
    page.get_by_role("tab", name="Server source").click()
    page.get_by_role("button", name="+ Source").click()
    form = page.locator(".add-source")
    form.locator("input[placeholder='/path/to/video.mp4']").fill(str(SOURCE_CLIP))
    form.locator("input[placeholder^='name']").fill("settings loop")
    form.locator("input[aria-label='gesture bowing']").uncheck()
    form.locator("input[aria-label='source minimum probability']").fill("0.3")
    form.locator("input[aria-label='source refractory seconds']").fill("4")
    form.get_by_role("button", name="Add and watch").click()
    expect(page.locator("[data-counter=fps]")).not_to_have_text("–", timeout=60_000)
    with api(srv) as http:
        src = next(s for s in http.get("/api/sources").json() if s["name"] == "settings loop")
    assert src["refractory_s"] == 4 and src["min_probability"] == 0.3 and "bowing" not in src["gestures"]
    assert "waving" in src["gestures"]
    run = page.locator("[data-testid=source-run]")
    expect(run).to_have_text("■ Stop source")
    run.click()
    expect(run).to_have_text("▶ Start source", timeout=10_000)
    expect(page.locator(".live-banner")).to_contain_text("The source is stopped")
    with api(srv) as http:
        frames = http.get(f"/api/sources/{src['id']}").json()["frames"]
        page.wait_for_timeout(1000)
        info = http.get(f"/api/sources/{src['id']}").json()
        assert info["state"] == "stopped" and info["frames"] == frames
    shot(page, "live-source-stopped")
    run.click()
    expect(run).to_have_text("■ Stop source", timeout=10_000)
    with api(srv) as http:
        page.wait_for_timeout(1500)
        assert http.get(f"/api/sources/{src['id']}").json()["frames"] > frames
        http.delete(f"/api/sources/{src['id']}")


def test_dataset_builder_filters_ticks_in_bulk_and_adds_keeping_the_split(page):
    from playwright.sync_api import expect
    srv = page.server
    first = _upload_synthetic(srv, "bulk-a", labels=("waving", "neutral"), per_class=2, seed=12)
    more = _upload_synthetic(srv, "bulk-b", labels=("waving", "neutral"), per_class=2, seed=13)
    with api(srv) as http:
        ds = http.post("/api/datasets", json={"name": "bulk set", "clips": [
            {"clip_id": first[0]["id"], "split": "test"}, {"clip_id": first[1]["id"], "split": "train"}]}).json()
    page.goto_hash("training")
    select_by_text(page, "select[name=dataset]", "bulk set")
    expect(page.locator("[data-testid=builder-count]")).to_contain_text(" shown of ")   # the clips are listed
    page.get_by_role("button", name="Untick shown").click()
    expect(page.locator("[data-testid=builder-count]")).to_contain_text("· 0 ticked")
    page.fill("input[aria-label='filter clips']", "bulk-b")
    expect(page.locator("[data-testid=builder-count]")).to_contain_text("4 shown")
    expect(page.locator("tr[data-clip-id]:visible", has_text="bulk-a")).to_have_count(0)
    page.get_by_role("button", name="Tick shown", exact=True).click()
    expect(page.locator("[data-testid=builder-count]")).to_contain_text("4 ticked")
    page.fill("input[aria-label='filter clips']", "bulk-a-0")   # a clip the dataset has already, ticked too
    page.get_by_role("button", name="Tick shown", exact=True).click()
    page.get_by_role("button", name="Add to selected dataset").click()
    with api(srv) as http:
        clips = {c["clip_id"]: c["split"] for c in http.get(f"/api/datasets/{ds['id']}").json()["clips"]}
    assert clips[first[0]["id"]] == "test" and clips[first[1]["id"]] == "train"   # kept as they were
    assert {c["id"] for c in more} <= set(clips) and len(clips) == 6
    shot(page, "dataset-builder")
