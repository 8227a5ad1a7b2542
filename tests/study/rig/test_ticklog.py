"""The loop's columnar log (issue 22: no per-tick containers): the sinks receive exactly what a row dict per
tick gave them: the same columns, values and order, the same parquet parts, the same live signals."""

import math

import numpy as np
import pandas as pd

import softsmc
from softsmc.runtime import DiscreteController
from study.experiment.rig.logs import PartLogger, read_log
from study.experiment.rig.loop import run_loop
from study.experiment.rig.record import LIVE_COLUMNS, LIVE_SIGNALS
from study.experiment.rig.sensors import LinearCalibration
from study.experiment.rig.ticklog import COLUMNS, TickLog
from study.experiment.rig.twin import SimRig
from study.experiment.rig.valves import make_policy


class Rows:
    def __init__(self):
        self.rows = []

    def append(self, r):
        self.rows.append(r)


class Blocks:
    def __init__(self):
        self.blocks = []

    def append_columns(self, b):
        self.blocks.append({k: list(v) for k, v in b.items()})


def test_blocks_and_rows_carry_the_same_ticks():
    rows, blocks = Rows(), Blocks()
    log = TickLog((rows, blocks), chunk=4)
    for k in range(10):
        log.put(tuple(k * 100 + j for j in range(len(COLUMNS))))
    assert [len(b["tick"]) for b in blocks.blocks] == [4, 4]  # full blocks only, until the flush
    assert len(rows.rows) == 10  # a row sink gets each tick at once
    log.flush()
    assert [len(b["tick"]) for b in blocks.blocks] == [4, 4, 2] and log.rows == 10
    merged = {c: sum((b[c] for b in blocks.blocks), []) for c in COLUMNS}
    assert merged == {c: [r[c] for r in rows.rows] for c in COLUMNS}
    assert list(rows.rows[3]) == list(COLUMNS) and rows.rows[3]["t"] == 301


def test_part_logger_writes_the_same_parts_from_blocks(tmp_path):
    data = {"tick": list(range(23)), "t": [0.005 * i for i in range(23)], "inflate": [i % 2 for i in range(23)]}
    by_row, by_block = PartLogger(tmp_path / "a", 10), PartLogger(tmp_path / "b", 10)
    for i in range(23):
        by_row.append({k: v[i] for k, v in data.items()})
    for a, b in ((0, 7), (7, 19), (19, 23)):  # blocks straddling the part boundaries
        by_block.append_columns({k: v[a:b] for k, v in data.items()})
    by_row.close()
    by_block.close()
    parts = sorted(p.name for p in (tmp_path / "a").iterdir())
    assert parts == sorted(p.name for p in (tmp_path / "b").iterdir()) and len(parts) == 3
    for name in parts:
        pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "a" / name), pd.read_parquet(tmp_path / "b" / name))


def test_live_signals_of_a_block_are_those_of_its_rows():
    rng = np.random.default_rng(3)
    block = {c: rng.normal(size=50) for c in LIVE_COLUMNS}
    for name, (f, _, _) in LIVE_SIGNALS.items():
        whole = f(block)
        each = [float(f({c: float(block[c][i]) for c in LIVE_COLUMNS})) for i in range(50)]
        assert whole.tolist() == each, name  # bit for bit
    x = float(block["angle"][0])
    assert LIVE_SIGNALS["angle"][0]({"angle": x}) == math.degrees(x)


def test_a_run_logs_the_same_data_to_block_and_row_sinks(twin_cfg, exp_cfg, tmp_path):
    gs = softsmc.load_gain_set("experiment")
    ctl = DiscreteController("proposed", gs["proposed"], gs.plant, trajectory=softsmc.get_trajectory("experiment"),
                             limits=softsmc.Limits(p_min=0.0, p_max=exp_cfg.p_max))
    rig = SimRig(twin_cfg, LinearCalibration(exp_cfg.cal_v0, exp_cfg.cal_slope), seed=0)
    rows, logger = Rows(), PartLogger(tmp_path / "log", 70, {"scheme": "proposed"})
    summ = run_loop(rig, ctl, make_policy(exp_cfg), exp_cfg, scheme="proposed", duration=0.63, realtime=False,
                    sinks=(rows, logger))
    logger.close()
    assert summ.stop_reason == "completed" and summ.ticks == 126 == len(rows.rows)
    df = read_log(tmp_path / "log")
    assert list(df.columns) == list(COLUMNS) and len(df) == 126
    assert len(list((tmp_path / "log").glob("part-*.parquet"))) == 2  # 70 + 56 rows, as row by row
    ref = pd.DataFrame(rows.rows)
    pd.testing.assert_frame_equal(df, ref, check_dtype=False)
    assert df["inflate"].dtype == np.int64 and df["qh1"].dtype == np.float64
