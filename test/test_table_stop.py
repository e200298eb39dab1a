"""A stop (SIGINT/SIGTERM arrive as KeyboardInterrupt) while the per-tick table is being opened
or closed leaves neither a partial ``.part`` file nor a final one: replay promises the table
whole or not at all. test_signals.py stops a real replay process; these place the stop exactly
in the two windows it hit only now and then (the writer thread starting, the last blocks being
written), so the rule is checked on every run."""
from __future__ import annotations

import numpy as np
import pytest

from singularity_monitor.core.margins import MarginModel


@pytest.fixture
def model(pr2_chain):
    return MarginModel(pr2_chain)


def _block(model, n=50):
    q = np.tile(np.array([0.3, 0.2, 0.5, -1.2, 0.4, -0.8, 0.1]), (n, 1))
    res = model.evaluate_batch(q)
    stamp = np.arange(n, dtype=np.int64) * 1_000_000
    return stamp, stamp, np.arange(n) * 1e-3, res


def _interrupt(*_args, **_kwargs):
    raise KeyboardInterrupt


@pytest.mark.parametrize("name", ["margins.parquet", "margins.csv"])
def test_stop_while_closing_leaves_no_file(model, tmp_path, monkeypatch, name):
    from singularity_monitor.data import background
    from singularity_monitor.offline.outputs import TableSink

    sink = TableSink(tmp_path / name, model, {})
    sink.write_ticks(*_block(model))
    real_finish = background.BackgroundWriter.finish
    calls = []

    def finish_interrupted(self):  # the stop lands while the thread writes the last blocks
        calls.append(1)
        if len(calls) == 1:
            raise KeyboardInterrupt
        real_finish(self)

    monkeypatch.setattr(background.BackgroundWriter, "finish", finish_interrupted)
    with pytest.raises(KeyboardInterrupt):
        sink.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_stop_while_opening_leaves_no_file(model, tmp_path, monkeypatch):
    from singularity_monitor.data import parquet
    from singularity_monitor.offline.outputs import TableSink

    monkeypatch.setattr(parquet, "BackgroundWriter", _interrupt)  # after the file is created
    with pytest.raises(KeyboardInterrupt):
        TableSink(tmp_path / "margins.parquet", model, {})
    assert sorted(p.name for p in tmp_path.iterdir()) == []
