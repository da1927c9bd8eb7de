"""The surgeon's view in a real browser (Playwright driving Debian's chromium) against a real
server: each question drawn where it belongs (the camera image, the map, the side view, the 3D
scene), answered by key, the detection edits undone, everything waiting approved at once, the
end-of-trial summary, the e-stop's banner and the banner of a lost connection. Screenshots are
kept in ``test-artifacts/browser``."""

from __future__ import annotations

import signal
import time

import pytest
from conftest import page_box
from test_browser import OP, RE, _events, _open, _shot, browser, server  # noqa: F401 - the fixtures, shared

pytestmark = pytest.mark.slow


@pytest.fixture
def page(server, browser):  # noqa: F811 - the shared fixtures, by name
    pg = _open(browser, server, OP, scene=True)
    pg.wait_for_selector("#role.operator")
    pg.locator("#token").blur()
    return pg


def _key(page, key: str) -> None:
    page.locator("body").press(key)


def test_a_question_is_drawn_in_context_and_answered_by_key(server, page):  # noqa: F811 - the shared fixture
    body = {"arms": 2, "fragments": 2, "seed": 8, "profile": "fast", "supervision": "confirm-plans", "pace": 16}
    _, created = server.call("POST", "/api/trials", body)
    tid = created["id"]  # type: ignore[index]

    # Detections: on the left camera's image, outlined and numbered, the right image beside it.
    page.wait_for_selector("#pending .item[data-kind=detections]", timeout=120000)
    page.wait_for_selector("#cameras:not([hidden]) #cam-left image", state="attached")
    shown_id = int(page.get_attribute("#pending .item", "data-id"))
    _, pending = server.call("GET", f"/api/trials/{tid}/pending", token=RE)
    item = next(i for i in pending["pending"] if i["id"] == shown_id)  # type: ignore[index]
    assert page.locator("#cam-left polygon.detection-image").count() == len(item["content"]["positions"])
    assert page.get_attribute("#cam-right", "src").startswith("blob:")
    assert "holds meanwhile" in page.inner_text("#pending .item")
    _shot(page, "q1-detections-on-the-camera-image")
    # A rejection undone by a second click adds nothing; an added detection is removed by a click.
    page.locator("#map circle.detection[data-index='0']").click()
    page.wait_for_selector("#map path.dropped")
    page.locator("#map circle.detection[data-index='0']").click()
    assert page.locator("#map path.dropped").count() == 0 and page.locator("#map path.added").count() == 0
    box = page_box(page, "#map rect.workspace")
    page.mouse.click(box["x"] + box["width"] * 0.2, box["y"] + box["height"] * 0.2)
    page.wait_for_selector("#map path.added")
    page.locator("#map g.added-mark").click()
    assert page.locator("#map path.added").count() == 0
    # Each detection shows its tissue as its colour says; a right click names it the other way.
    dot = page.locator("#map circle.detection[data-index='0']")
    assert dot.get_attribute("data-tissue").startswith("diseased")
    dot.click(button="right")
    page.wait_for_selector("#map circle.detection[data-index='0'][data-tissue='named healthy']")
    _key(page, "a")  # confirm, by key: an edit, naming detection 0 healthy
    reviewed = None
    for _ in range(100):
        got = _events(server, tid, "DetectionsReviewed")
        if got:
            reviewed = got[0]
            break
        time.sleep(0.1)
    assert reviewed is not None and reviewed["action"] == "edit" and reviewed["by"] == "operator (api)"
    assert reviewed["positions"] == item["content"]["positions"]  # nothing dropped, nothing added

    # A plan: its jaw path on the map, a side view with the margin, and in the 3D scene.
    page.wait_for_selector("#pending .item[data-kind=plan]", timeout=60000)
    page.wait_for_selector("#side:not([hidden]) line.margin", state="attached")  # a flat line: never "visible"
    assert page.locator("#map polyline.plan").count() == 1
    text = page.inner_text("#pending .item[data-kind=plan]")
    assert "mm" in text and ("fragment" in text or "safe pose" in text)
    # The 3D scene says what waits (its label on the path is drawn in WebGL: test_console_scene).
    page.frame_locator("#console").get_by_text("Waiting for you: plan").first.wait_for(timeout=30000)
    _shot(page, "q2-plan-in-context")
    # Seen: the rest is about the questions, and software WebGL redrawing the scene would take a core.
    page.route("**/scene/**", lambda route: route.abort())
    page.locator("#console").evaluate("(el) => { el.src = 'about:blank'; }")
    _key(page, "r")  # rejected, by key
    for _ in range(100):
        if any(r["action"] == "reject" for r in _events(server, tid, "PlanReviewed")):
            break
        time.sleep(0.1)
    assert [r["by"] for r in _events(server, tid, "PlanReviewed") if r["action"] == "reject"] == ["operator (api)"]

    # Left unanswered, both arms' plans wait at once (each holds its own arm): Tab moves between
    # them; then everything waiting is approved at once, until the trial is done.
    page.wait_for_selector("#pending .queue:not([hidden]) li:nth-child(2)", timeout=60000)
    first = page.get_attribute("#pending .queue li.current", "data-id")
    _key(page, "Tab")
    page.wait_for_selector(f"#pending .queue li.current:not([data-id='{first}'])")
    _shot(page, "q3-two-questions-tab")
    approved = 0
    t0 = time.time()
    while time.time() - t0 < 240:
        status = server.call("GET", f"/api/trials/{tid}", token=RE)[1]["status"]  # type: ignore[index]
        if status != "running":
            break
        if page.locator("#pending .item").count():
            _key(page, "Shift+A")
            approved += 1
        time.sleep(0.2)
    assert approved
    by = {r["by"] for r in _events(server, tid, "PlanReviewed") if r["action"] == "approve"}
    assert "operator (api)" in by
    trial = server.wait_for(tid, ("done", "failed", "cancelled"))
    k = trial["metrics"]["contacts_by_kind"]  # a grasp's touch of the surface is apart
    assert trial["status"] == "done" and k["arm_arm"] == k["receptacle"] == k["surface_shaft_wrist"] == 0, k
    # The end-of-trial summary: what was removed, the time per fragment, the person's decisions.
    page.wait_for_selector("#summary:not([hidden])", timeout=20000)
    summary = page.inner_text("#summary")
    assert f"{trial['metrics']['fragments_removed']}/2" in summary and "Your decisions" in summary
    _shot(page, "q4-end-of-trial-summary")


def test_the_estop_banner_and_the_lost_connection_banner(server, page):  # noqa: F811 - the shared fixture
    page.wait_for_selector("#start-submit:enabled")
    _key(page, "Space")  # the e-stop, by key
    page.wait_for_selector("#estop-banner:not([hidden])")
    assert "E-STOP ENGAGED" in page.inner_text("#estop-banner")
    page.wait_for_selector("#start-submit:disabled")
    assert "e-stop" in page.get_attribute("#start-submit", "title")
    _, state = server.call("GET", "/api/estop", token=RE)
    assert state["engaged"] is True  # type: ignore[index]
    _shot(page, "q5-estop-banner")
    page.click("#estop-reset")
    page.wait_for_selector("#estop-banner[hidden]", state="attached")
    page.wait_for_selector("#start-submit:enabled")
    # The server goes away: the page says so, and no longer claims the e-stop is clear.
    assert page.locator("#lost-banner[hidden]").count() == 1
    server.proc.send_signal(signal.SIGKILL)
    server.proc.wait(timeout=10)
    page.wait_for_selector("#lost-banner:not([hidden])", timeout=10000)
    assert "unknown" in page.inner_text("#estop-state")
    _shot(page, "q6-connection-lost")
