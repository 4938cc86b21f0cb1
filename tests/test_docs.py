"""The documentation site (mkdocs.yml, docs/): it builds with warnings as errors, its API page
names every public name, and the code of its usage page runs."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

import tsoft_jax

ROOT = Path(__file__).resolve().parent.parent
USAGE = ROOT / "docs" / "usage.md"


def _blocks(path: Path) -> list[str]:
  """The page's python blocks, but those marked `<!-- snippet: NAME -->` (tests/test_rejax.py
  runs them: they train)."""
  found = re.findall(r"^(<!-- snippet: [\w-]+ -->\n)?```python\n(.*?)^```$", path.read_text(),
                     re.M | re.S)  # fmt: skip
  return [block for marker, block in found if not marker]


def test_the_usage_page_runs_top_to_bottom():
  """Every python block of docs/usage.md, in order, in one namespace (as a reader pastes
  them); its rejax blocks run in tests/test_rejax.py."""
  blocks = _blocks(USAGE)
  assert len(blocks) >= 8
  namespace: dict = {"__name__": "usage"}
  for number, block in enumerate(blocks, 1):
    try:
      exec(compile(block, f"docs/usage.md, block {number}", "exec"), namespace)
    except Exception as error:
      raise AssertionError(f"docs/usage.md block {number} failed: {error!r}\n{block}") from error


def test_the_api_page_documents_every_public_name():
  page = (ROOT / "docs" / "api.md").read_text()
  documented = set(re.findall(r"^::: (tsoft_jax(?:\.\w+)*)$", page, re.M))
  missing = [name for name in tsoft_jax.__all__ if name != "__version__"
             and f"tsoft_jax.{name}" not in documented]  # fmt: skip
  assert not missing, missing
  assert "tsoft_jax.rejax" in documented and "`tsoft_jax.__version__`" in page


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
  """The site, built with warnings as errors (`mkdocs build --strict`)."""
  pytest.importorskip("mkdocs")
  site = tmp_path_factory.mktemp("docs") / "site"
  done = subprocess.run(
    [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(site)],
    cwd=ROOT, capture_output=True, text=True, env={"NO_MKDOCS_2_WARNING": "1",
    **__import__("os").environ},
  )  # fmt: skip
  assert done.returncode == 0, done.stderr[-3000:]
  return site


def test_the_site_builds_strictly_with_the_api_and_the_studies(site):
  api = (site / "api" / "index.html").read_text()
  for name in ("tsoft_incremental_update", "TSoftState", "TSoftSAC", "TSoftDQN"):
    assert f'id="tsoft_jax.{name}"' in api or f'id="tsoft_jax.rejax.{name}"' in api, name
  study = (site / "offpolicy" / "index.html").read_text()
  images = re.findall(r'<img[^>]+src="([^"]+)"', study)
  assert images, "the study page shows no figure"
  for src in images:
    assert (site / "offpolicy" / src).resolve().is_file(), src
  footer = (site / "index.html").read_text()
  assert f"tsoft_jax {tsoft_jax.__version__}" in footer and "built from commit" in footer


def test_the_site_in_a_real_browser(site, tmp_path):
  """The built site served on localhost and loaded in headless Chromium
  (tests/browser_check.py): the front page's title, the API page's signature in the DOM,
  every figure of the study pages and of the library page loaded. Chromium and ChromeDriver
  are Debian's, which .ci/run installs; elsewhere the test says what is missing and skips
  (`bash .ci/browser-check` installs them and keeps the screenshots)."""
  pytest.importorskip("selenium")
  from tests import browser_check

  missing = [path for path in (browser_check.CHROMIUM, browser_check.CHROMEDRIVER)
             if not Path(path).exists()]  # fmt: skip
  if missing:
    pytest.skip(f"no {' or '.join(missing)}: apt-get install chromium chromium-driver")
  failures = browser_check.check(site, tmp_path / "screenshots")
  assert not failures, failures
  assert sorted(p.name for p in (tmp_path / "screenshots").iterdir()) == sorted(
    f"{name}.png" for name in browser_check.PAGES
  )
