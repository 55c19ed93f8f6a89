"""One table style for every table of the book (issue #29, item 3).

:func:`table` turns a DataFrame (or a dict of columns, or a Series) into an object that a notebook page
shows as one plain HTML table:

* numbers with a fixed number of significant figures (``digits``), integers as integers, never the
  ``3.268547e-01`` of pandas' default;
* a missing value (NaN, None, NaT) as ``na`` ("–" unless the column means a time that never came, where
  the caller passes ``na="never"`` or a per-column dict);
* booleans as "yes" / "no";
* no index (unless ``index=True``), and every row shown: nothing is truncated with ``...``;
* numeric columns marked (``class="num"``, right-aligned by the book's stylesheet), text left-aligned;
* units go in the header (``units={"delay": "s"}`` makes the header ``delay [s]``).

The text form (what a terminal, or JupyterLab without HTML, shows) holds the same cells.
"""
from __future__ import annotations

import html
import math
import numbers

import numpy as np


def fmt_value(x, digits: int = 3, na: str = "–") -> str:
    """One cell as the book writes it: ``digits`` significant figures for a float (fixed-point where
    from 10⁻⁴ to 10⁶, ``1.20e-05`` outside), an integer as
    it is, a bool as yes/no, a missing value as ``na``; anything else as ``str``."""
    if x is None:
        return na
    if isinstance(x, (bool, np.bool_)):
        return "yes" if x else "no"
    if isinstance(x, numbers.Integral):
        return str(int(x))
    if isinstance(x, numbers.Real):
        x = float(x)
        if math.isnan(x):
            return na
        if math.isinf(x):
            return "∞" if x > 0 else "−∞"
        if x == 0:
            return "0"
        mag = math.floor(math.log10(abs(x)))
        if -4 <= mag < max(digits, 6):
            return f"{x:.{max(digits - 1 - mag, 0)}f}"
        return f"{x:.{digits - 1}e}"
    try:
        import pandas as pd
        if x is pd.NaT or (not isinstance(x, str) and pd.isna(x)):
            return na
    except (TypeError, ValueError):
        pass
    return str(x)


class Table:
    """A formatted table: ``header`` (list of str) and ``rows`` (lists of str), shown as HTML in a
    notebook (``_repr_html_``) and as aligned text elsewhere (``__repr__``)."""

    def __init__(self, header, rows, caption=None, numeric=None):
        self.header, self.rows, self.caption = list(header), [list(r) for r in rows], caption
        self.numeric = list(numeric) if numeric is not None else [False] * len(self.header)

    def _repr_html_(self) -> str:
        cap = f"<caption>{html.escape(self.caption)}</caption>" if self.caption else ""
        num = [' class="num"' if n else "" for n in self.numeric]
        head = "".join(f"<th{k}>{html.escape(h)}</th>" for h, k in zip(self.header, num))
        body = "".join("<tr>" + "".join(f"<td{k}>{html.escape(c)}</td>" for c, k in zip(r, num)) + "</tr>"
                       for r in self.rows)
        return (f'<table class="kkl-table">{cap}<thead><tr>{head}</tr></thead>'
                f"<tbody>{body}</tbody></table>")

    def __repr__(self) -> str:
        cols = [self.header] + self.rows
        w = [max(len(r[j]) for r in cols) for j in range(len(self.header))]
        lines = ["  ".join(c.ljust(w[j]) for j, c in enumerate(r)).rstrip() for r in cols]
        lines.insert(1, "  ".join("-" * n for n in w))
        return ("\n".join([self.caption, ""] + lines) if self.caption else "\n".join(lines))

    def __len__(self) -> int:
        return len(self.rows)


def table(data, digits: int = 3, na="–", units: dict | None = None, index: bool = False,
          columns: dict | None = None, caption: str | None = None) -> Table:
    """The book's one table style (see the module's docstring).

    ``data``: a DataFrame, a Series (one column, its name as the header) or a dict of columns;
    ``digits``: significant figures of floats, an int or ``{column: int}``;
    ``na``: the text of a missing value, a str or ``{column: str}`` (for example ``"never"``);
    ``units``: ``{column: unit}``, written into the header as ``name [unit]``;
    ``index``: keep the index as the first column(s);
    ``columns``: ``{column: new name}``, applied before ``units``;
    ``caption``: a line above the table.
    """
    import pandas as pd
    if isinstance(data, pd.Series):
        data = data.to_frame(name=data.name if data.name is not None else "value")
    elif not isinstance(data, pd.DataFrame):
        data = pd.DataFrame(data)
    if index:
        data = data.reset_index()
    if isinstance(data.columns, pd.MultiIndex):
        data = data.copy()
        data.columns = [" ".join(str(p) for p in c if str(p)) for c in data.columns]
    names = [str(c) for c in data.columns]
    for key, arg in (("digits", digits), ("na", na), ("units", units), ("columns", columns)):
        if isinstance(arg, dict):
            missing = sorted(set(map(str, arg)) - set(names))
            if missing:
                raise KeyError(f"table: {key} names column(s) {missing} that the table does not have: {names}")
    dg = {n: (digits.get(n, 3) if isinstance(digits, dict) else digits) for n in names}
    nas = {n: (na.get(n, "–") if isinstance(na, dict) else na) for n in names}
    rows = [[fmt_value(v, dg[n], nas[n]) for n, v in zip(names, r)]
            for r in data.itertuples(index=False, name=None)]
    header = [(columns or {}).get(n, n) for n in names]
    header = [f"{h} [{(units or {})[n]}]" if n in (units or {}) else h for h, n in zip(header, names)]
    numeric = [pd.api.types.is_numeric_dtype(data[c]) and not pd.api.types.is_bool_dtype(data[c])
               for c in data.columns]
    return Table(header, rows, caption, numeric)
