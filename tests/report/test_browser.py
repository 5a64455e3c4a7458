"""The report page in headless Chromium (Debian's ``chromium``): the figures load, the tables
are there, nothing sticks out sideways at 1280 px, and a full-page screenshot is kept in
``report_files/screenshot.png``. Skipped, with the reason printed, when Chromium cannot run."""
from __future__ import annotations

import sys

import pytest

from osimlite.report.browser import (
    BrowserError,
    find_chromium,
    inspect_page,
    screenshot,
)


def _skip(reason: str):
    print(f"\nSKIPPED browser test: {reason}", file=sys.__stderr__)
    pytest.skip(reason)


@pytest.fixture(scope="module")
def chromium(tmp_path_factory):
    exe = find_chromium()
    if exe is None:
        _skip("Chromium not found (Debian: apt-get install chromium; or set OSIMLITE_CHROMIUM)")
    probe = tmp_path_factory.mktemp("probe") / "probe.html"
    probe.write_text("<!DOCTYPE html><html><body><table><tr><td>x</td></tr></table></body></html>")
    try:
        info = inspect_page(probe, exe=exe, timeout=90)
    except BrowserError as exc:
        _skip(f"Chromium cannot render a page here: {exc}")
    assert info["tables"] == 1
    return exe


def test_the_check_sees_broken_images_and_overflow(chromium, tmp_path):
    page = tmp_path / "bad.html"
    page.write_text("<!DOCTYPE html><html><body><h2 id='a'>A</h2><img alt='gone' src='missing.png'>"
                    "<div style='width:2000px'>wide</div><div class='scroll' style='overflow-x:auto'>"
                    "<table style='width:3000px'><tr><td>t</td></tr></table></div></body></html>")
    info = inspect_page(page, exe=chromium)
    assert info["broken"] == ["gone"] and info["tables"] == 1 and info["headings"] == ["a"]
    assert info["inner_width"] == 1280
    assert info["scroll_width"] > info["client_width"]
    assert any(w.startswith("div right=2") for w in info["too_wide"])         # the bare div, not the scroll box
    assert not any(w.startswith("table") for w in info["too_wide"])


def test_report_page_in_chromium(chromium, study):
    from matplotlib.image import imread

    from osimlite.report import files_dir
    _, rep = study
    page = rep.html_path
    info = inspect_page(page, width=1280, exe=chromium)
    # every figure is an image that loaded, drawn at a readable size
    assert info["images"] == len(rep.figures) >= 4
    assert info["broken"] == []
    assert all(w >= 600 for w in info["image_widths"]), info["image_widths"]
    # the tables: the summary first, the per-trial table with roles, and every other table
    assert "summary" in info["table_classes"] and "trials" in info["table_classes"]
    assert info["tables"] >= 12
    assert info["headings"][:3] == ["summary", "figures", "tables"]
    # no horizontal overflow at 1280 px (wide tables scroll inside their own box)
    assert info["client_width"] == 1280 and info["scroll_width"] <= info["client_width"], info["too_wide"]
    assert info["too_wide"] == []
    # the screenshot the user gets, beside the page
    png = files_dir(page) / "screenshot.png"
    shot = screenshot(page, png, width=1280, exe=chromium)
    img = imread(str(png))
    assert img.shape[1] == 1280 and img.shape[0] == shot["screenshot_height"] == min(info["scroll_height"], 16000)
    assert float(img[..., :3].var()) > 0.01                                  # not a blank page
    print(f"\nreport screenshot: {png}", file=sys.__stderr__)


def test_missing_chromium_is_a_clear_error(monkeypatch, tmp_path):
    monkeypatch.setenv("OSIMLITE_CHROMIUM", str(tmp_path / "no-such-chromium"))
    assert find_chromium() is None
    page = tmp_path / "p.html"
    page.write_text("<html><body></body></html>")
    with pytest.raises(BrowserError, match="apt-get install chromium"):
        inspect_page(page)
