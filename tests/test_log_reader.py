"""A log back as arrays: time-aligned channels in engineering units, a lost block a NaN gap."""

import numpy as np
import pytest

from replay.reader import load_log
from replay.writer import LogWriter
from rig import wire_pb2 as pb
from rig.bus import wire

FS = 25600.0
START = 1_700_000_000_000_000_000
CAL = {"quantity": "velocity", "unit": "m/s", "sensitivity_v_per_unit": 20.0,
       "volts_per_count": 1e-6, "location": "frame3", "direction": "v"}


def _write(path, n_blocks, skip=(), size=1024, split_bytes=None, cal_fields=CAL):
    cal = wire.calibration_message(cal_fields)
    t = np.arange(n_blocks * size) / FS
    x = 1e-3 * np.sin(2 * np.pi * 337.0 * t)                      # 1 mm/s at 337 Hz
    with LogWriter(path, split_bytes=split_bytes, chunk_bytes=50_000, flush_s=0.0) as w:
        for i in range(n_blocks):
            t0 = START + int(round(i * size / FS * 1e9))
            for ch, sign in (("frame3_v", 1), ("frame3_h", -1)):
                if i in skip and ch == "frame3_v":
                    continue
                counts = np.round(sign * x[i * size:(i + 1) * size] * 20.0 / 1e-6).astype(np.int32)
                w.write_outgoing(wire.Outgoing(f"rig/v/sensor/{ch}", "rig.v1.SampleBlock",
                                               wire.sample_block(ch, cal, t0, FS, i, counts), t0, i))
            sp = pb.Speed(t_ns=t0, rpm=1000.0 + i, sequence=i).SerializeToString()
            w.write_outgoing(wire.Outgoing("rig/v/speed", "rig.v1.Speed", sp, t0, i))
        return list(w.files), x


def test_channels_come_back_aligned_in_engineering_units(tmp_path):
    files, x = _write(tmp_path / "a.mcap", 20)
    log = load_log(files)
    v, h = log.channels["frame3_v"], log.channels["frame3_h"]
    assert v.unit == "m/s" and v.fs_hz == FS and v.t0_s == 0.0
    np.testing.assert_allclose(v.values, x, atol=0.51e-6 / 20.0)
    np.testing.assert_allclose(h.values, -x, atol=0.51e-6 / 20.0)
    assert log.start_ns == START and log.rpm_at(np.array([0.0]))[0] == 1000.0
    raw = load_log(files, engineering=False, channels=["frame3_h"])
    assert set(raw.channels) == {"frame3_h"} and raw.channels["frame3_h"].unit == "counts"


def test_a_lost_block_is_a_nan_gap_not_a_shift(tmp_path):
    files, x = _write(tmp_path / "a.mcap", 20, skip={7})
    v = load_log(files).channels["frame3_v"]
    assert v.missing_blocks == 1 and len(v.values) == len(x)
    assert np.isnan(v.values[7 * 1024:8 * 1024]).all()
    np.testing.assert_allclose(v.values[8 * 1024:], x[8 * 1024:], atol=1e-7)


def test_a_calibration_that_gives_no_finite_value_is_refused_but_a_gap_is_not(tmp_path):
    files, _ = _write(tmp_path / "a.mcap", 4, skip={2}, cal_fields={**CAL, "sensitivity_v_per_unit": 1e-320})
    with pytest.raises(ValueError, match="calibration: channel 'frame3_v'"):
        load_log(files, channels=["frame3_v"])
    assert np.isnan(load_log(files, engineering=False).channels["frame3_v"].values[2048:3072]).all()


def test_split_files_given_together_are_one_log(tmp_path):
    files, x = _write(tmp_path / "a.mcap", 60, split_bytes=60_000)
    assert len(files) > 1
    v = load_log(files).channels["frame3_v"]
    assert v.missing_blocks == 0
    np.testing.assert_allclose(v.values, x, atol=1e-7)


def test_bad_files_and_channels_are_one_line(tmp_path):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"this is not an mcap file at all")
    with pytest.raises(ValueError, match="not an MCAP file"):
        load_log(junk)
    with pytest.raises(ValueError, match="cannot read"):
        load_log(tmp_path / "missing.mcap")
    files, _ = _write(tmp_path / "a.mcap", 2)
    with pytest.raises(ValueError, match="--channels: not in the log: disk9_v"):
        load_log(files, channels=["disk9_v"])
