"""Look at the report page as a person does: headless Chromium (Debian's ``chromium``
package, or ``$OSIMLITE_CHROMIUM``) measures the rendered page and takes a screenshot.

Nothing here is needed to build a report; ``python -m osimlite.report ... --screenshot``
and the tests use it. Chromium runs with a fresh profile in a temporary folder, no
network services, no GPU and no sandbox (it is typically run as root in CI containers).
"""
from __future__ import annotations

import html
import json
import os
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

from ..errors import OsimliteError

__all__ = ["CHROMIUM_FLAGS", "BrowserError", "find_chromium", "inspect_page", "screenshot"]

#: Flags of every Chromium run (plus a fresh ``--user-data-dir``).
CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--hide-scrollbars", "--mute-audio")
CANDIDATES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable", "chrome")
MAX_SHOT_HEIGHT = 16000          # px; Chromium's own limit for a headless surface is 16384

_PROBE_ID = "osimlite-page-check"
# Runs in a copy of the page only (the report itself has no script): on load, measure what a
# reader would notice and write it as JSON into a <pre> that --dump-dom prints.
_PROBE = """<script>
window.addEventListener('load', function () {
  var de = document.documentElement, imgs = Array.prototype.slice.call(document.images);
  var vw = window.innerWidth, wide = [];
  Array.prototype.forEach.call(document.body.querySelectorAll('*'), function (el) {
    var r = el.getBoundingClientRect();
    if (r.right > de.clientWidth + 0.5 && wide.length < 10 && el.offsetParent !== null &&
        !(el.closest && el.closest('.scroll') && el.closest('.scroll') !== el)) {
      wide.push(el.tagName.toLowerCase() + (el.className ? '.' + el.className : '') + ' right=' + Math.round(r.right));
    }
  });
  var out = {
    images: imgs.length,
    broken: imgs.filter(function (i) { return !i.complete || i.naturalWidth === 0; })
                .map(function (i) { return i.alt || i.src.slice(0, 60); }),
    image_widths: imgs.map(function (i) { return i.getBoundingClientRect().width; }),
    tables: document.querySelectorAll('table').length,
    table_classes: Array.prototype.map.call(document.querySelectorAll('table'), function (t) { return t.className; }),
    headings: Array.prototype.map.call(document.querySelectorAll('h2'), function (h) { return h.id || h.textContent; }),
    inner_width: vw, client_width: de.clientWidth, scroll_width: de.scrollWidth,
    scroll_height: Math.max(de.scrollHeight, document.body.scrollHeight), too_wide: wide
  };
  var pre = document.createElement('pre');
  pre.id = '%s';
  pre.textContent = JSON.stringify(out);
  document.body.appendChild(pre);
});
</script>""" % _PROBE_ID


class BrowserError(OsimliteError):
    """Chromium is missing, or failed to render a page."""


def find_chromium() -> str | None:
    """The Chromium executable: ``$OSIMLITE_CHROMIUM``, else the first of chromium,
    chromium-browser, google-chrome … on PATH; None when there is none."""
    env = os.environ.get("OSIMLITE_CHROMIUM")
    if env:
        return env if Path(env).is_file() or shutil.which(env) else None
    for name in CANDIDATES:
        exe = shutil.which(name)
        if exe:
            return exe
    return None


def _run(args: list[str], exe: str | None, timeout: float) -> subprocess.CompletedProcess:
    exe = exe or find_chromium()
    if exe is None:
        raise BrowserError("Chromium not found: install it (Debian: apt-get install chromium) or set "
                           "OSIMLITE_CHROMIUM to its executable")
    with tempfile.TemporaryDirectory(prefix="osimlite-chromium-") as profile:
        cmd = [exe, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", *args]
        try:
            return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout,
                                  env={**os.environ, "HOME": profile})
        except subprocess.TimeoutExpired:
            raise BrowserError(f"Chromium did not finish within {timeout:g} s: {' '.join(cmd)}") from None
        except OSError as exc:
            raise BrowserError(f"cannot run Chromium ({exe}): {exc}") from None


def inspect_page(page: str | os.PathLike, width: int = 1280, height: int = 900, *, exe: str | None = None,
                 timeout: float = 120.0) -> dict:
    """Render ``page`` at ``width`` × ``height`` CSS px and measure it: ``images`` (count),
    ``broken`` (images that did not load), ``image_widths``, ``tables`` and
    ``table_classes``, ``headings`` (h2 ids), ``client_width`` / ``scroll_width`` (a page
    wider than the window overflows horizontally), ``scroll_height`` and ``too_wide``
    (elements sticking out of the window, outside scroll boxes). The page is not modified: a
    copy with a measuring script is rendered from a temporary folder, so it must be
    self-contained (the report is)."""
    page = Path(page)
    try:
        text = page.read_text(encoding="utf-8")
    except OSError as exc:
        raise BrowserError(f"{page}: cannot read the page: {exc}") from None
    i = text.lower().rfind("</body>")
    probe = text[:i] + _PROBE + text[i:] if i >= 0 else text + _PROBE
    with tempfile.TemporaryDirectory(prefix="osimlite-page-") as d:
        copy = Path(d) / page.name
        copy.write_text(probe, encoding="utf-8")
        proc = _run([f"--window-size={int(width)},{int(height)}", "--virtual-time-budget=15000", "--dump-dom",
                     copy.as_uri()], exe, timeout)
    m = re.search(r'<pre id="%s">(.*?)</pre>' % _PROBE_ID, proc.stdout, re.DOTALL)
    if m is None:
        tail = (proc.stderr or "").strip().splitlines()[-5:]
        raise BrowserError(f"{page}: Chromium rendered no result (exit {proc.returncode}): " + " | ".join(tail))
    return json.loads(html.unescape(m.group(1)))


def screenshot(page: str | os.PathLike, png: str | os.PathLike, width: int = 1280, height: int | None = None, *,
               exe: str | None = None, timeout: float = 120.0) -> dict:
    """Screenshot ``page`` at ``width`` CSS px into ``png``; ``height`` None takes the whole
    page (measured with :func:`inspect_page`, at most :data:`MAX_SHOT_HEIGHT`). Returns the
    page measurements. ``png`` is replaced atomically."""
    info = inspect_page(page, width, 900 if height is None else height, exe=exe, timeout=timeout)
    h = int(height or min(max(int(info["scroll_height"]), 200), MAX_SHOT_HEIGHT))
    png = Path(png)
    png.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{png.stem}.", suffix=".png", dir=png.parent)
    os.close(fd)
    try:
        proc = _run([f"--window-size={int(width)},{h}", "--virtual-time-budget=15000", f"--screenshot={tmp}",
                     Path(page).resolve().as_uri()], exe, timeout)
        if not os.path.getsize(tmp):
            tail = (proc.stderr or "").strip().splitlines()[-5:]
            raise BrowserError(f"{page}: Chromium wrote no screenshot (exit {proc.returncode}): " + " | ".join(tail))
        os.chmod(tmp, 0o644)
        os.replace(tmp, png)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    info["screenshot"] = str(png)
    info["screenshot_height"] = h
    return info
