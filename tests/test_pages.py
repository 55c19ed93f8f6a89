"""The book's page helpers (:mod:`kkl_fdi.book.pages`)."""


def test_the_limit_page_says_why_a_method_without_a_matched_operating_point_has_no_rates(monkeypatch):
    """A hybrid that no multiplier of the sweep keeps free of false alarms is left out of the matched table;
    its glued rates then say so instead of a bare dash (a page read as "–" looks like a missing number)."""
    import pandas as pd

    from kkl_fdi.book import pages
    got = {}
    monkeypatch.setattr(pages, "glue", lambda k, v, *a, **kw: got.__setitem__(k, v))
    hy = pd.DataFrame({"method": ["ceiling", "paper"], "fa_95ci": [(0.0, 0.06), (0.0, 0.06)]})
    hy.attrs["unmatched"] = ["hybrid-glr"]
    hs = {"ceiling": {"within2": "9 of 9", "smooth": (1.0, 1.0, 10), "abrupt": (1.0, 1.0, 5), "healthy": "0 of 15"},
          "paper": {"within2": "0 of 9", "smooth": (0.1, 0.05, 10), "abrupt": (0.2, 0.1, 5), "healthy": "1 of 3"}}
    bench = {"spec": {"t_end": 30.0, "t_start": 1.0}, "scenarios": pd.DataFrame({"kind": ["none", "bias"]}),
             "calibration": {"hybrid-glr": {"anchor": [0.1] * 10}}}
    pages.glue_hybrid(hs, hy, bench, "paper")
    assert got["hy_smooth"] == pages.UNMATCHED and got["hy_within2"] == pages.UNMATCHED
    assert got["hy_smooth_ceiling"] == "100 / 100 %" and got["hy_smooth_kkl"] == "10 / 5 %"
    hy.attrs["unmatched"] = []
    hs["hybrid-glr"] = {"within2": "5 of 9", "smooth": (0.9, 0.8, 10), "abrupt": (1.0, 1.0, 5), "healthy": "2 of 14"}
    pages.glue_hybrid(hs, hy, bench, "paper")
    assert got["hy_smooth"] == "90 / 80 %" and got["hy_within2"] == "5 of 9"
