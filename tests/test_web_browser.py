"""pineye serve in a real headless Chromium (the system package, driven by Playwright)
against a server this test starts: fill the form, submit, read the dose and the nine-gaze
table from the page, check that the charts load, and save a screenshot of the plan page.

The browser is a system package that pip cannot install: on a machine without Chromium these
tests are skipped, with the reason. Where PINEYE_REQUIRE_BROWSER=1 (.ci/run sets it, after
installing Chromium) a missing Chromium or Playwright FAILS them instead."""

from __future__ import annotations

import os
import shutil
import socket
import threading
import time
from pathlib import Path

import pytest

from pineye.surgery import planning
from pineye.clinical.ninegaze import nine_gaze

# PINEYE_CHROMIUM names another browser binary (or a missing one, to see the skip).
CHROMIUM = (os.environ.get("PINEYE_CHROMIUM") or shutil.which("chromium")
            or "/usr/bin/chromium")
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                  "--no-first-run", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync"]
# The README's screenshot is refreshed only when asked (PINEYE_UPDATE_SCREENSHOT=1): a test run
# must not rewrite a tracked file.
README_SCREENSHOT = (Path(__file__).resolve().parent.parent / "notebooks" / "figures"
                     / "serve_plan.png")
REQUIRE_BROWSER = os.environ.get("PINEYE_REQUIRE_BROWSER") == "1"


def _missing_browser() -> str | None:
    """Why the browser cannot run here, or None."""
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError as exc:
        return f"playwright is not installed ({exc}); pip install -e '.[test]'"
    if not Path(CHROMIUM).exists():
        return f"no Chromium at {CHROMIUM}: apt-get install chromium (.ci/run does)"
    return None


@pytest.fixture(scope="module")
def browser_available():
    """Skip (or, with PINEYE_REQUIRE_BROWSER=1, fail) before the server compiles anything."""
    reason = _missing_browser()
    if reason is not None:
        if REQUIRE_BROWSER:
            pytest.fail(f"{reason} (PINEYE_REQUIRE_BROWSER=1: the browser is required here)")
        pytest.skip(f"{reason}; set PINEYE_REQUIRE_BROWSER=1 to make this a failure")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def server(browser_available):
    import uvicorn

    from pineye.web.app import create_app

    port = _free_port()
    config = uvicorn.Config(create_app(warm=True, allowed_hosts=["127.0.0.1", "localhost"]),
                            host="127.0.0.1", port=port, log_level="warning",
                            access_log=False)
    srv = uvicorn.Server(config)
    thread = threading.Thread(target=srv.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 180  # the warm-up compiles before the port opens
    while not srv.started:
        if not thread.is_alive() or time.monotonic() > deadline:
            pytest.fail("pineye serve did not start")
        time.sleep(0.1)
    yield f"http://127.0.0.1:{port}"
    srv.should_exit = True
    thread.join(timeout=10)


@pytest.fixture(scope="module")
def page(browser_available, tmp_path_factory):
    from playwright.sync_api import sync_playwright

    profile = tmp_path_factory.mktemp("chromium-profile")
    with sync_playwright() as pw:
        context = pw.chromium.launch_persistent_context(
            str(profile), executable_path=CHROMIUM, headless=True, args=CHROMIUM_FLAGS,
            viewport={"width": 1280, "height": 900})
        try:
            yield context.new_page()
        finally:
            context.close()


def test_plan_in_a_real_browser(server, page, tmp_path):
    page.goto(server + "/")
    page.check("input[name=eye][value=right]")
    page.fill("#deviation", "25")
    page.check("input[name=direction][value=exo]")
    page.select_option("#procedure", "unilateral")
    t0 = time.perf_counter()
    page.click("#submit")
    page.wait_for_selector("#result")
    elapsed = time.perf_counter() - t0

    expected = planning.plan(25.0, "exo")
    dose = page.get_attribute("#dose", "data-mm")
    assert float(dose) == pytest.approx(expected.rounded_recession_mm)
    assert f"{expected.rounded_recession_mm:.1f} mm" in page.inner_text("#dose")
    assert "Recess LR" in page.inner_text("#advice")
    assert page.inner_text("#model-pathology") == expected.pathology  # the form's default
    assert page.inner_text("#model-paths") == expected.paths

    ng = nine_gaze(25.0, "exo")
    for table, rows in (("#ninegaze-pre", ng.preop), ("#ninegaze-post", ng.postop)):
        cells = page.query_selector_all(f"{table} td")
        shown = {c.get_attribute("data-position"): float(c.inner_text()) for c in cells}
        assert len(shown) == 9
        for row in rows:
            assert shown[row.position] == pytest.approx(row.horizontal_pd, abs=0.051)
    assert float(page.inner_text("#ninegaze-pre td[data-position=primary]")) == \
        pytest.approx(25.0, abs=0.1)

    for img in ("#hess-chart", "#dose-response"):
        width = page.eval_on_selector(img, "e => e.complete && e.naturalWidth")
        assert width and width > 0, img
    shot = (README_SCREENSHOT if os.environ.get("PINEYE_UPDATE_SCREENSHOT") == "1"
            else tmp_path / "serve_plan.png")
    shot.parent.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(shot), full_page=True)
    assert shot.stat().st_size > 10_000
    assert elapsed < 5.0  # generous: the timings are measured by benchmarks/serve_timings.py


def test_bad_value_refused_in_the_browser(server, page):
    page.goto(server + "/")
    page.fill("#deviation", "abc")
    page.check("input[name=direction][value=exo]")
    page.click("#submit")
    page.wait_for_selector("#error-deviation")
    assert "argument --deviation: invalid float value: 'abc'" in page.inner_text(
        "#error-deviation")
    assert page.input_value("#deviation") == "abc"  # the form keeps what was typed
