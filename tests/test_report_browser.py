"""The HTML report in a real browser: headless Chromium (Debian's ``chromium``) through playwright.

At 1280 px and 390 px wide (a laptop, a phone): no console error, every image decoded
(``naturalWidth > 0``), every table-of-contents link brings its section to the top of the
window, and nothing is wider than the window; and the page as a working document (issue 25 §5):
each figure opens its PNG full size on a click, each table and figure links its file, no table
scrolls at 1280 px (Table 1 did, 1990 px in a 1008 px box), one precision per numeric column,
headings in prose, the library versions and the seed in the provenance. Screenshots go to the
test's temporary folder. Without Chromium or playwright the test is skipped, saying which is
missing (``.ci/run`` installs Chromium, so CI runs it)."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest

from fulcrum_analysis.io import write_session
from fulcrum_analysis.report.cohort import report_cohort
from fulcrum_analysis.report.control_section import control_section, control_summary
from fulcrum_analysis.report.patient import PatientOptions
from fulcrum_analysis.sim.control import ControlStudy
from tests._report_sessions import make_session

#: headless Chromium, and a report of three sessions with the control study
pytestmark = pytest.mark.slow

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
WIDTHS = {"wide": 1280, "narrow": 390}


def _browser_or_skip() -> None:
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        pytest.skip("no browser: the playwright package is not installed (pip install -e .[test])")
    if not Path(CHROMIUM).exists():
        pytest.skip(f"no browser: {CHROMIUM} not found (apt-get install -y chromium)")


@contextmanager
def _page(index_html: Path, width: int) -> Iterator[tuple[Any, list[str], list[str]]]:
    """The report open in headless Chromium at ``width`` px: the page, the console and page
    errors it raised, and every URL it requested (both filled while the block runs)."""
    from playwright.sync_api import sync_playwright

    errors: list[str] = []
    requests: list[str] = []
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": width, "height": 900})
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.on("request", lambda r: requests.append(r.url))
            page.goto(index_html.as_uri(), wait_until="load")
            yield page, errors, requests
        finally:
            browser.close()


@pytest.fixture(scope="module")
def index_html(tmp_path_factory: pytest.TempPathFactory, control_study_seed0: ControlStudy) -> Path:
    _browser_or_skip()
    d = tmp_path_factory.mktemp("cohort")
    for k in (1, 2, 3):
        write_session(make_session(f"patient-0{k}", n=900, seed=k), d / f"patient-0{k}.mcap")
    # run_control_study(0), every estimator: Table 1 as wide as the report's (the run's one
    # default study, tests/conftest.py)
    study = control_study_seed0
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
    width = WIDTHS[name]
    with _page(index_html, width) as (page, errors, requests):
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
    assert errors == []
    assert n_images >= 8  # Fig. 8, the sensitivity figure, the control study's, each session's
    assert broken == []
    assert toc == 1 + 2 + 3 + 1  # summary, control and statistics, three sessions, provenance
    assert unreached == []
    assert widths[0] <= widths[1], f"page {widths[0]} px wide in a {widths[1]} px window"
    assert [u for u in requests if not u.startswith(("file:", "data:"))] == []  # offline
    assert shot.stat().st_size > 10_000


_DOCUMENT = r"""() => {
  const rel = el => el.getAttribute("href");
  const figures = Array.from(document.querySelectorAll("figure")).map(f => {
    const a = f.querySelector("img")?.closest("a");
    return {alt: f.querySelector("img")?.alt.slice(0, 40), zoom: a ? rel(a) : null,
            download: Array.from(f.querySelectorAll("figcaption a.download")).map(rel)};
  });
  const tables = Array.from(document.querySelectorAll("table")).map(t => {
    const box = t.closest("div.table"), scroll = t.closest("div.scroll");
    const heads = Array.from(t.querySelectorAll("thead th")).map(th => th.textContent);
    const columns = heads.map((_, k) => Array.from(t.querySelectorAll("tbody tr"))
      .map(tr => tr.children[k]).filter(td => td && !td.classList.contains("text"))
      .map(td => td.textContent));
    return {head: heads.slice(0, 3).join(" | ") || t.textContent.slice(0, 40),
            download: box ? Array.from(box.querySelectorAll(":scope > p a.download")).map(rel) : [],
            scroll: scroll ? [scroll.scrollWidth, scroll.clientWidth,
                              getComputedStyle(scroll).overflowX] : null,
            font: parseFloat(getComputedStyle(t).fontSize), heads, columns};
  });
  const prov = Object.fromEntries(Array.from(document.querySelectorAll("#provenance tr"))
    .map(tr => Array.from(tr.children).map(td => td.textContent.trim()))
    .filter(r => r.length == 2));
  const links = Array.from(document.querySelectorAll("a[href]")).map(rel)
    .filter(h => !h.startsWith("#"));
  return {figures, tables, prov, links};
}"""


@pytest.mark.parametrize("name", list(WIDTHS))
def test_report_as_a_working_document_in_chromium(index_html: Path, name: str) -> None:
    import re
    from importlib.metadata import version

    width = WIDTHS[name]
    root = index_html.parent
    with _page(index_html, width) as (page, _, _):
        doc = page.evaluate(_DOCUMENT)
        shown = page.evaluate("document.querySelector('figure img').clientWidth")
        page.click("figure a.zoom")  # a tap on the first figure opens its file full size
        page.wait_for_load_state("load")
        opened = page.url
        full = page.evaluate("document.images.length && document.images[0].naturalWidth")

    assert len(doc["figures"]) >= 8
    for f in doc["figures"]:
        assert f["zoom"] and f["zoom"].startswith("figures/") and f["zoom"].endswith(".png"), f
        assert (root / f["zoom"]).is_file(), f
        assert f["download"] == [f["zoom"]], f
    assert opened.endswith(".png") and opened.startswith(root.as_uri())
    assert full > shown if width < 800 else full >= shown  # on a phone the file is larger
    code_name = re.compile(r"[a-z0-9]+(_[a-z0-9]+)+")
    number = re.compile(r"−?-?\d+(?:\.(\d+))?")
    negative_zero = re.compile(r"[-−]0(\.0+)?")
    for t in doc["tables"]:
        assert len(t["download"]) == 1 and (root / t["download"][0]).is_file(), t["head"]
        sw, cw, overflow = t["scroll"]
        assert overflow == "auto", t["head"]  # at 390 px a wide table scrolls in its box
        if width >= 1280:
            assert sw <= cw, f"{t['head']}: {sw} px in a {cw} px box at {width} px"
        assert t["font"] >= 12, t["head"]
        assert [h for h in t["heads"] if code_name.fullmatch(h)] == [], t["head"]
        for head, cells in zip(t["heads"], t["columns"], strict=True):
            decimals = {len(m.group(1) or "") for c in cells if (m := number.fullmatch(c))}
            if head == "value":  # the summary's: counts are whole, every other value alike
                decimals.discard(0)
            assert len(decimals) <= 1, (t["head"], head, cells)
            assert not [c for c in cells if "e" in c.lower()], (head, cells)  # no 1e-05
            assert not [c for c in cells if negative_zero.fullmatch(c)], (head, cells)
    (table1,) = [t for t in doc["tables"] if t["heads"][:2] == ["step", "direction"]]
    assert len(table1["heads"]) == 2 + 6  # every estimator: the widest table, fits at 1280 px
    assert sorted(set(doc["links"])) == sorted(
        {h for h in doc["links"] if (root / h).is_file()}
    )  # every link of the page is to a file the report wrote
    for rel in ("summary.json", "tables/table1.csv", "tables/patients.csv"):
        assert rel in doc["links"], rel
    prov = doc["prov"]
    for dist in ("numpy", "scipy", "pandas", "matplotlib"):
        assert prov.get(dist) == version(dist), (dist, prov)
    assert prov.get("seed of the resampled intervals") == "0"


_CANVAS = """cv => ({view: cv.getAttribute("data-view"), png: cv.toDataURL(),
                ink: (() => { const c = cv.getContext("2d"), d = c.getImageData(0, 0, cv.width,
                  cv.height).data; let n = 0; for (let k = 3; k < d.length; k += 4) n += d[k] > 0;
                  return n / (d.length / 4); })(),
                width: cv.getBoundingClientRect().width})"""


@pytest.mark.parametrize("name", list(WIDTHS))
def test_each_session_has_a_3d_view_that_a_drag_turns_and_the_wheel_zooms(
    index_html: Path, tmp_path: Path, name: str
) -> None:
    width = WIDTHS[name]
    with _page(index_html, width) as (page, errors, requests):
        n_views = page.locator("canvas.view3d").count()
        canvas = page.locator("#patient-0 canvas.view3d")
        canvas.scroll_into_view_if_needed()
        first = canvas.evaluate(_CANVAS)
        box = canvas.bounding_box()
        assert box is not None
        x, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
        page.mouse.move(x, y)
        page.mouse.down()
        page.mouse.move(x + 80, y + 30, steps=6)
        page.mouse.up()
        turned = canvas.evaluate(_CANVAS)
        page.screenshot(path=str(tmp_path / f"view3d-{name}.png"))
        before_wheel = page.evaluate("window.scrollY")
        page.mouse.wheel(0, -400)
        page.wait_for_function(
            "v => document.querySelector('#patient-0 canvas.view3d')"
            ".getAttribute('data-view') !== v",
            arg=turned["view"],
        )
        zoomed = canvas.evaluate(_CANVAS)
        scrolled = page.evaluate("window.scrollY")
        canvas.dblclick()
        reset = canvas.evaluate(_CANVAS)

    assert errors == []
    assert [u for u in requests if not u.startswith(("file:", "data:"))] == []  # offline
    assert n_views == 3  # one per session
    assert first["view"] == "-0.700 0.350 1.000" and first["ink"] > 0.01  # drawn
    assert first["width"] <= width - 20  # fits the phone's width
    yaw, pitch, zoom = map(float, turned["view"].split())
    assert (yaw, pitch, zoom) == (pytest.approx(0.1), pytest.approx(0.65), 1.0)  # 80, 30 px
    assert turned["png"] != first["png"]  # the drag turned the drawing
    assert float(zoomed["view"].split()[2]) > 1.5 and zoomed["png"] != turned["png"]
    assert scrolled == before_wheel  # the wheel zoomed the view, it did not scroll the page
    assert reset["view"] == first["view"] and reset["png"] == first["png"]
