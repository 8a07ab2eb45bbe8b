"""grf_train.plots: the error-per-block panel's numbers and the zoom that long series get."""

from __future__ import annotations

from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
from grf_train.plots import ZOOM_AFTER_S, block_errors, estimate_vs_measured


def test_block_errors_give_each_blocks_bias_and_rms_and_skip_empty_blocks() -> None:
    t = np.arange(40) / 10.0  # 4 s at 10 Hz
    measured = np.zeros(40)
    est = np.where(t < 2.0, 1.0, -3.0)
    est[(t >= 1.0) & (t < 2.0)] = np.nan  # no finite row in the second block
    centre, bias, rms = block_errors(t, measured, est, block_s=1.0)
    np.testing.assert_allclose(centre, [0.5, 2.5, 3.5])
    np.testing.assert_allclose(bias, [1.0, -3.0, -3.0])
    np.testing.assert_allclose(rms, [1.0, 3.0, 3.0])
    assert all(len(a) == 0 for a in block_errors(t[:0], measured[:0], est[:0], 1.0))
    # A drift shows as a bias that grows block by block.
    _, bias, _ = block_errors(t, measured, 0.5 * t, block_s=1.0)
    assert np.all(np.diff(bias) > 0)


def test_a_long_series_gets_a_zoom_panel(tmp_path: Path) -> None:
    def height(seconds: float) -> int:
        t = np.arange(int(seconds * 100)) / 100.0
        g = 40 + 5 * np.sin(t)
        path = estimate_vs_measured(tmp_path / f"{seconds}.png", t, g,
                                    {"stage 1": g + 1.0, "bridge": g + 0.1 * np.sin(3 * t)}, "x")
        return mpimg.imread(path).shape[0]

    short, long = height(ZOOM_AFTER_S / 2), height(2 * ZOOM_AFTER_S)
    assert long > 1.3 * short
