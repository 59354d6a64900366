"""Open a release report in headless Chromium (selenium + /usr/bin/chromedriver)
and check it as a reader would see it.

usage: python3 check_report.py INDEX_HTML [SCREENSHOT_PNG]

Checks: no console errors; every <img> loaded with a non-zero natural size;
every <table> has a header and at least one data row; every link that is not
absolute resolves to an existing file, and its #fragment to an element of
that page; no two figure boxes (the panels of a sequence's grid, each grown to
hold what is drawn inside it, and the thumbnails) overlap. Prints a JSON summary; exits non-zero with the problems listed."""
import json
import os
import sys
import tempfile
import urllib.parse
from html.parser import HTMLParser

try:
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
except ImportError:
    sys.exit("selenium is not installed: run scripts/setup.sh")

CHROMIUM = "/usr/bin/chromium"
CHROMEDRIVER = "/usr/bin/chromedriver"


class Ids(HTMLParser):
    def __init__(self):
        super().__init__()
        self.ids = set()

    def handle_starttag(self, tag, attrs):
        for k, v in attrs:
            if k == "id" and v is not None:
                self.ids.add(v)


def ids_of(path, cache={}):
    if path not in cache:
        p = Ids()
        with open(path, encoding="utf-8") as f:
            p.feed(f.read())
        cache[path] = p.ids
    return cache[path]


def main():
    index = os.path.abspath(sys.argv[1])
    screenshot = sys.argv[2] if len(sys.argv) > 2 else None
    for tool in (CHROMIUM, CHROMEDRIVER):
        if not os.path.exists(tool):
            sys.exit(f"{tool} is missing: run scripts/setup.sh")
    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    profile = tempfile.mkdtemp(prefix="scaredc-chromium-")
    for a in ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
              "--disable-background-networking", "--disable-component-update", "--disable-sync",
              "--window-size=1280,900", f"--user-data-dir={profile}"]:
        opts.add_argument(a)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=opts)
    problems = []
    try:
        driver.get("file://" + index)
        logs = driver.get_log("browser")
        errors = [l for l in logs if l["level"] in ("SEVERE", "ERROR")]
        problems += [f"console: {l['message']}" for l in errors]
        imgs = driver.execute_script(
            "return Array.from(document.images).map(i => [i.getAttribute('src'), i.complete, i.naturalWidth, i.naturalHeight])")
        for src, complete, w, h in imgs:
            if not complete or w == 0 or h == 0:
                problems.append(f"image {src} did not load ({w}x{h})")
        tables = driver.execute_script(
            "return Array.from(document.querySelectorAll('table')).map(t => [t.rows.length, t.rows.length ? t.rows[0].querySelectorAll('th').length : 0])")
        for i, (rows, headers) in enumerate(tables):
            if rows < 2 or headers == 0:
                problems.append(f"table {i} has {rows} rows and {headers} header cells")
        links = driver.execute_script(
            "return Array.from(document.querySelectorAll('a[href]')).map(a => a.getAttribute('href'))")
        checked = 0
        for href in links:
            u = urllib.parse.urlparse(href)
            if u.scheme or u.netloc:
                problems.append(f"link {href} leaves the release")
                continue
            path = os.path.normpath(os.path.join(os.path.dirname(index), urllib.parse.unquote(u.path))) if u.path else index
            if not os.path.isfile(path):
                problems.append(f"link {href}: no file {path}")
                continue
            if u.fragment and path.endswith(".html") and urllib.parse.unquote(u.fragment) not in ids_of(path):
                problems.append(f"link {href}: no element #{u.fragment} in {path}")
                continue
            checked += 1
        # No two figure boxes overlap: each panel of a sequence's grid, grown
        # to hold everything drawn inside it (a table or plot that overflows
        # its panel runs under the next one), against every other panel.
        boxes = driver.execute_script("""
            return Array.from(document.querySelectorAll('.grid > div, figure')).map(p => {
                let r = p.getBoundingClientRect();
                let b = [r.left, r.top, r.right, r.bottom];
                for (const c of p.querySelectorAll('*')) {
                    const q = c.getBoundingClientRect();
                    if (q.width === 0 || q.height === 0) continue;
                    b = [Math.min(b[0], q.left), Math.min(b[1], q.top), Math.max(b[2], q.right), Math.max(b[3], q.bottom)];
                }
                return [(p.querySelector('h3, figcaption') || p).textContent.slice(0, 40)].concat(b);
            })""")
        for i, a in enumerate(boxes):
            for b in boxes[i + 1:]:
                w = min(a[3], b[3]) - max(a[1], b[1])
                h = min(a[4], b[4]) - max(a[2], b[2])
                if w > 1 and h > 1:
                    problems.append(f"figure boxes overlap: {a[0]!r} and {b[0]!r} ({w:.0f} x {h:.0f} px)")
        width = driver.execute_script("return document.documentElement.scrollWidth")
        if width > 1280:
            problems.append(f"the page is {width} px wide at a 1280 px window")
        if screenshot:
            height = driver.execute_script("return document.documentElement.scrollHeight")
            driver.set_window_size(1280, min(height + 100, 6000))
            driver.save_screenshot(screenshot)
        print(json.dumps({
            "images": len(imgs), "tables": [t[0] for t in tables], "links_checked": checked,
            "boxes_checked": len(boxes),
            "console_messages": len(logs), "console_errors": len(errors), "scroll_width": width,
            "screenshot": screenshot,
        }))
    finally:
        driver.quit()
    if problems:
        sys.exit("report problems:\n" + "\n".join(problems))


main()
