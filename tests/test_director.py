"""``skyrail director`` in a real browser: headless Chromium driven by Playwright, on a shot flown by real processes.

The module flies ``skyrail demo SHOT --director --secure`` (real time, a secured studio: mutual
TLS, the router enforcing the shot's access control; router, scene, coordinator, an agent
process per drone of the demo shot's two, and the studio as a process of its own, on the
operator's identity) with a :class:`test_distributed_support.Watcher` (the observer) on its router. The browser loads the page while the
shot flies, drags a rail control point's gizmo and the agent flies the new
rail; it looks through a camera, clicks on that camera's picture, and the agent applies the
framing goal; it authors a two-drone shot and saves it, and ``skyrail sim`` flies the file; two pages of
one studio edit and save two drafts; a radius, a closed rail, a screen target and an event set as values in the
page are flown as set. The tests pass in any order: each finds the live page in the live mode at the home view,
and the landing spends the live studio (the next test that needs one starts another).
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
import signal
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
from test_distributed_support import Watcher, short_shot, write_shot

from helpers import MISSING_BROWSER, reaped, wait_until
from studio.run.cluster import free_port

VIEWPORT = {"width": 1400, "height": 900}
HOME = ((-9.0, -11.0, 9.0), (0.0, 0.0, 1.0), 0.9)   # studio.director.HOME_VIEW (checked below)


def _chromium() -> str | None:
    for name in (os.environ.get("SKYRAIL_CHROMIUM"), "chromium", "chromium-browser", "google-chrome"):
        if name and (path := shutil.which(name) or (name if os.path.isfile(name) else None)):
            return path
    return None


CHROMIUM = _chromium()
NO_CHROMIUM = f"{MISSING_BROWSER}: no chromium installed (apt-get install chromium, or set SKYRAIL_CHROMIUM to a Chromium binary)"
if CHROMIUM is None and os.environ.get("SKYRAIL_REQUIRE_CHROMIUM"):   # CI (.ci/run): a missing browser is a failure
    raise RuntimeError(f"{NO_CHROMIUM}; SKYRAIL_REQUIRE_CHROMIUM is set, so the browser tests may not skip")
pytestmark = [pytest.mark.skipif(CHROMIUM is None, reason=NO_CHROMIUM), pytest.mark.slow]   # a browser and a studio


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


class Studio:
    """``skyrail demo SHOT --director`` running (real time), and a Watcher on its router."""

    def __init__(self, tmp: Path) -> None:
        self.shot = short_shot(300.0, events=False)
        self.shot_path = write_shot(tmp / "shot.toml", self.shot)
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.out = tmp / "out"
        self.demo_log = tmp / "demo.log"
        self.log_path = self.out / "logs" / "director.log"    # the studio's own output
        self.watcher: Watcher | None = None
        with open(self.demo_log, "w") as log:
            self.demo = subprocess.Popen([sys.executable, "-m", "studio.cli", "demo", str(self.shot_path), "--director",
                                          "--director-port", str(self.port), "--secure", "--out", str(self.out)],
                                         stdout=log, stderr=subprocess.STDOUT, start_new_session=True)

    def log(self) -> str:
        return self.demo_log.read_text(errors="replace")

    def director_log(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""

    def start(self) -> None:
        found = wait_until(lambda: self._running() and re.search(r"router on (tls/\S+),", self.log()), 60, "the demo's router")
        self.watcher = wait_until(lambda: self._running() and self._watch(found.group(1)), 20, "a Watcher on the router")
        wait_until(lambda: self._running() and "studio on" in self.director_log(), 60, "the demo's studio")
        w = self.watcher
        wait_until(lambda: self._running() and {"cam1", "cam2"} <= {tr.drone for _, tr in w.snapshot("traces")}, 90,
                   "both drones planning")

    def _watch(self, endpoint: str) -> Watcher | None:
        import zenoh

        try:
            return Watcher(endpoint, self.shot, secure=self.out / "certs", identity="observer")
        except zenoh.ZError:   # the router is not listening yet
            time.sleep(0.1)
            return None

    def _running(self) -> bool:
        if self.demo.poll() is not None:
            raise AssertionError(f"skyrail demo exited with {self.demo.returncode}:\n{self.log()[-3000:]}")
        return True

    def traces(self, drone: str, since: float) -> list:
        return [tr for t, tr in self.watcher.snapshot("traces") if tr.drone == drone and t > since]

    def close(self) -> None:
        if self.watcher is not None:
            self.watcher.close()
        if self.demo.poll() is None:   # ctrl-C, as a director would: the demo stops every child
            self.demo.send_signal(signal.SIGINT)
        try:
            self.demo.wait(30)
        except subprocess.TimeoutExpired:
            os.killpg(self.demo.pid, signal.SIGKILL)
            self.demo.wait(5)


class Studios:
    """The module's live studio and its page, started when a test first needs them; :meth:`spend` closes both (a
    test that landed a drone: it stays down), and the next test that needs a studio starts another."""

    def __init__(self, tmp_path_factory, browser) -> None:
        self.tmp, self.browser = tmp_path_factory, browser
        self._studio: Studio | None = None
        self._page = None

    def studio(self) -> Studio:
        if self._studio is None:
            s = Studio(self.tmp.mktemp("director"))
            try:
                s.start()
            except BaseException:
                s.close()
                raise
            self._studio = s
        return self._studio

    def page(self):
        studio = self.studio()
        if self._page is None:
            pg = self.browser.new_page(viewport=VIEWPORT)
            pg.goto(studio.url)
            pg.get_by_text("Land all").wait_for(timeout=30000)
            self._page = pg
        return self._page

    def spend(self) -> None:
        if self._page is not None:
            self._page.close()
            self._page = None
        if self._studio is not None:
            self._studio.close()
            self._studio = None


@pytest.fixture(scope="module")
def studios(tmp_path_factory, browser):
    s = Studios(tmp_path_factory, browser)
    try:
        yield s
    finally:
        s.spend()


@pytest.fixture
def studio(studios):
    return studios.studio()


@pytest.fixture
def page(studios):
    """The live studio's page as each test finds it, whatever ran before: in the live mode, at the home view."""
    pg = studios.page()
    choose_mode(pg, "live")
    pg.get_by_text("Land all").wait_for(timeout=10000)
    centred(pg.get_by_role("button", name="Free view").first).click()   # no camera followed: the home view
    return pg


def text_input(page, label: str):
    """The text box of the row of the panel labelled `label`, exactly (viser's text inputs are not tied to their labels)."""
    return page.locator("label", has_text=re.compile(rf"^{re.escape(label)}$")).locator(
        "xpath=ancestor::div[.//input][1]//input[not(@type='hidden')]")


def save_draft(page, target: Path) -> None:
    """Save the page's draft to `target` and wait for the file."""
    save_to = text_input(page, "Save to")
    save_to.fill(str(target))
    save_to.press("Enter")
    page.get_by_role("button", name="Save").click()
    wait_until(target.exists, 10, "the saved shot file")
    page.get_by_text(re.compile(r"last edit\s+saved " + re.escape(str(target)))).wait_for(timeout=10000)   # and said so


def a_short_draft(page, drones: int) -> None:
    """A new draft of half a second, flown with the interpreted solver (no compile step), with `drones` drones added
    (each framing the first actor, added with the first)."""
    page.get_by_role("button", name="New shot").click()
    page.get_by_label("Duration s").fill("0.5")
    page.get_by_label("Duration s").press("Enter")
    page.get_by_label("Compiled solver").uncheck()
    for _ in range(drones):
        page.get_by_role("button", name="Add drone").click()
    names = ", ".join(f"cam{k + 1}" for k in range(drones))
    page.get_by_text(f"drones {names};").wait_for(timeout=10000)


def click_until(page, point, answer: str, *, tries: int = 4, each_ms: int = 5000) -> None:
    """Click a point of the 3D scene until the page shows ``answer``: a node added a moment before (a camera's
    picture) may not be drawn yet on a loaded machine, and a click that lands before it hits nothing (the click
    it answers sets the same thing again, so a repeat changes nothing)."""
    from playwright.sync_api import TimeoutError as PlaywrightTimeout  # as the browser fixture: only where one runs

    for k in range(tries):
        page.mouse.click(*point)
        try:
            page.get_by_text(answer).wait_for(timeout=each_ms)
            return
        except PlaywrightTimeout:
            if k == tries - 1:
                raise


def centred(locator):
    """`locator` scrolled to the middle of its panel (scrolled only into view, a row at the top of the panel lies under
    its title bar, which takes the click)."""
    locator.evaluate("e => e.scrollIntoView({block: 'center'})")
    return locator


def choose_mode(page, mode: str, tries: int = 3) -> None:
    """The studio's Mode dropdown set to `mode`, whatever the test before left over it: a list or a dialog still open
    (closed with Escape; on a loaded CI machine one took the click for 30 s), chromium's software-rendering notice."""
    from playwright.sync_api import TimeoutError as PlaywrightTimeout  # as the browser fixture: only where one runs
    for k in range(tries):
        page.keyboard.press("Escape")
        notice = page.locator("#webgl-software-rendering button")
        if notice.count():
            notice.first.click()
        try:
            centred(page.get_by_role("combobox").first).click(timeout=10000)   # the Mode dropdown
            page.get_by_role("option", name=mode).click(timeout=10000)
            return
        except PlaywrightTimeout:
            if k == tries - 1:
                raise


def shoot(page, artefacts, name: str) -> None:
    notice = page.locator("#webgl-software-rendering button")   # chromium without a GPU says so, over the scene
    if notice.count():
        notice.first.click()
        time.sleep(0.3)
    for folder in artefacts:
        page.screenshot(path=str(folder / name))


@contextmanager
def author_studio(shot: str, out: Path):
    """``skyrail director SHOT --author`` on a free port with no Zenoh flag (no router): ``(proc, url, line)``, `line`
    the one that says where the studio is; killed on the way out if still running (:func:`stopped` stops it)."""
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "studio.cli", "director", shot, "--author", "--port", str(port),
                             "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    with reaped(proc):
        line = proc.stdout.readline()
        while line and "studio on" not in line:   # viser's own banner comes first
            line = proc.stdout.readline()
        yield proc, f"http://127.0.0.1:{port}", line


def stopped(proc) -> str:
    """The studio stopped with ctrl-C, as a director would; what it wrote on stderr, once it stopped cleanly."""
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    return err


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
    system = studio
    p0 = np.array(system.shot.drones[0].rail[0], float)          # cam1's first rail point
    grab = screen_of(p0 + [0.35, 0.0, 0.0])                       # on the gizmo's x arrow (scale 0.6 m)
    drop = screen_of(p0 + [0.35 + 1.0, 0.0, 0.0])
    t0 = time.time()
    drag(page, grab, drop)
    shoot(page, artefacts, "director-rail-dragged.png")
    wait_until(lambda: "set rail: applied by cam1" in system.director_log(), 10, "the studio's set rail applied")
    flown = wait_until(lambda: [tr for tr in system.traces("cam1", t0) if tr.rail_version >= 1], 10,
                       "cam1 flying a new rail")
    new = np.asarray(flown[-1].rail, float)
    assert len(new) == 2
    assert abs(new[0, 0] - (p0[0] + 1.0)) < 0.3 and abs(new[0, 1] - p0[1]) < 0.05 and abs(new[0, 2] - p0[2]) < 0.05, new
    assert np.allclose(new[1], system.shot.drones[0].rail[1])


def drag(page, start, end, steps: int = 10) -> None:
    page.mouse.move(*start)
    page.mouse.down()
    for k in range(1, steps + 1):
        page.mouse.move(start[0] + (end[0] - start[0]) * k / steps, start[1] + (end[1] - start[1]) * k / steps)
        time.sleep(0.03)
    page.mouse.up()


def test_a_rail_point_added_in_the_page_is_flown(page, studio):
    t0 = time.time()
    page.get_by_role("button", name="cam2: add rail point").click()
    wait_until(lambda: "set rail: applied by cam2: the new rail (3 points)" in studio.director_log(), 10,
               "the studio's three-point rail applied")
    flown = wait_until(lambda: [tr for tr in studio.traces("cam2", t0) if len(tr.rail) == 3], 10, "cam2 flying three points")
    p0, p1, p2 = np.asarray(flown[-1].rail, float)   # no point of cam2 dragged yet: one segment on past the last
    assert np.allclose([p0, p1], studio.shot.drones[1].rail) and np.allclose(p2 - p1, p1 - p0)


def test_a_rail_the_agent_refuses_is_shown_with_its_reason(page, studio, artefacts):
    system = studio
    p1 = np.array(system.shot.drones[0].rail[1], float)          # cam1's second point, 4 m down: under the floor
    drag(page, screen_of(p1 + [0.0, 0.0, 0.35]), screen_of(p1 + [0.0, 0.0, 0.35 - 4.0]))
    wait_until(lambda: "set rail: refused by cam1" in system.director_log(), 10, "the studio's set rail refused")
    page.get_by_text(re.compile(r"NOT applied.*refused by cam1.*flight volume")).first.wait_for(timeout=10000)
    shoot(page, artefacts, "director-rail-refused.png")


def test_clicking_a_camera_picture_sets_the_framing_the_agent_applies(page, studio, artefacts):
    system = studio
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
    wait_until(lambda: "set framing: applied by cam2: the framing of alice" in system.director_log(), 10,
               "the studio's set framing applied")

    def applied():
        for tr in system.traces("cam2", t0):
            goal = {f[0]: f for f in tr.framing}["alice"]
            if abs(goal[1] - want[0]) < 0.06 and abs(goal[2] - want[1]) < 0.06:
                return goal
        return None

    wait_until(applied, 10, "cam2 framing alice where the picture was clicked")
    time.sleep(1.0)
    shoot(page, artefacts, "director-framed.png")
    page.get_by_role("button", name="Free view").first.click()


def test_the_distance_slider_sets_the_framing_distance(page, studio):
    t0 = time.time()
    box = text_input(page, "cam1 distance m")
    box.fill("5.2")
    box.press("Enter")
    wait_until(lambda: "set framing: applied by cam1: the framing of alice" in studio.director_log(), 10,
               "the studio's set framing (distance) applied")
    wait_until(lambda: [tr for tr in studio.traces("cam1", t0) if {f[0]: f for f in tr.framing}["alice"][3] == 5.2], 10,
               "cam1 framing alice from 5.2 m")


def test_the_program_shows_the_live_cut_and_the_director_takes_a_camera_and_hands_back(page, studio, artefacts):
    program = page.get_by_text(re.compile(r"on air: cam[12] since .* \(automatic cut\)"))
    program.first.wait_for(timeout=20000)   # the scene's live cut, over Zenoh
    on_air = re.search(r"on air: (cam[12])", program.first.inner_text()).group(1)
    other = "cam2" if on_air == "cam1" else "cam1"
    box = page.locator("label", has_text="Camera to take").locator(
        "xpath=ancestor::div[.//*[@role='combobox']][1]//*[@role='combobox']")
    box.click()
    page.get_by_role("option", name=other).click()
    page.get_by_role("button", name="Take").click()
    wait_until(lambda: f"cut take {other}: {other} taken" in studio.director_log(), 10, "the scene taking the camera")
    # on air once the scene's cut has put it there and said so on its key: the page heard the CutMsg
    page.get_by_text(re.compile(rf"on air: {other} since .* \(taken by the director\): the director took it")).first \
        .wait_for(timeout=10000)
    time.sleep(1.0)   # the program picture follows the camera on air
    shoot(page, artefacts, "director-program-taken.png")
    page.get_by_role("button", name="Auto cut").click()
    wait_until(lambda: "cut release: handed back to the automatic cut" in studio.director_log(), 10, "the hand-back")
    page.get_by_text(re.compile(r"on air: cam[12] since .* \(automatic cut\)")).first.wait_for(timeout=10000)


def test_a_shot_authored_in_the_page_is_saved_and_flown_by_skyrail_sim(page, tmp_path, artefacts):
    from protocol.shot import Camera, load_shot
    from studio.director import drafts, picture
    from vehicle.camera import intrinsics_of

    choose_mode(page, "author")
    opened = text_input(page, "Shot file")                  # a shipped shot, opened in the page
    opened.fill("fig4-crossing")
    opened.press("Enter")
    page.get_by_role("button", name="Open").click()
    page.get_by_text("opened fig4-crossing").wait_for(timeout=10000)
    page.get_by_text(re.compile(r"'crossing rails': drones cam1, cam2; actors alice, bob")).wait_for(timeout=10000)
    a_short_draft(page, 2)
    # cam1's picture hangs where the draft's own functions put it: click 30 % across, 40 % down
    draft = drafts.new_draft()
    drafts.add_drone(draft)
    drafts.add_drone(draft)
    panel = picture.camera_panel(drafts.start_state(draft.drones[0]), intrinsics_of(Camera()), 1.5)
    axes = picture._rotation(panel.wxyz)
    click_until(page, screen_of(np.asarray(panel.position) + axes @ [-0.2 * panel.width_m, -0.1 * panel.height_m, 0.0]),
                "cam1 frames actor1 at")
    target = tmp_path / "authored.toml"
    shoot(page, artefacts, "director-authoring.png")
    save_draft(page, target)
    shot = load_shot(target)
    assert [d.name for d in shot.drones] == ["cam1", "cam2"] and shot.duration == 0.5
    assert shot.drones[0].framing[0].subject == "actor1"
    assert shot.drones[0].framing[0].screen == pytest.approx((0.3, 0.4), abs=0.03)
    out = tmp_path / "out"
    sim = subprocess.Popen([sys.executable, "-m", "studio.cli", "sim", str(target), "--out", str(out)],
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        page.get_by_role("button", name="Fly it").click()     # meanwhile, the same shot flown in the studio
        page.get_by_text(re.compile(r"^safety: subject clearance")).wait_for(timeout=60000)
        page.get_by_text("contact sheet").wait_for(timeout=10000)
        page.get_by_text("contact sheet").scroll_into_view_if_needed()
        shoot(page, artefacts, "director-flown.png")
        text, _ = sim.communicate(timeout=180)
    finally:
        if sim.poll() is None:
            sim.kill()
    assert sim.returncode == 0, text[-3000:]
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["drones"] == ["cam1", "cam2"] and metrics["ticks"] == 10


def test_the_author_mode_opens_with_no_router_says_so_and_saves_a_shot_without_a_warning(browser, tmp_path, artefacts):
    """``skyrail director SHOT --author`` with no Zenoh flag needs no router (none runs here): it opens no session and
    says so, the live panel says how to go live, a shot opened, edited and saved loads; the terminal stays free of
    warnings (viser's "already removed node" ones came from removing a gizmo before the nodes under it)."""
    from protocol.shot import load_shot

    with author_studio("fig4-crossing", tmp_path / "o") as (proc, url, first):
        assert "no Zenoh session" in first, first + proc.stderr.read() if proc.poll() is not None else first
        pg = browser.new_page(viewport=VIEWPORT)
        try:
            pg.goto(url)
            pg.get_by_text(re.compile(r"'crossing rails': drones cam1, cam2")).wait_for(timeout=30000)
            choose_mode(pg, "live")   # it says it is not connected, and how to go live
            pg.get_by_text("not connected to a studio").wait_for(timeout=10000)
            shoot(pg, artefacts, "director-alone-live.png")
            choose_mode(pg, "author")
            pg.get_by_label("Duration s").fill("3.5")
            pg.get_by_label("Duration s").press("Enter")
            target = tmp_path / "edited.toml"
            save_draft(pg, target)
            shot = load_shot(target)
            assert shot.duration == 3.5 and [d.name for d in shot.drones] == ["cam1", "cam2"]
        finally:
            pg.close()
        err = stopped(proc)
    assert "Warning" not in err and "Traceback" not in err, err



def test_a_flown_draft_is_previewed_with_its_trajectories_a_timeline_to_scrub_and_play(browser, tmp_path, artefacts):
    """After "Fly it" the author mode shows what was flown: the preview's timeline (the moments a bound failed listed
    and marked) moves every drone, actor and camera picture to the moment asked for, and plays to the end."""
    with author_studio("fig6-mutual-visibility", tmp_path / "o") as (proc, url, _):
        pg = browser.new_page(viewport=VIEWPORT)
        try:
            pg.goto(url)
            pg.get_by_text(re.compile(r"drones cam1, cam2")).wait_for(timeout=30000)
            pg.get_by_label("Duration s").fill("2")
            pg.get_by_label("Duration s").press("Enter")
            pg.get_by_role("button", name="Fly it").click()
            pg.get_by_text(re.compile(r"^safety: subject clearance")).wait_for(timeout=120000)
            pg.get_by_text("where a bound failed").wait_for(timeout=30000)
            # fig6 opens with cam1 in cam2's picture: the preview lists it, and says so at that moment
            pg.get_by_text(re.compile(r"s in view: cam2 sees another drone")).first.wait_for(timeout=10000)
            pg.get_by_text(re.compile(r"t = 0\.00 s of 2\.00 s")).wait_for(timeout=10000)
            before = pg.locator("img").evaluate_all("els => els.map(e => e.src)")
            moment = text_input(pg, "Preview s")
            moment.fill("1.5")
            moment.press("Enter")
            pg.get_by_text(re.compile(r"t = 1\.50 s of 2\.00 s: every bound holds")).wait_for(timeout=10000)
            wait_until(lambda: pg.locator("img").evaluate_all("els => els.map(e => e.src)") != before, 10,
                       "the preview's pictures moved to 1.5 s")
            moment.fill("0.5")   # within the stretch the preview marked
            moment.press("Enter")
            pg.get_by_text(re.compile(r"t = 0\.50 s of 2\.00 s: in view: cam2 sees another drone")).wait_for(timeout=10000)
            pg.get_by_text("preview cam2").scroll_into_view_if_needed()
            shoot(pg, artefacts, "director-preview.png")
            moment.fill("0")
            moment.press("Enter")
            pg.get_by_text(re.compile(r"t = 0\.00 s")).wait_for(timeout=10000)
            pg.get_by_text("Play", exact=True).click()
            pg.get_by_text(re.compile(r"t = 2\.00 s of 2\.00 s")).wait_for(timeout=20000)   # played to the end
        finally:
            pg.close()
        err = stopped(proc)
    assert "Traceback" not in err, err


def test_two_pages_edit_two_drafts_each_saved_to_its_own_file(browser, tmp_path, artefacts):
    """Each page of an author studio has a draft of its own: an actor added and the shot renamed on page A are not on
    page B (neither in its panel nor in what it saves), each page saves its own file, and the page says so."""
    from protocol.shot import load_shot

    with author_studio("fig4-crossing", tmp_path / "o") as (proc, url, _):
        a, b = browser.new_page(viewport=VIEWPORT), browser.new_page(viewport=VIEWPORT)
        try:
            for pg in (a, b):
                pg.goto(url)
                pg.get_by_text(re.compile(r"'crossing rails': drones cam1, cam2; actors alice, bob;")).wait_for(timeout=60000)
                pg.get_by_text("each page edits its own draft").wait_for(timeout=10000)
            a.get_by_role("button", name="Add actor").click()
            a.get_by_text(re.compile(r"actors alice, bob, actor1;")).wait_for(timeout=10000)
            name = text_input(a, "Name")
            name.fill("page A's shot")
            name.press("Enter")
            b.get_by_label("Duration s").fill("4.5")
            b.get_by_label("Duration s").press("Enter")
            time.sleep(1.0)   # page A's edits had time to reach page B, were they shared
            assert b.get_by_text(re.compile(r"actors alice, bob, actor1")).count() == 0
            assert text_input(b, "Name").input_value() == "crossing rails"
            assert a.get_by_label("Duration s").input_value() != "4.5"
            shoot(a, artefacts, "director-page-a.png")
            shoot(b, artefacts, "director-page-b.png")
            save_draft(a, tmp_path / "a.toml")
            save_draft(b, tmp_path / "b.toml")
        finally:
            a.close()
            b.close()
        err = stopped(proc)
    assert "Warning" not in err and "Traceback" not in err, err
    shot_a, shot_b = load_shot(tmp_path / "a.toml"), load_shot(tmp_path / "b.toml")
    assert shot_a.name == "page A's shot" and [s.name for s in shot_a.subjects] == ["alice", "bob", "actor1"]
    assert shot_b.name == "crossing rails" and [s.name for s in shot_b.subjects] == ["alice", "bob"]
    assert shot_b.duration == 4.5 and shot_a.duration != 4.5


def combobox(page, label: str):
    """The dropdown of a labelled row of the panel."""
    return page.locator("label", has_text=re.compile(rf"^{re.escape(label)}$")).locator(
        "xpath=ancestor::div[.//*[@role='combobox']][1]//*[@role='combobox']")


def test_a_radius_a_closed_rail_a_screen_target_and_an_event_authored_in_the_page_are_flown_as_set(browser, tmp_path,
                                                                                                  artefacts):
    """The values of a shot's fields edited in the page, each checked by the shot loader (a refused one is said with
    the loader's line and leaves the draft as it was); what is saved is flown with them (``skyrail sim``'s run_shot)."""
    from agent.simulate import run_shot
    from protocol.shot import load_shot

    with author_studio("fig4-crossing", tmp_path / "o") as (proc, url, _):
        pg = browser.new_page(viewport=VIEWPORT)
        try:
            pg.goto(url)
            pg.get_by_text(re.compile(r"'crossing rails': drones cam1, cam2")).wait_for(timeout=30000)
            a_short_draft(pg, 1)

            def enter(box, value: str, answer: str) -> None:
                box.fill(value)
                box.press("Enter")
                pg.get_by_text(answer).first.wait_for(timeout=10000)

            radius = pg.get_by_label("Radius m")
            enter(radius, "-1", "drones[0].radius: expected float > 0.0, got -1.0")   # the loader's line
            wait_until(lambda: radius.input_value() == "0.4", 10, "the radius shown back as the draft's")
            enter(radius, "0.55", "cam1: radius 0.55")
            pg.get_by_role("button", name="Add rail point").click()
            pg.get_by_text("cam1: rail point 2 added").wait_for(timeout=10000)
            pg.get_by_label("Closed rail").check()
            pg.get_by_text("cam1: closed True").wait_for(timeout=10000)
            screen = text_input(pg, "Goal screen")
            enter(screen.nth(0), "0.3", "cam1 frames actor1 at [0.3, 0.5]")
            enter(screen.nth(1), "0.6", "cam1 frames actor1 at [0.3, 0.6]")
            pg.get_by_text("Events", exact=True).click()   # its folder open
            enter(pg.get_by_label("Event time s"), "0.25", "Event time s")
            combobox(pg, "Event command").click()
            pg.get_by_role("option", name="framing").click()
            enter(text_input(pg, "Event screen").nth(0), "0.7", "Event screen")
            time.sleep(0.3)
            pg.get_by_role("button", name="Add event").click()
            pg.get_by_text("event 0: 0.25 s cam1: frame actor1 screen [0.7, 0.5], distance 4 m").first.wait_for(timeout=10000)
            shoot(pg, artefacts, "director-fields.png")
            target = tmp_path / "fields.toml"
            save_draft(pg, target)
        finally:
            pg.close()
        err = stopped(proc)
    assert "Traceback" not in err, err
    shot = load_shot(target)
    d = shot.drones[0]
    assert d.radius == 0.55 and d.closed and len(d.rail) == 3 and d.framing[0].screen == (0.3, 0.6)
    assert [(e.at, e.drone, e.framing[0].subject, e.framing[0].screen) for e in shot.events] == [
        (0.25, "cam1", "actor1", (0.7, 0.5))]
    trace = run_shot(shot).drones[0]                          # what `skyrail sim` flies
    assert trace.radius_m == 0.55 and trace.rails_closed[trace.rail_index[0]]
    assert [f.screen for f in trace.framing[0]] == [(0.3, 0.6)] and [f.screen for f in trace.framing[-1]] == [(0.7, 0.5)]


def test_a_drone_landed_from_the_page_lands(studios, artefacts):
    """The module's live studio is spent after it (a landed drone stays down): the next test that needs one starts
    another, so the tests that fly both drones pass in whatever order (last here, it spends it for nothing)."""
    try:
        page, studio = studios.page(), studios.studio()
        choose_mode(page, "live")
        page.get_by_role("button", name="Land cam2").click()
        wait_until(lambda: "set land: applied by cam2: landed" in studio.director_log(), 40, "cam2 landed")
        page.get_by_text(re.compile(r"applied by cam2: landed")).first.wait_for(timeout=5000)
        shoot(page, artefacts, "director-landed.png")
    finally:
        studios.spend()
