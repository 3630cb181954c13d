"""CITATION.cff: valid Citation File Format 1.2.0, the software at the package's version,
the paper in its references.

The schema is the Citation File Format's own
(tests/data/citation-file-format-1.2.0.schema.json, from the citation-file-format project,
CC-BY-4.0); with jsonschema (the ``docs`` extra) the file is validated against all of it,
and its required keys are checked in any case, without the extra too."""

import json
import tomllib
from pathlib import Path

from extras import need

REPO = Path(__file__).resolve().parents[1]
SCHEMA = REPO / "tests" / "data" / "citation-file-format-1.2.0.schema.json"


def _load(path: Path) -> dict:
    yaml = need("yaml", "test")             # PyYAML: a dependency of distributed
    return yaml.safe_load(path.read_text(encoding="utf-8"))


def missing_keys(cff: dict, schema: dict) -> list[str]:
    """The schema's required keys that ``cff`` lacks, at the top level, in every author
    entry (a person needs family-names or a name) and in every reference."""
    out = [k for k in schema["required"] if k not in cff]
    ref_required = schema["definitions"]["reference"]["required"]
    for i, ref in enumerate(cff.get("references", [])):
        out += [f"references[{i}].{k}" for k in ref_required if k not in ref]
    entries = [("authors", a) for a in cff.get("authors", [])]
    entries += [(f"references[{i}].authors", a)
                for i, r in enumerate(cff.get("references", [])) for a in r.get("authors", [])]
    out += [f"{where}: an author without family-names or name" for where, a in entries
            if not ("family-names" in a or "name" in a)]
    return out


def test_citation_has_the_required_keys_and_the_package_version():
    schema = json.loads(SCHEMA.read_text())
    cff = _load(REPO / "CITATION.cff")
    assert missing_keys(cff, schema) == []
    assert cff["cff-version"] == "1.2.0"
    version = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["version"]
    assert str(cff["version"]) == version
    from jaxsync.version import __version__
    assert str(cff["version"]) == __version__
    paper = cff["references"][0]
    assert [a["family-names"] for a in paper["authors"]] == [
        "Nojavanzadeh", "Liu", "Saberi", "Stoorvogel"]


def test_the_required_key_check_sees_a_gap():
    schema = json.loads(SCHEMA.read_text())
    cff = {"cff-version": "1.2.0", "title": "x", "authors": [{"given-names": "A"}],
           "references": [{"type": "article", "authors": [{"name": "B"}]}]}
    assert sorted(missing_keys(cff, schema)) == sorted([
        "message", "references[0].title", "authors: an author without family-names or name"])


def test_citation_validates_against_the_schema():
    jsonschema = need("jsonschema")
    schema = json.loads(SCHEMA.read_text())
    validator = jsonschema.Draft7Validator(
        schema, format_checker=jsonschema.Draft7Validator.FORMAT_CHECKER)
    cff = _load(REPO / "CITATION.cff")
    assert [f"{list(e.path)}: {e.message}" for e in validator.iter_errors(cff)] == []
    bad = dict(cff, references=[dict(cff["references"][0], repository="arXiv")])
    assert any("repository" in list(e.path) for e in validator.iter_errors(bad))

