"""The report as a user sees it: report.html opened from file:// in headless Chromium (Debian's
``chromium`` package; skipped when it is not installed).

The page checks itself once loaded (every picture decoded, the 3D view drew, no script errors) and
writes the outcome into ``#page-check``, which ``--dump-dom`` shows; Chromium's log shows console
messages. WebGL runs on SwiftShader, Chromium's CPU renderer.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess

import pytest

from report_run import made_report

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (apt-get install chromium)")
FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
         "--hide-scrollbars", "--no-first-run", "--virtual-time-budget=20000")


@pytest.fixture(scope="module")
def page():
    return made_report().page


def browse(page, profile, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([CHROMIUM, *FLAGS, f"--user-data-dir={profile}", *args, page.as_uri()],
                          capture_output=True, text=True, timeout=180)


@pytest.fixture(scope="module")
def opened(page, tmp_path_factory):
    """The DOM after the page checked itself, and Chromium's log."""
    result = browse(page, tmp_path_factory.mktemp("profile"), "--dump-dom", "--enable-logging=stderr", "--v=0")
    assert result.returncode == 0, result.stderr[-2000:]
    return result.stdout, result.stderr


def page_check(dom: str) -> dict:
    found = re.search(r'<p id="page-check"([^>]*)>([^<]*)</p>', dom)
    assert found, "no #page-check in the DOM"
    attributes = dict(re.findall(r'data-([\w-]+)="([^"]*)"', found.group(1)))
    assert attributes.get("done") == "yes", f"the page check did not finish: {found.group(2)}"
    return {key: value.replace("&quot;", '"') for key, value in attributes.items()} | {"text": found.group(2)}


def test_every_picture_loaded(opened, page):
    check = page_check(opened[0])
    expected = len(re.findall(r"<img ", page.read_text()))
    assert expected == 7 and int(check["images"]) == expected  # 5 pictures of the full sequence, 2 of the bare one
    assert json.loads(check["broken"]) == [], check["text"]


def test_the_3d_view_drew(opened):
    check = page_check(opened[0])
    assert check["viewer"] == "drawn", check["text"]
    assert int(check["drawn-pixels"]) > 500  # trajectories and map on the background


def test_no_script_or_console_errors(opened):
    dom, log = opened
    assert json.loads(page_check(dom)["errors"]) == []
    # WebGL driver notices ("GPU stall due to ReadPixels": the page check reads the canvas back) are not errors.
    console = [line for line in log.splitlines() if "CONSOLE" in line and "GL Driver Message (OpenGL, Performance" not in line]
    assert not console, "\n".join(console)


def test_the_tables_are_there(opened):
    dom = opened[0]
    assert dom.count("<table") >= 6
    for title in ("Table I: tracking", "Table II: rendering", "Motion masks: DAVIS J and F", "Time and memory per step"):
        assert title in dom

