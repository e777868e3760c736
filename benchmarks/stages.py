"""Where the time of an `es.simulate` run goes, per source module (the pipeline stages of
the plant, the reference ECS, the driver), from the JAX profiler.

    python benchmarks/stages.py [--engine x62df] [--batch 256] [--seconds 1] [--mode fused|host]
                                [--devices 1] [--top 15] [--ops]

The run is traced with `jax.profiler` (one event per XLA CPU thunk, with its module and
op) and the optimised HLO of every program is dumped; each thunk's self time (its own
time less that of thunks nested in it, such as a while loop's body) is split over the
source lines of the operations it holds, by the HLO's stack-frame table, and summed per
enginesim module. Prints one JSON line: total thunk time per scenario-step (summed over
the threads that run thunks concurrently, so it can exceed the wall time) and the share
per module, then the top source lines (`--ops`: the top HLO ops too).
"""
from __future__ import annotations

import argparse
import collections
import glob
import gzip
import json
import os
import re
import shutil
import sys
import tempfile

DUMP = tempfile.mkdtemp(prefix="enginesim-stages-")
os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                           f" --xla_dump_to={DUMP} --xla_dump_hlo_as_text --xla_dump_hlo_module_re=fused_chunk|host_period|batched_step").strip()

import jax  # noqa: E402  (after XLA_FLAGS)

import enginesim as es  # noqa: E402

sys.path.insert(0, os.path.dirname(__file__))
from throughput import scenarios  # noqa: E402

OP = re.compile(r"^\s*(?:ROOT )?%?([\w.\-]+) = \S+ ([\w\-]+)\(")
# data movement and bookkeeping: not counted when a fusion's time is split over its sources
FREE = {"parameter", "constant", "broadcast", "bitcast", "reshape", "tuple", "get-tuple-element", "iota", "slice"}
CALLS = re.compile(r"calls=%?([\w.\-]+)")
FRAME = re.compile(r"stack_frame_id=(\d+)")
COMP = re.compile(r"^%?([\w.\-]+) .*\{\s*$")


class Module:
    """One dumped HLO module: per op the source locations (file, line) of what it computes."""

    def __init__(self, text: str):
        files, locs, frames = {}, {}, {}
        section = None
        comps, current = collections.defaultdict(list), None
        ops = {}
        for line in text.splitlines():
            head = line.strip()
            if head in ("FileNames", "FunctionNames", "FileLocations", "StackFrames"):
                section = head
                continue
            if section and re.match(r"^\d+ ", head):
                key, rest = head.split(" ", 1)
                if section == "FileNames":
                    files[int(key)] = rest.strip('"')
                elif section == "FileLocations":
                    m = re.search(r"file_name_id=(\d+).*? line=(\d+)", rest)
                    locs[int(key)] = (int(m.group(1)), int(m.group(2)))
                elif section == "StackFrames":
                    m = re.search(r"file_location_id=(\d+) parent_frame_id=(\d+)", rest)
                    frames[int(key)] = (int(m.group(1)), int(m.group(2)))
                continue
            if head:
                section = None
            m = COMP.match(line)
            if m and "=" not in line.split("(")[0]:
                current = m.group(1)
                continue
            m = OP.match(line)
            if m and current is not None:
                name = m.group(1)
                if m.group(2) in FREE and "calls=" not in line:
                    continue
                calls, frame = CALLS.search(line), FRAME.search(line)
                calls, frame = calls and calls.group(1), frame and frame.group(1)
                ops[name] = (calls, int(frame) if frame else None)
                if frame:
                    comps[current].append(int(frame))
        self.files, self.locs, self.frames, self.comps, self.ops = files, locs, frames, comps, ops

    def where(self, frame: int) -> tuple[str, int]:
        """The innermost enginesim source location of a stack frame."""
        seen = set()
        while frame in self.frames and frame not in seen:
            seen.add(frame)
            loc, parent = self.frames[frame]
            fid, line = self.locs.get(loc, (None, 0))
            path = self.files.get(fid, "")
            if "/enginesim/" in path:
                return path.split("/enginesim/", 1)[1], line
            frame = parent
        return "(other)", 0

    def sources(self, op: str) -> list[tuple[str, int]]:
        calls, frame = self.ops.get(op, (None, None))
        frames = list(self.comps.get(calls, [])) if calls else []
        if not frames and frame is not None:
            frames = [frame]
        return [self.where(f) for f in frames] or [("(other)", 0)]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--engine", default="x62df")
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--seconds", type=float, default=1.0)
    ap.add_argument("--mode", choices=("fused", "host"), default="fused")
    ap.add_argument("--devices", type=int, default=1)
    ap.add_argument("--top", type=int, default=15)
    ap.add_argument("--ops", action="store_true", help="also the top HLO ops with their source lines")
    a = ap.parse_args()
    spec = es.load_engine(a.engine)
    scen = scenarios(spec, a.batch, a.seconds)
    kw = dict(devices=a.devices, mode=a.mode, record_hz=10.0, chunk_s=a.seconds)
    es.simulate(spec, scen, **kw)                      # compile and warm up
    trace_dir = tempfile.mkdtemp(prefix="enginesim-trace-")
    opts = jax.profiler.ProfileOptions()
    opts.python_tracer_level = 0          # XLA thunks only: Python events would crowd them out
    with jax.profiler.trace(trace_dir, create_perfetto_trace=True, profiler_options=opts):
        es.simulate(spec, scen, **kw)
    events = json.load(gzip.open(glob.glob(f"{trace_dir}/**/*.trace.json.gz", recursive=True)[0]))["traceEvents"]

    modules = {}
    for path in glob.glob(f"{DUMP}/*after_optimizations.txt"):
        name = re.sub(r"^module_\d+\.", "", os.path.basename(path)).split(".cpu_after")[0]
        modules[name] = Module(open(path).read())
    for d in (trace_dir, DUMP):       # the dump holds object files too: hundreds of MB
        shutil.rmtree(d, ignore_errors=True)

    # self time per thunk: subtract the events nested inside it on the same thread
    per_op = collections.Counter()
    by_tid = collections.defaultdict(list)
    for e in events:
        if e.get("ph") == "X" and "hlo_op" in e.get("args", {}):
            by_tid[e["tid"]].append(e)
    for evs in by_tid.values():
        evs.sort(key=lambda e: (e["ts"], -e["dur"]))
        stack = []
        for e in evs:
            while stack and stack[-1]["ts"] + stack[-1]["dur"] <= e["ts"] + 1e-3:
                stack.pop()
            key = (e["args"]["hlo_module"], e["args"]["hlo_op"])
            per_op[key] += e["dur"]
            if stack:
                parent = stack[-1]
                per_op[(parent["args"]["hlo_module"], parent["args"]["hlo_op"])] -= e["dur"]
            stack.append(e)

    per_file, per_line = collections.Counter(), collections.Counter()
    for (mod, op), us in per_op.items():
        m = modules.get(mod)
        srcs = m.sources(op) if m else [("(other)", 0)]
        for src in srcs:
            per_file[src[0]] += us / len(srcs)
            per_line[src] += us / len(srcs)
    total = sum(per_op.values())
    steps = round(a.seconds / 1e-3) * a.batch
    print(json.dumps(dict(engine=spec.name, batch=a.batch, seconds=a.seconds, mode=a.mode, devices=a.devices,
                          thunk_us_per_scenario_step=round(total / steps, 3),
                          share={k: round(v / total, 3) for k, v in per_file.most_common()})))
    for (path, line), us in per_line.most_common(a.top):
        print(f"{us / total:6.1%}  {path}:{line}")
    if a.ops:
        for (mod, op), us in per_op.most_common(a.top):
            m = modules.get(mod)
            print(f"{us / total:6.1%}  {mod} {op} {sorted(set(m.sources(op)))[:4] if m else ''}")


if __name__ == "__main__":
    main()
