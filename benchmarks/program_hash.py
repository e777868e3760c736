"""Fingerprints of the programs `es.simulate` compiles: XLA's optimised HLO of each, with the
source metadata (file names, lines, stack frames) and the module name left out, hashed.
Two commits whose fingerprints match run the same executable, so their throughput is the
same by construction (a refactor that moves code, not work).

    python benchmarks/program_hash.py [--mode fused host] [--kind warm mixed] [--batch 256]

Run it from each commit's tree (two worktrees, the same jax and jaxlib) and compare the
lines. XLA_FLAGS is set here; the dump goes to a temporary directory.
"""
from __future__ import annotations

import argparse
import glob
import hashlib
import os
import re
import sys
import tempfile


def fingerprint(text: str) -> str:
    """The HLO text without what names the source: the module line, the stack-frame tables
    and every instruction's metadata."""
    text = re.sub(r", metadata=\{[^}]*\}", "", text)
    text = re.sub(r"stack_frame_id=\d+", "", text)
    if "StackFrames" in text:
        tail = text[text.find("StackFrames"):]
        text = tail[re.search(r"^(%|ENTRY)", tail, re.M).start():]
    return re.sub(r"^HloModule .*$", "", text, flags=re.M)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mode", nargs="+", default=["fused", "host"])
    ap.add_argument("--kind", nargs="+", default=["warm", "mixed"])
    ap.add_argument("--batch", type=int, default=256)
    args = ap.parse_args()
    dump = tempfile.mkdtemp()
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} --xla_dump_to={dump} --xla_dump_hlo_as_text"
    sys.path.insert(0, os.path.dirname(__file__))
    import enginesim as es
    import throughput
    spec = es.load_engine("x62df")
    for mode in args.mode:
        for kind in args.kind:
            before = set(glob.glob(f"{dump}/*after_optimizations.txt"))
            es.simulate(spec, throughput.scenarios(spec, args.batch, 0.2, kind), devices=1, mode=mode,
                        record_hz=10.0, chunk_s=0.2)
            for f in sorted(set(glob.glob(f"{dump}/*after_optimizations.txt")) - before):
                name = re.sub(r"^module_\d+\.", "", os.path.basename(f)).replace(".cpu_after_optimizations.txt", "")
                fp = fingerprint(open(f).read())
                print(mode, kind, name, len(fp), hashlib.sha256(fp.encode()).hexdigest()[:16])


if __name__ == "__main__":
    main()
