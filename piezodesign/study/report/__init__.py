"""The paper report: every experiment of the paper on a stage, as one PDF and one metrics file.

``build_report()`` runs the paper's study (:mod:`piezodesign.study.experiments`) on the default
P-615-like stage, or on the stage and design of a TOML file (:func:`piezodesign.io.config.load_config`),
and writes

* ``OUT.pdf``, a multi-page report (matplotlib ``PdfPages``): the stage and its
  assumptions, the linearised model, the hysteresis identification (simulated stage and the
  measured DBO data), inverse feedforward alone, the designed gains beside the paper's
  Tables 1 and 2, the stability bound and the Lyapunov check, Fig. 3 and the experiments
  of Sections 4.1-4.3 (Figs. 11-14, 16-20), one comparison of every controller on every
  task, an ablation, and a summary of where the simulation agrees with the paper;
* ``OUT.json`` beside it, the metrics: every number the report prints (schema:
  ``reports/metrics_schema.md``, :data:`SCHEMA`).

The package, in the order the data flows:

* :mod:`~piezodesign.study.report.compute`: the study run once, one function per step
  (:func:`compute_report`);
* :mod:`~piezodesign.study.report.claims`: the thresholds and one function per claim of the
  paper, judged on the metrics (the summary);
* :mod:`~piezodesign.study.report.pages`: one drawing function per page, in a registered list;
* :mod:`~piezodesign.study.report.layout`: the page-layout engine (header, figure, flowing text, tables);
* :mod:`~piezodesign.study.report.render`: the PDF, its metadata and the atomic writes
  (:func:`render_report`);
* :mod:`~piezodesign.study.report.numbers`, :mod:`~piezodesign.study.report.progress`: reading and
  formatting metrics, progress lines.

Each printed number is recorded with its key path (:attr:`ReportResult.printed`), so that a
test can check the PDF against the file.  With ``SOURCE_DATE_EPOCH`` set, two runs give the
same bytes.  The command line is :mod:`piezodesign.cli.report`::

    piezodesign report                          # the paper's study on the default stage
    piezodesign report my_stage.toml -o out/my_stage.pdf
"""

from __future__ import annotations

from piezodesign.study.report.claims import CLAIMS, THRESHOLDS, VERDICTS, count_phrase, summarise
from piezodesign.study.report.compute import SCHEMA, ReportData, compute_report, dbo_identification, source_date
from piezodesign.study.report.numbers import get_path
from piezodesign.study.report.progress import Progress
from piezodesign.study.report.render import DEFAULT_OUT, ReportResult, render_report, resolve_outputs

__all__ = ["build_report", "compute_report", "render_report", "resolve_outputs", "dbo_identification",
           "ReportData", "ReportResult", "Progress", "THRESHOLDS", "VERDICTS", "CLAIMS", "count_phrase", "SCHEMA",
           "DEFAULT_OUT", "get_path", "summarise"]


def build_report(config=None, out=None, *, out_dir=None, tasks=None, dbo_dir=None, ablation=True,
                 quiet=False, progress=None, robustness=None):
    """Run the paper's study and write the report PDF and its metrics JSON.

    Parameters
    ----------
    config : str or path-like, optional
        A stage TOML file; default the P-615-like default stage.
    out : str or path-like, optional
        The PDF's path (default :data:`DEFAULT_OUT`), or with ``out_dir`` a name inside it;
        the metrics go beside it with the suffix ``.json``.  Validated first
        (:func:`resolve_outputs`), before any work.
    out_dir : str or path-like, optional
        The output folder (``out`` is then a name inside it).
    tasks : list of str, optional
        Task ids to run (default all); see :func:`compute_report`.
    dbo_dir : str or path-like, optional
        Folder of the measured DBO data; see :func:`compute_report`.
    ablation : bool
        Run the rate-dependence ablation; see :func:`compute_report`.
    robustness : path-like, optional
        A robustness study table: the report gains its robustness page (see :func:`compute_report`).
    quiet : bool
        No progress lines (they go to stderr, and only when it is a terminal).
    progress : Progress, optional
        Overrides ``quiet``.

    Returns
    -------
    ReportResult

    Raises
    ------
    DataError
        For a refused output name (before any work).
    ConfigError
        For a bad ``SOURCE_DATE_EPOCH`` (before any work), an unknown task or a bad config file.
    """
    pdf, metrics = resolve_outputs(out, out_dir, config)
    source_date()                                    # a bad SOURCE_DATE_EPOCH fails before the work
    if progress is None:
        progress = Progress(False if quiet else None)
    # looked up in this package's namespace, so that a test can stand in for a step
    data = compute_report(config, tasks=tasks, dbo_dir=dbo_dir, ablation=ablation, progress=progress,
                          robustness=robustness)
    result = render_report(data, pdf, metrics, progress=progress)
    progress.done(f"{result.n_pages} pages written to {pdf}")
    return result
