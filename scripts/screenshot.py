"""Headless-Chromium screenshot of a web page (the viser viewer is a WebGL app).

    .venv/bin/python scripts/screenshot.py http://127.0.0.1:8080 /tmp/demo.png --wait 8

Needs Debian's ``chromium`` (``apt-get install chromium``) or ``--chromium PATH``; WebGL runs
in software (SwiftShader), so give the page a few seconds to connect and draw.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from pathlib import Path

CHROMIUM_ARGS = (
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--use-gl=angle",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
)


def find_chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


def screenshot(
    url: str,
    out: Path,
    *,
    wait_s: float = 8.0,
    width: int = 1280,
    height: int = 800,
    chromium: str | None = None,
    timeout_s: float = 30.0,
    hide_notifications: bool = True,
) -> Path:
    """Load ``url`` in headless Chromium, wait ``wait_s`` for WebGL to draw, save a PNG."""
    from playwright.sync_api import sync_playwright

    exe = chromium or find_chromium()
    if exe is None:
        raise FileNotFoundError("no chromium found; apt-get install chromium, or pass --chromium")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=exe, args=list(CHROMIUM_ARGS))
        try:
            page = browser.new_page(viewport={"width": width, "height": height})
            page.goto(url, timeout=timeout_s * 1000, wait_until="load")
            page.wait_for_selector("canvas", timeout=timeout_s * 1000)
            if hide_notifications:
                # viser warns about software WebGL in a toast that would cover the scene.
                page.add_style_tag(content='[class*="Notification"] { display: none !important; }')
            time.sleep(wait_s)
            page.screenshot(path=str(out))
        finally:
            browser.close()
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("url")
    p.add_argument("out", type=Path)
    p.add_argument("--wait", type=float, default=8.0, help="seconds to let the page draw (8)")
    p.add_argument("--width", type=int, default=1280)
    p.add_argument("--height", type=int, default=800)
    p.add_argument("--chromium", default=None, help="browser executable (default: on PATH)")
    a = p.parse_args(argv)
    path = screenshot(
        a.url, a.out, wait_s=a.wait, width=a.width, height=a.height, chromium=a.chromium
    )
    print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
