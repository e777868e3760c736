"""The FMU instances of one batch, in a process of their own (run as a script: it imports
only numpy and fmpy, never enginesim or JAX), so that an FMU that crashes takes down this
process, not the campaign. One instance per scenario.

Messages are pickled tuples over stdin (requests) and the process's original stdout
(replies); the FMU's own writes to stdout go to stderr.
- ("init", config) -> ("ok", None) or ("error", message)
- ("step", t_s, h_s, inputs (B, n_in) float64) -> ("ok", outputs (B, n_out) float64, {row: message})
  Each live instance gets its inputs, steps from t_s over h_s and gives its outputs; an
  instance that returns Discard, Error or Fatal (or asks to terminate) is reported once
  with its last log line and not stepped again (its outputs are NaN). Every variable is
  a Real (FMI 2.0) or Float64 (FMI 3.0).
- ("close",) -> ("ok", None), then the process ends.
"""
from __future__ import annotations

import ctypes
import os
import pickle
import sys

import numpy as np


class Instances:
    """B instances of one FMU (FMI 2.0 or 3.0 co-simulation), set up at the start time."""

    def __init__(self, cfg):
        self.cfg, self.v3 = cfg, cfg["fmi_version"].startswith("3")
        self.messages: dict[int, str] = {}
        self.dead: dict[int, str] = {}
        self.reported: set[int] = set()
        from fmpy import fmi2, fmi3
        from fmpy.fmi1 import FMICallException
        kw = dict(guid=cfg["guid"], unzipDirectory=cfg["unzip_dir"], modelIdentifier=cfg["model_identifier"],
                  instanceName="enginesim")
        self.lib = fmi3.FMU3Slave(**kw) if self.v3 else fmi2.FMU2Slave(**kw)
        self.exc = FMICallException
        n = cfg["instances"]
        self.vr_in, self.vr_out = self._refs(cfg["inputs"]), self._refs(cfg["outputs"])
        self.n_out = len(cfg["outputs"])
        self._keep = []            # ctypes objects the FMU or our prototypes hold on to
        self._calls()
        self.comps = []
        for row in range(n):
            self.comps.append(self._instantiate(row))
        for row, comp in enumerate(self.comps):
            self._call(row, self._setup, comp)

    @staticmethod
    def _refs(variables):
        """The value references of a list of (vr, type) as a ctypes array (every one a
        Real / Float64: the loader admits no other type)."""
        return (ctypes.c_uint32 * len(variables))(*[vr for vr, _ in variables])

    def _log(self, row, message):
        self.messages[row] = message.decode("utf-8", "replace") if isinstance(message, bytes) else str(message)

    def _instantiate(self, row):
        cfg, name = self.cfg, f"ecs_{row}".encode()
        if self.v3:
            from fmpy import fmi3
            cb = fmi3.fmi3LogMessageCallback(lambda env, status, cat, msg, row=row: self._log(row, msg))
            upd = fmi3.fmi3IntermediateUpdateCallback()
            self._keep += [cb, upd]
            res = os.path.join(cfg["unzip_dir"], "resources") + os.path.sep
            comp = self.lib.fmi3InstantiateCoSimulation(name, cfg["guid"].encode(), res.encode(), False, False,
                                                       False, False, (ctypes.c_uint32 * 0)(), 0, None, cb, upd)
        else:
            from pathlib import Path

            from fmpy import calloc, free, fmi2
            from fmpy.logging import addLoggerProxy
            cbs = fmi2.fmi2CallbackFunctions()
            cbs.logger = fmi2.fmi2CallbackLoggerTYPE(lambda env, inst, status, cat, msg, row=row: self._log(row, msg))
            cbs.allocateMemory = fmi2.fmi2CallbackAllocateMemoryTYPE(calloc)
            cbs.freeMemory = fmi2.fmi2CallbackFreeMemoryTYPE(free)
            addLoggerProxy(ctypes.byref(cbs))
            self._keep.append(cbs)
            uri = Path(cfg["unzip_dir"], "resources").as_uri()
            comp = self.lib.fmi2Instantiate(name, 1, cfg["guid"].encode(), uri.encode(), ctypes.byref(cbs), False,
                                            False)
        if not comp:
            raise RuntimeError(f"instance {row}: the FMU's instantiate returned NULL "
                               f"({self.messages.get(row, 'no log message')})")
        return comp

    def _setup(self, comp):
        t0 = float(self.cfg["start_time"])
        for vr, _, value in self.cfg["parameters"]:
            vrs, val = (ctypes.c_uint32 * 1)(vr), (ctypes.c_double * 1)(value)
            if self.v3:
                self.lib.fmi3SetFloat64(comp, vrs, 1, val, 1)
            else:
                self.lib.fmi2SetReal(comp, vrs, 1, val)
        if self.v3:
            self.lib.fmi3EnterInitializationMode(comp, False, 0.0, t0, False, 0.0)
            self.lib.fmi3ExitInitializationMode(comp)
        else:
            self.lib.fmi2SetupExperiment(comp, False, 0.0, t0, False, 0.0)
            self.lib.fmi2EnterInitializationMode(comp)
            self.lib.fmi2ExitInitializationMode(comp)

    def _call(self, row, fn, *args):
        """fn(*args) for instance `row`; an FMI error makes the instance dead, with its log."""
        try:
            return fn(*args) if row not in self.dead else None
        except self.exc as e:
            why = self.messages.get(row) or str(e)
            self.dead[row] = f"{e}: {why}" if why != str(e) else str(e)
        return None

    def _calls(self):
        """The FMU's set, doStep and get of each period, called straight through prototypes
        of our own that take addresses, for all rows in one loop (fmpy's wrappers build
        ctypes arrays from lists on each call: docs/performance.md)."""
        V, D, S, I = ctypes.c_void_p, ctypes.c_double, ctypes.c_size_t, ctypes.c_int
        dll = self.lib.dll
        addr = lambda name: ctypes.cast(getattr(dll, name), ctypes.c_void_p).value
        if self.v3:
            rw = ctypes.CFUNCTYPE(I, V, V, S, V, S)
            step = ctypes.CFUNCTYPE(I, V, D, D, ctypes.c_bool, V, V, V, V)(addr("fmi3DoStep"))
            flags, last = (ctypes.c_bool * 3)(), ctypes.c_double()
            self._keep += [flags, last]
            a = [ctypes.addressof(flags) + k * ctypes.sizeof(ctypes.c_bool) for k in range(3)] + [ctypes.addressof(last)]
            # a request to terminate the simulation ends the instance, as an error does
            do = lambda c, t, h: step(c, t, h, True, *a) or (5 if flags[1] else 0)
            setf, getf = rw(addr("fmi3SetFloat64")), rw(addr("fmi3GetFloat64"))
            self._sets = lambda c, vr, n, p: setf(c, vr, n, p, n)
            self._gets = lambda c, vr, n, p: getf(c, vr, n, p, n)
        else:
            rw = ctypes.CFUNCTYPE(I, V, V, S, V)
            step = ctypes.CFUNCTYPE(I, V, D, D, I)(addr("fmi2DoStep"))
            do = lambda c, t, h: step(c, t, h, 1)
            self._sets, self._gets = rw(addr("fmi2SetReal")), rw(addr("fmi2GetReal"))
        self._do = do

    def step(self, t, h, inputs):
        n, n_in, n_out = len(self.comps), len(self.vr_in), self.n_out
        outputs = np.full((n, n_out), np.nan)
        inputs = np.ascontiguousarray(inputs, np.float64)
        vr_in, vr_out = ctypes.addressof(self.vr_in), ctypes.addressof(self.vr_out)
        ib, ob = inputs.ctypes.data, outputs.ctypes.data
        t, h = float(t), float(h)
        for row, comp in enumerate(self.comps):
            if row in self.dead:
                continue
            st = self._sets(comp, vr_in, n_in, ib + 8 * row * n_in) if n_in else 0
            if st <= 1:
                st = max(st, self._do(comp, t, h))
            if st <= 1 and n_out:
                st = max(st, self._gets(comp, vr_out, n_out, ob + 8 * row * n_out))
            if st > 1:
                label = {2: "Discard", 3: "Error", 4: "Fatal", 5: "terminateSimulation"}.get(st, f"status {st}")
                self.dead[row] = f"the FMU returned {label}: {self.messages.get(row, 'no log message')}"
                outputs[row] = np.nan
        new = {row: why for row, why in self.dead.items() if row not in self.reported}
        self.reported |= set(new)
        return outputs, new

    def close(self):
        for row, comp in enumerate(self.comps):
            if row not in self.dead:
                try:
                    (self.lib.fmi3Terminate(comp) if self.v3 else self.lib.fmi2Terminate(comp))
                except self.exc:
                    pass
            try:
                (self.lib.fmi3FreeInstance(comp) if self.v3 else self.lib.fmi2FreeInstance(comp))
            except self.exc:
                pass


def main():
    requests = sys.stdin.buffer
    replies = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)            # the FMU's printf must not reach the message stream
    inst = None
    while True:
        try:
            msg = pickle.load(requests)
        except EOFError:
            break
        op = msg[0]
        try:
            if op == "init":
                inst = Instances(msg[1])
                reply = ("ok", None)
            elif op == "step":
                outputs, errors = inst.step(msg[1], msg[2], msg[3])
                reply = ("ok", outputs, errors)
            elif op == "close":
                if inst is not None:
                    inst.close()
                pickle.dump(("ok", None), replies, protocol=pickle.HIGHEST_PROTOCOL)
                replies.flush()
                break
            else:
                reply = ("error", f"unknown request {op!r}")
        except Exception as e:  # noqa: BLE001 - reported to the parent in one line
            reply = ("error", f"{type(e).__name__}: {e}")
        pickle.dump(reply, replies, protocol=pickle.HIGHEST_PROTOCOL)
        replies.flush()


if __name__ == "__main__":
    main()
