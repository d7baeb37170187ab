"""The paper's figures are written for a short run (PNG files that open as images)."""

import matplotlib.image as mpimg
import pytest

from torch_nnosc.workflow.config import load_config
from torch_nnosc.workflow.experiment import Experiment
from torch_nnosc.workflow.plots import save_run_figures


@pytest.mark.slow
def test_figures_of_a_short_run(tmp_path):
    cfg = load_config("nn_observer", ["controller.compile=false", "warmup.seconds=0.2", "logging.tensorboard=false"])
    record = Experiment(cfg).run()
    paths = save_run_figures(record, tmp_path, "test run")
    names = sorted(p.name for p in paths)
    assert names == [
        "fig4_path_xy.png",
        "fig5_position_error.png",
        "fig6_orientation_error.png",
        "fig7_8_weight_norms.png",
    ]
    for p in paths:
        image = mpimg.imread(p)
        assert image.ndim == 3 and image.shape[0] > 100 and image.shape[1] > 100
    assert sorted(p.name for p in tmp_path.iterdir()) == names  # no temporary files left
