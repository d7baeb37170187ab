"""MuJoCo's warnings go to logging, not to MUJOCO_LOG.TXT in the current folder."""

import logging

import mujoco
import numpy as np

from torch_nnosc.sim.plant import Plant

_ONE_JOINT = '<mujoco><worldbody><body><joint/><geom size="0.1"/></body></worldbody></mujoco>'


class _Records(logging.Handler):
    def __init__(self):
        super().__init__(logging.DEBUG)
        self.messages: list[str] = []

    def emit(self, record):
        self.messages.append(record.getMessage())


def test_a_diverging_simulation_logs_instead_of_writing_mujoco_log_txt(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    logger = logging.getLogger("torch_nnosc.mujoco")
    records, level = _Records(), logger.level
    logger.addHandler(records)
    logger.setLevel(logging.DEBUG)
    try:
        Plant(1, "puma560")  # the plant installs the routing
        model = mujoco.MjModel.from_xml_string(_ONE_JOINT)
        data = mujoco.MjData(model)
        data.qfrc_applied[:] = np.nan  # MuJoCo warns: "Nan, Inf or huge value in QACC"
        mujoco.mj_step(model, data)
    finally:
        logger.removeHandler(records)
        logger.setLevel(level)
    assert data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number == 1
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()
    assert any("QACC" in m for m in records.messages), records.messages


def test_a_users_own_warning_callback_is_left_in_place(monkeypatch):
    from torch_nnosc.model import mujoco_log

    seen = []
    previous = mujoco.get_mju_user_warning()
    monkeypatch.setitem(mujoco_log._state, "installed", False)
    try:
        mujoco.set_mju_user_warning(seen.append)
        assert mujoco_log.route_mujoco_warnings() is False
        model = mujoco.MjModel.from_xml_string(_ONE_JOINT)
        data = mujoco.MjData(model)
        data.qfrc_applied[:] = np.nan
        mujoco.mj_step(model, data)
        assert len(seen) == 1 and "QACC" in seen[0]
    finally:
        mujoco.set_mju_user_warning(previous)
