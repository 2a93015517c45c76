"""The viewer served in a thread and opened in headless Chromium (Debian's, driven by Playwright):
shared by the tests, scripts/viewer_screenshot.py and scripts/measure_viewer.py."""
from __future__ import annotations

import contextlib
import os
import threading

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--use-gl=swiftshader", "--enable-unsafe-swiftshader"]  # WebGL on SwiftShader
# WebGL on Mesa's llvmpipe through ANGLE's GL backend (EGL_PLATFORM=surfaceless): also software,
# ~1.5x faster than SwiftShader on large meshes here
LLVMPIPE_ARGS = ["--headless", "--no-sandbox", "--disable-background-networking", "--use-gl=angle",
                 "--use-angle=gl-egl", "--ignore-gpu-blocklist"]


def browser_missing() -> str | None:
    """Why the browser tests cannot run here, or None."""
    if not os.path.exists(CHROMIUM):
        return f"{CHROMIUM} is absent (apt-get install chromium)"
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "the playwright package is absent (pip install playwright)"
    return None


@contextlib.contextmanager
def serving(path: str, source: str | None = None, cache_mb: int = 512):
    """A fresh (cold) viewer server on a free port of 127.0.0.1, in a thread."""
    from pipeline.viewer import ArchiveView, ViewerServer
    view = ArchiveView(path, source=source, cache_mb=cache_mb)
    server = ViewerServer(view, "127.0.0.1", 0)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield server
    finally:
        server.shutdown()
        server.server_close()
        view.close()


@contextlib.contextmanager
def page_at(url: str, size=(960, 600), args=CHROMIUM_ARGS):
    """A headless Chromium page showing ``url``, once the viewer has drawn its first frame."""
    from playwright.sync_api import sync_playwright
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=args)
        try:
            page = browser.new_page(viewport={"width": size[0], "height": size[1]})
            errors = []
            page.on("pageerror", lambda exc: errors.append(str(exc)))
            page.goto(url)
            page.wait_for_function("window.animzReady === true", timeout=60000)
            page.errors = errors
            yield page
        finally:
            browser.close()


def screenshot(page, index: int = 30) -> bytes:
    """The page at timeline position ``index`` as PNG (what the tests check and docs/viewer.png shows)."""
    page.evaluate("(i) => animzSeek(i)", index)
    return page.screenshot(type="png")
