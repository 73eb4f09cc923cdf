"""Headless Chromium for the map's tests and bench: Debian's ``chromium`` + ``chromedriver``."""

from __future__ import annotations

import shutil
from typing import Any

from missions.errors import MissingDataError

INSTALL_HINT = "apt-get install chromium chromium-driver, and pip install selenium (the dev extra)"


def chromium_paths() -> tuple[str, str] | None:
    """(browser, driver) on PATH, or None."""
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    driver = shutil.which("chromedriver")
    if browser is None or driver is None:
        return None
    return browser, driver


def headless_chromium(*, width: int = 1400, height: int = 900) -> Any:
    """A selenium WebDriver on the system's headless Chromium (never a downloaded browser)."""
    try:
        # deferred: selenium is optional (the dev extra)
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service
    except ImportError as exc:
        raise MissingDataError(f"selenium is not installed ({exc}): {INSTALL_HINT}") from exc
    paths = chromium_paths()
    if paths is None:
        raise MissingDataError(f"no chromium/chromedriver on PATH: {INSTALL_HINT}")
    opts = webdriver.ChromeOptions()
    opts.binary_location = paths[0]
    for a in (
        "--headless=new",
        "--no-sandbox",
        "--disable-dev-shm-usage",
        "--disable-gpu",
        f"--window-size={width},{height}",
        "--disable-background-networking",
        "--disable-extensions",
    ):
        opts.add_argument(a)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    return webdriver.Chrome(service=Service(paths[1]), options=opts)
