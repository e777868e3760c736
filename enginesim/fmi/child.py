"""The FMU instances of one batch, in a process of their own (run as a script: it imports
only numpy and fmpy, never enginesim or JAX), so that an FMU that crashes takes down this
process, not the campaign. One instance per scenario.

Messages are pickled tuples over stdin (requests) and the process's original stdout
(replies); the FMU's own writes to stdout go to stderr.
- ("init", config) -> ("ok", None) or ("error", message)
- ("step", t_s, h_s, inputs (B, n_in) float64) -> ("ok", outputs (B, n_out) float64, {row: message})
  Each live instance gets its inputs, steps from t_s over h_s and gives its outputs; an
  instance that returns Error or Fatal (or asks to terminate) is reported once with its
  last log line and not stepped again (its outputs are NaN).
- ("close",) -> ("ok", None), then the process ends.
"""
from __future__ import annotations

import ctypes
import os
import pickle
import sys

import numpy as np


class _Terminate(Exception):
    """An FMI 3 instance asked to end the simulation."""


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
        self.exc = (FMICallException, _Terminate)
        n = cfg["instances"]
        self.inputs = self._groups(cfg["inputs"])
        self.outputs = self._groups(cfg["outputs"])
        self.n_out = len(cfg["outputs"])
        self.comps = []
        self._keep = []            # ctypes objects the FMU may hold on to
        for row in range(n):
            self.comps.append(self._instantiate(row))
        for row, comp in enumerate(self.comps):
            self._call(row, self._setup, comp)

    def _groups(self, variables):
        """[(type, value references (ctypes array), positions in the vector)] per type."""
        out = {}
        for pos, (vr, typ) in enumerate(variables):
            out.setdefault(typ, []).append((vr, pos))
        groups = []
        for typ, items in out.items():
            arr = (ctypes.c_uint32 * len(items))(*[vr for vr, _ in items])
            groups.append((typ, arr, np.array([p for _, p in items], np.intp)))
        return groups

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
        for vr, typ, value in self.cfg["parameters"]:
            self._set(comp, [(typ, (ctypes.c_uint32 * 1)(vr), np.array([0]))], np.array([value], np.float64))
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

    def _set(self, comp, groups, vec):
        for typ, vrs, pos in groups:
            n = len(vrs)
            if typ in ("Real", "Float64"):
                vals = np.ascontiguousarray(vec[pos], np.float64)
                ptr = vals.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
                (self.lib.fmi3SetFloat64(comp, vrs, n, ptr, n) if self.v3 else self.lib.fmi2SetReal(comp, vrs, n, ptr))
            elif typ == "Float32":
                vals = (ctypes.c_float * n)(*vec[pos])
                self.lib.fmi3SetFloat32(comp, vrs, n, vals, n)
            elif typ in ("Integer", "Int32"):
                vals = (ctypes.c_int32 * n)(*np.rint(np.nan_to_num(vec[pos])).astype(int))
                (self.lib.fmi3SetInt32(comp, vrs, n, vals, n) if self.v3 else self.lib.fmi2SetInteger(comp, vrs, n, vals))
            elif typ == "Boolean":
                flags = [bool(x > 0.5) for x in vec[pos]]
                if self.v3:
                    self.lib.fmi3SetBoolean(comp, vrs, n, (ctypes.c_bool * n)(*flags), n)
                else:
                    self.lib.fmi2SetBoolean(comp, vrs, n, (ctypes.c_int32 * n)(*flags))

    def _get(self, comp, out):
        for typ, vrs, pos in self.outputs:
            n = len(vrs)
            if typ in ("Real", "Float64"):
                vals = np.empty(n, np.float64)
                ptr = vals.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
                (self.lib.fmi3GetFloat64(comp, vrs, n, ptr, n) if self.v3 else self.lib.fmi2GetReal(comp, vrs, n, ptr))
                out[pos] = vals
            elif typ == "Float32":
                vals = (ctypes.c_float * n)()
                self.lib.fmi3GetFloat32(comp, vrs, n, vals, n)
                out[pos] = list(vals)
            elif typ in ("Integer", "Int32"):
                vals = (ctypes.c_int32 * n)()
                (self.lib.fmi3GetInt32(comp, vrs, n, vals, n) if self.v3 else self.lib.fmi2GetInteger(comp, vrs, n, vals))
                out[pos] = list(vals)
            elif typ == "Boolean":
                vals = (ctypes.c_bool * n)() if self.v3 else (ctypes.c_int32 * n)()
                (self.lib.fmi3GetBoolean(comp, vrs, n, vals, n) if self.v3 else self.lib.fmi2GetBoolean(comp, vrs, n, vals))
                out[pos] = [float(bool(v)) for v in vals]

    def _step_one(self, comp, t, h, vec, out):
        self._set(comp, self.inputs, vec)
        if self.v3:
            ev, term, early, last = ctypes.c_bool(), ctypes.c_bool(), ctypes.c_bool(), ctypes.c_double()
            self.lib.fmi3DoStep(comp, t, h, True, ctypes.byref(ev), ctypes.byref(term), ctypes.byref(early),
                                ctypes.byref(last))
            if term.value:
                raise _Terminate("fmi3DoStep asked to terminate the simulation")
        else:
            self.lib.fmi2DoStep(comp, t, h, True)
        self._get(comp, out)

    def step(self, t, h, inputs):
        n = len(self.comps)
        outputs = np.full((n, self.n_out), np.nan)
        for row, comp in enumerate(self.comps):
            if row not in self.dead:
                self._call(row, self._step_one, comp, t, h, inputs[row], outputs[row])
                if row in self.dead:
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
