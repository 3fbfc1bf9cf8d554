"""Debian's headless Chromium for the browser tests (NOTES.md, "Browser tests")."""

import contextlib
import shutil
import tempfile
from pathlib import Path
from urllib.parse import urlsplit

import pytest

CHROMIUM = Path("/usr/bin/chromium")
# what works as root with no network; without the background-networking flags Chromium keeps
# dialling out and the closed network refuses it
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
needs_chromium = pytest.mark.skipif(
    not CHROMIUM.is_file(), reason="needs Debian's chromium (apt-get install chromium)"
)


LOOPBACK = {"127.0.0.1", "localhost", "::1"}


class PageGuard:
    """Collects, from every page and frame of a browser context, console errors, uncaught page
    errors and requests to any host that is not loopback; :meth:`check` fails the test on any."""

    def __init__(self, context) -> None:
        self.errors: list[str] = []
        self.outside: list[str] = []
        context.on("request", self._request)
        for page in context.pages:
            self.watch(page)
        context.on("page", self.watch)

    def watch(self, page) -> None:
        page.on("console", self._console)
        page.on("pageerror", lambda exc: self.errors.append(f"uncaught: {exc}"))

    def _console(self, msg) -> None:
        if msg.type == "error":
            self.errors.append(f"{msg.text} ({msg.location})")

    def _request(self, request) -> None:
        url = urlsplit(request.url)
        if url.scheme in ("http", "https", "ws", "wss") and url.hostname not in LOOPBACK:
            self.outside.append(request.url)

    def check(self) -> None:
        assert not self.outside, f"requests left the machine: {self.outside}"
        assert not self.errors, f"console errors: {self.errors}"


@contextlib.contextmanager
def chromium_context(pw, viewport: tuple[int, int] = (1280, 1000)):
    """(context, PageGuard): headless Chromium on a throwaway profile, closed and removed after."""
    profile = tempfile.mkdtemp(prefix="tract-chromium-")
    try:
        browser = pw.chromium.launch_persistent_context(
            profile,
            executable_path=str(CHROMIUM),
            args=FLAGS,
            headless=True,
            viewport={"width": viewport[0], "height": viewport[1]},
        )
        try:
            yield browser, PageGuard(browser)
        finally:
            browser.close()
    finally:
        shutil.rmtree(profile, ignore_errors=True)
