"""The seeds of the benchmark's records: every record set (the calibration records, stream 1, and the
evaluation records, stream 2) draws its initial conditions and noise from seeds of its own, away from
those of the datasets and the notebooks."""
from __future__ import annotations

#: Seeds of the benchmark's initial conditions and noise are offset by this, away from the datasets
#: (1, 2, 3), the notebooks' noise seeds and the Fig. 2 cases (10 000 + seed).
SEED_OFFSET = 50_000


def record_seed_base(seed: int, stream: int) -> int:
    """The seed base of a record set: the Latin hypercube of its initial conditions, and with the record's
    index, its noise (stream 1: calibration, 2: evaluation)."""
    return SEED_OFFSET + 1000 * int(stream) + 97 * int(seed)
