"""MkDocs hooks of the documentation site (mkdocs.yml names this file).

Two things the Markdown of docs/ cannot do by itself:

* **Links that leave docs/ but stay in the repository** (``../BENCHMARKS.md``,
  ``../jaxsync/scenarios/paper_case2.toml``) are right on a checkout and on a code host,
  and would be dead links in the site. Every such target is copied into the site under
  ``repo/`` (a Markdown document becomes a page, its own links rewritten the same way; any
  other file is copied as it is) and the link is pointed there. A target that does not
  exist, or that lies outside the repository, is an error, so the strict build fails on
  it.
* **The notebooks' kernels** talk to the build over local sockets in a temporary folder
  (a Jupyter configuration file there, found through ``JUPYTER_CONFIG_PATH``), not over
  TCP, where ipykernel warns that its traffic is unencrypted.
* **The command line's help**: docs/reference/commands.md holds the marker
  ``<!-- jaxsync-help -->``, replaced by the ``--help`` of ``jaxsync`` and each of its
  commands, taken from the parser the command runs with (jaxsync/cli.py), so that the page
  cannot fall behind the code.
"""

from __future__ import annotations

import atexit
import json
import logging
import os
import posixpath
import re
import shutil
import tempfile
from pathlib import Path

from mkdocs.structure.files import File, Files

log = logging.getLogger("mkdocs.hooks.jaxsync")

REPO = Path(__file__).resolve().parents[2]
DOCS = "docs"
MIRROR = "repo"
#: a Markdown link or image target: ``[text](target)`` / ``![alt](target "title")``
LINK = re.compile(r"(!?\[[^\]\n]*\]\()([^)\s]+)((?:\s+\"[^\"]*\")?\))")
#: fenced code blocks, whose text is never a link
FENCE = re.compile(r"^(```|~~~).*?^\1", re.S | re.M)
HELP_MARKER = "<!-- jaxsync-help -->"

#: site path (src_uri) of each mirrored file -> its path in the repository
_mirrored: dict[str, str] = {}


def _external(target: str) -> bool:
    return (target.startswith(("#", "/", "mailto:"))
            or re.match(r"^[a-z][a-z0-9+.-]*:", target) is not None)


def _split(target: str) -> tuple[str, str]:
    path, sep, anchor = target.partition("#")
    return path, sep + anchor


def _repo_path(src_uri: str) -> str:
    """Where the Markdown of a site file lives in the repository."""
    return _mirrored.get(src_uri, posixpath.join(DOCS, src_uri))


def _targets(text: str, repo_file: str) -> list[tuple[str, str]]:
    """(link target as written, repository path it resolves to) of every relative link of
    a Markdown text that lives at ``repo_file``."""
    out = []
    for m in LINK.finditer(FENCE.sub("", text)):
        path, _ = _split(m.group(2))
        if not path or _external(path):
            continue
        out.append((m.group(2), posixpath.normpath(
            posixpath.join(posixpath.dirname(repo_file), path))))
    return out


def _mirror(repo_path: str, config, files: Files, queue: list[str]) -> None:
    src_uri = posixpath.join(MIRROR, repo_path)
    if src_uri in _mirrored:
        return
    _mirrored[src_uri] = repo_path
    files.append(File.generated(config, src_uri, abs_src_path=str(REPO / repo_path)))
    if repo_path.endswith(".md"):
        queue.append(repo_path)


def on_config(config):
    """Point the notebooks' kernels at IPC sockets in a folder of this build's own."""
    folder = Path(tempfile.mkdtemp(prefix="jaxsync-docs-"))
    atexit.register(shutil.rmtree, folder, ignore_errors=True)
    (folder / "jupyter_nbconvert_config.json").write_text(json.dumps(
        {"KernelManager": {"transport": "ipc", "ip": str(folder / "kernel")}}))
    paths = [str(folder)] + [p for p in os.environ.get("JUPYTER_CONFIG_PATH", "").split(
        os.pathsep) if p]
    os.environ["JUPYTER_CONFIG_PATH"] = os.pathsep.join(paths)
    return config


def on_files(files: Files, config) -> Files:
    """Copy into the site every repository file that a page links to outside docs/, and
    the files their own links name (transitively)."""
    _mirrored.clear()
    queue = [posixpath.join(DOCS, f.src_uri) for f in files if f.src_uri.endswith(".md")]
    # the nav names the repository's result documents as pages of their own
    queue += ["BENCHMARKS.md", "studies/README.md", "studies/tune/README.md"]
    seen: set[str] = set()
    while queue:
        repo_file = queue.pop()
        if repo_file in seen:
            continue
        seen.add(repo_file)
        if not repo_file.startswith(DOCS + "/"):
            _mirror(repo_file, config, files, queue)
        text = (REPO / repo_file).read_text(encoding="utf-8")
        for written, target in _targets(text, repo_file):
            if target.startswith(DOCS + "/") or target == DOCS:
                continue
            if target.startswith("..") or not (REPO / target).is_file():
                # the strict build fails on this warning
                log.warning("%s: link %r names %s, which is not a file of the repository",
                            repo_file, written, target)
                continue
            _mirror(target, config, files, queue)
    return files


def _site_target(target: str, page_uri: str) -> str | None:
    """The link to write in the page at ``page_uri`` for a repository path (None: leave
    the link as it is)."""
    if target.startswith(DOCS + "/"):
        site = target[len(DOCS) + 1:]
    else:
        site = posixpath.join(MIRROR, target)
        if site not in _mirrored:
            return None
    return posixpath.relpath(site, posixpath.dirname(page_uri) or ".")


def on_page_markdown(markdown: str, page, config, files: Files) -> str:
    src_uri = page.file.src_uri
    repo_file = _repo_path(src_uri)
    fences = [(m.start(), m.end()) for m in FENCE.finditer(markdown)]

    def rewrite(m: re.Match) -> str:
        if any(a <= m.start() < b for a, b in fences):
            return m.group(0)
        path, anchor = _split(m.group(2))
        if not path or _external(path):
            return m.group(0)
        target = posixpath.normpath(posixpath.join(posixpath.dirname(repo_file), path))
        site = _site_target(target, src_uri)
        if site is None or (site == path and src_uri not in _mirrored):
            return m.group(0)
        return m.group(1) + site + anchor + m.group(3)

    markdown = LINK.sub(rewrite, markdown)
    if HELP_MARKER in markdown:
        markdown = markdown.replace(HELP_MARKER, _cli_help())
    return markdown


HREF = re.compile(r'href="([^"#:]+\.(?:md|ipynb))(#[^"]*)?"')


def on_page_content(html: str, page, config, files: Files) -> str:
    """A notebook's Markdown cells are rendered by mkdocs-jupyter, not by MkDocs, so their
    links to other pages (``../math.md``, right in Jupyter and on a code host) are pointed
    at the pages' addresses here; one that names no page is an error."""
    if not page.file.src_uri.endswith(".ipynb"):
        return html
    here = posixpath.dirname(page.file.src_uri)

    def rewrite(m: re.Match) -> str:
        src = posixpath.normpath(posixpath.join(here, m.group(1)))
        target = files.get_file_from_path(src)
        if target is None:
            log.warning("%s: link %r names no page of the site", page.file.src_uri,
                        m.group(1))
            return m.group(0)
        url = target.url_relative_to(page.file)
        return f'href="{url}{m.group(2) or ""}"'

    return HREF.sub(rewrite, html)


def _cli_help() -> str:
    """``jaxsync --help`` and each command's ``--help``, as fenced text blocks."""
    from jaxsync.cli import build_parser

    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = "90"          # argparse wraps to the terminal's width
    try:
        parser = build_parser()
        blocks = [("jaxsync", parser.format_help())]
        subs = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
        blocks += [(f"jaxsync {name}", sub.format_help())
                   for name, sub in subs.choices.items()]
    finally:
        if old is None:
            del os.environ["COLUMNS"]
        else:
            os.environ["COLUMNS"] = old
    return "\n".join(f"### `{title}`\n\n```text\n{text.rstrip()}\n```\n"
                     for title, text in blocks)
