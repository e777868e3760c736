"""The console script: engine listing and the exit-2 contract for bad input."""
import subprocess
import sys

from enginesim.cli import main


def test_engines_lists_geometry_and_rating(capsys):
    assert main(["engines"]) == 0
    out = capsys.readouterr().out.splitlines()
    rows = {line.split()[0]: line.split() for line in out[1:]}
    assert rows["x62df"][1:7] == ["dual-fuel", "6", "620", "2658", "13450", "97.0"]
    assert rows["x92"][1:7] == ["diesel", "12", "920", "3468", "76800", "80.0"]


def test_bad_engine_path_exits_2_with_one_line(tmp_path):
    bad = tmp_path / "e.toml"
    bad.write_text("[engine]\nname = 3\n")
    r = subprocess.run([sys.executable, "-m", "enginesim.cli", "demo", "--engine", str(bad)],
                       capture_output=True, text=True)
    assert r.returncode == 2
    assert r.stdout == ""
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and str(bad) in lines[0] and "Traceback" not in r.stderr


def test_bad_usage_exits_2(capsys):
    try:
        main(["demo", "--seconds", "abc"])
    except SystemExit as e:
        assert e.code == 2
    else:  # pragma: no cover
        raise AssertionError("no exit")
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--seconds" in err[0]
