import msgpack
import numpy as np
import pytest

from common import messages as m
from tests.helpers.publish_frames import frame


def roundtrip(msg):
    return m.decode(m.encode(msg), type(msg), key="veg/robot/x/y")


@pytest.mark.unit
def test_rgbd_roundtrip_is_exact_and_zero_copy_views():
    f = frame(7, 640, 480)
    g = roundtrip(f)
    assert g.header == f.header
    assert np.array_equal(g.color.data, f.color.data) and g.color.data.dtype == np.uint8
    assert np.array_equal(g.depth.data, f.depth.data) and g.depth.data.dtype == np.uint16
    assert np.array_equal(g.calibration.K, f.calibration.K)
    assert not g.color.data.flags.writeable  # a view on the received bytes, not a copy


@pytest.mark.unit
def test_arrays_are_binary_not_lists():
    raw = msgpack.unpackb(m.encode(frame(1)))
    data = raw["fields"]["color"]["data"]
    assert set(data) == {"dtype", "shape", "data"} and isinstance(data["data"], bytes)
    assert raw["schema"] == "veg.RGBDFrame" and raw["version"] == 1


@pytest.mark.unit
def test_encoding_carries_schema():
    assert m.RGBDFrame.encoding() == "application/msgpack;veg.RGBDFrame/1"
    assert m.schema_of_encoding(m.RGBDFrame.encoding()) == ("veg.RGBDFrame", 1)
    assert m.schema_of_encoding("text/plain") is None


@pytest.mark.unit
def test_decode_without_class_uses_registry():
    msg = m.RobotState(t=3, joint_positions=np.arange(7.0))
    assert isinstance(m.decode(m.encode(msg)), m.RobotState)


def _tamper(msg, path, value):
    raw = msgpack.unpackb(m.encode(msg))
    node = raw
    for p in path[:-1]:
        node = node[p]
    node[path[-1]] = value
    return msgpack.packb(raw)


@pytest.mark.unit
@pytest.mark.parametrize(
    "path,value,field,text",
    [
        (("fields", "depth", "data", "dtype"), "<f4", "depth.data", "bytes"),
        (("fields", "calibration", "K", "shape"), [9], "calibration.K", "shape"),
        (("fields", "depth_scale"), "x", "depth_scale", "number"),
        (("fields", "color", "encoding"), "yuv", "color", "encoding"),
        (("header", "seq"), "one", "header.seq", "int"),
    ],
)
def test_strict_decoding_names_key_schema_and_field(path, value, field, text):
    with pytest.raises(m.DecodeError) as e:
        m.decode(_tamper(frame(1), path, value), m.RGBDFrame, key="veg/robot/camera/front/rgbd")
    assert e.value.field == field and e.value.schema == "veg.RGBDFrame" and e.value.key == "veg/robot/camera/front/rgbd"
    assert text in str(e.value) and "veg/robot/camera/front/rgbd" in str(e.value)


@pytest.mark.unit
def test_wrong_schema_version_and_garbage():
    with pytest.raises(m.DecodeError, match="expected 'veg.RGBDFrame'"):
        m.decode(m.encode(m.Action()), m.RGBDFrame)
    with pytest.raises(m.DecodeError, match="version"):
        m.decode(_tamper(m.Action(), ("version",), 9), m.Action)
    with pytest.raises(m.DecodeError, match="not msgpack"):
        m.decode(b"\xc1\xc1", m.Action)
    with pytest.raises(m.DecodeError, match="unknown field"):
        m.decode(_tamper(m.Action(), ("fields", "extra"), 1), m.Action)
    with pytest.raises(m.DecodeError, match="missing field"):
        raw = msgpack.unpackb(m.encode(m.Action()))
        del raw["fields"]["u"]
        m.decode(msgpack.packb(raw), m.Action)


@pytest.mark.unit
def test_cross_field_validation():
    f = frame(1, 64, 48)
    f.depth = m.RawImage.of(np.zeros((10, 10), np.uint16), "16UC1")
    with pytest.raises(m.DecodeError, match="depth is 10x10"):
        m.decode(m.encode(f), m.RGBDFrame)


@pytest.mark.unit
def test_image_construction_checks_encoding():
    with pytest.raises(ValueError, match="needs uint8"):
        m.RawImage.of(np.zeros((4, 4), np.uint16), "rgb8")


@pytest.mark.unit
def test_large_arrays_encode_exactly_as_msgpack_would():
    payload = m.encode(frame(3, 640, 480))
    assert len(payload) > 1_500_000
    assert msgpack.packb(msgpack.unpackb(payload), use_bin_type=True) == payload


@pytest.mark.unit
def test_every_schema_encodes_exactly_as_msgpack_would():
    for cls in m.REGISTRY.values():
        payload = m.encode(cls())
        assert msgpack.packb(msgpack.unpackb(payload), use_bin_type=True) == payload, cls.SCHEMA
        assert m.encode(m.decode(payload, cls)) == payload
    # float fields given ints go out as floats, numpy scalars as plain numbers
    p = m.encode(m.RobotState(t=np.int64(3), gripper=0, joint_positions=np.arange(3.0)))
    assert msgpack.unpackb(p)["fields"]["gripper"] == 0.0 and type(msgpack.unpackb(p)["fields"]["gripper"]) is float
    assert msgpack.packb(msgpack.unpackb(p), use_bin_type=True) == p


@pytest.mark.unit
def test_decoded_arrays_are_views_on_the_payload():
    payload = m.encode(frame(5, 640, 480))
    g = m.decode(payload, m.RGBDFrame)
    raw = np.frombuffer(payload, np.uint8)
    assert np.shares_memory(g.color.data, raw) and np.shares_memory(g.depth.data, raw)  # no copy
    assert not g.color.data.flags.writeable
    assert not m.decode(bytearray(payload), m.RGBDFrame).color.data.flags.writeable  # even from a writable buffer
    big_endian = m.RobotState(joint_positions=np.arange(3.0).astype(">f8"))
    assert np.array_equal(m.decode(m.encode(big_endian), m.RobotState).joint_positions, np.arange(3.0))


@pytest.mark.unit
@pytest.mark.slow
def test_damaged_large_payloads_always_raise_decode_error():
    f = frame(9, 640, 480)
    payload = m.encode(f)
    # The bytes that are not pixels: the structure, whose damage must be caught.
    c0 = payload.index(f.color.data.tobytes())
    d0 = payload.index(f.depth.data.tobytes(), c0 + f.color.data.nbytes)
    structure = [*range(0, c0), *range(c0 + f.color.data.nbytes, d0), *range(d0 + f.depth.data.nbytes, len(payload))]
    rng = np.random.default_rng(0)
    cuts = [1, 10, 200, 900, len(payload) // 2, len(payload) - 1]
    damaged = [payload[:c] + bytes(256 * 1024) for c in cuts] + [payload + b"\x00"]
    for i in rng.choice(structure, 300, replace=False):
        b = bytearray(payload)
        b[i] ^= 0xFF
        damaged.append(bytes(b))
    raised = 0
    for d in damaged:  # any exception but DecodeError fails the test
        try:
            m.decode(d, m.RGBDFrame, key="k")
        except m.DecodeError:
            raised += 1
    # Flips inside numbers (the stamp, the calibration's floats) can stay valid; most cannot.
    assert raised > len(damaged) // 2


@pytest.mark.unit
def test_descriptor_image_roundtrip_float16_and_strict():
    from common import keys

    d = np.random.default_rng(0).standard_normal((6, 8, 3)).astype(np.float16)
    msg = m.DescriptorImage(header=m.Header(5, "front", 42), data=d, calibration=m.CameraCalibration.pinhole(np.eye(3), 8, 6), model="abc")
    back = m.decode(m.encode(msg), m.DescriptorImage)
    assert back.header.seq == 42 and back.data.dtype == np.float16 and np.array_equal(back.data, d) and back.model == "abc"
    with pytest.raises(m.DecodeError, match="data"):
        m.decode(m.encode(m.DescriptorImage(data=d.astype(np.float64))), m.DescriptorImage)
    with pytest.raises(m.DecodeError, match="calibration says"):  # data past the frame
        m.decode(m.encode(m.DescriptorImage(data=d, calibration=m.CameraCalibration.pinhole(np.eye(3), 7, 6))), m.DescriptorImage)
    # a box of a 12x10 frame at (row 3, col 2): read at frame pixels, NaN off the box
    box = m.DescriptorImage(data=d, calibration=m.CameraCalibration.pinhole(np.eye(3), 12, 10), origin=np.array([3, 2]))
    back = m.decode(m.encode(box), m.DescriptorImage)
    assert back.origin.tolist() == [3, 2] and back.size == (10, 12)
    got = back.at(np.array([[3, 2], [8, 9], [2, 2], [9, 10]]))
    assert np.array_equal(got[0], d[0, 0].astype(np.float32)) and np.array_equal(got[1], d[5, 7].astype(np.float32))
    assert np.isnan(got[2:]).all()
    full = back.full()
    assert full.shape == (10, 12, 3) and np.array_equal(full[3:9, 2:10], d) and np.isnan(full[:3]).all()
    with pytest.raises(m.DecodeError, match="calibration says"):
        m.decode(m.encode(m.DescriptorImage(data=d, calibration=m.CameraCalibration.pinhole(np.eye(3), 12, 10), origin=np.array([5, 2]))),
                 m.DescriptorImage)
    assert keys.descriptors_image("robot", "front") == "veg/robot/descriptors/front/image"
