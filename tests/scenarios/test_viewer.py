"""The served web viewer draws a recorded trial of every scenario, offline: headless Chromium, screenshots.

Debian's ``chromium`` (installed by ``make setup``) runs headless, driven by playwright pointed at it (no
browser download); WebGL goes through SwiftShader, Chromium's software renderer, since the machine has
no GPU.  A page counts as drawing the scene when enough pixels of the 3-D view are coloured (the
estimated objects, the gripper axes, the ToF beams): the grid, the background, the true poses' grey edges,
the panels' text and the viewer's loading and welcome screens are grey, so an empty recording stays below
the threshold — which the test checks too, waiting longer than the quickest real recording took to appear.
Every request the page makes is counted: none may go to a host other than this machine.

Marked ``browser``: it takes minutes (the software renderer, and a shared machine), so the default suite
leaves it out and ``.ci/run`` runs it on its own (``make test-browser``).  One small trial per scenario.
The screenshots are saved under ``$MANIPGRAPH_ARTIFACTS`` (default ``test-artifacts/``) as
``viewer_<scenario>.png``, with what was seen of each (seconds to draw, coloured fraction, outbound
requests) in ``viewer_seen.json``.
"""

from __future__ import annotations

import io
import json
import os
import time
import urllib.parse
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from manipgraph.io.recording import Recording, serve
from manipgraph.scenarios import registry
from manipgraph.scenarios.config import build_config
from manipgraph.scenarios.inhand.config import InHandConfig
from manipgraph.scenarios.runner import run_trial
from tests.scenarios.test_inhand import SMALL as INHAND_SMALL

pytestmark = pytest.mark.browser

CHROMIUM = Path("/usr/bin/chromium")
SOFTWARE_GL = ["--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
VIEWPORT = {"width": 1280, "height": 800}
# The 3-D view of the recording's layout (left 3/5 of the page, below the top bar and the view tabs, above the
# time panel), as fractions of the page, with a margin so no panel edge or label falls inside.
REGION = (slice(0.12, 0.70), slice(0.17, 0.57))  # rows, columns (clear of the panels the viewer opens while loading)
COLOURED = 80  # a pixel is coloured when its largest and smallest channel differ by more than this
THRESHOLD = 0.005  # fraction of coloured pixels in the region that means "the scene is drawn"
TIMEOUT = 300.0  # s a recording may take to appear
ARTIFACTS = Path(os.environ.get("MANIPGRAPH_ARTIFACTS", Path(__file__).resolve().parents[2] / "test-artifacts"))
LOCAL = {"127.0.0.1", "localhost", "::1", "[::1]"}
# one small trial per scenario: (seed, config fields)
TRIALS = {
    "rubiks": (5, {"min_turns": 2, "max_turns": 3}),
    "pretouch": (7, {"objects": ("wallet", "mug"), "scans": 2, "methods": ("random", "info")}),
    "transparent": (1, {"scene": "keypose", "methods": ("icp", "graph")}),
    "inhand": (0, None),  # the in-hand tests' small matcher
    "can": (2, {"methods": ("image", "graph")}),
    "calibration": (2, {}),
}


def coloured_fraction(png: bytes) -> float:
    """Fraction of the 3-D view's pixels that are coloured (not grey)."""
    a = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    h, w, _ = a.shape
    rows, cols = REGION
    r = a[int(rows.start * h):int(rows.stop * h), int(cols.start * w):int(cols.stop * w)]
    return float(np.mean(r.max(axis=2) - r.min(axis=2) > COLOURED))


def outbound(url: str) -> bool:
    """Whether a request the page made would leave this machine."""
    parts = urllib.parse.urlsplit(url)
    return parts.scheme in ("http", "https", "ws", "wss") and parts.hostname not in LOCAL


def wait_for_scene(browser, path: Path, timeout: float) -> tuple[bool, bytes, float, list[str]]:
    """Serve ``path``, open it, screenshot until the scene is drawn or ``timeout`` s pass:
    (drawn, last screenshot, seconds waited, the requests that left the machine)."""
    with serve(path) as viewer:
        page = browser.new_page(viewport=VIEWPORT)
        remote: list[str] = []
        page.on("request", lambda request: remote.append(request.url) if outbound(request.url) else None)
        t0 = time.monotonic()
        page.goto(viewer.url, timeout=1e3 * timeout)
        while True:
            png = page.screenshot(timeout=1e3 * timeout)
            waited = time.monotonic() - t0
            drawn = coloured_fraction(png) >= THRESHOLD
            if drawn or waited > timeout:
                if drawn:  # the rest of the layout (plots, events) a moment later
                    page.wait_for_timeout(3000)
                    png = page.screenshot(timeout=1e3 * timeout)
                page.close()
                return drawn, png, waited, remote
            page.wait_for_timeout(1000)


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    """A recorded small trial of every scenario."""
    out = tmp_path_factory.mktemp("recordings")
    os.environ.setdefault("MANIPGRAPH_CACHE", str(out / "cache"))  # the in-hand templates, built once
    paths = {}
    for scenario, (seed, fields) in TRIALS.items():
        config = (build_config(InHandConfig, overrides=INHAND_SMALL) if fields is None
                  else registry.get(scenario).config_cls(**fields))
        paths[scenario] = out / f"{scenario}.rrd"
        run_trial(scenario, config.model_dump(mode="json"), seed, str(paths[scenario]))
    return paths


@pytest.fixture(scope="module")
def browser():
    if not CHROMIUM.exists():
        pytest.fail(f"{CHROMIUM} is missing: install Debian's chromium package (make setup does)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        chromium = p.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=SOFTWARE_GL)
        yield chromium
        chromium.close()


def test_every_scenarios_recording_is_drawn_offline_and_an_empty_one_is_not(recordings, browser, tmp_path):
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    waits, seen, failures = {}, {}, []
    for scenario, path in recordings.items():
        drawn, png, waited, remote = wait_for_scene(browser, path, TIMEOUT)
        shot = ARTIFACTS / f"viewer_{scenario}.png"
        shot.write_bytes(png)
        waits[scenario] = waited
        seen[scenario] = {"drawn": drawn, "seconds": round(waited, 1), "coloured": round(coloured_fraction(png), 4),
                          "outbound_requests": len(remote)}
        if not drawn:
            failures.append(f"{scenario}: no scene after {waited:.0f} s (see {shot})")
        if remote:
            failures.append(f"{scenario}: {len(remote)} request(s) left the machine: {sorted(set(remote))}")
    (ARTIFACTS / "viewer_seen.json").write_text(json.dumps(seen, indent=1))
    assert not failures, "; ".join(failures)
    empty = tmp_path / "empty.rrd"
    Recording(empty).close()
    drawn, png, _, remote = wait_for_scene(browser, empty, timeout=max(30.0, 1.5 * min(waits.values())))
    (ARTIFACTS / "viewer_empty_recording.png").write_bytes(png)
    assert not drawn, f"an empty recording looks drawn: {coloured_fraction(png):.3f}"
    assert not remote
