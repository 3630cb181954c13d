"""The gallery (docs/gallery/*.ipynb): each notebook is stored without outputs, cites only
files of the repository, and executes from top to bottom without an error and with at
least one figure (nbclient, the ``docs`` extra; in CI a missing extra fails instead of
skipping, tests/extras.py). The notebooks' sizes are chosen to run in well under a minute
each on two cores; the documentation build executes them too (docs/index.md)."""

import json
from pathlib import Path

import pytest

from extras import need
from test_house import broken_references

REPO = Path(__file__).resolve().parents[1]
GALLERY = REPO / "docs" / "gallery"
NOTEBOOKS = sorted(GALLERY.glob("*.ipynb"))

#: what the gallery must show (its index, docs/gallery/index.md, lists the same)
TOPICS = {"case2_step_by_step", "own_agent_class", "scale_free_study", "tuning_region",
          "moving_delays", "large_network"}


def test_the_gallery_has_its_notebooks():
    assert {p.stem for p in NOTEBOOKS} >= TOPICS
    index = (GALLERY / "index.md").read_text()
    assert all(f"({p.name})" in index for p in NOTEBOOKS)


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebooks_are_stored_without_outputs(path):
    nb = json.loads(path.read_text())
    code = [c for c in nb["cells"] if c["cell_type"] == "code"]
    assert code, "a notebook without code"
    assert [c["execution_count"] for c in code] == [None] * len(code)
    assert [c["outputs"] for c in code] == [[]] * len(code)
    assert nb["metadata"]["kernelspec"]["name"] == "python3"


def test_notebooks_cite_only_files_of_the_repository():
    assert broken_references(NOTEBOOKS) == []


def _figures(cell) -> int:
    return sum("image/png" in o.get("data", {}) for o in cell.get("outputs", []))


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_executes_with_a_figure(path, tmp_path):
    nbformat = need("nbformat")
    nbclient = need("nbclient")
    need("ipykernel")
    manager = need("jupyter_client.manager")
    nb = nbformat.read(path, as_version=4)
    # the kernel talks over local sockets in this test's folder (over TCP it warns that
    # its traffic is unencrypted); the working folder is a scratch one too: a notebook
    # must not depend on it or write into the repository
    km = manager.KernelManager(kernel_name="python3", transport="ipc",
                               ip=str(tmp_path / "kernel"))
    client = nbclient.NotebookClient(nb, km=km, timeout=600,
                                     resources={"metadata": {"path": str(tmp_path)}})
    try:
        client.execute()
    finally:
        # a kernel manager given to nbclient is the caller's to shut down
        if km.has_kernel:
            km.shutdown_kernel(now=True)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert sum(_figures(c) for c in code) >= 1, f"{path.name} drew no figure"
    # every cell that shows a figure shows it (a backend switched to Agg shows nothing)
    showing = [c for c in code if "plt.show()" in c.source or "display(" in c.source]
    assert [c.source.splitlines()[0] for c in showing if _figures(c) == 0] == []
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs
              if o.output_type == "error"
              or (o.output_type == "stream" and "Traceback" in o.get("text", ""))]
    assert errors == []
