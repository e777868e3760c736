"""`enginesim.interface`: the module is `enginesim.ecs.interface`; this path stays for the
controllers users write against it (the same module object, not a copy)."""
import sys

from .ecs import interface as _module

sys.modules[__name__] = _module
