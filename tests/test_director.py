"""``skyrail director`` in a real browser: headless Chromium driven by Playwright, on a shot flown by real processes.

The studio runs as its own process (``python -m studio.cli director``) beside the router,
scene, agents and coordinator of :class:`test_distributed_support.System` (real time, the demo
shot's two drones). The browser drags a rail control point's gizmo and the agent flies the new
rail; it looks through a camera, clicks on that camera's picture, and the agent applies the
framing goal; it authors a two-drone shot and saves it, and ``skyrail sim`` flies the file.
Screenshots are kept as test artefacts: in pytest's tmp folder, and in ``$SKYRAIL_SCREENSHOTS``
when that names a folder. Playwright's own browser download is not reachable here: the
system's ``chromium`` is used (``$SKYRAIL_CHROMIUM`` names another); the tests skip, saying
so, where none is installed.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from test_distributed_support import System, short_shot

from helpers import wait_until
from studio.launcher import free_port

VIEWPORT = {"width": 1400, "height": 900}
HOME = ((-9.0, -11.0, 9.0), (0.0, 0.0, 1.0), 0.9)   # studio.director.HOME_VIEW (checked below)


def _chromium() -> str | None:
    for name in (os.environ.get("SKYRAIL_CHROMIUM"), "chromium", "chromium-browser", "google-chrome"):
        if name and (path := shutil.which(name) or (name if os.path.isfile(name) else None)):
            return path
    return None


CHROMIUM = _chromium()
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="no chromium installed (apt-get install chromium, "
                                                          "or set SKYRAIL_CHROMIUM to a Chromium binary)")


def screen_of(point, viewport=VIEWPORT, home=HOME) -> tuple[float, float]:
    """Where a world point appears on the page for the studio's home view (three.js lookAt, up +z, vertical fov)."""
    pos, target, fov = (np.asarray(home[0], float), np.asarray(home[1], float), home[2])
    f = target - pos
    f /= np.linalg.norm(f)
    r = np.cross(f, [0.0, 0.0, 1.0])
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    d = np.asarray(point, float) - pos
    t = math.tan(fov / 2)
    aspect = viewport["width"] / viewport["height"]
    x_ndc = (d @ r) / (d @ f) / (t * aspect)
    y_ndc = (d @ u) / (d @ f) / t
    return (x_ndc + 1) / 2 * viewport["width"], (1 - y_ndc) / 2 * viewport["height"]


@pytest.fixture(scope="module")
def artefacts(tmp_path_factory) -> list[Path]:
    folders = [tmp_path_factory.mktemp("screenshots")]
    if os.environ.get("SKYRAIL_SCREENSHOTS"):
        folders.append(Path(os.environ["SKYRAIL_SCREENSHOTS"]))
        folders[-1].mkdir(parents=True, exist_ok=True)
    return folders


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox", "--use-gl=angle", "--use-angle=swiftshader",
                                                               "--enable-unsafe-swiftshader"])
        try:
            yield b
        finally:
            b.close()


@pytest.fixture(scope="module")
def studio(tmp_path_factory):
    """A shot flying in real time, and the studio on it: (system, url, director log path)."""
    tmp = tmp_path_factory.mktemp("director")
    s = System(tmp, short_shot(300.0, events=False), realtime=True, coordinator_args=["--budget", "0.04"])
    try:
        port = free_port()
        s.cluster.start("director", ["director", str(s.shot_path), "--port", str(port), "--out", str(tmp / "studio")])
        log_path = s.cluster.log_dir / "director.log"
        wait_until(lambda: (s.check(), "studio on" in log_path.read_text())[1], 60, "the studio's URL")
        s.wait_rounds(5, planned={"cam1", "cam2"})
        yield s, f"http://127.0.0.1:{port}", log_path
    finally:
        s.close()


@pytest.fixture(scope="module")
def page(browser, studio):
    _, url, _ = studio
    pg = browser.new_page(viewport=VIEWPORT)
    pg.goto(url)
    pg.get_by_text("Land all").wait_for(timeout=30000)
    try:   # chromium without a GPU says so, over the scene
        pg.locator("#webgl-software-rendering button").click(timeout=5000)
    except Exception:  # noqa: BLE001 - no notice, nothing to close
        pass
    yield pg
    pg.close()


def text_input(page, label: str):
    """The text box of a labelled row of the panel (viser's text inputs are not tied to their labels)."""
    return page.locator("label", has_text=label).locator("xpath=ancestor::div[.//input][1]//input")


def shoot(page, artefacts, name: str) -> None:
    for folder in artefacts:
        page.screenshot(path=str(folder / name))


def _traces(system, drone: str, since: float):
    return [tr for t, tr in system.watcher.snapshot("traces") if tr.drone == drone and t > since]


def test_the_home_view_the_test_projects_with_is_the_studios():
    from studio.director import HOME_VIEW

    assert HOME_VIEW == HOME


def test_the_page_shows_the_live_shot(page, studio, artefacts):
    status = page.get_by_text(re.compile(r"token:"))
    status.wait_for(timeout=20000)
    page.get_by_text("cam2 camera").first.wait_for(timeout=20000)
    wait_until(lambda: page.get_by_role("cell", name="cam1").count() + page.get_by_role("cell", name="cam1 (token)").count(),
               20, "cam1 in the status table")
    time.sleep(1.0)   # a few camera pictures
    shoot(page, artefacts, "director-live.png")


def test_dragging_a_rail_point_sets_the_rail_the_agent_flies(page, studio, artefacts):
    system, _, log_path = studio
    p0 = np.array(system.shot.drones[0].rail[0], float)          # cam1's first rail point
    grab = screen_of(p0 + [0.35, 0.0, 0.0])                       # on the gizmo's x arrow (scale 0.6 m)
    drop = screen_of(p0 + [0.35 + 1.0, 0.0, 0.0])
    t0 = time.time()
    page.mouse.move(*grab)
    page.mouse.down()
    for k in range(1, 11):
        page.mouse.move(grab[0] + (drop[0] - grab[0]) * k / 10, grab[1] + (drop[1] - grab[1]) * k / 10)
        time.sleep(0.03)
    page.mouse.up()
    shoot(page, artefacts, "director-rail-dragged.png")
    wait_until(lambda: "set rail: applied by cam1" in log_path.read_text(), 10, "the studio's set rail applied")
    flown = wait_until(lambda: [tr for tr in _traces(system, "cam1", t0) if tr.rail_version >= 1], 10,
                       "cam1 flying a new rail")
    new = np.asarray(flown[-1].rail, float)
    assert len(new) == 2
    assert abs(new[0, 0] - (p0[0] + 1.0)) < 0.3 and abs(new[0, 1] - p0[1]) < 0.05 and abs(new[0, 2] - p0[2]) < 0.05, new
    assert np.allclose(new[1], system.shot.drones[0].rail[1])


def test_clicking_a_camera_picture_sets_the_framing_the_agent_applies(page, studio, artefacts):
    system, _, log_path = studio
    page.get_by_role("button", name="Look through cam2").click()
    time.sleep(1.5)   # the view follows cam2's camera
    shoot(page, artefacts, "director-look-through-cam2.png")
    # the picture fills 1/1.25 of the page's height, centred; its width follows the camera's aspect
    cam = system.shot.camera
    h_px = VIEWPORT["height"] / 1.25
    w_px = h_px * (cam.width / cam.fx) / (cam.height / cam.fy)
    want = (0.3, 0.62)
    x = VIEWPORT["width"] / 2 + (want[0] - 0.5) * w_px
    y = VIEWPORT["height"] / 2 + (want[1] - 0.5) * h_px
    t0 = time.time()
    page.mouse.click(x, y)
    wait_until(lambda: "set framing: applied by cam2: the framing of alice" in log_path.read_text(), 10,
               "the studio's set framing applied")

    def applied():
        for tr in _traces(system, "cam2", t0):
            goal = {f[0]: f for f in tr.framing}["alice"]
            if abs(goal[1] - want[0]) < 0.06 and abs(goal[2] - want[1]) < 0.06:
                return goal
        return None

    wait_until(applied, 10, "cam2 framing alice where the picture was clicked")
    time.sleep(1.0)
    shoot(page, artefacts, "director-framed.png")
    page.get_by_role("button", name="Free view").first.click()


def test_a_shot_authored_in_the_page_is_saved_and_flown_by_skyrail_sim(page, studio, tmp_path, artefacts):
    system = studio[0]
    for name in ("coordinator", *[f"agent-{d.name}" for d in system.shot.drones]):   # no shot flying now
        system.cluster.stop(name)
    page.get_by_role("combobox").first.click()   # the Mode dropdown
    page.get_by_role("option", name="author").click()
    page.get_by_role("button", name="New shot").click()
    page.get_by_label("Duration s").fill("0.5")
    page.get_by_label("Duration s").press("Enter")
    page.get_by_label("Compiled solver").uncheck()
    page.get_by_role("button", name="Add drone").click()
    page.get_by_role("button", name="Add drone").click()
    page.get_by_text("drones cam1, cam2").wait_for(timeout=10000)
    target = tmp_path / "authored.toml"
    shoot(page, artefacts, "director-authoring.png")
    save_to = text_input(page, "Save to")
    save_to.fill(str(target))
    save_to.press("Enter")
    page.get_by_role("button", name="Save").click()
    wait_until(target.exists, 10, "the saved shot file")
    shoot(page, artefacts, "director-authored.png")
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "studio.cli", "sim", str(target), "--out", str(out)],
                       capture_output=True, text=True, timeout=180)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["drones"] == ["cam1", "cam2"] and metrics["ticks"] == 10
