"""The research notebooks run end to end in their small mode."""

import os
from pathlib import Path

import nbformat
import pytest
from helpers import DATA
from nbclient import NotebookClient

NOTEBOOKS = sorted((Path(__file__).parent.parent / "notebooks").glob("*.ipynb"))
#: a figure that each notebook writes at its end
LAST_FIGURE = {
    "01_hybrid_oscillator_cpg.ipynb": "fig10_stick_diagram.png",
    "02_fitting_to_gait_data.ipynb": "gait_modulation.png",
    "03_limit_cycles_and_recovery.ipynb": "isochrons.png",
    "04_phase_estimation.ipynb": "time_scaling.png",
    "05_mjx_biped_robustness.ipynb": "search_history.png",
}


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_executes(path, tmp_path, monkeypatch):
    monkeypatch.setenv("CPGJAX_NOTEBOOK_SMALL", "1")
    if DATA.is_dir():  # the notebooks read ../shared/data wherever the package is installed
        monkeypatch.setenv("CPGJAX_DATA", str(DATA))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    nb = nbformat.read(path, as_version=4)
    NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}).execute()
    outputs = [o for cell in nb.cells if cell.cell_type == "code" for o in cell.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    assert len(NOTEBOOKS) >= 2 and os.path.exists(tmp_path / "notebook-figures" / LAST_FIGURE[path.name])
