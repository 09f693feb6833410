"""Open a report in headless Chromium and read back what the page says about itself.

The report's script records on ``<body>`` how many images loaded (``data-images="ok/all"``)
and the errors it saw (``data-errors``, ``data-error-text``: script errors, resources that
failed to load, ``console.error``), and on each viewer canvas the share of pixels it drew
that differ from the background (``data-drawn``). :func:`check_report` runs Chromium with
``--dump-dom`` and returns those, plus the console lines Chromium logged; ``screenshot``
also saves a PNG of the page.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

from torchrecon.errors import TorchreconError

NAMES = ("chromium", "chromium-browser", "google-chrome", "chrome")


def find_chromium() -> str | None:
    """The path of a Chromium (or Chrome) executable on ``PATH``, or None."""
    for n in NAMES:
        p = shutil.which(n)
        if p:
            return p
    return None


@dataclass
class PageCheck:
    """What a report page said in the browser."""

    images_loaded: int
    images: int
    errors: int
    error_text: str
    drawn: list[float] = field(default_factory=list)
    console: list[str] = field(default_factory=list)
    attempts: int = 1


def _flags(width: int, height: int, budget_ms: int) -> list[str]:
    return [
        "--headless",
        "--no-sandbox",  # runs as root in containers
        "--disable-gpu",
        "--use-angle=swiftshader",
        "--enable-unsafe-swiftshader",  # WebGL on the CPU
        "--hide-scrollbars",
        "--allow-file-access-from-files",
        f"--window-size={width},{height}",
        f"--virtual-time-budget={budget_ms}",
    ]


NO_WEBGL = "WebGL context could not be created"


def check_report(
    html_path: str | os.PathLike,
    screenshot: str | os.PathLike | None = None,
    width: int = 1280,
    height: int = 1600,
    budget_ms: int = 8000,
    timeout_s: float = 120.0,
    tries: int = 3,
) -> PageCheck:
    """Load ``html_path`` in headless Chromium and return :class:`PageCheck`.

    Chromium's software GPU process sometimes fails to start on a heavily loaded machine (the
    page then logs "WebGL context could not be created"): such a load is tried again, up to
    ``tries`` times in all (:attr:`PageCheck.attempts` says how many it took).

    Raises:
        TorchreconError: no Chromium on ``PATH``, or it did not produce a page.
    """
    for k in range(1, tries + 1):
        page = _check_once(html_path, screenshot, width, height, budget_ms, timeout_s)
        page.attempts = k
        if NO_WEBGL not in page.error_text:
            break
    return page


def _browser_env() -> dict[str, str]:
    """The environment for Chromium: without ``LD_LIBRARY_PATH``, which importing OpenCV's
    wheel points at its bundled libraries (Chromium's GPU process then cannot start)."""
    return {k: v for k, v in os.environ.items() if k != "LD_LIBRARY_PATH"}


def _check_once(html_path, screenshot, width, height, budget_ms, timeout_s) -> PageCheck:
    exe = find_chromium()
    if exe is None:
        raise TorchreconError(
            f"report check: expected chromium on PATH (one of {NAMES}), found none"
        )
    url = Path(html_path).resolve().as_uri()
    base = [exe, *_flags(width, height, budget_ms)]
    run = subprocess.run(
        [*base, "--enable-logging=stderr", "--v=0", "--dump-dom", url],
        capture_output=True,
        text=True,
        timeout=timeout_s,
        env=_browser_env(),
    )
    dom = run.stdout
    m = re.search(r"<body([^>]*)>", dom)
    if not m:
        raise TorchreconError(
            f"report check: expected a page from chromium for {url}, found none "
            f"(exit {run.returncode}: {run.stderr.strip().splitlines()[-1:] or ''})"
        )
    attrs = dict(re.findall(r'(data-[a-z-]+)="([^"]*)"', m.group(1)))
    ok, _, total = attrs.get("data-images", "0/-1").partition("/")
    drawn = [float(x) for x in re.findall(r'data-drawn="([\d.]+)"', dom)]
    console = [ln for ln in run.stderr.splitlines() if "CONSOLE" in ln or "Uncaught" in ln]
    if screenshot is not None:
        subprocess.run(
            [*base, f"--screenshot={Path(screenshot).resolve()}", url],
            capture_output=True,
            timeout=timeout_s,
            check=False,
            env=_browser_env(),
        )
    return PageCheck(
        images_loaded=int(ok),
        images=int(total),
        errors=int(attrs.get("data-errors", "-1")),
        error_text=attrs.get("data-error-text", ""),
        drawn=drawn,
        console=console,
    )
