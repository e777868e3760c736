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


def test_version_prints_the_package_version(capsys):
    import enginesim
    try:
        main(["--version"])
    except SystemExit as e:
        assert e.code == 0
    else:  # pragma: no cover
        raise AssertionError("no exit")
    assert capsys.readouterr().out.strip() == f"enginesim {enginesim.__version__}"


def _commands(capsys) -> dict:
    """{command: help} as `enginesim` with no arguments lists them (exit 0, one line each)."""
    assert main([]) == 0
    out = capsys.readouterr().out.splitlines()
    rows = out[out.index("commands:") + 1:]
    assert rows and all(r.startswith("  ") and len(r.split(None, 1)) == 2 for r in rows), out
    return dict(r.split(None, 1) for r in rows)


def test_no_arguments_lists_every_command_on_one_line(capsys):
    cmds = _commands(capsys)
    assert {"run", "judge", "merge", "show", "diff", "fuzz", "plot", "report", "interface", "engines",
            "demo"} <= set(cmds)
    assert cmds["run"] == "run a campaign file into a results directory"


def test_every_positional_argument_of_every_command_has_help(capsys):
    for cmd in _commands(capsys):
        try:
            main([cmd, "--help"])
        except SystemExit as e:
            assert e.code == 0
        text = capsys.readouterr().out
        if "positional arguments:" not in text:
            continue
        section = text.split("positional arguments:", 1)[1].split("\n\n", 1)[0].splitlines()[1:]
        names = [line.split() for line in section if line.startswith("  ") and not line.startswith("    ")]
        assert names, (cmd, text)
        for words in names:     # "  dir    a judged results directory": the name, then its help
            assert len(words) >= 2, f"{cmd}: positional {words[0]!r} has no help"
