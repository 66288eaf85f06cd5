"""The dashboard in Debian's Firefox ESR, headless, driven over Marionette (Firefox's own remote
protocol, through the `marionette-driver` client) against the real service on 127.0.0.1: every page
renders, and a real clip plays with its skeletons drawn over the video on the Labelling page.

The Chromium tests (test_dashboard_browser.py) drive the full flows; this one guards against
Chromium-only code. Screenshots land in out/screens/firefox/.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import time
from pathlib import Path

import pytest

from conftest import FIXTURES, make_avi
from service_fixtures import free_port

pytestmark = pytest.mark.browser

REPO = Path(__file__).resolve().parents[1]
SCREENS = Path(os.environ.get("GESTURE_SCREENSHOTS", REPO / "out" / "screens")) / "firefox"
FIREFOX = os.environ.get("GESTURE_FIREFOX") or shutil.which("firefox-esr") or shutil.which("firefox")
# Keep a closed-network machine quiet: no updates, telemetry, safe-browsing or captive-portal probes.
PREFS = {
    "app.update.disabledForTesting": True, "browser.shell.checkDefaultBrowser": False,
    "datareporting.policy.dataSubmissionEnabled": False, "toolkit.telemetry.reportingpolicy.firstRun": False,
    "browser.safebrowsing.malware.enabled": False, "browser.safebrowsing.phishing.enabled": False,
    "network.captive-portal-service.enabled": False, "network.connectivity-service.enabled": False,
    "browser.startup.homepage_override.mstone": "ignore", "extensions.update.enabled": False,
}


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    from service_fixtures import start_server, wait_job
    srv = start_server(tmp_path_factory.mktemp("firefox") / "data")
    with srv.client() as http, open(FIXTURES / "pose2sim_multiperson.mp4", "rb") as f:
        r = http.post("/api/clips", files={"file": ("pose2sim_multiperson.mp4", f, "video/mp4")})
        assert r.status_code == 202, r.text
        job = wait_job(http, r.json()["job"]["id"])
        assert job["state"] == "succeeded", job
        srv.clip_id = r.json()["clip"]["id"]
        avi = make_avi(FIXTURES / "sports2d_4x3.mp4", tmp_path_factory.mktemp("avi") / "old-camera.avi")
        r = http.post("/api/clips", files={"file": (avi.name, avi.read_bytes(), "video/x-msvideo")})
        assert wait_job(http, r.json()["job"]["id"], timeout=180)["state"] == "succeeded"
        srv.avi_clip_id = r.json()["clip"]["id"]
    yield srv
    srv.stop()


@pytest.fixture(scope="module")
def firefox(tmp_path_factory):
    if not FIREFOX:
        pytest.skip("Debian's Firefox is not installed: apt-get install -y firefox-esr")
    marionette = pytest.importorskip("marionette_driver.marionette",
                                     reason="the Marionette client is not installed (pip install marionette-driver)")
    profile = tmp_path_factory.mktemp("firefox-profile")
    port = free_port()
    prefs = {**PREFS, "marionette.port": port}
    (profile / "user.js").write_text("".join(
        f'user_pref("{k}", {str(v).lower() if isinstance(v, bool) else repr(v) if isinstance(v, str) else v});\n'
        for k, v in prefs.items()).replace("'", '"'))
    proc = subprocess.Popen([FIREFOX, "--headless", "--marionette", "--no-remote", "--profile", str(profile)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            env={**os.environ, "MOZ_HEADLESS": "1"})
    try:
        client = marionette.Marionette(host="127.0.0.1", port=port, startup_timeout=90)
        deadline = time.monotonic() + 90
        while True:
            try:
                client.start_session()
                break
            except Exception:
                if time.monotonic() > deadline or proc.poll() is not None:
                    raise
                time.sleep(1)
        client.set_window_rect(width=1280, height=800)
        yield client
        client.delete_session()
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()


def _wait_for(client, script: str, timeout: float = 30.0):
    deadline = time.monotonic() + timeout
    while True:
        value = client.execute_script(script)
        if value or time.monotonic() > deadline:
            return value
        time.sleep(0.25)


def _open(client, server, route: str) -> None:
    """Open a page with the server's token in this tab's sessionStorage (where the dashboard keeps it)."""
    client.navigate(f"{server.base_url}/#/healthz-blank")
    client.execute_script("sessionStorage.setItem('gesturelets.token', arguments[0])", script_args=[server.token])
    client.navigate(f"{server.base_url}/#/{route}")
    client.refresh()  # the hash alone does not reload the shell, which reads the token at start


def _shot(client, name: str) -> None:
    SCREENS.mkdir(parents=True, exist_ok=True)
    (SCREENS / f"{name}.png").write_bytes(client.screenshot(format="binary"))


@pytest.mark.parametrize("route, expected", [
    ("live", "Server source"), ("clips", "Upload"), ("training", "Dataset"),
    ("evaluation", "Run an evaluation"), ("models", "Gesture models"),
])
def test_every_page_renders_in_firefox(firefox, server, route, expected):
    _open(firefox, server, route)
    text = _wait_for(firefox, f"""const m = document.querySelector('main');
        return m && m.innerText.includes({expected!r}) ? m.innerText : null;""")
    assert text, f"the {route} page did not render in Firefox"
    _shot(firefox, route)


def test_labelling_draws_skeletons_over_the_video_in_firefox(firefox, server):
    _open(firefox, server, f"label/{server.clip_id}")
    lanes = _wait_for(firefox, "return document.querySelectorAll('.lane, [class*=lane]').length")
    assert lanes, "no track lanes on the Labelling page"
    # pixels in the colour of track 0 on the overlay canvas: the skeleton is drawn over the video
    firefox.timeout.script = 30
    pixels = firefox.execute_async_script("""
        const done = arguments[arguments.length - 1];
        (async () => {
            const { trackColour } = await import('/js/ui.js');
            const rgb = [1, 3, 5].map(i => parseInt(trackColour(0).slice(i, i + 2), 16));
            for (let tries = 0; tries < 60; tries++) {
                for (const c of document.querySelectorAll('canvas')) {
                    if (!c.width || !c.height) continue;
                    const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
                    let n = 0;
                    for (let i = 0; i < d.length; i += 4)
                        if (d[i + 3] > 0 && Math.abs(d[i] - rgb[0]) + Math.abs(d[i+1] - rgb[1]) + Math.abs(d[i+2] - rgb[2]) < 30) n++;
                    if (n > 50) return done(n);
                }
                await new Promise(r => setTimeout(r, 250));
            }
            done(0);
        })().catch(e => done('error: ' + e));""")
    _shot(firefox, "labelling")
    assert isinstance(pixels, int) and pixels > 50, f"no skeleton drawn over the video in Firefox ({pixels})"


# the first frame decoded and shown: the element has data, its size, and no "cannot play" note
PLAYING = """const v = document.querySelector('.player video');
    const note = document.querySelector('.player .player-note');
    if (note && !note.hidden) return 'note: ' + note.textContent;
    return v && v.readyState >= 2 && v.videoWidth === 640 ? v.currentSrc : null;"""


def test_an_avi_upload_plays_in_firefox(firefox, server):
    """An MPEG-4 AVI (which Firefox cannot play) shows its picture through the copy made at upload."""
    firefox.navigate(f"{server.base_url}/#/clips/{server.avi_clip_id}")
    src = _wait_for(firefox, PLAYING, timeout=60)
    _shot(firefox, "clip-avi")
    assert src and not str(src).startswith("note"), f"the AVI clip's video did not play in Firefox: {src}"
