"""The web pages in a real browser (headless Chromium), as a user would use them: find a
library, open a version and its atlas, try a task (with a spec error first), read the
selection, watch a job run and cancel it, and read the API docs, all with the network beyond
127.0.0.1 blocked. Screenshots of each page go to the artifacts directory (conftest)."""

from __future__ import annotations

import re

from playwright.sync_api import Page, expect

from tests.browser.support import TAG, TINY, Site, Watch, image_loaded, live_pretrain, shoot
from tests.service.support import TOKEN

SHIPPED = "planar-default"  # the shipped library the server registers at start
ERROR_TASK = '{"reward": "-dist(pos, [50, 20]) + foo"}'
GOOD_TASK = (
    '{"waypoints": [{"goal": {"feature": "pos", "target": [80, 0]}, "steps": 100},\n'
    '               {"goal": {"feature": "pos", "target": [80, 80]}, "steps": 100}]}'
)


def test_find_a_library_and_open_a_version(page: tuple[Page, Watch], site: Site) -> None:
    pg, _ = page
    pg.goto("/")
    expect(pg.locator("h1")).to_have_text("skillmatch")
    shoot(pg, site, "01-home")
    pg.get_by_role("link", name="Libraries", exact=True).first.click()
    expect(pg).to_have_url(re.compile(r"/ui/libraries$"))
    pg.get_by_role("searchbox").fill(TAG)  # a tag of the tiny library's version
    pg.get_by_role("button", name="Search").click()
    rows = pg.locator("#libraries tbody tr")
    expect(rows).to_have_count(1)
    expect(rows.first).to_contain_text(TINY)
    expect(rows.first).to_contain_text("stable → 1")
    shoot(pg, site, "02-libraries-search")
    rows.first.get_by_role("link", name=TINY).click()

    expect(pg.locator("h1")).to_have_text(TINY)
    expect(pg.locator("#versions tbody tr")).to_have_count(1)
    expect(pg.locator("#versions")).to_contain_text("pretrain")  # lineage: the producing job
    expect(pg.locator("#alias-history")).to_contain_text("stable")
    shoot(pg, site, "03-library")
    pg.locator("#versions").get_by_role("link", name="v1").click()

    expect(pg.locator("h1")).to_have_text(f"{TINY}@1")
    image_loaded(pg, "#atlas")
    image_loaded(pg, "#training")
    expect(pg.locator("#files")).to_contain_text("policy.safetensors")
    pg.get_by_role("button", name="Verify checksums").click()
    expect(pg.locator("#verify-result")).to_contain_text("files match their sha256")
    shoot(pg, site, "04-version-tiny")


def test_shipped_library_version(page: tuple[Page, Watch], site: Site) -> None:
    """The shipped library: no job produced it, its atlas comes from its dynamics model."""
    pg, _ = page
    pg.goto(f"/ui/libraries/{SHIPPED}")
    pg.locator("#versions").get_by_role("link", name="v1").click()
    expect(pg.locator("h1")).to_have_text(f"{SHIPPED}@1")
    image_loaded(pg, "#atlas")
    expect(pg.locator("#training")).to_have_count(0)  # no pretraining job recorded here
    expect(pg.locator("details", has_text="Dynamics model")).to_contain_text("held_out.r2")
    shoot(pg, site, "04-version-shipped")


def test_try_a_task_with_an_error_then_without(page: tuple[Page, Watch], site: Site) -> None:
    pg, watch = page
    pg.goto(f"/ui/libraries/{SHIPPED}")
    form = pg.locator("#try-form")
    form.locator("textarea[name=spec]").fill(ERROR_TASK)
    watch.allow.append(f"/ui/libraries/{SHIPPED}/try")  # the form's answer to a bad spec is a 422
    form.get_by_role("button", name="Select a skill").click()
    error = pg.locator("#spec-error")
    expect(error).to_contain_text("unknown feature 'foo'")
    expect(error.locator(".err-span")).to_have_text("foo")
    # Retried: the DOM can answer before the page's stylesheet has been applied.
    expect(error.locator(".err-span")).to_have_css("text-decoration-line", re.compile("underline"))
    shoot(pg, site, "05-try-spec-error")

    form = pg.locator("#try-form")
    expect(form.locator("textarea[name=spec]")).to_have_value(ERROR_TASK)  # kept for editing
    form.locator("textarea[name=spec]").fill(GOOD_TASK)
    form.locator("select[name=metric]").select_option("epic")
    form.get_by_role("button", name="Select a skill").click()

    expect(pg).to_have_url(re.compile(r"/ui/selections/[0-9a-f]{32}$"))
    expect(pg.locator("h1")).to_contain_text(f"{SHIPPED}@1")
    expect(pg.locator("#task-spec")).to_contain_text('"waypoints"')
    expect(pg.locator("#answer")).to_contain_text("epic")
    expect(pg.locator("#segments tbody tr")).to_have_count(2)
    image_loaded(pg, "#path")
    for i in range(pg.locator("img.landscape").count()):
        image_loaded(pg, f"#landscape-{i}")
    shoot(pg, site, "06-selection")
    pg.goto("/ui/selections")
    expect(pg.locator("tbody tr").first).to_contain_text("2 waypoints")


def test_finished_job_page(page: tuple[Page, Watch], site: Site) -> None:
    pg, _ = page
    pg.goto("/ui/jobs?status=succeeded")
    expect(pg.locator("#jobs tbody tr")).to_have_count(1)
    pg.locator("#jobs tbody tr").first.get_by_role("link").first.click()
    expect(pg.locator("#job-status")).to_have_text("succeeded")
    expect(pg.locator("#job-registered")).to_contain_text(f"{TINY}@1")
    expect(pg.locator("#event-log")).to_contain_text("registered")
    image_loaded(pg, "#curve")
    shoot(pg, site, "07-job-finished")


def test_watch_a_job_run_and_cancel_it(page: tuple[Page, Watch], site: Site) -> None:
    pg, _ = page
    job_id = live_pretrain(site)
    pg.goto(f"/ui/jobs/{job_id}")
    pg.evaluate("window.__sameDocument = true")  # gone if the page reloads
    progress = pg.locator("#job-progress-text")
    first = progress.text_content()
    # The poller moves the progress on without a reload, at least twice.
    pg.wait_for_function(
        "t => { const p = document.getElementById('job-progress-text').textContent;"
        " return /^\\d+ \\/ \\d+$/.test(p) && p !== t && !p.startsWith('0 '); }",
        arg=first,
        timeout=60_000,
    )
    seen = progress.text_content()
    pg.wait_for_function(
        "t => document.getElementById('job-progress-text').textContent !== t",
        arg=seen,
        timeout=60_000,
    )
    assert pg.evaluate("window.__sameDocument === true")
    expect(pg.locator("#job-status")).to_have_text("running")
    expect(pg.locator("#event-log")).to_contain_text("pretraining CIC")
    # The learning curve is redrawn as metric points arrive (the placeholder is 120 px high).
    pg.wait_for_function(
        "() => document.getElementById('curve').naturalHeight > 200", timeout=60_000
    )
    shoot(pg, site, "08-job-running")

    pg.locator("#cancel-form input[name=token]").fill(TOKEN)
    pg.get_by_role("button", name="Cancel job").click()
    expect(pg.locator("#job-status")).to_have_text("canceled", timeout=60_000)
    expect(pg.locator("#cancel-form")).to_have_count(0)


def test_api_docs_render_offline(page: tuple[Page, Watch], site: Site) -> None:
    pg, watch = page
    pg.goto("/docs")
    ops = pg.locator(".opblock")
    expect(ops.first).to_be_visible(timeout=30_000)
    assert ops.count() >= 17
    expect(pg.locator(".opblock-summary-path", has_text="/select").first).to_be_visible()
    shoot(pg, site, "09-docs")
    assert not watch.blocked
