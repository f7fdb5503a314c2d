"""A headless Debian chromium on a page, driven by playwright (never a downloaded browser).

One way to open the browser for the dashboard's benchmarks and browser tests: headless,
``--no-sandbox``, ``--disable-gpu``, ``--disable-background-networking``, at
``/usr/bin/chromium``.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

__all__ = ["CHROMIUM", "CHROMIUM_ARGS", "chromium_page", "launch_chromium"]

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ("--no-sandbox", "--disable-gpu", "--disable-background-networking")


def launch_chromium(pw: Any) -> Any:
    """A headless chromium browser from a started playwright (``sync_playwright()``)."""
    if not CHROMIUM.exists():
        raise FileNotFoundError(f"{CHROMIUM} not found: apt-get install chromium")
    return pw.chromium.launch(
        executable_path=str(CHROMIUM), headless=True, args=list(CHROMIUM_ARGS)
    )


@contextmanager
def chromium_page(url: str, *, width: int = 1500, height: int = 900) -> Iterator[Any]:
    """A page of a headless chromium at ``url``; browser and playwright close on exit."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        browser = launch_chromium(pw)
        try:
            page = browser.new_page(viewport={"width": width, "height": height})
            page.goto(url)
            yield page
        finally:
            browser.close()
