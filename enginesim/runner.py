"""`enginesim.runner`: the module is `enginesim.testbench.runner`; this path stays for code and
notebooks written against it (the same module object, not a copy)."""
import sys

from .testbench import runner as _module

sys.modules[__name__] = _module
