"""The benchmarks' instrumentation: a method or a module's function replaced for the time of a block."""

from __future__ import annotations

from contextlib import contextmanager


@contextmanager
def patched(owner, attribute: str, make):
    """While inside, ``owner.attribute`` is ``make(original)``; on the way out the original again, an
    inherited attribute by removing the wrapper (so that the class finds its base's once more)."""
    original, own = getattr(owner, attribute), attribute in vars(owner)
    setattr(owner, attribute, make(original))
    try:
        yield
    finally:
        if own:
            setattr(owner, attribute, original)
        else:
            delattr(owner, attribute)
