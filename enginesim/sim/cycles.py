"""The cycle ring's host side: per-cylinder cycle values collected chunk by chunk."""
from __future__ import annotations

import warnings

import numpy as np

from ..limits import MAX_SPEED_FACTOR
from .period import N_CYC


class CycleCollector:
    """Host side of the cycle ring. After each chunk the cycles each cylinder completed in
    it are read from their slots into a window of pending rows per scenario (indexed by
    cycle number); rows that every cylinder has completed leave the window as compact
    float32 blocks. Memory is then 4 values per cylinder and cycle, exactly, and the window
    holds only the last chunk's cycles, however long the horizon."""

    def __init__(self, n_real, n_cyl, n_slots, counts, dtype=np.float32):
        self.n_real, self.n_cyl, self.n_slots = n_real, n_cyl, n_slots
        self.counts = np.asarray(counts)[:n_real].astype(np.int64)
        self.base = self.counts.min(axis=1) + 1 if n_real else np.zeros(0, np.int64)  # first pending cycle
        self.values = np.full((n_real, n_slots + 8, n_cyl, N_CYC), np.nan, dtype)
        self.blocks = [[] for _ in range(n_real)]      # per scenario: (cycle numbers, values) blocks

    def take(self, ring, counts):
        ring, counts = np.asarray(ring)[:self.n_real], np.asarray(counts)[:self.n_real].astype(np.int64)
        if np.any(counts - self.counts > self.n_slots):
            warnings.warn(f"more cycles in a chunk than the ring holds (speed above {MAX_SPEED_FACTOR}x rated); "
                          "the oldest are missing from cycles()", RuntimeWarning, stacklevel=3)
        lo = np.maximum(np.maximum(self.counts + 1, counts - self.n_slots + 1), 1)
        k = np.maximum(counts - lo + 1, 0).ravel()
        self.counts = counts
        total = int(k.sum())
        if not total:
            return
        # every (scenario, cylinder, cycle) completed in this chunk, as flat index arrays
        cell = np.repeat(np.arange(k.size), k)
        n = np.repeat(lo.ravel(), k) + np.arange(total) - np.repeat(np.cumsum(k) - k, k)
        b, j = cell // self.n_cyl, cell % self.n_cyl
        row = n - self.base[b]
        if row.max() >= self.values.shape[1]:
            cap = max(2 * self.values.shape[1], int(row.max()) + 1)
            grown = np.full((self.n_real, cap, self.n_cyl, N_CYC), np.nan, self.values.dtype)
            grown[:, :self.values.shape[1]] = self.values
            self.values = grown
        self.values[b, row, j] = ring[b, n % self.n_slots, j]
        self._flush()

    def _flush(self):
        """Move each scenario's leading complete rows out of the window."""
        complete = np.all(np.isfinite(self.values[:, :, :, -1]), axis=2)            # (B, W)
        lead = np.argmin(np.c_[complete, np.zeros((self.n_real, 1), bool)], axis=1)  # first pending row
        for b in np.flatnonzero(lead):
            self.blocks[b].append((self.base[b] + np.arange(lead[b]), self.values[b, :lead[b]].copy()))
        w = self.values.shape[1]
        src = np.arange(w)[None, :] + lead[:, None]                                   # shift left by lead
        shifted = np.take_along_axis(self.values, np.minimum(src, w - 1)[:, :, None, None], axis=1)
        shifted[src >= w] = np.nan
        self.values = shifted
        self.base = self.base + lead

    def rows(self):
        """Per scenario: (cycle numbers (N,), values (N, C, 4)) of the complete cycles, with
        those still in the window behind one a cylinder never completed (cycles lost above
        limits.MAX_SPEED_FACTOR x rated speed)."""
        out = []
        for b, blocks in enumerate(self.blocks):
            done = np.flatnonzero(np.all(np.isfinite(self.values[b, :, :, -1]), axis=1))
            blocks = blocks + [(self.base[b] + done, self.values[b, done])]
            out.append(tuple(np.concatenate(x) for x in zip(*blocks)))
        return out
