"""`enginesim.fuzz`: the module is `enginesim.testbench.fuzz`; this path stays for code and
notebooks written against it (the same module object, not a copy)."""
import sys

from .testbench import fuzz as _module

sys.modules[__name__] = _module
