"""A self-contained HTML report: one file, figures embedded as base64 PNG, no network.

Layout: a table of contents (sticky at the left on a wide screen, a wrapping link bar above
the page on a narrow one), a header (title, date, package version), the cohort summary
(headline numbers, Fig. 8, the per-patient table, the sessions that failed with their error),
optional extra sections (the control study), one section per patient that folds
(``<details>``: key numbers, the sd of A with serially correlated residuals first and the
independent-noise one as its lower bound, Fig. 7, Fig. 6, the moving fulcrum, the site table
with each site's sd from A), and the provenance (package version, command line, every input
file with its SHA-256, date, the versions of numpy, scipy, pandas and matplotlib and the seed of
the resampled intervals). The CSS is inline and the one script is inline too (the rotatable 3D
view of each session beside Fig. 6, :mod:`fulcrum_analysis.report.view3d`; nothing else needs
it), with no network, so the page works offline, reads on a laptop or a phone, and prints.

Written beside its files (:func:`render_html`'s ``session_names`` and ``figure_paths``), the page
links them: each figure opens its PNG full size on a tap or click and its caption links the file;
each table links its CSV, each session its JSON, the provenance ``summary.json``. Each numeric
column has one precision (:func:`column_decimals`) and prose headings with units
(:func:`prose_heading`), the column's own name on hover.

Every string that comes from data (patient ids, file names, error messages, metadata) goes through
:func:`html.escape`, after :func:`fulcrum_analysis._text.printable` (control and bidirectional
override characters shown escaped, so an id cannot reverse or hide the text around it); anchors
are built from positions, never from ids found in files. Sessions are shown by session: two
sessions of one patient are two sections, "a (session 1 of 2, file x.mcap)" and the next.
"""

from __future__ import annotations

import base64
import html
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from fulcrum_analysis._text import printable
from fulcrum_analysis.report.patient import FailedSession, PatientResult
from fulcrum_analysis.report.view3d import VIEW3D_CSS, view3d_html, view3d_script_tag

__all__ = ["HtmlSection", "Provenance", "prose_heading", "render_html", "table_html"]

_CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; margin: 0;
       color: #222; background: #fafafa; line-height: 1.45; }
.layout { display: flex; align-items: flex-start; max-width: 1400px; margin: 0 auto; }
nav.toc { position: sticky; top: 0; flex: 0 0 14rem; max-height: 100vh; overflow-y: auto;
          box-sizing: border-box; padding: 1rem 0.8rem; font-size: 0.9rem; }
nav.toc ul { list-style: none; margin: 0; padding: 0; }
nav.toc li { margin: 0.15rem 0; } nav.toc li.sub { padding-left: 0.8rem; }
nav.toc a { color: #0645ad; text-decoration: none; overflow-wrap: anywhere; }
nav.toc a:hover { text-decoration: underline; }
main { flex: 1 1 auto; min-width: 0; max-width: 1100px; padding: 1rem 1.5rem 3rem;
       background: #fff; box-sizing: border-box; }
@media (max-width: 900px) {
  .layout { display: block; }
  nav.toc { position: static; max-height: none; background: #fff; padding: 0.4rem 0.8rem;
            border-bottom: 1px solid #ddd; }
  nav.toc ul { display: flex; flex-wrap: wrap; gap: 0.2rem 0.8rem; }
  nav.toc li, nav.toc li.sub { margin: 0; padding: 0; }
  main { padding: 0.5rem 0.8rem 2rem; }
}
h1 { font-size: 1.6rem; margin-bottom: 0.2rem; }
h2 { font-size: 1.3rem; border-bottom: 2px solid #ddd; padding-bottom: 0.2rem; margin-top: 2.2rem; }
h3 { font-size: 1.05rem; margin-top: 1.4rem; }
section { scroll-margin-top: 0.5rem; }
details > summary { cursor: pointer; } details > summary h2 { display: inline; border: 0; }
section.patient { border-bottom: 2px solid #ddd; margin-top: 1.2rem; padding-bottom: 0.3rem; }
.meta { color: #666; font-size: 0.9rem; }
table { border-collapse: collapse; margin: 0.6rem 0 0.2rem; font-size: 0.85rem;
        font-variant-numeric: tabular-nums; }
th, td { border: 1px solid #ddd; padding: 0.2rem 0.5rem; text-align: right; }
th { background: #f0f0f0; font-weight: 600; vertical-align: bottom; }
td.text, th.text { text-align: left; } td.text { overflow-wrap: break-word; }
.scroll { overflow-x: auto; max-width: 100%; }
.table { margin-bottom: 0.8rem; }
a.download { font-size: 0.8rem; color: #0645ad; white-space: nowrap; }
p.download { margin: 0; }
figure { margin: 1rem 0; } figure img { max-width: 100%; height: auto; border: 1px solid #eee; }
figure a.zoom { display: inline-block; max-width: 100%; cursor: zoom-in; }
figcaption { font-size: 0.85rem; color: #555; }
.error { color: #a40000; } .note { color: #8a5a00; }
ul.notes { font-size: 0.85rem; margin: 0.4rem 0; padding-left: 1.2rem; }
code { font-size: 0.85rem; word-break: break-all; }
@media print { nav.toc { display: none; } }
"""


#: The columns of the per-patient table shown in the page, with their headings.
_PATIENT_COLUMNS = {
    "patient": "patient",
    "file": "file",
    "n_sites": "cores",
    "duration_s": "duration (s)",
    "fulcrum_x_mm": "A_x (mm)",
    "fulcrum_y_mm": "A_y (mm)",
    "fulcrum_z_mm": "A_z (mm)",
    "axis_rms_mm": "axis RMS (mm)",
    "mean_error_mm": "mean |eps| (mm)",
    "median_error_mm": "median |eps| (mm)",
    "max_error_mm": "max |eps| (mm)",
    "tracked_lateral_span_mm": "A moved sideways, tracked (mm)",
    "true_span_mm": "A moved, true (mm)",
}

#: Prose headings, with units, of the code-named columns the page shows (the CSV files keep the
#: code names: each heading's ``title`` says which column it is).
_HEADINGS = {
    "ex_mm": "eps_x (mm)", "ey_mm": "eps_y (mm)", "ez_mm": "eps_z (mm)",
    "error_norm_mm": "|eps| (mm)", "error_norm_sd_serial_mm": "sd of |eps| from A, serial (mm)",
    "t_s": "time (s)", "n_cores": "cores", "n_sites": "cores",
    "n_patients": "patients", "n_samples": "samples", "n_resamples": "resamples",
    "duration_s": "duration (s)", "mean_error_mm": "mean |eps| (mm)",
    "median_error_mm": "median |eps| (mm)", "max_error_mm": "max |eps| (mm)",
    "min_error_mm": "min |eps| (mm)", "rmse_error_mm": "rms |eps| (mm)",
    "sd_error_mm": "sd of |eps| (mm)", "mean_ex_mm": "mean eps_x (mm)",
    "mean_ey_mm": "mean eps_y (mm)", "mean_ez_mm": "mean eps_z (mm)",
    "ci95_low_mm": "95 % interval, low (mm)", "ci95_high_mm": "95 % interval, high (mm)",
    "ax_mm": "A_x (mm)", "ay_mm": "A_y (mm)", "az_mm": "A_z (mm)",
    "sd_serial_x_mm": "sd of A_x, serial (mm)", "sd_serial_y_mm": "sd of A_y, serial (mm)",
    "sd_serial_z_mm": "sd of A_z, serial (mm)", "line_rms_mm": "axis RMS of the fit (mm)",
    "line_distance_p95_mm": "axis distance from A, 95th percentile of the axes drawn (mm)",
    "moving_lateral_travel_mm": "moving fulcrum's sideways travel (mm)",
    "moving_lateral_span_mm": "moving fulcrum's sideways span (mm)",
}  # fmt: skip

_UNITS = {"mm": "mm", "s": "s", "pct": "%", "deg": "°", "rad": "rad"}


def prose_heading(column: object) -> str:
    """The heading the page shows for a column: prose with its unit (``ex_mm`` is
    "eps_x (mm)"); a heading already in prose is kept."""
    name = str(column)
    if name in _HEADINGS:
        return _HEADINGS[name]
    if not re.fullmatch(r"[a-z0-9]+(_[a-z0-9]+)+", name):
        return name
    words = name.split("_")
    unit = _UNITS.get(words[-1])
    if unit is not None:
        words = words[:-1]
    if words[0] == "n" and len(words) > 1:
        words = words[1:]
    text = " ".join(words)
    return f"{text} ({unit})" if unit else text


def download_link(href: str, label: str | None = None) -> str:
    """A link to a file the report wrote beside the page (a table's CSV, a figure's PNG)."""
    return (
        f'<a class="download" href="{_e(href)}" download>{_e(label or "download")} '
        f"<code>{_e(href)}</code></a>"
    )


@dataclass(frozen=True)
class Provenance:
    """Where a report comes from.

    Attributes
    ----------
    package_version
        ``fulcrum_analysis.__version__``.
    command_line
        The command that made the report (as typed, or the function call).
    created_utc
        ISO 8601 date and time, UTC.
    inputs
        ``(file name, SHA-256)`` of every input session, failed ones included.
    extra
        Any other key/value to show (Python version, options).
    """

    package_version: str
    command_line: str
    created_utc: str
    inputs: tuple[tuple[str, str], ...] = ()
    extra: tuple[tuple[str, str], ...] = ()


@dataclass(frozen=True)
class HtmlSection:
    """An extra section of the report (e.g. the control study), placed after the summary.

    ``body_html`` is trusted HTML built by this package; ``figures`` are PNG bytes shown in
    order with their captions; ``files`` are ``(path relative to the report, contents)`` that
    the report writes beside its own (the section's tables and figures as files).
    """

    title: str
    anchor: str
    body_html: str = ""
    figures: tuple[tuple[bytes, str], ...] = field(default_factory=tuple)
    files: tuple[tuple[str, bytes | str], ...] = field(default_factory=tuple)


def _e(value: object) -> str:
    return html.escape(printable(value), quote=True)


def _fixed(value: object, decimals: int) -> str:
    """``value`` with exactly ``decimals`` decimals (no exponent, no "-0.00")."""
    if isinstance(value, (bool, np.bool_)):
        return str(value)
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        v = float(value)
        if math.isnan(v):
            return "–"
        if math.isinf(v):
            return "∞" if v > 0 else "−∞"
        shown = f"{v:.{decimals}f}"
        return shown[1:] if shown.startswith("-") and float(shown) == 0 else shown
    return str(value)


def column_decimals(values: pd.Series, digits: int = 2) -> int:
    """The decimals of a numeric column: ``digits``, 0 for whole numbers, more where every value
    is so small that ``digits`` would show one significant digit or none (at most 4): one
    precision for the whole column."""
    v = pd.to_numeric(values, errors="coerce").to_numpy(dtype=np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return digits
    if np.all(v == np.round(v)) and values.dtype.kind in "iu":
        return 0
    top = float(np.max(np.abs(v)))
    if 0 < top < 10 ** (1 - digits):
        return min(4, max(digits, 1 - math.floor(math.log10(top))))
    return digits


def table_html(
    frame: pd.DataFrame,
    *,
    digits: int | Mapping[str, int] = 2,
    text_columns: Sequence[str] = (),
    href: str | None = None,
    headings: Mapping[str, str] | None = None,
) -> str:
    """An HTML ``<table>`` of ``frame`` in a box that scrolls sideways if the window is too narrow.

    Every cell is escaped. Each numeric column has one precision
    (:func:`column_decimals` of ``digits``, or ``digits[column]``); the headings are prose with
    units (``headings``, else :func:`prose_heading`), the column's own name as their ``title``;
    ``href`` (a file the report wrote, e.g. ``tables/sites.csv``) is linked below the table.
    """
    text = set(text_columns) | {
        c for c in frame.columns if frame[c].dtype == object or frame[c].dtype.kind in "OSU"
    }
    names = dict(headings or {})
    shown = {c: names.get(c, prose_heading(c)) for c in frame.columns}
    head = "".join(
        f'<th class="{"text" if c in text else "num"}"'
        + ("" if shown[c] == str(c) else f' title="{_e(c)}"')
        + f">{_e(shown[c])}</th>"
        for c in frame.columns
    )
    decimals = {
        c: (digits.get(c, 2) if isinstance(digits, Mapping) else column_decimals(frame[c], digits))
        for c in frame.columns
        if c not in text
    }
    body = []
    for row in frame.itertuples(index=False, name=None):
        cells = "".join(
            f'<td class="text">{_e(v)}</td>'
            if c in text
            else f"<td>{_e(_fixed(v, decimals[c]))}</td>"
            for c, v in zip(frame.columns, row, strict=True)
        )
        body.append(f"<tr>{cells}</tr>")
    link = "" if href is None else f'<p class="download">{download_link(href, "CSV")}</p>'
    return (
        f'<div class="table"><div class="scroll"><table><thead><tr>{head}</tr></thead>'
        f"<tbody>{''.join(body)}</tbody></table></div>{link}</div>"
    )


def _boxed(table: str, href: str | None, label: str = "CSV") -> str:
    """A hand-built ``<table>`` in the box of :func:`table_html`, with its file's link."""
    link = "" if href is None else f'<p class="download">{download_link(href, label)}</p>'
    return f'<div class="table"><div class="scroll">{table}</div>{link}</div>'


def _img(png: bytes, caption: str, href: str | None = None) -> str:
    """A figure embedded as a data: PNG; with ``href`` (its file beside the page) the image opens
    full size on a tap or a click and the caption links the file."""
    data = base64.b64encode(png).decode("ascii")
    img = f'<img src="data:image/png;base64,{data}" alt="{_e(caption)}">'
    if href is None:
        return f"<figure>{img}<figcaption>{_e(caption)}</figcaption></figure>"
    return (
        f'<figure><a class="zoom" href="{_e(href)}" title="open full size">{img}</a>'
        f"<figcaption>{_e(caption)} {download_link(href, 'PNG')}</figcaption></figure>"
    )


#: What each metric of the cohort summary means, for the page.
_METRIC_LABELS = {
    "n_sessions": "sessions in the cohort",
    "n_analysed": "sessions analysed",
    "n_patients": "patients analysed (a patient's sessions count once)",
    "n_failed": "sessions that could not be analysed",
    "n_sites": "biopsy cores",
    "mean_error_mm": "mean |eps| over every core (paper: 7.5 mm)",
    "median_error_mm": "median |eps| over every core",
    "max_error_mm": "largest |eps| at a core",
    "rmse_error_mm": "root mean square |eps| over every core",
    "sd_error_mm": "standard deviation of |eps| over every core (n − 1)",
    "min_error_mm": "smallest |eps| at a core",
    "mean_of_patient_means_mm": "mean of the per-patient means",
    "min_patient_mean_mm": "smallest per-patient mean",
    "max_patient_mean_mm": "largest per-patient mean",
    "max_tracked_lateral_span_mm": "largest sideways fulcrum motion in a session, tracked "
    "(perpendicular to the mean probe axis)",
    "n_patients_tracked_lateral_span_over_20mm": "patients whose tracked fulcrum moved more "
    "than 20 mm sideways",
    "max_true_span_mm": "largest fulcrum motion in a session, true (simulation)",
    "n_patients_true_span_over_20mm": "patients whose true fulcrum moved more than 20 mm",
}


def _summary_html(summary: pd.DataFrame) -> str:
    rows = []
    for metric, value, unit in summary[["metric", "value", "unit"]].itertuples(
        index=False, name=None
    ):
        shown = (
            _fixed(int(value), 0) if unit == "count" and np.isfinite(value) else _fixed(value, 2)
        )
        label = _METRIC_LABELS.get(str(metric), "")
        rows.append(
            f'<tr><td class="text">{_e(label)}</td><td class="text"><code>{_e(metric)}</code>'
            f'</td><td data-metric="{_e(metric)}">{_e(shown)}</td>'
            f'<td class="text">{_e(unit)}</td></tr>'
        )
    return _boxed(
        '<table class="summary"><thead><tr><th class="text">what</th>'
        '<th class="text" title="the key in summary.json">metric</th><th>value</th>'
        f'<th class="text">unit</th></tr></thead><tbody>{"".join(rows)}</tbody></table>',
        "tables/cohort_summary.csv",
    )


def _patient_html(
    k: int,
    r: PatientResult,
    figures: Mapping[str, bytes],
    site_frame: pd.DataFrame,
    heading: str,
    paths: Mapping[bytes, str],
    name: str | None,
) -> str:
    norm = r.sites["error_norm_mm"].to_numpy(dtype=np.float64)
    a, sd = r.fulcrum_mm, r.fulcrum_sd_serial_mm
    facts = [
        ("file", r.file_name),
        ("source", r.source or "–"),
        ("samples", f"{r.n_samples} over {r.duration_s:.1f} s"),
        ("biopsy cores", str(norm.size)),
        (
            "fulcrum A ± sd, serially correlated residuals (mm)",
            f"({a[0]:.2f}, {a[1]:.2f}, {a[2]:.2f}) ± ({sd[0]:.2f}, {sd[1]:.2f}, {sd[2]:.2f})",
        ),
        (
            "sd of A for independent noise: a lower bound (mm)",
            "({:.2f}, {:.2f}, {:.2f})".format(*r.fulcrum_sd_iid_lower_bound_mm),
        ),
        ("RMS distance of the axes to A (mm)", f"{r.rms_mm:.2f}"),
        (
            "|eps| at the sites (mm)",
            f"mean {norm.mean():.2f}, median {np.median(norm):.2f}, max {norm.max():.2f}"
            if norm.size
            else "no biopsy event",
        ),
    ]
    if r.tracked is not None:
        facts.append(
            (
                "fulcrum moved sideways by (tracked, perpendicular to the mean probe axis, mm)",
                f"{r.tracked.lateral_span_mm:.1f}",
            )
        )
        facts.append(
            (
                "tracked fulcrum's range along the probe axis (poorly determined, mm)",
                f"{r.tracked.axial_span_mm:.1f}",
            )
        )
    if r.truth is not None:
        facts.append(("fulcrum moved by (true, mm)", f"{r.truth.span_mm:.1f}"))
    dl = "".join(
        f'<tr><td class="text">{_e(name)}</td><td class="text">{_e(value)}</td></tr>'
        for name, value in facts
    )
    parts = [
        f'<section id="patient-{k}" class="patient"><details open><summary>'
        f"<h2>Patient {_e(heading)}</h2></summary>",
        _boxed(f"<table>{dl}</table>", None if name is None else f"patients/{name}.json", "JSON"),
    ]
    if r.notes:
        notes = "".join(f'<li class="note">{_e(n)}</li>' for n in r.notes)
        parts.append(f'<ul class="notes">{notes}</ul>')
    for key, caption in (
        (
            "sites",
            "Fig. 7: fixed-fulcrum tip error eps = T − T_r at each biopsy site; the "
            "error bars are ±1 sd of |eps| that the uncertainty of A alone explains "
            "(serially correlated residuals; the tip's covariance projected on eps's "
            "direction)",
        ),
        ("axes", "Fig. 6: probe axes over the session and the least-squares fulcrum A"),
        (
            "trajectory",
            "The fulcrum tracked over a sliding window. The ±2 sd band is the statistical "
            "uncertainty of each window's fit with serially correlated residuals (AR(1) "
            "effective sample size from the lag-1 autocorrelation of the residual vectors). "
            "It leaves out model error: the probe rests on tissue rather than on a point, and "
            "the residuals stay correlated longer than an AR(1) process of the same lag-1 "
            "correlation, so on the simulated cohort the true fulcrum is often outside the "
            "band, mostly along the probe axis.",
        ),
    ):
        if key in figures:
            parts.append(_img(figures[key], caption, paths.get(figures[key])))
        if key == "axes":
            parts.append(view3d_html(r, f"patient {heading}"))
    if len(site_frame):
        parts.append("<h3>Biopsy sites</h3>")
        drop = [c for c in ("patient", "session", "file") if c in site_frame.columns]
        shown = site_frame.drop(columns=drop)
        parts.append(table_html(shown, digits=2, href="tables/sites.csv" if name else None))
    parts.append("</details></section>")
    return "".join(parts)


def render_html(
    *,
    title: str,
    summary: pd.DataFrame,
    patients: pd.DataFrame,
    results: Sequence[PatientResult],
    failed: Sequence[FailedSession],
    site_frames: Sequence[pd.DataFrame],
    cohort_figures: Mapping[str, bytes],
    patient_figures: Sequence[Mapping[str, bytes]],
    provenance: Provenance,
    sections: Sequence[HtmlSection] = (),
    site_summary: pd.DataFrame | None = None,
    headings: Sequence[str] | None = None,
    session_names: Sequence[str] | None = None,
    figure_paths: Mapping[bytes, str] | None = None,
) -> str:
    """The whole report as one HTML document (a ``str``).

    Parameters
    ----------
    title
        Page title.
    summary
        :func:`fulcrum_analysis.report.tables.cohort_summary`.
    patients
        :func:`fulcrum_analysis.report.tables.patient_table`.
    results, failed
        The analysed patients and the sessions that failed.
    site_frames
        For each result, its site table (scheme order).
    cohort_figures
        PNG bytes by key: ``"boxplot"`` (Fig. 8).
    patient_figures
        For each result, PNG bytes by key: ``"sites"``, ``"axes"``, ``"trajectory"``.
    provenance
        Where the report comes from.
    sections
        Extra sections placed after the cohort summary.
    site_summary
        :func:`fulcrum_analysis.report.tables.site_summary_table` (shown after the patients).
    headings
        For each result, how its section is titled after "Patient" (default: its patient id;
        the report passes :attr:`fulcrum_analysis.report._sessions.SessionKey.heading`, which
        tells two sessions of one patient apart).
    session_names
        For each result, the name of its files (``patients/NAME.json``, ``figures/NAME-*.png``)
        when the page is written beside them: the tables then link their CSV and JSON files.
    figure_paths
        PNG bytes to the path, relative to the page, of the file holding them: each such
        figure opens full size on a tap or click and has its download link. The figures of a
        section's ``files`` are found there too.

    Returns
    -------
    str
        The document; every value from the data is escaped.
    """
    titles = [r.patient_id for r in results] if headings is None else list(headings)
    names: list[str | None] = [None] * len(results) if session_names is None else [*session_names]
    linked = session_names is not None
    paths = dict(figure_paths or {})
    for s in sections:
        for rel, data in s.files:
            if isinstance(data, bytes) and rel.endswith(".png"):
                paths.setdefault(data, rel)
    nav = ['<li><a href="#summary">Cohort summary</a></li>']
    nav += [f'<li><a href="#{_e(s.anchor)}">{_e(s.title)}</a></li>' for s in sections]
    nav += [
        f'<li class="sub"><a href="#patient-{k}">{_e(t)}</a></li>' for k, t in enumerate(titles)
    ]
    nav.append('<li><a href="#provenance">Provenance</a></li>')

    out = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{_e(title)}</title><style>{_CSS}{VIEW3D_CSS}</style></head>",
        '<body><div class="layout">',
        f'<nav class="toc" aria-label="Contents"><ul>{"".join(nav)}</ul></nav><main>',
        f"<h1>{_e(title)}</h1>",
        f'<p class="meta">Made {_e(provenance.created_utc)} by fulcrum-analysis '
        f"{_e(provenance.package_version)}</p>",
        '<section id="summary"><h2>Cohort summary</h2>',
        "<p>Tip error of the fixed-fulcrum lever model at the biopsy sites: eps = T − T_r, "
        "where T is the measured tip and T_r the tip the lever about the session's "
        "least-squares fulcrum A predicts from the wrist centre.</p>",
        _summary_html(summary),
    ]
    if "boxplot" in cohort_figures:
        out.append(
            _img(
                cohort_figures["boxplot"],
                "Fig. 8: |eps| at the biopsy sites, per patient, with the cohort mean and its "
                "95 % interval (patients as clusters)",
                paths.get(cohort_figures["boxplot"]),
            )
        )
    out.append("<h3>Patients</h3>")
    shown = [c for c in _PATIENT_COLUMNS if c in patients.columns]
    out.append(
        table_html(
            patients[shown], digits=2, headings=_PATIENT_COLUMNS,
            href="tables/patients.csv" if linked else None,
        )
    )  # fmt: skip
    out.append(
        '<p class="meta">Every column (standard deviations of A, conditioning, systematic '
        "and targeted means) is in <code>tables/patients.csv</code>.</p>"
    )
    if site_summary is not None and len(site_summary):
        out.append("<h3>Per biopsy site, over the cohort</h3>")
        out.append(
            table_html(
                site_summary, digits=2, text_columns=("site", "kind"),
                href="tables/site_summary.csv" if linked else None,
            )
        )  # fmt: skip
    out.append(f'<h3 id="failed">Sessions that could not be analysed ({len(failed)})</h3>')
    if failed:
        items = "".join(
            f'<li><code>{_e(f.file_name)}</code>: <span class="error">{_e(f.error)}</span></li>'
            for f in failed
        )
        out.append(f'<ul class="failed">{items}</ul>')
    else:
        out.append("<p>None: every session was analysed.</p>")
    out.append("</section>")

    for s in sections:
        out.append(f'<section id="{_e(s.anchor)}"><h2>{_e(s.title)}</h2>{s.body_html}')
        out += [_img(png, caption, paths.get(png)) for png, caption in s.figures]
        out.append("</section>")

    for k, (r, figs, sites, heading, name) in enumerate(
        zip(results, patient_figures, site_frames, titles, names, strict=True)
    ):
        out.append(_patient_html(k, r, figs, sites, heading, paths, name))

    inputs = "".join(
        f'<tr><td class="text"><code>{_e(name)}</code></td>'
        f'<td class="text"><code>{_e(sha or "unreadable")}</code></td></tr>'
        for name, sha in provenance.inputs
    )
    extra = "".join(
        f'<tr><td class="text">{_e(k)}</td><td class="text">{_e(v)}</td></tr>'
        for k, v in provenance.extra
    )
    json_link = f'<p class="download">{download_link("summary.json", "JSON")}</p>' if linked else ""
    out += [
        '<section id="provenance"><h2>Provenance</h2><div class="table"><div class="scroll">'
        "<table>",
        f'<tr><td class="text">package</td><td class="text">fulcrum-analysis '
        f"{_e(provenance.package_version)}</td></tr>",
        f'<tr><td class="text">command</td><td class="text"><code>'
        f"{_e(provenance.command_line)}</code></td></tr>",
        f'<tr><td class="text">date (UTC)</td><td class="text">{_e(provenance.created_utc)}'
        "</td></tr>",
        extra,
        f"</table></div>{json_link}</div><h3>Input files</h3>",
        '<div class="table"><div class="scroll"><table class="inputs"><thead><tr>'
        '<th class="text">file</th><th class="text">SHA-256</th></tr></thead>',
        f"<tbody>{inputs}</tbody></table></div>{json_link}</div></section>",
        "</main></div>",
        view3d_script_tag() if any('<canvas class="view3d"' in part for part in out) else "",
        "</body></html>",
    ]
    return "\n".join(out)
