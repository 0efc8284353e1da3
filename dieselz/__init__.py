"""dieselz: digital speed governors for marine diesel engines, after M. Mosleh,
"Discretized model of Diesel engine including sampling effect due to fuel injection".

    >>> from dieselz import load_spec, design
    >>> result = design(load_spec("engines/5rta58.toml").with_overrides(period_s=0.1))
    >>> round(float(result.controller.gain[0]), 5)
    0.04086

Importing this package is light; numpy is loaded when a pipeline function is first used.
"""

__version__ = "0.1.0"

__all__ = ["load_spec", "parse_spec", "design", "design_points", "SpecError", "DesignError"]

from .errors import DesignError, SpecError  # noqa: E402
from .spec import load_spec, parse_spec  # noqa: E402


def __getattr__(name):
    if name in ("design", "design_points", "Design"):
        from . import pipeline
        return getattr(pipeline, name)
    raise AttributeError(name)
