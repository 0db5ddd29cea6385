import msgspec
import pytest

from oboat import codec, keys
from oboat import messages as m


def _example(cls):
    """A valid instance of every message type, built from its fields' types."""
    values = {}
    for f in msgspec.structs.fields(cls):
        if f.default is not msgspec.NODEFAULT or f.default_factory is not msgspec.NODEFAULT:
            continue
        t = f.type
        if t is bool:
            values[f.name] = True
        elif t is float:
            values[f.name] = 1.5
        elif t is int:
            values[f.name] = 2
        elif t is str:
            values[f.name] = "b1" if f.name == "boat" else "x"
        elif t is bytes:
            values[f.name] = b"\x00\x01"
        elif f.name == "action":
            values[f.name] = "start"
        elif f.name == "mode":
            values[f.name] = "follow"
        elif f.name == "end":
            values[f.name] = "dock"
        elif f.name == "values":
            values[f.name] = {"auc": 0.9}
        else:
            values[f.name] = []
    return cls(**values)


@pytest.mark.parametrize("cls", m.ALL_TYPES, ids=lambda c: c.__name__)
def test_every_message_round_trips_and_is_tagged(cls):
    msg = _example(cls)
    data = codec.encode(msg)
    assert codec.decode(data, cls) == msg
    assert codec.decode(data) == msg  # the tag picks the type
    assert codec.encoding_name(cls) == f"application/msgpack;{cls.__name__}"


def test_wrong_type_on_a_key_is_a_validation_error():
    data = codec.encode(m.Heading(boat="b1", t=0.0, heading_deg=10.0))
    with pytest.raises(msgspec.ValidationError):
        codec.decode(data, m.GpsFix)
    with pytest.raises(msgspec.DecodeError):
        codec.decode(b"\xc1garbage", m.GpsFix)


def test_old_reader_ignores_new_fields():
    class GpsFixV2(m.Message, frozen=True, tag="GpsFix"):
        lat_deg: float
        lon_deg: float
        new_field: int = 7

    data = msgspec.msgpack.encode(GpsFixV2(boat="b1", t=1.0, lat_deg=1.0, lon_deg=2.0))
    assert codec.decode(data, m.GpsFix).lat_deg == 1.0


def test_key_builders_and_validation():
    assert keys.sensor("b1", "gps") == "oboat/b1/sensor/gps"
    assert keys.cmd("b1", "route") == "oboat/b1/cmd/route"
    assert keys.op_token("b1", "planner", "shore") == "oboat/b1/op/planner/shore"
    assert keys.parse_op_token("oboat/b1/op/planner/shore") == ("b1", "planner", "shore")
    assert keys.resolve("b2", "sensor/gps") == "oboat/b2/sensor/gps"
    assert keys.resolve("b2", "oboat/*/sensor/gps") == "oboat/*/sensor/gps"
    for bad in ["B1", "1boat", "", "a/b", "x" * 40, "boat one"]:
        with pytest.raises(ValueError, match="bad boat id"):
            keys.sensor(bad, "gps")
    with pytest.raises(ValueError, match="bad operator id"):
        keys.op_token("b1", "Planner!", "shore")
    with pytest.raises(ValueError, match="bad key"):
        keys.resolve("b1", "sensor//gps")
