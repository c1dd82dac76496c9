"""The HTML report is self-contained and opens in headless Chromium without console errors."""

import os
import shutil
import subprocess

import numpy as np
import pytest

from demograsp.report import Report, figure_png


def _chromium():
    for name in ("chromium", "chromium-browser", "google-chrome"):
        p = shutil.which(name)
        if p:
            return p
    return None


def _sample_report(tmp_path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4, 3))
    x = np.linspace(0, 1, 50)
    ax.plot(x, x ** 2)
    rep = Report("demograsp test report", "subtitle <with> markup")
    rep.heading("Figures")
    rep.figure(figure_png(fig), "a curve")
    rep.table(["stage", "seconds", "ok"], [["track", 1.25, True], ["learn", 0.5, False]])
    return rep.write(tmp_path / "report.html")


def test_report_is_self_contained(tmp_path):
    path = _sample_report(tmp_path)
    text = path.read_text()
    assert "data:image/png;base64," in text
    assert "subtitle &lt;with&gt; markup" in text
    assert "src=\"http" not in text and "<script" not in text


def screenshot_console(path, tmp_path, size="1100,900"):
    """Open `path` in headless Chromium: (screenshot path, console lines)."""
    shot = tmp_path / "shot.png"
    cmd = [_chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
           "--no-first-run", "--disable-background-networking", "--disable-component-update",
           "--disable-sync", f"--user-data-dir={tmp_path / 'profile'}", "--enable-logging=stderr",
           "--v=0", f"--screenshot={shot}", f"--window-size={size}", path.as_uri()]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120,
                         env={**os.environ, "HOME": str(tmp_path)})
    assert shot.is_file(), res.stderr[-2000:]
    return shot, [ln for ln in res.stderr.splitlines() if "CONSOLE" in ln]


@pytest.mark.skipif(_chromium() is None, reason="needs Debian's chromium (.ci/run installs it)")
def test_report_opens_in_headless_chromium(tmp_path):
    path = _sample_report(tmp_path)
    shot, console = screenshot_console(path, tmp_path)
    assert shot.stat().st_size > 5000
    assert not console, console
