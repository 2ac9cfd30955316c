"""The served web viewer draws a recorded rubiks trial: headless Chromium, screenshots of the 3-D view.

Debian's ``chromium`` (installed by ``make setup``) runs headless, driven by playwright pointed at it (no
browser download); WebGL goes through SwiftShader, Chromium's software renderer, since the machine has
no GPU.  A page counts as drawing the scene when enough pixels of the 3-D view are coloured (the
estimated cubes, the gripper axes, the ToF beams): the grid, the background, the panels' text and the
viewer's loading and welcome screens are grey, so an empty recording stays below the threshold — which
the test checks too, waiting at least as long as the real recording took to appear.

Marked ``browser``: it takes one to several minutes (the software renderer, and a shared machine), so the
default suite leaves it out and ``.ci/run`` runs it on its own (``make test-browser``).  The screenshots
are saved under ``$MANIPGRAPH_ARTIFACTS`` (default ``test-artifacts/``).
"""

from __future__ import annotations

import io
import os
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from manipgraph.io.recording import Recording, serve
from manipgraph.scenarios.rubiks.config import RubiksConfig
from manipgraph.scenarios.runner import run_trial

pytestmark = pytest.mark.browser

CHROMIUM = Path("/usr/bin/chromium")
SOFTWARE_GL = ["--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
VIEWPORT = {"width": 960, "height": 600}
# The 3-D view of the recording's layout (left 3/5 of the page, below the top bar, above the time panel),
# as fractions of the page, with a margin so no panel edge or label falls inside.
REGION = (slice(0.10, 0.60), slice(0.20, 0.57))  # rows, columns
COLOURED = 80  # a pixel is coloured when its largest and smallest channel differ by more than this
THRESHOLD = 0.005  # fraction of coloured pixels in the region that means "the scene is drawn"
ARTIFACTS = Path(os.environ.get("MANIPGRAPH_ARTIFACTS", Path(__file__).resolve().parents[3] / "test-artifacts"))


def coloured_fraction(png: bytes) -> float:
    """Fraction of the 3-D view's pixels that are coloured (not grey)."""
    a = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    h, w, _ = a.shape
    rows, cols = REGION
    r = a[int(rows.start * h):int(rows.stop * h), int(cols.start * w):int(cols.stop * w)]
    return float(np.mean(r.max(axis=2) - r.min(axis=2) > COLOURED))


def wait_for_scene(browser, path: Path, timeout: float) -> tuple[bool, bytes, float]:
    """Serve ``path``, open it, screenshot until the scene is drawn or ``timeout`` s pass:
    (drawn, last screenshot, seconds waited)."""
    with serve(path) as viewer:
        page = browser.new_page(viewport=VIEWPORT)
        t0 = time.monotonic()
        page.goto(viewer.url, timeout=1e3 * timeout)
        while True:
            png = page.screenshot(timeout=1e3 * timeout)
            waited = time.monotonic() - t0
            if coloured_fraction(png) >= THRESHOLD or waited > timeout:
                page.close()
                return coloured_fraction(png) >= THRESHOLD, png, waited
            page.wait_for_timeout(1000)


def test_the_served_viewer_draws_a_recorded_trial_and_not_an_empty_recording(tmp_path):
    if not CHROMIUM.exists():
        pytest.fail(f"{CHROMIUM} is missing: install Debian's chromium package (make setup does)")
    from playwright.sync_api import sync_playwright

    rrd, empty = tmp_path / "trial_0.rrd", tmp_path / "empty.rrd"
    run_trial("rubiks", RubiksConfig(min_turns=2, max_turns=3).model_dump(mode="json"), 5, str(rrd))
    Recording(empty).close()
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=SOFTWARE_GL)
        try:
            drawn, png, waited = wait_for_scene(browser, rrd, timeout=300.0)
            (ARTIFACTS / "viewer_rubiks_trial.png").write_bytes(png)
            assert drawn, f"no scene after {waited:.0f} s (see {ARTIFACTS / 'viewer_rubiks_trial.png'})"
            drawn_empty, png_empty, _ = wait_for_scene(browser, empty, timeout=max(30.0, 1.5 * waited))
            (ARTIFACTS / "viewer_empty_recording.png").write_bytes(png_empty)
            assert not drawn_empty, f"an empty recording looks drawn: {coloured_fraction(png_empty):.3f}"
        finally:
            browser.close()
