"""The book's one table style (kkl_fdi.book.tables, #29 item 3)."""
import numpy as np
import pandas as pd
import pytest

from kkl_fdi.book.tables import fmt_value, table


def test_cells():
    assert fmt_value(0.3268547) == "0.327"
    assert fmt_value(0.014727) == "0.0147"
    assert fmt_value(1.2e-7) == "1.20e-07"
    assert fmt_value(12345.6) == "12346"
    assert fmt_value(np.float64("nan"), na="never") == "never"
    assert fmt_value(None) == "–"
    assert fmt_value(np.int64(7)) == "7"
    assert fmt_value(np.bool_(True)) == "yes"
    assert fmt_value(float("inf")) == "∞"


def test_table_shows_every_row_without_index_nan_or_dtype():
    df = pd.DataFrame({"delay": np.r_[np.arange(200) * 0.01, np.nan], "n": np.arange(201)})
    t = table(df, na={"delay": "never"}, units={"delay": "s"})
    html = t._repr_html_()
    assert html.count("<tr>") == 202 and "..." not in html and "NaN" not in html
    assert "<th class=\"num\">delay [s]</th>" in html and "never" in html
    text = repr(table(pd.Series([1.0, 2.5], name="seconds (all records)")))
    assert "dtype" not in text and "Name:" not in text and "2.50" in text


def test_unknown_column_is_named():
    with pytest.raises(KeyError, match="units names column"):
        table({"a": [1]}, units={"b": "s"})


def test_numeric_columns_are_marked_for_right_alignment():
    html = table({"method": ["a"], "delay": [0.5], "n": [3], "ok": [True]})._repr_html_()
    assert '<td>a</td><td class="num">0.500</td><td class="num">3</td><td>yes</td>' in html
