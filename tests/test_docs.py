"""The documentation: the site builds strictly (``mkdocs build --strict``: a warning, a dead
link or anchor, an unresolved API object fails it), with the notebooks rendered unexecuted
(tests/test_gallery.py executes them); a broken link does fail such a build; and the README
keeps the shape a newcomer needs (at most 150 lines, the two set-up commands first, the
test command installing the docs extra as .ci/run does, a tour that writes only into
scratch folders and pastes as written)."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from extras import need

REPO = Path(__file__).resolve().parents[1]
README = (REPO / "README.md").read_text()

MAIN = ("python3 -m venv .venv && .venv/bin/pip install -e . && "
        ".venv/bin/jaxsync reproduce --out out")
TESTS = ("python3 -m venv .venv && .venv/bin/pip install -e '.[test,docs]' && "
         ".venv/bin/python -m pytest -q -n auto")


def _build(config: Path, site: Path, cwd: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, JAXSYNC_DOCS_EXECUTE="false")
    return subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-f",
                           str(config), "-d", str(site)], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=600)


@pytest.mark.slow
def test_the_site_builds_strictly(tmp_path):
    need("mkdocs")
    need("mkdocstrings")
    need("mkdocs_jupyter")
    site = tmp_path / "site"
    r = _build(REPO / "mkdocs.yml", site, REPO)
    log = r.stdout + r.stderr
    assert r.returncode == 0, log[-4000:]
    assert [ln for ln in log.splitlines() if "WARNING" in ln or "ERROR" in ln] == []
    # what the build is for: the pages, the notebooks, the API from the docstrings, the
    # command line's help from its parser, the repository's result documents
    for page in ("index.html", "getting-started.html", "math.html", "formats.html",
                 "citing.html", "reference/commands.html", "repo/BENCHMARKS.html",
                 "repo/studies/index.html", "gallery/case2_step_by_step.html"):
        assert (site / page).is_file(), page
    api = (site / "reference" / "api" / "models.html").read_text()
    assert "jaxsync.models.files.load_scenario" in api and ":func:" not in api
    commands = (site / "reference" / "commands.html").read_text()
    for name in ("design", "simulate", "study", "merge", "tune", "reproduce"):
        assert f"usage: jaxsync {name}" in commands
    testing = (site / "testing.html").read_text()
    assert 'href="repo/BENCHMARKS.html' in testing


def test_a_broken_link_fails_a_strict_build(tmp_path):
    """The site's validation settings, on a page with a dead link and a dead anchor."""
    yaml = need("yaml", "test")
    need("mkdocs")
    ours = yaml.load((REPO / "mkdocs.yml").read_text(), Loader=yaml.BaseLoader)
    docs = tmp_path / "docs"
    docs.mkdir()
    (docs / "index.md").write_text("# Home\n\n[a](gone.md), [b](other.md#nowhere)\n")
    (docs / "other.md").write_text("# Other\n")
    config = tmp_path / "mkdocs.yml"
    config.write_text(yaml.safe_dump({"site_name": "t", "strict": True,
                                      "validation": ours["validation"]}))
    r = _build(config, tmp_path / "site", tmp_path)
    assert r.returncode != 0
    assert "gone.md" in r.stderr and "#nowhere" in r.stderr


def test_the_readme_starts_with_the_two_commands_and_stays_short():
    lines = README.splitlines()
    assert len(lines) <= 150
    blocks = re.findall(r"```bash\n(.*?)\n```", README, re.S)
    assert blocks[:2] == [MAIN, TESTS]
    ci = (REPO / ".ci" / "run").read_text()
    assert ".venv/bin/pip install -q -e '.[test,docs]'" in ci
    assert ".venv/bin/python -m pytest -q -n auto" in ci


def _scratch(path: str) -> bool:
    """Whether a folder a command writes is scratch: below /tmp or a folder git ignores
    (the first component of the path named in .gitignore)."""
    ignored = {ln.strip().rstrip("/") for ln in (REPO / ".gitignore").read_text().splitlines()}
    return path.startswith("/tmp/") or path.split("/")[0] in ignored


def test_the_readme_tour_writes_only_scratch_folders_and_pastes():
    commands = [ln.lstrip("$ ").strip() for block in re.findall(r"```\w*\n(.*?)```", README,
                                                                 re.S)
                for ln in block.splitlines() if ln.lstrip("$ ").startswith("jaxsync ")]
    assert len(commands) >= 4
    outs = [m for c in commands for m in re.findall(r"--out (\S+)", c)]
    assert outs and [o for o in outs if not _scratch(o)] == []
    # a bare | outside quotes is a pipe when pasted into a shell
    assert [c for c in commands if "|" in c] == []
    assert "--export csv" in README and "--export parquet" in README
    assert "source .venv/bin/activate" in README


def test_the_scratch_check_sees_a_tracked_folder():
    assert _scratch("runs/case2") and _scratch("out") and _scratch("/tmp/x")
    assert not _scratch("studies/paper") and not _scratch("docs/x")
