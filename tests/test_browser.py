"""What a person sees, checked in a real browser: headless Chromium driven by Playwright.

The replay page must draw the lab (framed: the table fills the view), and on the live ``drive``
page a key pressed in the browser must move the leader, and then the follower, in the simulation.
Where no Chromium is installed these tests are skipped, saying so; under CI (``CI`` set) they fail
instead, because ``.ci/run`` installs Chromium.
"""

from __future__ import annotations

import os
import shutil
import time

import numpy as np
import pytest

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
try:
    from playwright.sync_api import sync_playwright
except ImportError:  # pragma: no cover - the dev extra installs it
    sync_playwright = None

_missing = (
    None
    if CHROMIUM and sync_playwright
    else ("no Chromium on this machine (apt-get install chromium)" if not CHROMIUM else "playwright is not installed")
)
if _missing and os.environ.get("CI"):
    pytest.fail(f"the browser tests cannot run under CI: {_missing}", pytrace=False)
pytestmark = pytest.mark.skipif(_missing is not None, reason=_missing or "")

# Small enough that software WebGL (SwiftShader) leaves the other test worker its core.
VIEW = {"width": 900, "height": 600}


@pytest.fixture(scope="module")
def browser():
    with sync_playwright() as p:
        browser = p.chromium.launch(
            executable_path=CHROMIUM, args=["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
        )
        yield browser
        browser.close()


def _screenshot(browser, url: str, settle: float = 3.0) -> np.ndarray:
    import cv2

    page = browser.new_page(viewport=VIEW)
    page.goto(url)
    page.wait_for_timeout(settle * 1000)
    png = page.screenshot()
    page.close()
    return cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR).astype(float)


def test_the_replay_page_draws_the_lab_filling_the_view(browser, tmp_path):
    from pydrake.geometry import Meshcat

    from biact_drake.station.builders import frame_meshcat
    from biact_drake.station.config import StationConfig
    from biact_drake.station.scenarios import run_teleop

    meshcat = Meshcat()
    run_teleop("free", duration=0.3, meshcat=meshcat, record_html=True)
    lab = tmp_path / "lab.html"
    lab.write_text(meshcat.StaticHtml())
    empty_meshcat = Meshcat()
    frame_meshcat(empty_meshcat, StationConfig())
    empty = tmp_path / "empty.html"
    empty.write_text(empty_meshcat.StaticHtml())

    drawn, blank = _screenshot(browser, lab.as_uri()), _screenshot(browser, empty.as_uri())
    height, width = drawn.shape[:2]
    centre = (slice(height // 4, 3 * height // 4), slice(width // 4, 3 * width // 4))
    changed = np.abs(drawn - blank).sum(axis=2) > 60
    # The table and both arms fill the middle of the view (unframed, the lab was 0.6 % of it).
    assert changed[centre].mean() > 0.5, changed[centre].mean()
    assert changed.mean() > 0.25, changed.mean()


def test_the_view_looks_at_the_tables_centre():
    from biact_drake.station.config import StationConfig

    config = StationConfig()
    eye, target = np.asarray(config.view_position), np.asarray(config.view_target)
    table_centre = np.array([0.15, 0.15, 0.0])  # models/table.sdf: the top's middle
    view, to_table = target - eye, table_centre - eye
    angle = np.degrees(np.arccos(view @ to_table / np.linalg.norm(view) / np.linalg.norm(to_table)))
    assert angle < 8.0, angle  # within 8° of the image centre (Meshcat's field of view is 75°)


def test_a_key_pressed_in_the_drive_page_moves_the_leader_then_the_follower(browser):
    from pydrake.geometry import Meshcat

    from biact_drake.data.drive import CARTESIAN, DriveSession, _gripper_point

    meshcat = Meshcat()
    session = DriveSession(meshcat, "none", log=lambda _: None)
    station, simulator = session.station, session.simulator

    def gripper_height(arm: str) -> float:
        theta = station.GetOutputPort(f"{arm}_state").Eval(station.GetMyContextFromRoot(simulator.get_context()))
        return float(_gripper_point(theta[:4])[2])

    session.step(0.3)
    before = {arm: gripper_height(arm) for arm in ("leader", "follower")}
    z_slider = CARTESIAN[2][0]
    z0 = meshcat.GetSliderValue(z_slider)
    page = browser.new_page(viewport=VIEW)
    page.goto(meshcat.web_url())
    deadline = time.time() + 20
    while meshcat.GetNumActiveConnections() == 0 and time.time() < deadline:
        page.wait_for_timeout(100)
    page.wait_for_timeout(1500)
    page.mouse.click(VIEW["width"] // 3, VIEW["height"] // 2)  # the page has the focus
    for _ in range(15):
        page.keyboard.press("KeyR")  # R: the hand's target up, 2 mm per press
        page.wait_for_timeout(40)
    # Every press reaches the slider, however slowly a loaded host passes them on (a deadline of
    # its own: waiting for two thirds of them under the page's load deadline was a race).
    deadline = time.time() + 30
    while meshcat.GetSliderValue(z_slider) < z0 + 0.03 - 1e-6 and time.time() < deadline:
        page.wait_for_timeout(100)
    page.close()
    assert meshcat.GetSliderValue(z_slider) == pytest.approx(z0 + 0.03, abs=0.005)
    session.step(0.15)
    early = {arm: gripper_height(arm) for arm in ("leader", "follower")}
    session.step(1.5)
    after = {arm: gripper_height(arm) for arm in ("leader", "follower")}
    for arm in ("leader", "follower"):
        assert after[arm] - before[arm] > 0.02, (arm, before, after)
    # The hand pulls the leader; the follower copies it a moment later.
    assert early["leader"] - before["leader"] >= early["follower"] - before["follower"] > 0
