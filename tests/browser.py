"""A local HTML file opened in the system's headless Chromium (Debian's `chromium`, which
`.ci/run` installs) through Playwright, for the report tests. Never `playwright install`: the
browser is the system's (`executable_path`), run with --no-sandbox (CI runs as root).

`visit(path)` opens file `path` offline: every request that is not to a file: or data: URL
is aborted and recorded. It returns what the page did: console errors, uncaught exceptions,
the blocked requests, each image's natural width once loaded, the ids of its h3 headings,
its number of tables and a PNG screenshot of the top of the page."""
import io
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

NAMES = ("chromium", "chromium-headless-shell", "chromium-browser", "google-chrome")


def chromium() -> str | None:
    """The first Chromium executable on PATH, else None."""
    return next((shutil.which(n) for n in NAMES if shutil.which(n)), None)


requires_chromium = pytest.mark.skipif(
    chromium() is None, reason="no Chromium on PATH (" + "/".join(NAMES) + "): apt-get install chromium, as .ci/run does")


@dataclass
class Visit:
    """What a page did in the browser (see the module's docstring)."""
    console_errors: list = field(default_factory=list)
    page_errors: list = field(default_factory=list)
    blocked: list = field(default_factory=list)          # URLs the page asked for beyond file: and data:
    image_widths: list = field(default_factory=list)     # naturalWidth of each <img>, 0 where it did not decode
    h3_ids: list = field(default_factory=list)
    tables: int = 0
    screenshot: bytes = b""


def visit(path: Path, width: int = 1200, height: int = 900) -> Visit:
    """Open the local file `path` in a fresh headless Chromium with a `width` x `height`
    viewport, offline, and record what it did once loaded; the screenshot is the viewport."""
    from playwright.sync_api import sync_playwright
    v = Visit()
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=chromium(), args=["--no-sandbox", "--disable-gpu"])
        try:
            page = browser.new_page(viewport={"width": width, "height": height})
            page.on("console", lambda m: v.console_errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: v.page_errors.append(str(e)))

            def route(r):
                if r.request.url.startswith(("file:", "data:")):
                    r.continue_()
                else:
                    v.blocked.append(r.request.url)
                    r.abort()
            page.route("**/*", route)
            page.goto(Path(path).absolute().as_uri(), wait_until="load")
            v.image_widths = page.evaluate(
                "Array.from(document.images).map(i => i.complete ? i.naturalWidth : 0)")
            v.h3_ids = page.evaluate("Array.from(document.querySelectorAll('h3[id]')).map(h => h.id)")
            v.tables = page.evaluate("document.querySelectorAll('table').length")
            v.screenshot = page.screenshot(type="png")
        finally:
            browser.close()
    return v


def ink(png: bytes) -> float:
    """The fraction of a PNG's pixels that differ from its most common colour (0: blank)."""
    from PIL import Image
    a = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).reshape(-1, 3)
    colours, n = np.unique(a, axis=0, return_counts=True)
    return 1.0 - n.max() / len(a)
