"""The wire format: messages round-trip, carry their calibration, and need only the schema."""

import subprocess
import sys

import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

from rig.bus import wire
from rig import wire_pb2 as pb

CAL = {"sensor": "eddy_current_probe", "quantity": "displacement", "unit": "m",
       "sensitivity_v_per_unit": -7870.0, "offset_v": -10.0, "volts_per_count": 24.0 / 2**23,
       "input_range_v": 24.0, "location": "disk1", "direction": "v", "angle_deg": 0.0,
       "not_a_field": 1}


def test_sample_block_round_trip_in_engineering_units():
    x_m = 50e-6 * np.sin(np.linspace(0, 20, 1024))
    cal = wire.calibration_message(CAL)
    volts = CAL["offset_v"] + CAL["sensitivity_v_per_unit"] * x_m
    counts = np.round(volts / CAL["volts_per_count"]).astype(np.int32)
    data = wire.sample_block("disk1_v", cal, 123, 25600.0, 7, counts)
    m = wire.decode(pb.SampleBlock, data)
    assert (m.channel, m.t0_ns, m.sequence, m.sample_rate_hz) == ("disk1_v", 123, 7, 25600.0)
    np.testing.assert_array_equal(wire.block_values(m, engineering=False), counts)
    # back to metres within half an ADC step
    step_m = CAL["volts_per_count"] / abs(CAL["sensitivity_v_per_unit"])
    np.testing.assert_allclose(wire.block_values(m), x_m, atol=0.51 * step_m)
    assert wire.stamp(m) == (123, 7)


@pytest.mark.parametrize("field, value", [("sensitivity_v_per_unit", 0.0), ("sensitivity_v_per_unit", 1e-320),
                                          ("volts_per_count", float("inf")), ("offset_v", float("nan"))])
def test_a_calibration_that_gives_no_finite_value_is_refused_naming_the_channel(field, value):
    cal = wire.calibration_message({**CAL, field: value})
    m = wire.decode(pb.SampleBlock, wire.sample_block("disk1_v", cal, 0, 25600.0, 0, np.full(8, 2**22, np.int32)))
    with pytest.raises(ValueError, match="calibration: .*'disk1_v'"):
        wire.block_values(m)


def test_topics_name_their_message():
    assert wire.topic("virtual", "sensor", "frame3_h") == "rig/virtual/sensor/frame3_h"
    assert wire.message_class("rig/virtual/sensor/frame3_h") is pb.SampleBlock
    assert wire.message_class("rig/x/speed") is pb.Speed
    assert wire.message_class("rig/x/status") is pb.RigStatus
    assert wire.message_class("other/x/speed") is None
    with pytest.raises(ValueError, match="topic kind"):
        wire.topic("virtual", "sensors")


def test_garbage_is_refused_in_one_line():
    with pytest.raises(ValueError, match="payload: not a rig.v1.SampleBlock") as e:
        wire.decode(pb.SampleBlock, b"\xff\xff\xff\xff\x0f")
    assert "\n" not in str(e.value)


def test_schema_alone_decodes_a_message():
    """What an outside reader does: build the class from the FileDescriptorSet bytes."""
    fds = descriptor_pb2.FileDescriptorSet.FromString(wire.file_descriptor_set(pb.SampleBlock))
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName("rig.v1.SampleBlock"))
    data = wire.sample_block("frame3_h", wire.calibration_message(CAL), 5, 25600.0, 1,
                             np.array([-3, 0, 8_000_000], np.int32))
    m = cls.FromString(data)
    assert list(m.counts) == [-3, 0, 8_000_000]
    assert m.calibration.location == "disk1"


def test_generated_module_matches_the_proto(tmp_path):
    """rig/wire_pb2.py is committed; it must describe rig/wire.proto as it is now."""
    pytest.importorskip("grpc_tools")
    out = tmp_path / "fds.bin"
    subprocess.run([sys.executable, "-m", "grpc_tools.protoc", "-I.", f"--descriptor_set_out={out}",
                    "rig/wire.proto"], check=True)
    compiled = descriptor_pb2.FileDescriptorSet.FromString(out.read_bytes()).file[0]
    committed = descriptor_pb2.FileDescriptorProto()
    pb.DESCRIPTOR.CopyToProto(committed)
    compiled.ClearField("source_code_info")
    for fdp in (compiled, committed):          # protoc fills json_name, CopyToProto may not
        for msg in fdp.message_type:
            for f in msg.field:
                f.ClearField("json_name")
    assert committed == compiled, "run `make proto` after editing rig/wire.proto"
