"""Rendering the report: the pages drawn into one PDF (PdfPages), deterministic metadata, atomic writes.

The PDF and the metrics JSON are written to temporary files in the output folder and
moved into place only when everything has succeeded: a failed or interrupted run leaves
an earlier report untouched.  With ``SOURCE_DATE_EPOCH`` set, two runs give the same bytes
(the creation date is that epoch; the constrained layout is run once and frozen, rounded).
"""

from __future__ import annotations

import copy
import os
import uuid
from dataclasses import dataclass
from pathlib import Path

from piezodesign import __version__
from piezodesign.errors import DataError
from piezodesign.io import files as fileio
from piezodesign.plotting import freeze_layout
from piezodesign.study.report.claims import summarise
from piezodesign.study.report.compute import source_date
from piezodesign.study.report.layout import Page
from piezodesign.study.report.numbers import Numbers
from piezodesign.study.report.pages import PageContext, pages_of
from piezodesign.study.report.progress import Progress

__all__ = ["DEFAULT_OUT", "ReportResult", "resolve_outputs", "render_report", "SUMMARY_TITLE"]

#: Where ``piezodesign report`` writes without ``-o`` (relative to the working folder).
DEFAULT_OUT = Path("reports") / "out" / "paper_report.pdf"
#: Title of the summary page (where the summary's numbers are recorded as printed).
SUMMARY_TITLE = "Summary: where the simulation agrees with the paper"


@dataclass(frozen=True)
class ReportResult:
    """What :func:`build_report` wrote.

    Parameters
    ----------
    pdf_path, metrics_path : pathlib.Path
    pages : tuple of str
        Page titles in order (``len(pages)`` is the page count).
    metrics : dict
        The metrics as written.
    printed : tuple of (page title, key path tuple, format, text)
        Every number printed on the pages, with where it comes from in ``metrics``.
    timings : tuple of (step, seconds)
    """

    pdf_path: Path
    metrics_path: Path
    pages: tuple
    metrics: dict
    printed: tuple
    timings: tuple = ()

    @property
    def n_pages(self):
        """The page count."""
        return len(self.pages)


def resolve_outputs(out=None, out_dir=None, config=None):
    """The validated ``(pdf_path, metrics_path)`` of a report.

    ``out`` is the PDF's path (default :data:`DEFAULT_OUT`); with ``out_dir``, ``out`` is a
    name inside that folder.  Either way the name is resolved inside its folder with
    :func:`piezodesign.io.files.safe_output_path`: a name that leads outside it (``..``, an
    absolute name with ``out_dir``, a symbolic link pointing elsewhere) is refused, as is a
    name not ending in ``.pdf`` or one that would overwrite ``config``.

    Parameters
    ----------
    out : str or path-like, optional
    out_dir : str or path-like, optional
    config : str or path-like, optional
        The input file, which the outputs must not overwrite.

    Returns
    -------
    pdf_path, metrics_path : pathlib.Path

    Raises
    ------
    DataError
        For a refused name.
    """
    if out_dir is None:
        p = Path(DEFAULT_OUT if out is None else out)
        folder, name = p.parent, p.name
    else:
        folder, name = Path(out_dir), Path(DEFAULT_OUT.name if out is None else out)
    if str(name) in ("", ".", "..") or not str(name).lower().endswith(".pdf"):
        raise DataError(f"report name {str(name)!r} must end in .pdf")
    pdf = fileio.safe_output_path(folder, name)
    metrics = fileio.safe_output_path(folder, Path(name).with_suffix(".json"))
    if pdf.is_dir():
        raise DataError(f"{pdf} is a folder, not a file name for the report")
    if config is not None and Path(config).resolve() in (pdf, metrics):
        raise DataError(f"the report would overwrite its input file {config}")
    return pdf, metrics


def render_report(data, pdf_path, metrics_path, *, progress=None):
    """Draw the pages of ``data`` and write the PDF and the metrics, atomically.

    The summary is generated here from the metrics (:func:`~piezodesign.study.report.claims.summarise`);
    the page list and page count are added to the metrics.  Nothing at ``pdf_path`` or
    ``metrics_path`` changes unless everything succeeds.

    Parameters
    ----------
    data : ReportData
        What :func:`~piezodesign.study.report.compute.compute_report` returned.
    pdf_path, metrics_path : path-like
        Where to write (see :func:`resolve_outputs`).
    progress : Progress, optional

    Returns
    -------
    ReportResult

    Raises
    ------
    ConfigError
        For a bad ``SOURCE_DATE_EPOCH``.
    """
    import matplotlib
    from matplotlib.backends.backend_pdf import PdfPages

    progress = Progress(False) if progress is None else progress
    metrics = copy.deepcopy(data.metrics)
    numbers = Numbers(metrics)
    numbers.page = SUMMARY_TITLE
    summarise(metrics, numbers)
    pages = pages_of(PageContext(data, metrics, numbers))
    titles = [title for title, *_ in pages]
    metrics["report"]["pages"] = titles
    metrics["report"]["n_pages"] = len(titles)
    date = source_date()
    meta = {"Title": f"piezodesign paper report: {metrics['report']['stage_source']}",
            "Author": "piezodesign", "Creator": f"piezodesign {__version__} (piezodesign.study.report)",
            "Subject": "Robust control with unknown dynamic estimation for multi-axial piezoelectric actuators: "
                       "the paper's experiments in simulation",
            "Keywords": "piezo, hysteresis, Prandtl-Ishlinskii, sliding mode, RBF, report"}
    if date is not None:
        meta["CreationDate"] = date
    pdf_path, metrics_path = Path(pdf_path), Path(metrics_path)
    pdf_path.parent.mkdir(parents=True, exist_ok=True)
    tag = uuid.uuid4().hex
    tmp_pdf = pdf_path.with_name(f".{pdf_path.name}.{tag}.tmp")
    tmp_json = metrics_path.with_name(f".{metrics_path.name}.{tag}.tmp")
    overflow = []
    footer = f"piezodesign {__version__}  -  {metrics['report']['stage_source']}"
    try:
        with progress.step(f"drawing {len(pages)} pages"), matplotlib.rc_context(_rc()):
            with PdfPages(tmp_pdf, metadata=meta) as pdf:
                for k, (title, frac, subtitle, draw) in enumerate(pages, start=1):
                    numbers.page = title
                    page = Page(title, frac, subtitle=subtitle)
                    draw(PageContext(data, metrics, numbers, titles), page)
                    page.finish(k, len(pages), footer)
                    if page.overflow:
                        overflow.append(title)
                    freeze_layout(page.fig)
                    pdf.savefig(page.fig)
        if overflow:
            metrics["report"]["layout_overflow"] = overflow
        text = fileio.dumps_json(metrics) + "\n"
        with open(tmp_json, "xb") as f:
            f.write(text.encode("utf-8"))
            f.flush()
            os.fsync(f.fileno())
        with open(tmp_pdf, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp_json, metrics_path)
        os.replace(tmp_pdf, pdf_path)
    except BaseException:
        tmp_pdf.unlink(missing_ok=True)
        tmp_json.unlink(missing_ok=True)
        raise
    return ReportResult(pdf_path, metrics_path, tuple(titles), metrics, tuple(numbers.printed),
                        tuple(data.timings) + tuple(progress.timings[len(data.timings):]))


def _rc():
    """matplotlib settings of every page, fixed so that a user's matplotlibrc does not change the report."""
    from matplotlib import cycler
    return {"font.size": 9.0, "axes.titlesize": 9.5, "axes.labelsize": 9.0, "xtick.labelsize": 8.0,
            "ytick.labelsize": 8.0, "legend.fontsize": 8.0, "pdf.fonttype": 42, "pdf.compression": 6,
            "path.simplify": True, "figure.dpi": 100, "savefig.dpi": 100, "lines.linewidth": 1.0,
            "font.family": "DejaVu Sans", "axes.unicode_minus": True,
            "axes.prop_cycle": cycler(color=["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd",
                                             "#8c564b", "#e377c2", "#7f7f7f"])}
