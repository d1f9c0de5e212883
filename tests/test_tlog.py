"""The .tlog writer: records readable by pymavlink, frames cut correctly from split and mixed link bytes."""
import os

from pymavlink import mavutil

from l1quad.mavlink.mav import MAV, Endpoint
from l1quad.mavlink.tlog import TlogWriter


def test_frames_split_across_writes_are_logged_once_each(tmp_path):
    ep = Endpoint(1, 1)
    frames = [ep.pack(MAV.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3)) for _ in range(3)]
    frames.append(ep.pack(MAV.MAVLink_hil_actuator_controls_message(5, [0.5] * 16, 129, 1)))
    stream = b"\x00garbage" + b"".join(frames)
    path = tmp_path / "a.tlog"
    with TlogWriter(str(path)) as w:
        for i in range(0, len(stream), 7):  # TCP-like chunks that split frames
            w.write(stream[i:i + 7])
    assert w.frames == 4
    assert os.path.getsize(path) == 4 * 8 + sum(len(f) for f in frames)
    log = mavutil.mavlink_connection(str(path))
    types = []
    while (m := log.recv_match()) is not None:
        types.append(m.get_type())
    assert types == ["HEARTBEAT"] * 3 + ["HIL_ACTUATOR_CONTROLS"]
