"""How evenly the reference ECS fuels the cylinders: per cylinder the mean IMEP and fuel of
the last cycles, at a steady speed and after a CCM cut-out (the governor-on-measured-speed
item of the part-load and air-path issue).

    python benchmarks/governor_ripple.py [--engine x62df] [--speed 61] [--ccm 2] [--seconds 30]
        [--window DEG]

Two scenarios under the reference ECS: steady at `--speed` rpm, and the same with CCM
`--ccm` dropped out from a third of the run on (its cylinders cut out). Over the last
`--average` seconds: each cylinder's mean IMEP (bar) and fuel (g per cycle), and the spread
(max - min) among the cylinders that fire. One JSON line per scenario.
"""
from __future__ import annotations

import argparse
import json

import numpy as np

import enginesim as es


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--engine", default="x62df")
    ap.add_argument("--speed", type=float, default=61.0)
    ap.add_argument("--ccm", type=int, default=2)
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--average", type=float, default=8.0)
    ap.add_argument("--window", type=float, default=None,
                    help="the reference ECS's speed_window_deg (default its own default)")
    a = ap.parse_args()
    spec = es.load_engine(a.engine)
    base = dict(duration_s=a.seconds, initial=es.Initial(speed_rpm=a.speed),
                commands=[es.Command(t_s=0.0, speed_setpoint_rpm=a.speed)])
    scs = [es.Scenario(name=f"steady_{a.speed:g}", **base),
           es.Scenario(name=f"ccm{a.ccm}_cut_{a.speed:g}", **base,
                       faults=[es.faults.CCMDropout(ccm=a.ccm, t_on_s=a.seconds / 3)])]
    controller = None
    if a.window is not None:
        from enginesim import plant
        from enginesim.ecs import ReferenceECS
        controller = ReferenceECS(spec, plant.make_params(spec), 0.01, speed_window_deg=a.window)
    res = es.simulate(spec, scs, record_hz=10.0, controller=controller)
    cyc, ts = res.cycles(), res.timeseries()
    for sc in scs:
        c = cyc[(cyc.scenario == sc.name) & (cyc.t_s > a.seconds - a.average)]
        t = ts[(ts.scenario == sc.name) & (ts.t_s > a.seconds - a.average)]
        imep = np.array([np.nanmean(c[f"imep_bar_{j + 1}"]) for j in range(spec.n_cyl)])
        fuel = np.array([np.nanmean(c[f"fuel_g_{j + 1}"]) for j in range(spec.n_cyl)])
        firing = imep > 1.0
        print(json.dumps(dict(
            scenario=sc.name, speed_rpm=round(float(t.speed_rpm.mean()), 2),
            speed_ripple_rpm=round(float(t.speed_rpm.max() - t.speed_rpm.min()), 2),
            imep_bar=[round(float(x), 2) for x in imep], fuel_g=[round(float(x), 2) for x in fuel],
            imep_spread_bar=round(float(np.ptp(imep[firing])), 2),
            fuel_spread_pct=round(float(np.ptp(fuel[firing]) / np.mean(fuel[firing]) * 100), 1))), flush=True)


if __name__ == "__main__":
    main()
