"""The console page in a real browser (Playwright driving Debian's chromium) against a real server.

A surgeon's session: open the dashboard, start a supervised two-arm trial, confirm the
detections and approve the plans in the page, take an arm, move it, hand it back, see the
trial finish and its row in the CSV export. Screenshots are kept in ``test-artifacts/browser``.
"""

from __future__ import annotations

import os
import re
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import page_box

from bench.api import ServerProcess
from bench.browser import CHROMIUM, launch

OP, RE = "operator-token-for-browser", "researcher-token-for-browser"
ARTIFACTS = Path(__file__).resolve().parents[1] / "test-artifacts" / "browser"

if not CHROMIUM.exists() and not os.environ.get("DEBRIDE_REQUIRE_BROWSER"):
    pytest.skip("Debian's chromium is not installed (.ci/run installs it)", allow_module_level=True)

playwright_sync = pytest.importorskip("playwright.sync_api")
pytestmark = pytest.mark.slow


@pytest.fixture
def server(tmp_path, calibration_file):
    s = ServerProcess(tmp_path, calibration_file, OP, RE, console=True).start()
    yield s
    if s.proc is not None and s.proc.poll() is None:
        s.stop()


@pytest.fixture
def browser():
    with playwright_sync.sync_playwright() as p:
        b = launch(p)
        yield b
        b.close()


def _open(browser, server, token, scene: bool = False):
    """The console page signed in with ``token``. Without ``scene`` the 3D scene's frame is
    refused: software WebGL redrawing it takes most of a core that the tests not about it need
    (the tests of the scene in the page ask for it)."""
    page = browser.new_page(viewport={"width": 1400, "height": 1100}, accept_downloads=True)
    if not scene:
        page.route("**/scene/**", lambda route: route.abort())
    page.goto(f"http://127.0.0.1:{server.port}/")
    page.fill("#token", token)
    page.dispatch_event("#token", "change")
    return page


def _says(page, text: str, timeout: float = 30000) -> None:
    """Wait until the page's message line says ``text`` (a locator, not an evaluated string: the
    page's Content-Security-Policy refuses eval, as it should)."""
    page.locator("#message", has_text=text).wait_for(timeout=timeout)


def _shot(page, name: str) -> None:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / f"{name}.png"), full_page=True)


def _contacts(server, tid):
    """The trial's contact episodes as stored (bodies, kind, when, depth): what a failure shows."""
    import sqlite3

    with sqlite3.connect(server.folder / "d.sqlite") as db:
        return db.execute("SELECT * FROM contacts WHERE trial_id = ?", (tid,)).fetchall()


def _events(server, tid, kind):
    _, out = server.call("GET", f"/api/trials/{tid}/events?limit=10000", token=RE)
    return [e["payload"] for e in out["events"] if e["kind"] == kind]  # type: ignore[index]


def test_a_surgeon_supervises_a_two_arm_trial_in_the_page(server, browser, tmp_path):
    from playwright.sync_api import TimeoutError as PlaywrightTimeout

    page = _open(browser, server, OP)
    page.wait_for_selector("#role.operator")
    _shot(page, "1-dashboard")
    page.select_option("#start-form select[name=arms]", "2")
    page.fill("#start-form input[name=fragments]", "2")
    page.fill("#start-form input[name=seed]", "8")
    page.select_option("#start-form select[name=supervision]", "confirm-plans")
    page.select_option("#start-form select[name=pace]", "16")
    page.click("#start-form button[type=submit]")
    page.wait_for_selector("#trial-table tbody tr[data-id='1']")
    tid = 1

    decided = {"detections": 0, "plan": 0}
    clicked = {"detections": 0, "plan": 0}  # every click tried on an answer, whether or not its message was seen
    took = moved = handed_back = edited = False
    t0 = time.time()
    while time.time() - t0 < 300:
        row = page.query_selector(f"#trial-table tbody tr[data-id='{tid}'] td:nth-child(3)")
        status = row.inner_text() if row else ""
        if status in ("done", "failed", "cancelled"):
            break
        # The page redraws its questions as they come: a locator finds the button again at each use.
        answer = (
            "#pending .item button[data-action=confirm-detections], #pending .item button[data-action=approve-plan]"
        )
        button = page.locator(answer).first if page.locator(answer).count() else None
        # A question holds only its arm: the surgeon may take the other arm while one waits. A map
        # click while detections are shown would add a detection, so the arm is sent when none are.
        if status == "running" and decided["plan"] >= 2 and not took:
            page.click(".arm[data-arm=right] button[data-act=manual]")
            page.wait_for_selector(".arm[data-arm=right] .mode.manual")
            took = True
        elif took and not moved and page.query_selector("#pending .item[data-kind=detections]") is None:
            box = page_box(page, "#map rect.workspace")  # where a manual target may go
            page.mouse.click(box["x"] + box["width"] * 0.8, box["y"] + box["height"] * 0.25)  # right, towards the back
            try:
                _says(page, "going to", timeout=5000)
                moved = True
                _shot(page, "3-right-arm-manual")
            except PlaywrightTimeout:
                pass  # a question came first: answer it, then click again
        elif moved and not handed_back and any(s["stage"] == "manual" for s in _events(server, tid, "StepExecuted")):
            page.click(".arm[data-arm=right] button[data-act=auto]")
            page.wait_for_selector(".arm[data-arm=right] .mode:not(.manual)")
            handed_back = True
        elif button is not None:
            try:
                kind = (
                    "detections"
                    if button.get_attribute("data-action", timeout=2000) == "confirm-detections"
                    else "plan"
                )
            except PlaywrightTimeout:
                continue  # answered or withdrawn meanwhile
            if sum(decided.values()) == 0:
                _shot(page, "2-detections-to-confirm")
                # The surgeon rejects detection 0 with a click and adds one by clicking the surface beside it.
                _, pending = server.call("GET", f"/api/trials/{tid}/pending", token=RE)
                shown_id = page.get_attribute("#pending .item[data-kind=detections]", "data-id", timeout=2000)
                if shown_id is None:
                    continue
                item = next((i for i in pending["pending"] if str(i["id"]) == shown_id), None)  # type: ignore[index]
                if item is None:
                    continue  # answered or withdrawn meanwhile
                shown = item["content"]["positions"]
                circle = page.locator("#map circle.detection[data-index='0']")  # found again: the map redraws live
                c = circle.bounding_box(timeout=2000)
                if c is None:
                    continue  # the question went (withdrawn): the next one
                centres = [
                    (b["x"] + b["width"] / 2, b["y"] + b["height"] / 2)
                    for k in range(page.locator("#map circle.detection").count())
                    if (b := page.locator("#map circle.detection").nth(k).bounding_box()) is not None
                ]
                cx, cy = c["x"] + c["width"] / 2, c["y"] + c["height"] / 2
                # 14 px beside it, on a side where no other detection's circle would take the click
                dx, dy = next(
                    (
                        d
                        for d in ((14, 0), (-14, 0), (0, 14), (0, -14))
                        if all(np.hypot(cx + d[0] - x, cy + d[1] - y) > 12 for x, y in centres)
                    ),
                    (14, 0),
                )
                try:  # the map redraws live: under load the circle may not hold still long enough
                    circle.click(timeout=5000)
                except PlaywrightTimeout:
                    continue  # the question stays: the next pass clicks again
                page.mouse.click(cx + dx, cy + dy)
                page.wait_for_selector("#map path.added")
                _shot(page, "2b-detections-edited")
                edited = True
            page.evaluate("() => { document.querySelector('#message').textContent = ''; }")
            clicked[kind] += 1  # before: a click that times out as the page redraws may still have landed
            try:
                button.click(timeout=3000)  # decided when the page says it was taken (one withdrawn meanwhile is not)
            except PlaywrightTimeout:
                continue
            page.locator("#message", has_text=re.compile("done|refused")).wait_for(timeout=30000)
            decided[kind] += "refused" not in page.inner_text("#message")
        time.sleep(0.1)
    _shot(page, "4-finished")
    _, trial = server.call("GET", f"/api/trials/{tid}", token=RE)
    assert trial["status"] == "done", trial  # type: ignore[index]
    assert trial["metrics"]["fragments_removed"] == 2  # type: ignore[index]
    assert decided["detections"] >= 1 and decided["plan"] >= 2, decided
    assert (took, moved, handed_back) == (True, True, True)
    # What the page did is what the trial recorded: the edit (one dropped, one added 14 px = a few
    # mm beside it), the person's approvals, and the arm handed over and back.
    assert edited
    first = _events(server, tid, "DetectionsReviewed")[0]
    assert first["action"] == "edit" and first["by"] == "operator (api)" and len(first["positions"]) == len(shown)
    kept = [p for p in first["positions"] if p not in shown]
    assert len(kept) == 1 and shown[0] not in first["positions"]  # detection 0 out, one new one in...
    gap = np.hypot(kept[0][0] - shown[0][0], kept[0][1] - shown[0][1])
    assert 0.002 < gap < 0.012  # ...where the surgeon clicked, beside it
    reviews = _events(server, tid, "PlanReviewed")
    # Each approval the page saw taken is a review by the operator, but for one race: a plan of the
    # right arm approved just as the arm is taken by hand is withdrawn by the trial (the answer,
    # already on its way, is then not used), so at most one per hand-over goes unrecorded.
    by_api = sum(r["by"] == "operator (api)" for r in reviews)
    handovers = sum(m["mode"] == "manual" for m in _events(server, tid, "ModeChanged"))
    # And every review by the operator came from a click in this page (no other client answers),
    # though the loop may miss the message of an approval the server took as the page redraws.
    assert decided["plan"] <= by_api + handovers
    # (a click is counted under the kind its button had just before: a redraw may swap the two)
    detections_by_api = sum(r["by"] == "operator (api)" for r in _events(server, tid, "DetectionsReviewed"))
    assert by_api + detections_by_api <= sum(clicked.values()), (by_api, detections_by_api, clicked)
    assert {r["by"] for r in reviews} <= {"operator (api)", "corridor", "operator (by hand)"}
    assert {r["arm"] for r in reviews if r["by"] == "operator (by hand)"} <= {"right"}  # the arm taken, never asked
    assert [(m["arm"], m["mode"]) for m in _events(server, tid, "ModeChanged")] == [
        ("right", "manual"),
        ("right", "auto"),
    ]
    # Table I in the page, then the trial's row in the CSV export.
    page.check(f"#trial-table tbody tr[data-id='{tid}'] input[type=checkbox]")
    page.click("#report-btn")
    page.wait_for_selector("#table1")
    page.wait_for_selector("#breakdown rect")
    _shot(page, "5-table1")
    with page.expect_download() as download:
        page.click("button[data-export=trials]")
    path = tmp_path / "trials.csv"
    download.value.save_as(path)
    lines = path.read_text().strip().splitlines()
    assert len(lines) == 2 and lines[1].startswith(f"{tid},")


def test_a_page_action_without_the_operator_token_moves_nothing(server, browser):
    status, created = server.call("POST", "/api/trials", {"arms": 2, "fragments": 2, "seed": 3, "pace": 1})
    tid = created["id"]  # type: ignore[index]
    server.wait_for(tid, ("running",))
    page = _open(browser, server, RE)
    page.wait_for_selector("#role.researcher")
    controls = [".arm[data-arm=left] button[data-act=manual]", "#estop", "#start-submit", "#apply-supervision"]
    for sel in controls:  # disabled, saying why (once the role is known: before, they say to enter a token)
        page.wait_for_selector(f"{sel}:disabled[title*='researcher role']")
        assert page.is_disabled(sel)
    page.locator("body").press("Space")  # the e-stop's key does nothing for a researcher either
    page.locator("body").press("a")
    page.fill("#token", "")
    page.dispatch_event("#token", "change")
    page.wait_for_selector("#role:not(.researcher)")
    for sel in controls:
        page.wait_for_selector(f"{sel}:disabled")
        assert "enter a token" in page.get_attribute(sel, "title")
    _shot(page, "6-disabled-without-operator-token")
    # The server refuses the same actions by itself: the page's disabled buttons are a courtesy.
    assert server.call("POST", "/api/arms/left/mode", {"mode": "manual"}, token=RE)[0] == 403
    assert server.call("POST", "/api/estop", token=RE)[0] == 403
    assert server.call("POST", "/api/arms/left/mode", {"mode": "manual"}, token=None)[0] == 401
    server.call("POST", f"/api/trials/{tid}/cancel")
    server.wait_for(tid, ("cancelled", "done"))
    assert _events(server, tid, "ModeChanged") == []  # no arm changed hands
    _, estop = server.call("GET", "/api/estop", token=RE)
    assert estop["engaged"] is False  # type: ignore[index]


def test_a_surgeon_lets_a_faulty_arm_go_on_and_then_keeps_it_halted_in_the_page(server, browser):
    """A stalled elbow halts the left arm and the page asks; the first time the surgeon lets it
    go on, the second (the joint still stalled) keeps it halted; the right arm finishes."""
    sets = ["execution.compute_charge=fixed", "faults.stall_joint=1", "faults.stall_at_s=8"]
    body = {"arms": 2, "fragments": 4, "seed": 3, "profile": "fast", "pace": 16, "overrides": sets}
    _, created = server.call("POST", "/api/trials", body)
    tid = created["id"]  # type: ignore[index]
    page = _open(browser, server, OP)
    page.wait_for_selector("#role.operator")
    clicks = []
    for action in ("resume-arm", "keep-halted"):
        item = page.wait_for_selector("#pending .item[data-kind=fault]", timeout=120000)
        assert "halted for a fault" in item.inner_text() and "left" in item.inner_text()
        if not clicks:
            _shot(page, "7-fault-asked")
        page.evaluate("() => { document.querySelector('#message').textContent = ''; }")
        page.click(f"#pending button[data-action={action}]")
        _says(page, "done")
        clicks.append(action)
        page.wait_for_selector("#pending .item[data-kind=fault]", state="detached", timeout=30000)
    trial = server.wait_for(tid, ("done", "failed", "cancelled"))
    assert trial["status"] == "done" and trial["metrics"]["stop_reason"] == "halted", trial
    faults = _events(server, tid, "ArmFaulted")
    answers = [a for a in _events(server, tid, "FaultAnswered") if a["kind"] == "fault"]  # not the back-offs
    assert [f["arm"] for f in faults] == ["left", "left"]
    assert [(a["action"], a["by"]) for a in answers] == [("approve", "operator (api)"), ("reject", "operator (api)")]
    steps = _events(server, tid, "StepExecuted")
    assert not [s for s in steps if s["arm"] == "left" and s["t_start"] > faults[1]["t"]]  # halted for good
    k = trial["metrics"]["contacts_by_kind"]  # a grasp's touch of the surface is apart
    seen = "\n".join(map(str, [k, *_contacts(server, tid), *_events(server, tid, "FaultAnswered")]))
    assert trial["status"] == "done" and k["arm_arm"] == k["surface_shaft_wrist"] == 0, seen
    holds = trial["metrics"]["watchdog_holds"]
    if k["receptacle"] and holds:  # a loaded server's watchdog held the arms: see the README's fault table
        pytest.xfail(f"the watchdog held the arms {holds} times and the stall's step then met the receptacle:\n{seen}")
    assert k["receptacle"] == 0, seen


def _empty_trials(server, seeds_and_profiles) -> list[int]:  # noqa: ANN001
    """One-arm trials of no fragment (a second each), one per (seed, profile), run to their end."""
    made = []
    for seed, prof in seeds_and_profiles:
        status, created = server.call(
            "POST", "/api/trials", {"arms": 1, "fragments": 0, "seed": seed, "profile": prof}, token=OP
        )
        assert status == 201, created
        made.append(created["id"])  # type: ignore[index]
    for tid in made:
        server.wait_for(tid, ("done", "failed"))
    return made


def test_the_trials_table_sorts_by_a_column_and_shows_only_what_matches_the_filter(server, browser):
    """Three trials of different seeds and profiles: a click on ``seed`` orders them by it (again:
    the other way), and typing in the filter hides the rows that do not match."""
    made = _empty_trials(server, ((7, "fast"), (2, "paper"), (5, "fast")))
    page = _open(browser, server, RE)
    for tid in made:
        page.wait_for_selector(f"#trial-table tbody tr[data-id='{tid}']")

    def shown() -> list[tuple[str, str]]:  # (seed, profile) of the visible rows, top to bottom
        rows = page.locator("#trial-table tbody tr:not([hidden])")
        return [
            (rows.nth(k).locator("td").nth(6).inner_text(), rows.nth(k).locator("td").nth(4).inner_text())
            for k in range(rows.count())
        ]

    page.click("#trial-table th[data-sort='5']")  # seed: a number, largest first
    page.wait_for_selector("#trial-table th[data-sort='5'][data-order='descending']")
    assert shown() == [("7", "fast"), ("5", "fast"), ("2", "paper")]
    page.click("#trial-table th[data-sort='5']")
    page.wait_for_selector("#trial-table th[data-sort='5'][data-order='ascending']")
    assert shown() == [("2", "paper"), ("5", "fast"), ("7", "fast")]
    page.fill("#trial-filter", "fast")
    assert shown() == [("5", "fast"), ("7", "fast")]
    page.fill("#trial-filter", "paper api")
    assert shown() == [("2", "paper")]
    page.fill("#trial-filter", "")
    assert len(shown()) == 3
    assert page.locator("#trial-table button.edit").first.is_disabled()  # a researcher reads, writes nothing
    _shot(page, "6-trials-table-sorted")


def test_the_operator_writes_notes_and_labels_in_the_table_and_an_export_takes_what_it_shows(server, browser):
    """A note (then a newer one) and a failure mode written in a row's cells are kept by the API,
    the older note too; a ticked row the filter hides is not exported."""
    made = _empty_trials(server, ((7, "fast"), (2, "paper")))
    seven, two = made
    page = _open(browser, server, OP)
    row = page.locator(f"#trial-table tbody tr[data-id='{two}']")
    row.wait_for()
    for text in ("jaws slipped on the second fragment", "checked again: the first fragment"):
        row.locator("button[data-edit=note]").click()
        row.locator("input.field").fill(text)
        row.locator("input.field").press("Enter")
        row.locator("td", has_text=text).wait_for()
    row.locator("button[data-edit=label]").click()
    row.locator("select.field").select_option("grasp_failure")
    row.locator("td", has_text="grasp_failure").wait_for()
    _, notes = server.call("GET", f"/api/trials/{two}/notes", token=RE)
    assert [n["text"] for n in notes["notes"]] == [  # type: ignore[index]
        "jaws slipped on the second fragment",
        "checked again: the first fragment",
    ]  # the older note is kept
    _, failures = server.call("GET", f"/api/trials/{two}/failures", token=RE)
    assert [(f["mode"], f["source"], f["by"]) for f in failures["failures"]] == [  # type: ignore[index]
        ("grasp_failure", "person", "operator")
    ]
    _, listed = server.call("GET", "/api/trials", token=RE)
    mine = next(t for t in listed["trials"] if t["id"] == two)  # type: ignore[index]
    assert (mine["note"], mine["notes"], mine["labels"]) == ("checked again: the first fragment", 2, ["grasp_failure"])

    # A ticked row the filter hides is not exported: with none shown ticked, the rows shown are.
    page.check(f"#trial-table tbody tr[data-id='{seven}'] input[type=checkbox]")
    page.fill("#trial-filter", "paper")
    with page.expect_download() as got:
        page.click("button[data-export=trials]")
    rows = Path(got.value.path()).read_text().strip().splitlines()
    header = rows[0].split(",")
    assert [r.split(",")[header.index("trial_id")] for r in rows[1:]] == [str(two)]
    page.fill("#trial-filter", "")
    with page.expect_download() as got:
        page.click("button[data-export=trials]")
    rows = Path(got.value.path()).read_text().strip().splitlines()
    assert [r.split(",")[header.index("trial_id")] for r in rows[1:]] == [str(seven)]  # ticked and shown
    _shot(page, "6-trials-table-notes")


def test_a_past_trial_is_replayed_in_the_page_from_its_recording(server, browser):
    """A finished trial, replayed: the map and the 3D scene show the arms where the recording had
    them at the time the slider says, the event list stops there, and play at 16x moves the time on."""
    status, created = server.call(
        "POST", "/api/trials", {"arms": 2, "fragments": 2, "seed": 3, "profile": "fast"}, token=OP
    )
    tid = created["id"]  # type: ignore[index]
    trial = server.wait_for(tid, ("done", "failed"))
    assert trial["status"] == "done" and trial["recording"]
    page = _open(browser, server, OP, scene=True)  # the operator watches the 3D scene (serve --scene-viewers)
    page.check(f"#trial-table tbody tr[data-id='{tid}'] input[type=checkbox]")
    page.click("#replay-btn")
    page.wait_for_selector("#replay:not([hidden])")

    def at(t: float) -> tuple[float, list[str]]:
        page.locator("#replay-slider").evaluate(
            f"(el) => {{ el.value = '{t}'; el.dispatchEvent(new Event('input')); }}"
        )
        page.wait_for_function(
            f"() => Math.abs(parseFloat(document.querySelector('#map').dataset.replayT) - {t}) < 0.35"
        )
        shown = float(page.get_attribute("#map", "data-replay-t"))
        arms = [
            page.locator("#map line[stroke-linecap=round]").nth(k).get_attribute("x2")
            for k in range(page.locator("#map line[stroke-linecap=round]").count())
        ]
        return shown, arms

    _, view = server.call("GET", f"/api/trials/{tid}/replay?t=4", token=RE)
    t4, arms4 = at(4.0)
    assert t4 == pytest.approx(view["t"]) and len(arms4) == 8  # type: ignore[index]  # both arms, four segments each
    # The 3D scene follows the same time, drawn from the same recording.
    page.wait_for_function(
        f"() => Math.abs(parseFloat(document.querySelector('#replay-scene').dataset.t) - {t4}) < 1e-6"
    )
    _, info = server.call("GET", "/api/console", token=RE)
    assert info["replaying"] == tid and info["replay_t"] == pytest.approx(t4)  # type: ignore[index]
    t9, arms9 = at(9.0)
    assert t9 > t4 and arms9 != arms4  # the arms moved between the two times
    page.wait_for_function(
        f"() => Math.abs(parseFloat(document.querySelector('#replay-scene').dataset.t) - {t9}) < 1e-6"
    )
    _, info = server.call("GET", "/api/console", token=RE)
    assert info["replay_t"] == pytest.approx(t9)  # type: ignore[index]
    times = [float(li.split(" s ")[0]) for li in page.locator("#replay-events li").all_inner_texts()]
    assert times and max(times) <= 9.0 + 1e-9
    _, events = server.call("GET", f"/api/trials/{tid}/events?limit=10000", token=RE)
    before = [e["t"] for e in events["events"] if e["t"] <= 9.0]  # type: ignore[index]
    assert max(times) == pytest.approx(max(before), abs=0.006)  # the list stops where the slider is
    page.locator("#replay-slider").evaluate("(el) => { el.value = '0'; el.dispatchEvent(new Event('input')); }")
    page.select_option("#replay-speed", "16")
    page.click("#replay-play")
    page.wait_for_function("() => parseFloat(document.querySelector('#replay-slider').value) > 3")
    page.click("#replay-play")  # pause
    _shot(page, "7-replay")
    status, _ = server.call("GET", "/api/trials/99999/replay?t=1", token=RE)
    assert status == 404
