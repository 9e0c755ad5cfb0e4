"""The report as a person sees it: headless Chromium renders the HTML page, takes a screenshot and reports
whether every image decoded.

The report page itself has no script.  To read what the browser made of the images, :func:`rendered_images`
opens a copy of the page with a small script appended that, once the page has loaded, writes each image's
``naturalWidth`` and ``naturalHeight`` into the document; ``--dump-dom`` prints the document after a virtual
time budget, and the numbers are read back from it.  An image whose data URI is broken has a natural width 0.

Run ``python -m servocon.reproduce.browser REPORT.html SHOT.png [HEIGHT]`` for a screenshot.
"""

from __future__ import annotations

import html
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from servocon.exceptions import ServoconError
from servocon.files.atomic import scratch_directory

#: Debian's package installs the browser here; ``chromium`` on the PATH is tried first.
DEBIAN_CHROMIUM = "/usr/bin/chromium"
#: Flags of a quiet, offline, throw-away browser: no sandbox (CI runs as root in containers), no GPU, no
#: network services, no first-run pages, a fresh profile each time.
HEADLESS_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
)
WINDOW = (1200, 3000)
#: Virtual time the page gets before its DOM is dumped [ms]: the images are data URIs, decoded in far less.
VIRTUAL_TIME_BUDGET_MS = 10000
#: A browser that has not finished after this long [s] is stopped.
TIMEOUT_S = 180
IMAGES_MARKER = "servocon-rendered-images"
_CHECKER = f"""<script>
window.addEventListener("load", function () {{
  var images = Array.prototype.map.call(document.images, function (img) {{
    return {{alt: img.alt, complete: img.complete, width: img.naturalWidth, height: img.naturalHeight}};
  }});
  var out = document.createElement("pre");
  out.id = "{IMAGES_MARKER}";
  out.textContent = JSON.stringify(images);
  document.body.appendChild(out);
}});
</script>"""


def find_chromium() -> str | None:
    """The path of a Chromium executable, or None."""
    found = shutil.which("chromium")
    if found:
        return found
    return DEBIAN_CHROMIUM if os.access(DEBIAN_CHROMIUM, os.X_OK) else None


def _run(arguments: list[str], profile: Path) -> subprocess.CompletedProcess:
    chromium = find_chromium()
    if chromium is None:
        raise ServoconError(
            "Chromium is not installed: install it (Debian: apt-get install --no-install-recommends chromium) or "
            "put a 'chromium' executable on PATH."
        )
    command = [chromium, *HEADLESS_FLAGS, f"--user-data-dir={profile}", *arguments]
    try:
        return subprocess.run(command, capture_output=True, text=True, timeout=TIMEOUT_S, check=False)
    except subprocess.TimeoutExpired as exc:
        raise ServoconError(
            f"Chromium did not finish within {TIMEOUT_S} s ({' '.join(arguments)}); is another instance using "
            f"the profile, or the machine overloaded?"
        ) from exc


def screenshot(page: str | os.PathLike[str], png: str | os.PathLike[str], window: tuple[int, int] = WINDOW) -> Path:
    """Render ``page`` and save a screenshot of its top ``window`` (width, height in px) to ``png``.

    The screenshot is taken in a scratch directory and moved onto ``png``: the target never holds a partial
    image.
    """
    png = Path(png)
    with scratch_directory(png.parent) as scratch:
        shot = scratch / "shot.png"
        done = _run([f"--screenshot={shot}", f"--window-size={window[0]},{window[1]}",
                     Path(page).resolve().as_uri()], scratch / "profile")  # fmt: skip
        if not shot.exists():
            raise ServoconError(
                f"Chromium wrote no screenshot of {page} (exit {done.returncode}); its last messages: "
                f"{done.stderr[-2000:]}"
            )
        os.replace(shot, png)
    return png


def rendered_images(page: str | os.PathLike[str]) -> list[dict]:
    """``[{alt, complete, width, height}]`` of every image of ``page`` as Chromium decoded it."""
    text = Path(page).read_text(encoding="utf-8")
    if "</body>" not in text:
        raise ServoconError(f"{page} has no </body>: not an HTML page; give the report.html servocon reproduce wrote.")
    with tempfile.TemporaryDirectory(prefix="servocon-browser-") as scratch:
        copy = Path(scratch) / "checked.html"
        copy.write_text(text.replace("</body>", _CHECKER + "\n</body>", 1), encoding="utf-8")
        done = _run(["--dump-dom", f"--virtual-time-budget={VIRTUAL_TIME_BUDGET_MS}", copy.as_uri()],
                    Path(scratch) / "profile")  # fmt: skip
    match = re.search(rf'<pre id="{IMAGES_MARKER}">(.*?)</pre>', done.stdout, re.S)
    if match is None:
        raise ServoconError(
            f"Chromium did not report the images of {page} (exit {done.returncode}); its last messages: "
            f"{done.stderr[-2000:]}"
        )
    return json.loads(html.unescape(match.group(1)))  # the DOM dump escapes the text of the <pre>


def main(argv: list[str]) -> int:  # pragma: no cover - a script
    if len(argv) not in (2, 3):
        print("usage: python -m servocon.reproduce.browser REPORT.html SHOT.png [HEIGHT]", file=sys.stderr)
        return 2
    height = int(argv[2]) if len(argv) == 3 else WINDOW[1]
    print(screenshot(argv[0], argv[1], (WINDOW[0], height)))
    for image in rendered_images(argv[0]):
        print(f"{image['width']} x {image['height']} px, complete {image['complete']}: {image['alt']}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main(sys.argv[1:]))
