"""Alias package: ``from openworld_radio_twin import rt as owrt`` is ``owrt.rt``."""

import importlib
import sys

import owrt

__version__ = owrt.__version__


def __getattr__(name: str):
    """Resolve ``openworld_radio_twin.<name>`` to the module ``owrt.<name>``."""
    try:
        module = importlib.import_module(f"owrt.{name}")
    except ModuleNotFoundError as exc:
        raise AttributeError(f"module 'openworld_radio_twin' has no attribute {name!r}") from exc
    sys.modules[f"{__name__}.{name}"] = module
    return module
