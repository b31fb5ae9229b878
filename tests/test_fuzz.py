"""Bounded fuzzing of everything that reads outside input: wire decoders, the live nodes'
message intake, the config loader. Whatever the bytes, the answer is a clean ValueError
(or a skip), never another exception."""

import string

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rig.bus import wire
from rig import wire_pb2 as pb
from rig.config import ConfigError, load_config
from rig.diagnostics.live import LiveAnalyzer

FUZZ = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
SCHEMAS = sorted(wire.BY_SCHEMA)


@FUZZ
@given(st.sampled_from(SCHEMAS), st.binary(max_size=2048))
def test_decoders_refuse_garbage_with_a_value_error(schema, data):
    cls = wire.BY_SCHEMA[schema]
    try:
        msg = wire.decode(cls, data)
    except ValueError as e:
        assert "\n" not in str(e) and f"not a {schema}" in str(e), e
        return
    # bytes protobuf takes (unknown fields are skipped): a message of that class, the same
    # when written again and read back, with its stamp in its own fields
    assert type(msg) is cls
    assert wire.decode(cls, msg.SerializeToString()) == msg
    t_field, seq_field = wire.STAMP_FIELDS[cls]
    assert wire.stamp(msg) == (getattr(msg, t_field), getattr(msg, seq_field))


@FUZZ
@given(st.sampled_from(SCHEMAS), st.integers(-2**63, 2**63 - 1), st.integers(0, 2**64 - 1))
def test_decoders_take_every_well_formed_message_back_as_it_was(schema, t_ns, seq):
    cls = wire.BY_SCHEMA[schema]
    t_field, seq_field = wire.STAMP_FIELDS[cls]
    m = cls(**{t_field: t_ns, seq_field: seq})
    got = wire.decode(cls, m.SerializeToString())
    assert got == m and wire.stamp(got) == (t_ns, seq)


CAL = wire.calibration_message({"unit": "m/s", "sensitivity_v_per_unit": 20.0, "volts_per_count": 1e-6})


def _valid_block(seq: int) -> bytes:
    """Block ``seq`` of frame3_v, 1024 samples at 25.6 kHz, counts that differ per block."""
    return wire.sample_block("frame3_v", CAL, 10**18 + seq * 40_000_000, 25600.0, seq,
                             np.arange(1024, dtype=np.int32) * (seq + 1) - 512)


def _came_through(a: LiveAnalyzer, block: bytes) -> None:
    """The analyzer took ``block``: nothing skipped, its values the newest its channel holds."""
    skipped = a.skipped
    a.feed("rig/v/sensor/frame3_v", "rig.v1.SampleBlock", block)
    assert a.skipped == skipped
    held = a.ch["frame3_v"]
    assert held.fs == 25600.0 and held.n_held >= 1024
    np.testing.assert_array_equal(held.buf[-1], wire.block_values(pb.SampleBlock.FromString(block)))


@FUZZ
@given(st.lists(st.tuples(st.sampled_from(["rig/v/sensor/frame3_v", "rig/v/speed", "rig/v/keyphasor",
                                           "rig/v/status", "other/key"]),
                          st.sampled_from(SCHEMAS + [None, "foo.Bar"]),
                          st.binary(max_size=512)), max_size=30))
def test_live_diagnostics_survive_any_payload(msgs):
    a = LiveAnalyzer(rig_id="v")
    for i in range(3):                                # some good data around the junk
        _came_through(a, _valid_block(i))
    assert a.ch["frame3_v"].n_held == 3 * 1024
    for m in msgs:
        a.feed(*m)                                    # must not raise
    _came_through(a, _valid_block(3))                 # and the junk leaves it taking good data


def test_live_diagnostics_report_a_clean_window_with_its_speed():
    """The positive case beside the fuzzing: a speed and 1 s of good blocks give a report."""
    a = LiveAnalyzer(rig_id="v")
    a.feed("rig/v/speed", "rig.v1.Speed", pb.Speed(t_ns=10**18, rpm=3000.0).SerializeToString())
    a.feed("rig/v/speed", "rig.v1.Speed", pb.Speed(t_ns=10**18 + 2 * 10**9, rpm=3000.0).SerializeToString())
    reports = [r for i in range(26) for r in a.feed("rig/v/sensor/frame3_v", "rig.v1.SampleBlock", _valid_block(i))]
    assert a.skipped == 0 and len(reports) == 1
    assert reports[0].channel == "frame3_v" and reports[0].rpm == pytest.approx(3000.0)


@FUZZ
@given(st.text(alphabet=string.printable, max_size=60))
def test_config_set_refuses_nonsense_in_one_line(text):
    for item in (text, f"bearing3.clearance={text}", f"{text}=1"):
        try:
            load_config(sets=[item])
        except ConfigError as e:
            assert "\n" not in str(e)


@FUZZ
@given(st.binary(max_size=400))
def test_config_file_refuses_nonsense_in_one_line(tmp_path_factory, data):
    p = tmp_path_factory.mktemp("cfg") / "c.toml"
    p.write_bytes(data)
    try:
        load_config(p)
    except ConfigError as e:
        assert "\n" not in str(e)


def test_a_block_with_absurd_calibration_is_skipped():
    a = LiveAnalyzer(rig_id="v")
    m = pb.SampleBlock(channel="x", sample_rate_hz=25600.0)   # sensitivity 0: no engineering units
    m.counts.extend(range(10))
    assert a.feed("rig/v/sensor/x", "rig.v1.SampleBlock", m.SerializeToString()) == []
    assert a.skipped == 1


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.floats(allow_nan=True, allow_infinity=True, width=64),
                          st.integers(-2**63, 2**63 - 1),
                          st.lists(st.integers(-2**31, 2**31 - 1), max_size=300),
                          st.floats(allow_nan=True, allow_infinity=True),
                          st.integers(0, 2**64 - 1)), min_size=1, max_size=8))
def test_live_diagnostics_survive_well_formed_but_absurd_blocks(blocks):
    a = LiveAnalyzer(rig_id="v")
    a.feed("rig/v/speed", "rig.v1.Speed", pb.Speed(t_ns=0, rpm=3000.0).SerializeToString())
    for fs, t0, counts, sens, seq in blocks:
        m = pb.SampleBlock(channel="frame3_v", sample_rate_hz=fs, t0_ns=t0, sequence=seq)
        m.counts.extend(counts)
        m.calibration.sensitivity_v_per_unit = sens
        m.calibration.volts_per_count = 1e-6
        a.feed("rig/v/sensor/frame3_v", "rig.v1.SampleBlock", m.SerializeToString())
