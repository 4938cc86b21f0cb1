"""MkDocs hooks of the documentation site (mkdocs.yml): the repository's own text, as is.

The pages (docs/*.md) and the committed study outputs (results/) link to each other with
paths relative to the repository, as GitHub renders them. The site holds docs/ at its root
and results/ beside it, so each link is mapped to where its target is on the site: a page of
docs/, a file of results/ (a folder: its README.md, else its report), the page that
includes a repository file (README.md, CHANGELOG.md, benchmarks/RESULTS.md), or the
repository file itself as a static file (source code). A target that exists nowhere is left
as written, and `mkdocs build --strict` fails on it.

The footer names the package version and the commit the site was built from.
"""

from __future__ import annotations

import posixpath
import re
import subprocess
from pathlib import Path

from mkdocs.structure.files import File, Files, InclusionLevel

REPO = Path(__file__).resolve().parent.parent
# Repository files whose text a page includes (pymdownx.snippets): a link to one goes there.
INCLUDED = {"README.md": "index.md", "CHANGELOG.md": "changelog.md",
            "benchmarks/RESULTS.md": "benchmarks.md"}  # fmt: skip
# A folder's page: the first of these it holds.
FOLDER_PAGES = ("README.md", "PROVENANCE.md", "summary.md", "offpolicy.md", "report.md")
LINK = re.compile(r"(\]\()([^)\s]+)(\))")


def _version() -> str:
  text = (REPO / "tsoft_jax" / "__init__.py").read_text()
  return re.search(r'^__version__ = "([^"]+)"', text, re.M).group(1)


def _commit() -> str:
  try:
    done = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO,
                          capture_output=True, text=True, check=True)  # fmt: skip
    dirty = subprocess.run(["git", "status", "--porcelain"], cwd=REPO, capture_output=True,
                           text=True, check=True).stdout.strip()  # fmt: skip
  except (OSError, subprocess.CalledProcessError):
    return "an unknown commit (not a git checkout)"
  return f"commit {done.stdout.strip()}" + (" with uncommitted changes" if dirty else "")


def on_config(config):
  config.copyright = f"tsoft_jax {_version()} · built from {_commit()}"
  return config


def on_files(files: Files, config) -> Files:
  """Adds every committed study output (results/) to the site, its reports as pages that are
  not in the navigation, and the source files the pages link to as static files."""
  site, urls = config.site_dir, config.use_directory_urls
  for path in sorted((REPO / "results").rglob("*")):
    if path.is_file():
      rel = path.relative_to(REPO).as_posix()
      files.append(File(rel, str(REPO), site, urls, inclusion=InclusionLevel.NOT_IN_NAV))
  for rel in sorted(_linked_sources(files)):
    files.append(File(rel, str(REPO), site, urls, inclusion=InclusionLevel.NOT_IN_NAV))
  return files


def _repo_path(page_src: str) -> str:
  """A page's path in the repository (docs/ pages sit at the site's root)."""
  return page_src if page_src.startswith("results/") else f"docs/{page_src}"


def _linked_sources(files: Files) -> set[str]:
  """Repository files outside docs/ and results/ that a page links to and that no page
  includes: source code, shown as static files."""
  found = set()
  texts = [
    (_repo_path(f.src_uri), Path(f.abs_src_path)) for f in files if f.src_uri.endswith(".md")
  ]
  texts += [(rel, REPO / rel) for rel in INCLUDED]
  for rel_page, source in texts:
    base = posixpath.dirname(rel_page)
    for match in LINK.finditer(source.read_text()):
      target = _split(match.group(2))[0]
      if not target or _external(target):
        continue
      rel = posixpath.normpath(posixpath.join(base, target))
      top = rel.split("/")[0]
      if top not in ("docs", "results", "..") and rel not in INCLUDED and (REPO / rel).is_file():
        found.add(rel)
  return found


def _external(target: str) -> bool:
  return bool(re.match(r"^[a-z][a-z0-9+.-]*:", target)) or target.startswith(("#", "/"))


def _split(target: str) -> tuple[str, str]:
  path, _, anchor = target.partition("#")
  return path, f"#{anchor}" if anchor else ""


def _site_path(rel: str) -> str | None:
  """Where the repository path `rel` is on the site (relative to its root), or None."""
  rel = rel.rstrip("/")
  if rel in INCLUDED:
    return INCLUDED[rel]
  if rel.startswith("docs/"):
    return rel.removeprefix("docs/")
  full = REPO / rel
  if full.is_dir():
    for name in FOLDER_PAGES:
      if (full / name).is_file():
        return f"{rel}/{name}"
    return None
  return rel if full.is_file() else None


INCLUDE = re.compile(r'^--8<-- "([^":]+)(?::([\w-]+))?"$', re.M)


def _included(rel: str, section: str | None) -> str:
  """A repository file's text, or the part between its `<!-- --8<-- [start:NAME] -->` and
  `<!-- --8<-- [end:NAME] -->` lines (a heading demoted one level: the page has its own)."""
  text = (REPO / rel).read_text()
  if section is not None:
    start, end = f"<!-- --8<-- [start:{section}] -->", f"<!-- --8<-- [end:{section}] -->"
    if start not in text or end not in text:
      raise ValueError(f"{rel} has no section {section!r} (its {start} and {end} lines)")
    text = text.split(start, 1)[1].split(end, 1)[0]
  return text


def _rewrite(markdown: str, base: str, here: str) -> str:
  """`markdown`'s links, written relative to the repository folder `base`, made relative
  to the site folder `here`."""

  def replace(match: re.Match) -> str:
    path, anchor = _split(match.group(2))
    if not path or _external(path):
      return match.group(0)
    target = _site_path(posixpath.normpath(posixpath.join(base, path)))
    if target is None:
      return match.group(0)  # broken: the strict build names it
    return f"{match.group(1)}{posixpath.relpath(target, here or '.')}{anchor}{match.group(3)}"

  return LINK.sub(replace, markdown)


def on_page_markdown(markdown: str, page, config, files) -> str:
  """Maps the page's repository-relative links to the site's paths, and puts in the text of
  each `--8<-- "FILE"` or `--8<-- "FILE:SECTION"` line (a repository path), its links
  mapped from FILE's folder."""
  src = page.file.src_uri
  here = posixpath.dirname(src)
  markdown = _rewrite(markdown, posixpath.dirname(_repo_path(src)), here)

  def include(match: re.Match) -> str:
    rel, section = match.group(1), match.group(2)
    return _rewrite(_included(rel, section), posixpath.dirname(rel), here)

  return INCLUDE.sub(include, markdown)
