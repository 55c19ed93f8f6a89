"""kkl-fdi: sensor fault detection and isolation with neural KKL observers (Cao, Niazi, Barreau,
Johansson), rebuilt as a reproducible package behind an executable book.

The names below load on first use (PEP 562), so ``import kkl_fdi.book`` or ``kkl_fdi.artifacts`` does
not pull in torch.
"""
__version__ = "0.1.0"
__all__ = ["ObserverDesign", "KKLObserver", "estimation_errors", "kuramoto", "make_system", "__version__"]


def __getattr__(name):
    if name == "ObserverDesign":
        from .design import ObserverDesign
        return ObserverDesign
    if name in ("KKLObserver", "estimation_errors"):
        from . import observer
        return getattr(observer, name)
    if name in ("kuramoto", "make_system"):
        from . import systems
        return getattr(systems, name)
    raise AttributeError(f"module 'kkl_fdi' has no attribute {name!r}")
