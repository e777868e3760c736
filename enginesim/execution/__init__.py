"""Execution strategy, apart from the physics (docs/design.md "Why the execution looks the
way it does"): how a batch of plant steps runs fast on the machine at hand.

- `gate`: the batched gate the step's skips and settles go through (`plant.gate`);
- `lastwise`: the step evaluated on a batch held batch-last (scenarios on the minor axis);
- `tiles`: a device's rows in tiles, loops with trip counts XLA cannot see, padding;
- `packing`: pytrees as one array per dtype between host and devices (host mode);
- `devices`: the CPU device count, the batch's sharding over devices, memory sizing.

The plant knows none of this; `enginesim.sim` (es.simulate) puts it together.
"""
from .devices import (batch_sharding, configure_cpu_devices, enable_compilation_cache, fitting_batch, pick_devices,
                      placement, put, replicated, return_free_memory, shard)
from .gate import BatchGate, batch_gate
from .lastwise import Layout, lastwise
from .packing import Bundle, Packer
from .tiles import TILE_ROWS_CPU, by_tiles, opaque_scan, pad_rows, tiling

__all__ = ["BatchGate", "batch_gate", "Layout", "lastwise", "Bundle", "Packer", "TILE_ROWS_CPU", "by_tiles",
           "opaque_scan", "pad_rows", "tiling", "batch_sharding", "configure_cpu_devices", "enable_compilation_cache",
           "fitting_batch", "pick_devices", "placement", "put", "replicated", "return_free_memory", "shard"]
