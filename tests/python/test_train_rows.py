"""Row classes used for scoring and training: settled stance and rows at a joint stop."""

from __future__ import annotations

import numpy as np
import pytest
from grf_train.commands.evaluate import (
    STOP_AFTER_MS,
    STOP_BEFORE_MS,
    away_from_stops,
    settled_stance,
)

pytest.importorskip("grf_rs")


def test_rows_at_the_knee_stop_are_left_out_with_their_margins() -> None:
    n = 1000
    cols = {"q1": np.full(n, 1.0), "q2": np.full(n, -2.0)}
    cols["q2"][500:510] = -2.79  # the authors' knee stop is at -160 deg = -2.7925 rad
    away = away_from_stops(cols, "authors")
    out = np.flatnonzero(~away)
    assert out[0] == 500 - STOP_BEFORE_MS
    assert out[-1] == 509 + STOP_AFTER_MS
    assert len(out) == 10 + STOP_BEFORE_MS + STOP_AFTER_MS
    # A knee bent as far, but on a robot file without that stop, is not at a stop.
    cols["q2"][500:510] = -2.5
    assert away_from_stops(cols, "authors").all()


def test_settled_stance_waits_after_landing() -> None:
    contact = np.ones(400)
    contact[100:150] = 0
    s = settled_stance(contact, after_ms=100)
    assert not s[100:250].any() and s[250:].all() and s[:100].all()
