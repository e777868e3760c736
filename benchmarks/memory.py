"""Peak memory of a long run with the timeseries streamed to disk: one JSON line.

    python benchmarks/memory.py [--batch 512] [--seconds 600] [--record-hz 10] [--engine x62df]

Run it at two horizons (e.g. 60 and 600 s) in separate processes: with streaming, the peak
RSS should not grow with the horizon (the chunked scan holds one chunk of records; the
cycles are held as compact float32 blocks and written a group of scenarios at a time).
Times the run and `Results.write` of the whole results directory.
"""
from __future__ import annotations

import argparse
import json
import resource
import tempfile
import time

import pyarrow.parquet as pq

import enginesim as es


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--engine", default="x62df")
    ap.add_argument("--batch", type=int, default=512)
    ap.add_argument("--seconds", type=float, default=600.0)
    ap.add_argument("--record-hz", type=float, default=10.0)
    a = ap.parse_args()
    spec = es.load_engine(a.engine)
    rpm = 0.8 * spec.engine.rated_speed_rpm
    sc = [es.Scenario(name=f"s{i}", duration_s=a.seconds, initial=es.Initial(speed_rpm=rpm), seed=i,
                      commands=[es.Command(t_s=0.0, speed_setpoint_rpm=rpm)]) for i in range(a.batch)]
    with tempfile.TemporaryDirectory() as out:
        t = time.perf_counter()
        res = es.simulate(spec, sc, record_hz=a.record_hz, out=out)
        res.write(out)        # the whole results directory, as a campaign run leaves it
        wall = time.perf_counter() - t
        rows = pq.ParquetFile(f"{out}/cycles.parquet").metadata.num_rows
    print(json.dumps(dict(engine=a.engine, batch=a.batch, seconds=a.seconds, record_hz=a.record_hz,
                          wall_s=round(wall, 1), cycles=rows,
                          peak_rss_mb=round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024))))


if __name__ == "__main__":
    main()
