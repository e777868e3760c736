"""`enginesim.campaign`: the module is `enginesim.testbench.campaign`; this path stays for code and
notebooks written against it (the same module object, not a copy)."""
import sys

from .testbench import campaign as _module

sys.modules[__name__] = _module
