"""The HTML report and the `plot`/`report` commands on the tiny sweep campaign (two of its
scenarios fail the rail floor): every failed scenario is in the page, the page is valid
HTML5 with nothing fetched from outside, and headless Chromium renders it (tests/browser.py;
skipped only where no Chromium is installed)."""
import base64
import re

import html5lib
import pytest
from browser import ink, requires_chromium, visit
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


@requires_chromium
def test_report_in_headless_chromium(page):
    """Loads with no console error or exception, fetches nothing beyond the file and its data:
    URLs, every image decodes, the failed scenarios' sections and the tables are there, and
    the screenshot is not blank."""
    v = visit(page)
    assert not v.console_errors and not v.page_errors, v.console_errors + v.page_errors
    assert not v.blocked
    text = page.read_text()
    assert len(v.image_widths) == text.count("<img") >= 3 and min(v.image_widths) > 0, v.image_widths
    assert v.h3_ids == FAILED
    # summary, requirements, one per failed scenario, worst margins, events
    assert v.tables == text.count("<table") >= 4 + len(FAILED)
    assert ink(v.screenshot) > 0.02


@requires_chromium
def test_the_browser_check_sees_what_it_looks_for(tmp_path):
    """The checks above can fail: an outside fetch is blocked and recorded, a console error,
    an exception and an undecodable image are seen, and a page with nothing shown is blank."""
    bad = tmp_path / "bad.html"
    bad.write_text('<!DOCTYPE html><html><body style="background:#fff">'
                   '<img style="display:none" src="http://203.0.113.1/x.png">'
                   '<img style="display:none" src="data:image/png;base64,AAAA">'
                   '<script>console.error("boom"); throw new Error("uncaught");</script></body></html>')
    v = visit(bad)
    assert v.blocked == ["http://203.0.113.1/x.png"]
    assert "boom" in v.console_errors and any("uncaught" in e for e in v.page_errors)
    assert v.image_widths == [0, 0] and v.h3_ids == [] and v.tables == 0
    assert ink(v.screenshot) == 0.0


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
