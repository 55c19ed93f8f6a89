"""Sensor fault signals of book eq-system (the paper's system_output): y = φ(t) ⊙ [h(x) + v + ζ(t)].

A :class:`Fault` is one signal on one sensor (numbered from 1, as in the paper). Faults compose: a list
of them gives φ(t) ∈ {0,1}^{n_y} (complete failures) and ζ(t) (degradations, summed per sensor).

Kinds and their parameters (all start at ``onset``, in seconds):

* ``failure``  — φ_i(t) = 0;
* ``bias``     — ζ_i(t) = magnitude (an abrupt step);
* ``sigmoid``  — a logistic step of height ``magnitude`` and steepness ``rate`` (1/s), shifted so that
  it is exactly 0 at the onset and continuous there;
* ``noise``    — white noise N(0, 1) from ``seed``, times an amplitude that grows linearly from 0 to
  ``magnitude`` over 1/``rate`` seconds;
* ``sinusoid`` — sin(2π·frequency·(t − onset)) times an amplitude that grows linearly from 0 to
  ``magnitude`` over 1/``rate`` seconds (the paper: from 0 to 5).

Kinds that the paper lacks and the benchmarks of the field use (beyond the paper, see the benchmark
chapter for the magnitudes chosen):

* ``stuck``    — the sensor freezes: from the onset it repeats the last value it gave before it
  (``magnitude`` is not used and must be 1). The "fixed value" sensor fault of the wind-turbine FDI
  benchmark (Odgaard, Stoustrup & Kinnaert 2013) and the "stuck" fault of the ADAPT competitions
  (DXC, Kurtoglu et al. 2009);
* ``drift``    — ζ_i(t) = magnitude·(t − onset), a bias that grows at ``magnitude`` units per second
  (ADAPT's "drift");
* ``gain``     — the sensor's scale changes by the factor 1 + magnitude at the onset:
  y_i(t) = y_i(t₀) + (1 + magnitude)·(y_i(t) − y_i(t₀)), with t₀ the last sample before the onset
  (the wind-turbine benchmark's "gain factor" faults, 1.2 and 0.9; taken relative to the onset
  value, because a phase has no natural zero);
* ``intermittent`` — a bias of ``magnitude`` that is on for the first half of every period
  1/``frequency`` s from the onset and off for the second (ADAPT's "intermittent offset").

``stuck`` and ``gain`` act on the measured value itself, so they need the record (:func:`apply`).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

#: The paper's five kinds, then the kinds added from the field's benchmarks.
PAPER_KINDS = ("failure", "bias", "sigmoid", "noise", "sinusoid")
KINDS = PAPER_KINDS + ("stuck", "drift", "gain", "intermittent")
#: Kinds whose ζ depends on the measured value (:meth:`Fault.zeta` needs ``y``).
VALUE_KINDS = ("stuck", "gain")


@dataclass(frozen=True)
class Fault:
    kind: str
    sensor: int               # 1-based
    onset: float = 5.0
    magnitude: float = 1.0
    rate: float = 0.1         # sigmoid steepness, or growth rate of noise/sinusoid amplitude (1/s)
    frequency: float = 1.0    # Hz, sinusoid only
    seed: int = 0             # noise only

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"kind: unknown fault kind {self.kind!r}; choose one of {KINDS}")
        if int(self.sensor) < 1:
            raise ValueError(f"sensor: sensors are numbered from 1, got {self.sensor}")
        if not self.onset >= 0:
            raise ValueError(f"onset: must be ≥ 0 s, got {self.onset}")
        if self.kind in ("sigmoid", "noise", "sinusoid") and not self.rate > 0:
            raise ValueError(f"rate: must be > 0 for a {self.kind} fault, got {self.rate}")
        if self.kind in ("sinusoid", "intermittent") and not self.frequency > 0:
            raise ValueError(f"frequency: must be > 0, got {self.frequency}")
        if self.kind == "stuck" and self.magnitude != 1.0:
            raise ValueError(f"magnitude: a stuck sensor has no magnitude (leave it at 1), got {self.magnitude}")
        if self.kind == "gain" and not self.magnitude > -1:
            raise ValueError(f"magnitude: a gain fault scales by 1 + magnitude; need > −1, got {self.magnitude}")
        if not np.isfinite(self.magnitude):
            raise ValueError(f"magnitude: must be finite, got {self.magnitude}")
        if self.kind == "noise" and self.magnitude < 0:
            raise ValueError(f"magnitude: a noise amplitude must be ≥ 0, got {self.magnitude}")

    def zeta(self, t: np.ndarray, y: np.ndarray | None = None) -> np.ndarray:
        """ζ_i(t) of this fault (0 for a failure); ``y`` (…, T): the sensor's fault-free record, which the
        kinds of :data:`VALUE_KINDS` need."""
        t = np.asarray(t, dtype=np.float64)
        on = t >= self.onset
        s = np.where(on, t - self.onset, 0.0)
        if self.kind == "failure":
            return np.zeros_like(t)
        if self.kind in VALUE_KINDS:
            if y is None:
                raise ValueError(f"y: a {self.kind} fault depends on the measured value; pass the record")
            y = np.asarray(y, dtype=np.float64)
            k0 = max(int(np.searchsorted(t, self.onset, side="left")) - 1, 0)   # last sample before the onset
            y0 = y[..., k0:k0 + 1]
            if self.kind == "stuck":
                return np.where(on, y0 - y, 0.0)
            return np.where(on, self.magnitude * (y - y0), 0.0)
        if self.kind == "drift":
            return self.magnitude * s
        if self.kind == "intermittent":
            phase = (s * self.frequency) % 1.0
            return np.where(on & (phase < 0.5), self.magnitude, 0.0)
        if self.kind == "bias":
            return np.where(on, self.magnitude, 0.0)
        if self.kind == "sigmoid":
            mid = 5.0 / self.rate   # the logistic's midpoint, 5/rate after the onset
            lo = 1.0 / (1.0 + np.exp(self.rate * mid))
            val = (1.0 / (1.0 + np.exp(-self.rate * (s - mid))) - lo) / (1.0 - lo)
            return np.where(on, self.magnitude * val, 0.0)
        amp = self.magnitude * np.clip(s * self.rate, 0.0, 1.0)
        if self.kind == "noise":
            n = np.random.default_rng(self.seed).standard_normal(t.shape)
            return np.where(on, amp * n, 0.0)
        return np.where(on, amp * np.sin(2 * np.pi * self.frequency * s), 0.0)

    def phi(self, t: np.ndarray) -> np.ndarray:
        """φ_i(t): 0 from the onset of a failure, else 1."""
        t = np.asarray(t, dtype=np.float64)
        if self.kind == "failure":
            return np.where(t >= self.onset, 0.0, 1.0)
        return np.ones_like(t)

    def to_dict(self) -> dict:
        return asdict(self)

    def describe(self) -> str:
        """This fault in words, for a page title, a legend or the command line, with every parameter
        that shapes it, e.g. ``"bias of 0.5 on sensor 2 from 5 s"``."""
        m, on, s = f"{self.magnitude:g}", f"from {self.onset:g} s", f"sensor {self.sensor}"
        what = {
            "failure": f"failure of {s}",
            "stuck": f"{s} stuck at its last value",
            "bias": f"bias of {m} on {s}",
            "drift": f"drift of {m} per second on {s}",
            "gain": f"gain change ×{1 + self.magnitude:g} on {s}",
            "intermittent": f"intermittent offset of {m} ({self.frequency:g} Hz) on {s}",
            "sigmoid": f"sigmoid of {m} (steepness {self.rate:g}/s) on {s}",
            "noise": f"white noise growing to {m} (at {self.rate:g}/s, seed {self.seed}) on {s}",
            "sinusoid": f"sinusoid growing to {m} ({self.frequency:g} Hz, at {self.rate:g}/s) on {s}",
        }[self.kind]
        return f"{what} {on}"


def make_faults(spec) -> list[Fault]:
    """Faults from a list of dicts (or Fault objects)."""
    if spec is None:
        return []
    if isinstance(spec, (Fault, dict)):
        spec = [spec]
    return [f if isinstance(f, Fault) else Fault(**f) for f in spec]


def apply(t: np.ndarray, y_clean_plus_noise: np.ndarray, faults) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """y = φ ⊙ (h(x) + v + ζ) for a record (T, n_y); returns (y, φ, ζ)."""
    faults = make_faults(faults)
    y0 = np.asarray(y_clean_plus_noise, dtype=np.float64)
    n_y = y0.shape[-1]
    phi = np.ones(y0.shape)
    zeta = np.zeros(y0.shape)
    for f in faults:
        if f.sensor > n_y:
            raise ValueError(f"sensor: fault on sensor {f.sensor}, but there are only {n_y} sensors")
        i = f.sensor - 1
        zeta[..., i] += f.zeta(t, y0[..., i] if f.kind in VALUE_KINDS else None)
        phi[..., i] *= f.phi(t)
    return phi * (y0 + zeta), phi, zeta


def describe(faults) -> str:
    """Faults in words (:meth:`Fault.describe`), joined by "; "; ``"no fault"`` for none."""
    faults = make_faults(faults)
    return "; ".join(f.describe() for f in faults) if faults else "no fault"


def onsets(faults) -> dict[int, float]:
    """First onset per faulty sensor (1-based)."""
    out: dict[int, float] = {}
    for f in make_faults(faults):
        out[f.sensor] = min(out.get(f.sensor, np.inf), f.onset)
    return out


#: The five cases of Fig. 2. Values the paper leaves unstated are chosen here and shown on each page:
#: the onset of (a), the sigmoid's steepness, the growth laws of (d) and (e), the horizon (30 s).
FIG2_CASES = {
    "a": {"title": "Complete failure of sensor 4",
          "faults": [{"kind": "failure", "sensor": 4, "onset": 10.0}]},
    "b": {"title": "Abrupt degradation of sensors 1 and 5",
          "faults": [{"kind": "bias", "sensor": 1, "onset": 5.0, "magnitude": 1.0},
                     {"kind": "bias", "sensor": 5, "onset": 15.0, "magnitude": 1.0}]},
    "c": {"title": "Smooth sigmoidal fault in sensor 2",
          "faults": [{"kind": "sigmoid", "sensor": 2, "onset": 5.0, "magnitude": 1.0, "rate": 2.0}]},
    "d": {"title": "Gradually increasing white noise in sensor 3",
          "faults": [{"kind": "noise", "sensor": 3, "onset": 5.0, "magnitude": 1.0, "rate": 0.1, "seed": 7}]},
    "e": {"title": "Gradually increasing sinusoid in sensor 3",
          "faults": [{"kind": "sinusoid", "sensor": 3, "onset": 5.0, "magnitude": 5.0, "rate": 0.1,
                      "frequency": 1.0}]},
}
