"""kkl-fdi: sensor fault detection and isolation with neural KKL observers (Cao, Niazi, Barreau,
Johansson), rebuilt as a reproducible package behind an executable book."""
from .design import ObserverDesign
from .observer import KKLObserver, estimation_errors
from .systems import kuramoto, make_system

__version__ = "0.1.0"
__all__ = ["ObserverDesign", "KKLObserver", "estimation_errors", "kuramoto", "make_system", "__version__"]
