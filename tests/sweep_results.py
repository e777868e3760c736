"""Small judged results directories shared by the plot and report tests, made
once per test session (whichever module asks first): the tiny sweep campaign
(campaigns/sweeps_tiny.toml: 3 starts, CCM 1/2 off at 60 and 90 rpm, two of them failing
the rail floor), and one short warm run with a crank-angle window (p(phi), p-V)."""
from pathlib import Path

import enginesim as es

CAMPAIGNS = Path(__file__).parent.parent / "campaigns"
_MADE = {}


def tiny_results(tmp_path_factory) -> Path:
    if "tiny" not in _MADE:
        from enginesim.runner import run_campaign
        out = tmp_path_factory.mktemp("sweeps") / "tiny"
        run_campaign(CAMPAIGNS / "sweeps_tiny.toml", out)
        _MADE["tiny"] = out
    return _MADE["tiny"]


def crank_results(tmp_path_factory) -> Path:
    """Two warm scenarios at 90 rpm, 1 s, every plant step from 0.2 to 0.9 s recorded
    (crank angle, cylinder pressure and volume: a full revolution is 0.67 s)."""
    if "crank" not in _MADE:
        sc = [es.Scenario(name=f"warm_{i}", duration_s=1.0, initial=es.Initial(speed_rpm=90.0),
                          commands=[es.Command(t_s=0.0, speed_setpoint_rpm=90.0)], seed=i) for i in range(2)]
        res = es.simulate("x62df", sc, windows=[es.Window(0.2, 0.9, signals=("crank_deg", "p_cyl_bar", "v_cyl_l"))],
                          devices=1)
        _MADE["crank"] = res.write(tmp_path_factory.mktemp("crank") / "warm")
    return _MADE["crank"]
