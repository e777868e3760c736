"""Campaign files: every bad-input class is one line naming file, table and key; sweeps
expand to the right names and values; the CLI exits 2 and writes nothing."""
import subprocess
import sys

import pytest

import enginesim as es
from enginesim.campaign import CampaignError, expand_sweep, parse_campaign

HEAD = """
[campaign]
name = "t"
engine = "x62df"
"""
SC = """
[[scenario]]
name = "a"
duration_s = 5.0
initial = { speed_rpm = 60.0 }
commands = [{ t_s = 0.0, speed_setpoint_rpm = 60.0 }]
"""


def _err(text):
    with pytest.raises(CampaignError) as e:
        parse_campaign(text, source="c.toml")
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith("c.toml: ")
    return msg


def test_a_scenario_table_becomes_an_es_scenario():
    c = parse_campaign(HEAD + """
[[scenario]]
name = "ccm"
duration_s = 30
initial = { crank_deg = 212, speed_rpm = 0 }
commands = [{ t_s = 0, start = true, speed_setpoint_rpm = 36 }, { t_s = 5, soi_offsets_deg = [1, 0, 0, 0, 0, -1] }]
faults = [{ kind = "CCMDropout", ccm = 2, t_on_s = 20, t_off_s = 30 },
          { kind = "ActuatorFault", actuator = "injector", index = [3, 1], mode = "stuck_closed", t_on_s = 1 },
          { kind = "PropellerEmergence", t_on_s = 2, t_off_s = 4 }]
load = { scale = 0.5 }
seed = 7
tags = ["x"]
""", source="c.toml")
    (e,) = c.entries
    assert e.engine == "x62df"
    assert e.scenario == es.Scenario(
        name="ccm", duration_s=30.0, initial=es.Initial(crank_deg=212.0, speed_rpm=0.0),
        commands=[es.Command(t_s=0.0, start=True, speed_setpoint_rpm=36.0),
                  es.Command(t_s=5.0, soi_offsets_deg=(1.0, 0.0, 0.0, 0.0, 0.0, -1.0))],
        faults=[es.faults.CCMDropout(ccm=2, t_on_s=20.0, t_off_s=30.0),
                es.faults.ActuatorFault(actuator="injector", index=(3, 1), mode="stuck_closed", t_on_s=1.0),
                es.faults.LoadStep(t_on_s=2.0, scale=0.3, t_off_s=4.0)],
        load=es.Load(scale=0.5), seed=7, tags=("x",))


def test_sweep_expands_the_cartesian_product_with_the_name_template():
    rows = expand_sweep({"name": "s_{initial.crank_deg:03d}_ccm{faults[0].ccm}", "duration_s": 5.0,
                         "faults": [{"kind": "CCMDropout", "ccm": 1, "t_on_s": 1.0}],
                         "over": {"initial.crank_deg": {"from": 0, "to": 30, "step": 15},
                                  "faults[0].ccm": [2, 5]}})
    assert [r["name"] for r in rows] == ["s_000_ccm2", "s_000_ccm5", "s_015_ccm2", "s_015_ccm5",
                                         "s_030_ccm2", "s_030_ccm5"]
    assert rows[3]["initial"] == {"crank_deg": 15} and rows[3]["faults"][0]["ccm"] == 5
    assert rows[0]["faults"][0]["ccm"] == 2          # the base is copied, not shared
    floats = expand_sweep({"name": "f{index}", "duration_s": 1.0,
                           "over": {"load.scale": {"from": 0.5, "to": 1.0, "step": 0.25}}})
    assert [r["load"]["scale"] for r in floats] == [0.5, 0.75, 1.0]


def test_sweep_in_a_campaign_and_its_scenarios_validate():
    c = parse_campaign(HEAD + """
[[sweep]]
name = "start_{initial.crank_deg:03.0f}"
duration_s = 5.0
commands = [{ t_s = 0.0, start = true, speed_setpoint_rpm = 36.0 }]
over = { "initial.crank_deg" = { from = 0, to = 345, step = 15 } }
""", source="c.toml")
    assert len(c.entries) == 24
    assert c.entries[14].scenario.name == "start_210" and c.entries[14].scenario.initial.crank_deg == 210.0


@pytest.mark.parametrize("text, where, key", [
    (HEAD + "[[scenario]\nname=1", "TOML syntax", ""),
    ("[campaign]\nname = 't'\n", "[campaign]", "engine: missing"),
    (HEAD.replace('engine = "x62df"', 'engine = "x62df"\nspeed = 3') + SC, "[campaign]", "speed: unknown key"),
    (HEAD.replace('"t"', '"a b"') + SC, "[campaign]", "name:"),
    (HEAD.replace("x62df", "nope") + SC, "[campaign]", "engine:"),
    (HEAD + SC.replace("duration_s = 5.0", "duration_s = 5.0\ncolour = 1"), "[[scenario]] 1 'a'", "colour: unknown key"),
    (HEAD + SC.replace("duration_s = 5.0", 'duration_s = "5"'), "[[scenario]] 1 'a'", "duration_s: expected a number"),
    (HEAD + SC.replace("speed_rpm = 60.0 }", "speed_rpm = true }"), "[[scenario]] 1 'a'", "initial.speed_rpm"),
    (HEAD + SC + 'faults = [{ kind = "Meteor", t_on_s = 1 }]\n', "[[scenario]] 1 'a'", "faults[0].kind"),
    (HEAD + SC + 'faults = [{ kind = "CCMDropout", ccm = 9, t_on_s = 1 }]\n', "[[scenario]] 1 'a'", "ccm: CCM 9"),
    (HEAD + SC + 'faults = [{ kind = "CCMDropout", ccm = 1 }]\n', "[[scenario]] 1 'a'", "faults[0].t_on_s: missing"),
    (HEAD + SC + SC, "[[scenario]] 2 'a'", "name: duplicate scenario name"),
    (HEAD + SC.replace('"a"', '"../a"'), "[[scenario]] 1 '../a'", "name:"),
    (HEAD + SC + '[[sweep]]\nname = "s{index}"\nduration_s = 1.0\nover = { "initial.crank" = [1] }\n',
     "[[sweep]] 1", "crank"),
    (HEAD + SC + '[[sweep]]\nname = "s{index}"\nduration_s = 1.0\nover = { "colour" = [1] }\n',
     "[[sweep]] 1", "over.colour"),
    (HEAD + SC + '[[sweep]]\nname = "s"\nduration_s = 1.0\nover = { "seed" = [1, 2] }\n',
     "[[sweep]] 1", "name: the template uses none"),
    (HEAD + SC + '[[sweep]]\nname = "{seed.__class__}"\nduration_s = 1.0\nover = { "seed" = [1] }\n',
     "[[sweep]] 1", "field path"),
    (HEAD + SC + '[[requirement]]\nname = "r"\nkind = "always"\nsignal = "warp_speed"\nmax = 1.0\n',
     "[[requirement]] 1 'r'", "signal: unknown signal"),
    (HEAD + SC + '[[requirement]]\nname = "r"\nkind = "never"\nevent = "kraken_*"\n',
     "[[requirement]] 1 'r'", "event:"),
    (HEAD + SC + '[[requirement]]\nname = "r"\nkind = "always"\nsignal = "speed_rpm"\nmax = 1.0\nscenarios = "zz*"\n',
     "[[requirement]] 1 'r'", "selects no scenario"),
    (HEAD + SC + '[[requirement]]\nname = "r"\nkind = "sometimes"\nsignal = "speed_rpm"\nmax = 1.0\n',
     "[[requirement]] 1 'r'", "kind"),
    (HEAD + "[[requirement]]\nname='r'\n", "[[scenario]]", "no scenarios"),
    (HEAD + SC + "[extra]\n", "[extra]", "unknown table"),
])
def test_every_bad_input_is_one_line_naming_file_table_and_key(text, where, key):
    msg = _err(text)
    assert where in msg and key in msg, msg


def test_cli_exits_2_and_writes_nothing_on_a_bad_campaign(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(HEAD + SC.replace("duration_s = 5.0", "duration_s = -5.0"))
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "enginesim.cli", "run", str(bad), "--out", str(out)],
                       capture_output=True, text=True)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and str(bad) in lines[0] and "duration_s" in lines[0] and "Traceback" not in r.stderr
    assert not out.exists()


def test_shipped_campaigns_parse():
    from pathlib import Path

    from enginesim.campaign import load_campaign
    root = Path(__file__).parent.parent / "campaigns"
    smoke = load_campaign(root / "smoke.toml")
    assert 3 <= len(smoke.entries) <= 10 and smoke.requirements
    paper = load_campaign(root / "paper_validation.toml")
    assert len(paper.entries) == 3 and len(paper.requirements) >= 10
    nightly = load_campaign(root / "nightly.toml")
    assert len(nightly.entries) >= 300 and len(nightly.requirements) >= 20
    assert {e.scenario.name for e in nightly.entries} >= {f"x62df_start_{a:03d}" for a in range(0, 360, 15)}
