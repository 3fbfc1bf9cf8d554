"""Headless Chromium on the review page: open a trial, scrub, submit, reload, restart the server."""

from __future__ import annotations

import re

import pytest
from chromium import CHROMIUM, FLAGS, needs_chromium
from test_review_data import VARIANT_NAMES, make_review_dirs, review_app, serve

from tract_core.eval.reviews import HUMAN, table_from_reviews

NAMES = "|".join(VARIANT_NAMES)
LEAK = re.compile(rf"\b(?:{NAMES})\b|T_[PURF]")

pytestmark = [
    pytest.mark.browser,
    needs_chromium,
]


def test_review_in_the_browser_survives_a_restart(tmp_path):
    from playwright.sync_api import expect, sync_playwright

    results, recordings = make_review_dirs(tmp_path)
    db = tmp_path / "reviews.sqlite"
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=str(CHROMIUM), args=FLAGS)
        page = browser.new_page(viewport={"width": 1400, "height": 900})
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))

        with serve(review_app(results, recordings, db)) as base:
            page.goto(f"{base}/review")
            expect(page.locator("#mode")).to_have_text("blinded")
            page.fill("#reviewer", "ana")
            page.click("#who button")
            run = page.locator("#filter-run option", has_text="run 1").get_attribute("value")
            page.select_option("#filter-run", run)
            expect(page.locator("#trials li")).to_have_count(6)
            page.locator("#trials button").first.click()
            expect(page.locator("#player")).to_be_visible()
            external = page.locator("#view-external")
            expect(external).to_have_attribute("src", re.compile(r"frames/external\?tick=0$"))

            page.locator("#scrub").fill("20")  # scrub the timeline
            expect(page.locator("#clock")).to_have_text("tick 20 · 0.67 s")
            expect(external).to_have_attribute("src", re.compile(r"tick=20$"))
            expect(page.locator("#view-board")).to_have_attribute(
                "src", re.compile(r"frames/board\?tick=15$")
            )
            page.click("#next")  # step one frame
            expect(page.locator("#clock")).to_have_text("tick 21 · 0.70 s")
            page.wait_for_function("document.getElementById('view-external').naturalWidth > 0")
            assert LEAK.search(page.inner_text("body")) is None  # blinded: nothing names the variant
            expect(page.locator("#unblinded")).to_be_hidden()

            # no verdict is chosen for the reviewer, and Submit waits for all three
            expect(page.locator("#annotation input[type=radio]:checked")).to_have_count(0)
            expect(page.locator("#submit")).to_be_disabled()
            expect(page.locator("#form-missing")).to_have_text(
                "choose: phase ambiguity, stall, full-sequence success"
            )
            page.check("input[name=ambiguity][value=yes]")
            page.select_option("#category", "delayed_transition")
            page.click("[data-now=start_s]")
            page.locator("#scrub").fill("35")
            page.click("[data-now=end_s]")
            page.check("input[name=stall][value=yes]")
            expect(page.locator("#submit")).to_be_disabled()
            page.check("input[name=success][value=no]")
            expect(page.locator("#submit")).to_be_enabled()
            page.fill("#note", "gripper closed late")
            page.click("#submit")
            expect(page.locator("#history li")).to_have_count(1)
            expect(page.locator("#unblinded")).to_be_visible()  # submitted: the telemetry is revealed
            assert re.search(r"#trial=[0-9a-f]{16}$", page.url)

            page.reload()
            expect(page.locator("#note")).to_have_value("gripper closed late")
            expect(page.locator("#history li")).to_have_count(1)
            expect(page.locator("#history li").first).to_contain_text("ana v1")

        port = int(base.rsplit(":", 1)[1])  # the same address, so the page's stored reviewer id is kept
        with serve(review_app(results, recordings, db, blinded=False), port) as base:  # a new server, same db
            page.reload()  # the page still shows #trial=<id>
            expect(page.locator("#mode")).to_have_text("unblinded")
            expect(page.locator("#note")).to_have_value("gripper closed late")
            expect(page.locator("#end_s")).to_have_value("1.17")
            expect(page.locator("input[name=stall][value=yes]")).to_be_checked()
            expect(page.locator("#results-trials")).to_contain_text(HUMAN)  # Table I now uses the review
        browser.close()
        assert errors == []

    reviewed = table_from_reviews(results / "table1", db).trials
    rows = [r for r in reviewed.iter_rows(named=True) if r["ambiguity_source"] == HUMAN]
    assert len(rows) == 1 and rows[0]["ambiguity"] is True and rows[0]["stall"] is True
