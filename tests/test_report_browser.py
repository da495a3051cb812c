"""The report in headless Chromium (Debian's ``chromium``): it draws every plot offline, with
no console error, no request but the file itself, and no script from a log run (issue 17)."""

from __future__ import annotations

import io
import json
import re
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from nav_tune.log import Log
from nav_tune.logfile import save_log

from .test_report import EVIL_IMG, EVIL_SCRIPT, TRAJECTORY_PLOTS, evil_log, ok
from .test_tuning import CLEAN

CHROMIUM = shutil.which("chromium")
pytestmark = pytest.mark.skipif(
    CHROMIUM is None,
    reason="Debian's chromium is not installed (.ci/run installs it: apt-get install chromium)",
)
SimLog = Callable[..., Log]


@pytest.fixture(scope="module")
def report(
    simulated_log: SimLog, tmp_path_factory: pytest.TempPathFactory
) -> tuple[Path, dict[str, Any]]:
    """The report (replay and smoother computed by the command) of a short flight whose
    stream, port, message and vehicle-fact names carry script injections, and its numbers."""
    folder = tmp_path_factory.mktemp("report_browser")
    log = folder / "evil.mcap"
    save_log(evil_log(simulated_log("aggressive", 30.0, seed=5, **CLEAN)), log)
    html = folder / "report.html"
    return html, ok("report", log, "-o", html)


# What each drawn plot holds, read back from plotly's own figure objects: by div id, each
# trace's name and x, y (plain arrays: what the report's JSON gave plotly as lists).
TRACES_JS = """
() => Object.fromEntries(Array.from(document.querySelectorAll("div.plot.js-plotly-plot"))
  .map(d => [d.id, d.data.map(t => ({name: t.name || "", x: Array.from(t.x || []),
                                     y: Array.from(t.y || [])}))]))
"""


def _open(html: Path) -> dict[str, Any]:
    """Load ``html`` in Chromium: what it logged, requested and drew (``traces``: see
    :data:`TRACES_JS`), and a screenshot."""
    from playwright.sync_api import sync_playwright  # noqa: PLC0415 - dev dependency

    seen: dict[str, Any] = {"console": [], "requests": [], "dialogs": [], "errors": []}
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 2400})
            page.on("console", lambda m: seen["console"].append((m.type, m.text)))
            page.on("pageerror", lambda e: seen["errors"].append(str(e)))
            page.on("request", lambda r: seen["requests"].append(r.url))

            def dialog(d: Any) -> None:
                seen["dialogs"].append(d.message)
                d.dismiss()

            page.on("dialog", dialog)
            page.goto(html.as_uri(), wait_until="load")
            page.wait_for_function(
                "document.querySelectorAll('div.plot .main-svg').length > 0 && "
                "document.querySelectorAll('div.plot.js-plotly-plot').length === "
                "document.querySelectorAll('div.plot').length",
                timeout=60_000,
            )
            seen["plots"] = page.eval_on_selector_all(
                "div.plot.js-plotly-plot",
                "els => els.map(e => [e.id, (e.layout && e.layout.title && e.layout.title.text) || ''])",
            )
            seen["divs"] = page.eval_on_selector_all("div.plot", "els => els.map(e => e.id)")
            seen["traces"] = page.evaluate(TRACES_JS)
            seen["warnings_text"] = (
                page.inner_text("#warnings") if page.query_selector("#warnings") else ""
            )
            seen["body_text"] = page.inner_text("body")
            seen["screenshot"] = page.screenshot(full_page=False)
        finally:
            browser.close()
    return seen


@pytest.fixture(scope="module")
def opened(report: tuple[Path, dict[str, Any]]) -> dict[str, Any]:
    return _open(report[0])


def test_no_console_error_no_request_no_dialog(
    report: tuple[Path, dict[str, Any]], opened: dict[str, Any]
) -> None:
    errors = [text for kind, text in opened["console"] if kind == "error"]
    assert errors == [] and opened["errors"] == []
    assert opened["requests"] == [report[0].as_uri()]
    assert opened["dialogs"] == []


def test_every_expected_plot_is_drawn(
    report: tuple[Path, dict[str, Any]], opened: dict[str, Any]
) -> None:
    sensors = list(report[1]["estimates"]["replay"]["sensors"])
    expected = [*TRAJECTORY_PLOTS]
    for k in range(len(sensors)):
        expected += [f"innovations-{k}", f"nis-{k}", f"whiteness-{k}"]
    assert opened["divs"] == expected
    drawn = dict(opened["plots"])
    assert list(drawn) == expected  # every div became a plotly plot
    assert drawn["plan"] == "plan (north against east)"
    assert drawn["nis-0"].startswith("GPS position: NIS")


def test_log_strings_show_as_text(opened: dict[str, Any]) -> None:
    """The injections are on the page as the text they are, and ran nothing."""
    body = opened["body_text"]
    assert f"imu.{EVIL_SCRIPT}" in body
    assert EVIL_IMG in body


def test_the_screenshot_is_not_blank(opened: dict[str, Any]) -> None:
    from PIL import Image  # noqa: PLC0415 - dev dependency

    image = np.asarray(Image.open(io.BytesIO(opened["screenshot"])).convert("L"), dtype=float)
    assert image.std() > 10.0  # a blank (white) page has 0
    dark = np.mean(image < 128)
    assert 0.005 < dark < 0.5


def test_the_embedded_numbers_are_the_json(report: tuple[Path, dict[str, Any]]) -> None:
    text = report[0].read_text(encoding="utf-8")
    found = re.search(r'<script type="application/json" id="report-data">(.*?)</script>', text)
    assert found is not None
    numbers = json.loads(found.group(1))
    assert {**numbers, "output": str(report[0])} == report[1]
