"""report.html of a job folder: its render time and size, and a Chromium screenshot of every section.

    python benchmarks/report_html.py JOB [--shots docs/report] [--repeat 3]

Renders the page ``--repeat`` times (``paintcam.job.write_report_html``, the best time is printed), prints its
size and how much of it is pictures, then opens it in headless Chromium (Debian's ``chromium``): the page's
own script must have run (``<body data-ready="1">``), every section must be there, and no console line may
show. With ``--shots DIR`` one full-page screenshot is cut into one PNG per section (``DIR/<section>.png``,
at most ``--max-height`` px tall), the pictures checked in under docs/report/.
"""

from __future__ import annotations

import argparse
import json
import platform
import re
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import cv2

from paintcam.job import missing_sections, write_report_html
from paintcam.job.html import SECTION_IDS

WIDTH = 1400
# the same page plus a script that writes each section's top and height into the DOM
_OFFSETS = ("<script>document.body.setAttribute('data-offsets', JSON.stringify([...document.querySelectorAll("
            "'section')].map(s => [s.id, s.getBoundingClientRect().top + scrollY, s.getBoundingClientRect().height])"
            "));</script>")


def chromium(work: Path, height: int, *args: str) -> subprocess.CompletedProcess:
    shutil.rmtree(work / "profile", ignore_errors=True)
    return subprocess.run(["chromium", "--headless=new", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
                           "--enable-logging=stderr", "--v=0", f"--user-data-dir={work / 'profile'}",
                           f"--window-size={WIDTH},{height}", *args], capture_output=True, text=True, check=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("job", type=Path)
    ap.add_argument("--shots", type=Path, default=None, help="folder for one screenshot per section")
    ap.add_argument("--max-height", type=int, default=900, help="tallest screenshot, px")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    times = []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        page = write_report_html(args.job)
        times.append(time.perf_counter() - t0)
    text = page.read_text(encoding="utf-8")
    pictures = sum(len(m) for m in re.findall(r'data:image/png;base64,[A-Za-z0-9+/=]+', text))
    print(f"# report.html: {platform.machine()}, {args.job}")
    print(f"render {min(times):.2f} s (best of {args.repeat}), {len(text) / 1e6:.2f} MB "
          f"({100 * pictures / len(text):.0f} % inlined pictures); sections missing: {missing_sections(text) or 'none'}")
    if shutil.which("chromium") is None:
        print("chromium not on PATH: no browser check (apt-get install chromium)")
        return
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        probe = work / "probe.html"
        probe.write_text(text.replace("</body>", _OFFSETS + "</body>"), encoding="utf-8")
        t0 = time.perf_counter()
        run = chromium(work, 1000, "--dump-dom", page.resolve().as_uri())
        load_s = time.perf_counter() - t0
        console = [line for line in run.stderr.splitlines() if "CONSOLE" in line or "Uncaught" in line]
        ready = 'data-ready="1"' in run.stdout
        print(f"chromium: loaded and dumped in {load_s:.1f} s; script ran: {ready}; console lines: {len(console)}")
        dom = chromium(work, 1000, "--dump-dom", probe.as_uri()).stdout
        offsets = json.loads(re.search(r'data-offsets="([^"]*)"', dom).group(1).replace("&quot;", '"'))
        height = int(max(t + h for _, t, h in offsets)) + 40
        offsets = json.loads(re.search(r'data-offsets="([^"]*)"', chromium(work, height, "--dump-dom", probe.as_uri())
                                       .stdout).group(1).replace("&quot;", '"'))
        if args.shots is None:
            return
        args.shots.mkdir(parents=True, exist_ok=True)
        chromium(work, height, f"--screenshot={work / 'full.png'}", page.resolve().as_uri())
        full = cv2.imread(str(work / "full.png"))
        for key, top, h in offsets:
            if key not in SECTION_IDS:
                continue
            y0 = max(0, int(top) - 12)
            crop = full[y0:min(full.shape[0], y0 + min(int(h) + 24, args.max_height))]
            out = args.shots / f"{key}.png"
            cv2.imwrite(str(out), crop, [cv2.IMWRITE_PNG_COMPRESSION, 9])
            print(f"  {out}: {crop.shape[1]} x {crop.shape[0]} px, {out.stat().st_size / 1e3:.0f} kB")


if __name__ == "__main__":
    main()
