"""owrt: turn a place on Earth into a native Sionna RT scene.

``import owrt`` loads no Mitsuba; the radio side lives in :mod:`owrt.rt`.
"""

__version__ = "0.1.0"
# Bumped whenever the compiler's output for the same inputs changes; part of the cache key.
COMPILER_VERSION = "6"

__all__ = ["COMPILER_VERSION", "__version__"]
