"""Debian's headless Chromium for the browser tests (NOTES.md, "Browser tests")."""

from pathlib import Path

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
