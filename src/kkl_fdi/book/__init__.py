"""The book's plumbing, apart from the library: nothing in ``kkl_fdi`` outside this package needs it
to simulate, learn an observer or detect faults.

* :mod:`~kkl_fdi.book.pipeline` — the recipes of a chain of notebooks (setup, datasets, observers,
  banks) and the obtain-or-train steps the notebooks and the build's jobs share (where each artefact
  lives is the library's :mod:`kkl_fdi.layout`);
* :mod:`~kkl_fdi.book.ledger` — the claims ledger: the paper's claims and their measured verdicts;
* :mod:`~kkl_fdi.book.pages` — page helpers: ``glue``, the cell tags of the two kinds of system,
  the build's job records;
* :mod:`~kkl_fdi.book.timing` — the timings of the performance page and ``perf/``;
* :mod:`~kkl_fdi.book.plotting` — the house plotting style and the paper's figures.
* :mod:`~kkl_fdi.book.tables` — the house table style (significant figures, units, no NaN, nothing cut).

This file imports nothing, so that importing one of them costs only that module.
"""
