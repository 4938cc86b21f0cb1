"""The documentation site as a reader sees it: served on localhost and loaded in headless
Chromium (Debian's `chromium` and `chromium-driver`, through selenium).

    python -m tests.browser_check SITE_DIR [--screenshots DIR]

checks that the front page renders with its title, that the API page's DOM holds
`tsoft_jax.tsoft_incremental_update`'s signature, and that every figure of the study pages
(and of the library page) loaded (no broken image), and saves a screenshot of each page.
`.ci/browser-check` installs Chromium, builds the site and runs it; tests/test_docs.py runs
it on the suite's build of the site where Chromium is installed (.ci/run installs it). Exit
status 0 when every check passed; each failure is one line.
"""

from __future__ import annotations

import argparse
import functools
import http.server
import sys
import threading
from pathlib import Path

PAGES = {
  "front": "",
  "api": "api/",
  "offpolicy": "offpolicy/",
  "reproduction": "reproduction/",
  "guide": "guide/",
}
STUDY_PAGES = ("offpolicy", "reproduction", "guide")  # pages whose figures must load


class _QuietHandler(http.server.SimpleHTTPRequestHandler):
  def log_message(self, *args) -> None:  # no line per request
    pass


def _serve(site: Path) -> tuple[http.server.ThreadingHTTPServer, str]:
  handler = functools.partial(_QuietHandler, directory=str(site))
  server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
  threading.Thread(target=server.serve_forever, daemon=True).start()
  return server, f"http://127.0.0.1:{server.server_address[1]}/"


CHROMIUM, CHROMEDRIVER = "/usr/bin/chromium", "/usr/bin/chromedriver"  # Debian's packages
PAGE_LOAD_S = 60  # a page that takes longer fails the check instead of hanging it


def _browser():
  from selenium import webdriver
  from selenium.webdriver.chrome.service import Service

  options = webdriver.ChromeOptions()
  options.binary_location = CHROMIUM
  for flag in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage",
               "--window-size=1280,1600"):  # fmt: skip
    options.add_argument(flag)
  driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)
  driver.set_page_load_timeout(PAGE_LOAD_S)
  return driver


def check(site: Path, screenshots: Path) -> list[str]:
  """The failures, one line each (none: every check passed)."""
  from selenium.webdriver.common.by import By

  screenshots.mkdir(parents=True, exist_ok=True)
  server, root = _serve(site)
  driver = _browser()
  failures = []
  try:
    for name, path in PAGES.items():
      driver.get(root + path)
      driver.save_screenshot(str(screenshots / f"{name}.png"))
      title = driver.title
      if "tsoft_jax" not in title:
        failures.append(f"{name}: the title is {title!r}, not the site's")
      if name == "api":
        heading = driver.find_elements(By.ID, "tsoft_jax.tsoft_incremental_update")
        text = heading[0].find_element(By.XPATH, "..").text if heading else ""
        if "tsoft_incremental_update(" not in text or "nu" not in text:
          failures.append("api: no signature of tsoft_jax.tsoft_incremental_update in the DOM")
      if name in STUDY_PAGES:
        images = driver.execute_script(
          "return Array.from(document.images).map(i => [i.getAttribute('src'),"
          " i.complete && i.naturalWidth > 0]);"
        )
        if not images:
          failures.append(f"{name}: no figure")
        failures += [f"{name}: broken image {src}" for src, ok in images if not ok]
        print(f"{name}: {sum(ok for _, ok in images)} of {len(images)} figures loaded")
      print(f"{name}: {title!r}, screenshot {screenshots / (name + '.png')}")
  finally:
    driver.quit()
    server.shutdown()
  return failures


def main(argv: list[str] | None = None) -> int:
  parser = argparse.ArgumentParser(
    prog="python -m tests.browser_check",
    description=__doc__,
    formatter_class=argparse.RawDescriptionHelpFormatter,
  )
  parser.add_argument("site", type=Path, help="the built site (mkdocs build --site-dir)")
  parser.add_argument("--screenshots", type=Path, default=Path("browser-check"))
  args = parser.parse_args(argv)
  failures = check(args.site, args.screenshots)
  for line in failures:
    print(f"error: {line}", file=sys.stderr)
  return 1 if failures else 0


if __name__ == "__main__":
  sys.exit(main())
