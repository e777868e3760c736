"""The HTML report and the `plot`/`report` commands on the tiny sweep campaign (two of its
scenarios fail the rail floor): every failed scenario is in the page, the page is valid
HTML5 with nothing fetched from outside, and headless Chromium (if installed) renders it."""
import base64
import re
import shutil
import subprocess

import html5lib
import pytest
from sweep_results import tiny_results

from enginesim.analysis import report
from enginesim.cli import main

FAILED = ["ccm1_60rpm", "ccm2_60rpm"]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return tiny_results(tmp_path_factory)


@pytest.fixture(scope="module")
def page(tiny, tmp_path_factory):
    out = tmp_path_factory.mktemp("report") / "report.html"
    assert main(["report", str(tiny), "--out", str(out)]) == 0
    return out


def test_report_lists_every_failed_scenario(tiny, page):
    assert report.failed_scenarios(tiny) == FAILED
    text = page.read_text()
    for name in FAILED:
        assert f'id="{name}"' in text and f'href="#{name}"' in text
    assert "Failures (2)" in text and "rail_floor" in text
    # the passing scenarios appear in the worst-margins table only, not as failures
    assert 'id="ccm1_90rpm"' not in text


def test_report_is_valid_self_contained_html(page):
    text = page.read_text()
    html5lib.HTMLParser(strict=True).parse(text)        # raises on any parse error
    assert not re.search(r"<(script|link|iframe)\b", text)
    srcs = re.findall(r'src="([^"]*)"', text)
    assert len(srcs) >= 3 and all(s.startswith("data:image/png;base64,") for s in srcs)
    for s in srcs:
        assert base64.b64decode(s.split(",", 1)[1])[:8] == b"\x89PNG\r\n\x1a\n"
    assert "http://" not in text and "https://" not in text


def _chromium():
    for name in ("chromium", "chromium-headless-shell", "chromium-browser", "google-chrome"):
        if shutil.which(name):
            return shutil.which(name)
    return None


@pytest.mark.skipif(_chromium() is None, reason="no Chromium installed (apt-get install chromium-headless-shell)")
def test_report_opens_in_headless_chromium(page, tmp_path):
    r = subprocess.run([_chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--enable-logging=stderr",
                        "--v=0", f"--user-data-dir={tmp_path / 'profile'}", "--dump-dom", page.as_uri()],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    dom = r.stdout
    for name in FAILED:
        assert f'id="{name}"' in dom
    assert dom.count("<img") == page.read_text().count("<img")
    assert not re.search(r"CONSOLE.*(Uncaught|Error)", r.stderr), r.stderr[-2000:]


def test_plot_command_writes_pngs(tiny, tmp_path, capsys):
    out = tmp_path / "plots"
    code = main(["plot", str(tiny), "--scenario", "ccm*", "--signal", "rail_p_bar", "--signal", "speed_cycle_rpm",
                 "--color-by", "verdict", "--pmax", "--timeline", "--margins",
                 "--heatmap", "rail_floor", "faults[0].ccm", "initial.speed_rpm", "--out", str(out)])
    assert code == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted(["rail_p_bar.png", "speed_cycle_rpm.png", "timeline.png", "margins.png",
                            "heatmap_rail_floor.png"] + [f"pmax_ccm{m}_{s}rpm.png" for m in (1, 2) for s in (60, 90)])
    assert all(p.read_bytes()[:4] == b"\x89PNG" for p in out.iterdir())
    assert sorted(capsys.readouterr().out.split()) == sorted(str(out / n) for n in names)


@pytest.mark.parametrize("args, needle", [
    (["--scenario", "nope*"], "no scenario matches 'nope*'"),
    (["--signal", "nope"], "unknown signal 'nope'"),
    (["--color-by", "nope"], "unknown parameter 'nope'"),
    (["--heatmap", "nope", "faults[0].ccm", "initial.speed_rpm"], "unknown requirement 'nope'"),
    (["--heatmap", "rail_floor", "nope", "initial.speed_rpm"], "unknown parameter 'nope'"),
])
def test_plot_bad_input_exits_2_with_one_line_and_writes_nothing(tiny, tmp_path, capsys, args, needle):
    out = tmp_path / "plots"
    assert main(["plot", str(tiny), *args, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0] and "Traceback" not in err[0]
    assert not out.exists()


@pytest.mark.parametrize("cmd", ["plot", "report"])
def test_missing_directory_exits_2(tmp_path, capsys, cmd):
    assert main([cmd, str(tmp_path / "missing")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "missing" in err[0] and "not a results directory" in err[0]
