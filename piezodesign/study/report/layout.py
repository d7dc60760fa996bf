"""The page-layout engine of the report: A4 pages with a header, a figure region, flowing text and tables."""

from __future__ import annotations

import re

__all__ = ["Page", "units", "PAGE_IN", "MARGIN_IN", "MAX_POINTS"]

#: Page size, inches (A4 portrait).
PAGE_IN = (8.27, 11.69)
#: Left and right margin, inches.
MARGIN_IN = 0.6
#: Points per drawn line (min/max thinning).
MAX_POINTS = 3000


class Page:
    """An A4 page: a header, an optional figure region, a text region and a footer.

    Text and tables flow down the text region from the top (:attr:`y`, in axes fractions);
    :attr:`overflow` is set when they run past its bottom.

    Parameters
    ----------
    title : str
        The header's title (shrunk to fit one line).
    plot_frac : float
        Share of the body given to the figure region :attr:`plot` (0: no figure).
    subtitle : str, optional
        A grey line under the title.
    """

    def __init__(self, title, plot_frac=0.55, *, subtitle=None):
        from matplotlib.figure import Figure
        width_in, height_in = PAGE_IN
        self.fig = Figure(figsize=PAGE_IN, layout="constrained")
        head, foot = 0.8, 0.45
        body = height_in - head - foot
        plot_h = body * plot_frac
        text_h = body - plot_h
        ratios = [head] + ([plot_h] if plot_frac > 0 else []) + [text_h, foot]
        subs = self.fig.subfigures(len(ratios), 1, height_ratios=ratios, hspace=0.0)
        self.header, self.footer = subs[0], subs[-1]
        self.plot = subs[1] if plot_frac > 0 else None
        self.text_sub = subs[-2]
        self.title = title
        # about 0.6 em per character of bold DejaVu Sans: shrink a long title to the line
        size = min(13.5, (width_in - 2 * MARGIN_IN) * 72.0 / (0.62 * max(len(title), 1)))
        self.header.text(MARGIN_IN / width_in, 0.42, units(title), fontsize=size, weight="bold", ha="left",
                         va="center")
        if subtitle:
            self.header.text(MARGIN_IN / width_in, 0.08, subtitle, fontsize=9, ha="left", va="center", color="0.3")
        self.ax = self.text_sub.add_axes([MARGIN_IN / width_in, 0.0, 1 - 2 * MARGIN_IN / width_in, 1.0])
        self.ax.set_axis_off()
        self.width_in = width_in - 2 * MARGIN_IN
        self.height_in = text_h
        self.y = 0.98
        self.overflow = False

    def text(self, s, size=9.0, **kw):
        """A paragraph, wrapped to the region's width.

        Parameters
        ----------
        s : str
        size : float
            Font size, points.
        **kw
            Matplotlib text properties, and ``indent`` (axes fraction).
        """
        width = int(100 * 9.0 / size * self.width_in / 7.07)
        self.y = _draw_text(self, units(s), size, width, **kw)
        self._check()

    def gap(self, lines=0.6):
        """Vertical space.

        Parameters
        ----------
        lines : float
            In lines of 9-point text.
        """
        self.y -= lines * 9.0 * 1.38 / 72.0 / self.height_in

    def heading(self, s):
        """A bold 10-point heading after a small gap.

        Parameters
        ----------
        s : str
        """
        self.gap(0.3)
        self.text(s, size=10.0, weight="bold")

    def table(self, columns, rows, **kw):
        """A table (:func:`piezodesign.plotting.draw_table`).

        Parameters
        ----------
        columns : list of str
        rows : list of list of str
        **kw
            Options of ``draw_table`` (``fontsize`` 8 by default, ``align``, ``highlight``).
        """
        from piezodesign.plotting import draw_table
        kw.setdefault("fontsize", 8.0)
        columns = [units(c) for c in columns]
        rows = [[units(c) for c in r] for r in rows]
        self.y = draw_table(self.ax, self.y, columns, rows, height_in=self.height_in,
                            width_in=self.width_in, **kw) - 0.004
        self._check()

    def _check(self):
        if self.y < -0.005:
            self.overflow = True

    def finish(self, k, n, label):
        """Write the footer.

        Parameters
        ----------
        k, n : int
            This page's number and the page count ("page k of n", on the right).
        label : str
            On the left.
        """
        width_in = PAGE_IN[0]
        self.footer.text(MARGIN_IN / width_in, 0.5, label, fontsize=7.5, color="0.45", ha="left", va="center")
        self.footer.text(1 - MARGIN_IN / width_in, 0.5, f"page {k} of {n}", fontsize=7.5, color="0.45",
                         ha="right", va="center")


_UM = re.compile(r"\bum\b")


def units(s):
    """Text as printed: the ASCII 'um' of the code and metrics becomes the micro sign.

    Parameters
    ----------
    s : object
        Converted with ``str``.

    Returns
    -------
    str
    """
    return _UM.sub("\u00b5m", str(s))


def _draw_text(page, s, size, width, **kw):
    from piezodesign.plotting import draw_text
    return draw_text(page.ax, page.y, s, fontsize=size, height_in=page.height_in, width_chars=width, **kw)
