"""`enginesim.plots`: the module is `enginesim.analysis.plots`; this path stays for code and
notebooks written against it (the same module object, not a copy)."""
import sys

from .analysis import plots as _module

sys.modules[__name__] = _module
