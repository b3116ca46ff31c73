"""The HTML report in a real browser: headless Chromium (Debian's ``chromium``) through playwright.

At 1400 px and 420 px wide: no console error, every image decoded (``naturalWidth > 0``), every
table-of-contents link brings its section to the top of the window, and nothing is wider than
the window. Screenshots go to the test's temporary folder. Without Chromium or playwright the
test is skipped, saying which is missing (``.ci/run`` installs Chromium, so CI runs it).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from fulcrum_analysis.io import write_session
from fulcrum_analysis.report.cohort import report_cohort
from fulcrum_analysis.report.control_section import control_section, control_summary
from fulcrum_analysis.report.patient import PatientOptions
from fulcrum_analysis.sim.control import run_control_study
from tests._report_sessions import make_session

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
WIDTHS = {"wide": 1400, "narrow": 420}


def _browser_or_skip() -> None:
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        pytest.skip("no browser: the playwright package is not installed (pip install -e .[test])")
    if not Path(CHROMIUM).exists():
        pytest.skip(f"no browser: {CHROMIUM} not found (apt-get install -y chromium)")


@pytest.fixture(scope="module")
def index_html(tmp_path_factory: pytest.TempPathFactory) -> Path:
    _browser_or_skip()
    d = tmp_path_factory.mktemp("cohort")
    for k in (1, 2, 3):
        write_session(make_session(f"patient-0{k}", n=900, seed=k), d / f"patient-0{k}.mcap")
    study = run_control_study(0, estimators=("constant", "eq3"))
    out = tmp_path_factory.mktemp("report") / "rep"
    rep = report_cohort(
        d, out, workers=1, options=PatientOptions(window_s=15.0),
        sections=[control_section(study)], extra_summary={"control": control_summary(study)},
    )  # fmt: skip
    return rep.index_html


_TOC_REACHES = """() => {
  // each link, clicked from the bottom of the page, brings its section to the top of the
  // window (or as near as the page's end allows)
  const out = [], root = document.documentElement;
  for (const a of document.querySelectorAll("nav.toc a")) {
    const id = decodeURIComponent(a.getAttribute("href").slice(1));
    const target = document.getElementById(id);
    if (!target) { out.push(id + ": no such section"); continue; }
    window.scrollTo(0, root.scrollHeight);
    window.scrollTo(0, 0);
    a.click();
    const top = target.getBoundingClientRect().top;
    const atEnd = window.scrollY + window.innerHeight >= root.scrollHeight - 2;
    if (!(Math.abs(top) <= 20 || (top > 0 && atEnd)) || !target.checkVisibility()) {
      out.push(id + ": at " + Math.round(top) + " px after its link");
    }
  }
  return out;
}"""


@pytest.mark.parametrize("name", list(WIDTHS))
def test_report_in_chromium(index_html: Path, tmp_path: Path, name: str) -> None:
    from playwright.sync_api import sync_playwright

    width = WIDTHS[name]
    errors: list[str] = []
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": width, "height": 900})
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(str(e)))
            requests: list[str] = []
            page.on("request", lambda r: requests.append(r.url))
            page.goto(index_html.as_uri(), wait_until="load")

            n_images = page.evaluate("document.images.length")
            broken = page.evaluate(
                "Array.from(document.images).filter(i => !(i.complete && i.naturalWidth > 0))"
                ".map(i => i.alt)"
            )
            toc = page.evaluate("Array.from(document.querySelectorAll('nav.toc a')).length")
            unreached = page.evaluate(_TOC_REACHES)
            page.evaluate("window.scrollTo(0, 0)")
            widths = page.evaluate("[document.documentElement.scrollWidth, window.innerWidth]")
            shot = tmp_path / f"report-{name}.png"
            page.screenshot(path=str(shot))
            page.click('nav.toc a[href="#patient-0"]')
            page.screenshot(path=str(tmp_path / f"report-{name}-patient.png"))
        finally:
            browser.close()
    assert errors == []
    assert n_images >= 8  # Fig. 8, the sensitivity figure, the control study's, each session's
    assert broken == []
    assert toc == 1 + 2 + 3 + 1  # summary, control and statistics, three sessions, provenance
    assert unreached == []
    assert widths[0] <= widths[1], f"page {widths[0]} px wide in a {widths[1]} px window"
    assert [u for u in requests if not u.startswith(("file:", "data:"))] == []  # offline
    assert shot.stat().st_size > 10_000
