"""Devices: on CPU one JAX host device per core (set up by the package's first call that
needs JAX, so users need no XLA flags), and the scenario axis sharded over the devices a run uses."""
from __future__ import annotations

import ctypes
import os
import sys
import time

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from .packing import Bundle


_configured = [False]


def configure_cpu_devices() -> None:
    """One CPU device per core, unless the user chose (`configure`, ENGINESIM_CPU_DEVICES,
    XLA_FLAGS, jax_num_cpu_devices) or JAX's backends already started (then the count is left as it is). Called by the
    package's public functions before their first JAX operation (`jaxmode.entry`), never
    on import; only the first call acts."""
    if _configured[0]:
        return
    _configured[0] = True
    if "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", ""):
        return
    if jax.config.jax_num_cpu_devices != -1:        # the user's own jax_num_cpu_devices
        return
    n = int(os.environ.get("ENGINESIM_CPU_DEVICES", os.cpu_count() or 1))
    try:
        jax.config.update("jax_num_cpu_devices", max(1, n))
    except RuntimeError:
        pass        # backends already initialised by the importer: keep their devices


def configure(cpu_devices: int) -> None:
    """`es.configure`: run on `cpu_devices` CPU devices (the default is one per core). Call it
    before any JAX work in the process; ValueError once JAX's backends have started."""
    if isinstance(cpu_devices, bool) or not isinstance(cpu_devices, int) or cpu_devices < 1:
        raise ValueError(f"cpu_devices: expected a positive integer, got {cpu_devices!r}")
    try:
        jax.config.update("jax_num_cpu_devices", cpu_devices)
    except RuntimeError:
        raise ValueError("cpu_devices: JAX's backends have already started in this process; call "
                         "es.configure before any JAX work") from None
    _configured[0] = True


def _libc_malloc_trim():
    if not sys.platform.startswith("linux"):
        return None
    try:
        return ctypes.CDLL(None).malloc_trim
    except (OSError, AttributeError):
        return None


_MALLOC_TRIM = _libc_malloc_trim()


_last_trim = [0.0]


def return_free_memory(min_interval_s: float = 5.0) -> bool:
    """Give the memory malloc holds free back to the system (glibc's malloc_trim), at most
    once per min_interval_s; returns whether it did (never off glibc). The driver calls it
    after each chunk: each device runs its program on threads of its own, each with a malloc
    arena of its own, whose free space otherwise grows a long run's peak. The interval,
    because the next chunk faults trimmed pages back in (docs/performance.md)."""
    now = time.monotonic()
    if _MALLOC_TRIM is None or now - _last_trim[0] < min_interval_s:
        return False
    _last_trim[0] = now
    return bool(_MALLOC_TRIM(0))


def enable_compilation_cache(path: str | None = None) -> str | None:
    """JAX's persistent compilation cache (default for the CLI): a second process with the
    same engine and batch shape loads its programs instead of compiling them. Directory:
    `path`, else ENGINESIM_CACHE_DIR (empty: off), else ~/.cache/enginesim/xla."""
    path = path if path is not None else os.environ.get("ENGINESIM_CACHE_DIR",
                                                        os.path.join(os.path.expanduser("~"), ".cache", "enginesim", "xla"))
    if not path:
        return None
    jax.config.update("jax_compilation_cache_dir", path)
    # every program, the small eager ones too: together they compile slower than they load
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path


def pick_devices(devices=None) -> list:
    """None: all local devices; an int: the first n; or a list of jax devices."""
    local = jax.local_devices()
    if devices is None:
        return local
    if isinstance(devices, int) and not isinstance(devices, bool):
        if not 1 <= devices <= len(local):
            raise ValueError(f"devices: {devices} requested, {len(local)} local devices available")
        return local[:devices]
    return list(devices)


def batch_sharding(devices: list) -> NamedSharding:
    """Leading (scenario) axis split over the devices."""
    return NamedSharding(Mesh(np.asarray(devices), ("batch",)), PartitionSpec("batch"))


def replicated(devices: list) -> NamedSharding:
    """A full copy on every device (engine parameters)."""
    return NamedSharding(Mesh(np.asarray(devices), ("batch",)), PartitionSpec())


def shard(tree, sharding: NamedSharding):
    """Place every leaf with a leading batch axis on the devices, split along it."""
    # one call for the whole tree: each call costs a fixed overhead
    return jax.device_put(tree, sharding)


def put(tree, sharding: NamedSharding, batched: bool = True):
    """`shard` (batched: every leaf split along its leading axis) or a copy of every leaf on
    every device (batched False, `replicated`), in a few arrays: the leaves of each dtype
    packed into one (`Bundle`; the large ones kept apart), put, and unpacked on the devices
    by one compiled program (cached per layout). The same leaves, bit for bit. A put costs a
    fixed overhead per array: 473 leaves of a warm batch took 28 ms, a tenth of its call
    (docs/performance.md)."""
    bundle = Bundle.of(tree, batched=batched)
    return _unpacker(bundle, sharding)(jax.device_put(bundle.pack(tree, np), sharding))


@functools.lru_cache(maxsize=64)
def _unpacker(bundle: Bundle, sharding: NamedSharding):
    return jax.jit(lambda arrays: bundle.unpack(arrays, jnp), out_shardings=sharding)


def placement(devs):
    """(the batch split over the devices, the mesh for shard_map or None on one device)."""
    sharding = batch_sharding(devs)
    return sharding, (sharding.mesh if len(devs) > 1 else None)


def fitting_batch(spec, batch, n_chunk, devs=(), share=0.25) -> int:
    """How many scenarios fit in a quarter of the machine's memory, and of the devices' own
    where every device reports it (an accelerator's `memory_stats()["bytes_limit"]`; CPU
    devices report none, their memory is the machine's): the state, the scenario params
    (their fault table is the larger) and a chunk of records per scenario, each held a few
    times over (device, host, table)."""
    state_b = sum(x.nbytes for x in jax.tree.leaves((batch.state, batch.scen))) / len(batch.names)
    cols = 16 + 4 * spec.n_cyl + spec.fuel_pumps.count + 32
    per = 4 * state_b + 4 * n_chunk * cols * 8
    try:
        mem = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        mem = 8 << 30
    own = [device_bytes(d) for d in devs]
    if own and all(own):
        mem = min(mem, sum(own))
    return max(8, int(share * mem / per))


def device_bytes(dev) -> int | None:
    """A device's own memory in bytes, where it reports it."""
    try:
        stats = dev.memory_stats()
    except Exception:  # noqa: BLE001  (backends without the call raise their own errors)
        return None
    return int(stats["bytes_limit"]) if stats and stats.get("bytes_limit") else None
