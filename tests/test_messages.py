"""Wire format and validation of fleet messages (SPEC §8): every bad input is a named rejection."""

from __future__ import annotations

import math

import msgpack
import numpy as np
import pytest

from fleet import messages as m

SHAPE = (5, 4)

GOOD: list[m.Message] = [
    m.Hello(0, 0, False, (-1, -1)),
    m.Hello(1, 7, True, (2, 3)),
    m.Assign(m.CENTRAL_ID, 0, 1, 5, 4, (0, 0), (1, 0), 12, 2),
    m.StepRequest(1, 3, (4, 3), 2),
    m.StepReply(m.CENTRAL_ID, 3, 1, 0, (3, 3), True, 2, False),
    m.StepReply(m.CENTRAL_ID, 3, 1, 2, (3, 3), False, 0, True, "stale", 9),
    m.Leave(1, 9),
    m.Ack(m.CENTRAL_ID, 9, 1),
    m.DiscoveryMsg(0, 11, (2, 1), 0),
    m.ValueMsg(0, 12, (0, 0), 1, -3.25),
    m.Progress(1, 4, 2, 8, 5, 40, 45, (1, 1), False, False, {"coop_sent": 3}),
    m.StatusRequest(m.CENTRAL_ID, 0),
]


@pytest.mark.parametrize("msg", GOOD, ids=lambda x: type(x).__name__)
def test_round_trip(msg: m.Message) -> None:
    out = m.decode(m.encode(msg), type(msg), shape=SHAPE, agents=2)
    assert out == msg


def test_status_round_trip() -> None:
    st = m.Status(m.CENTRAL_ID, 3, {0: {"cell": [1, 2], "executed": 5}}, {"executed": 5})
    out = m.decode(m.encode(st), m.Status, max_bytes=m.MAX_STATUS_BYTES)
    assert out == st


def _raw(**fields: object) -> bytes:
    base: dict[str, object] = {"v": m.SCHEMA_VERSION, "t": "value", "s": 0, "q": 1,
                               "cell": [1, 1], "action": 0, "value": 0.5}
    base.update(fields)
    return msgpack.packb({k: v for k, v in base.items() if v is not ...})


BAD = {
    "random_bytes": (bytes(np.random.default_rng(0).integers(0, 256, 64, dtype=np.uint8)),
                     {"malformed", "not_a_map", "version"}),
    "truncated": (m.encode(GOOD[9])[:-3], {"malformed"}),
    "oversized": (b"\x00" * (m.MAX_MESSAGE_BYTES + 1), {"too_large"}),
    "empty": (b"", {"malformed"}),
    "a_list": (msgpack.packb([1, 2, 3]), {"not_a_map"}),
    "wrong_version": (_raw(v=2), {"version"}),
    "version_as_float": (_raw(v=1.0), {"version"}),
    "unknown_type": (_raw(t="launch"), {"unknown_type"}),
    "wrong_type": (_raw(t="disc", kind=0), {"wrong_type"}),
    "off_grid_cell": (_raw(cell=[5, 0]), {"off_grid"}),
    "negative_cell": (_raw(cell=[-1, 0]), {"off_grid"}),
    "cell_of_floats": (_raw(cell=[1.0, 1.0]), {"bad_field"}),
    "cell_too_long": (_raw(cell=[1, 1, 1]), {"bad_field"}),
    "nan_value": (_raw(value=math.nan), {"non_finite"}),
    "inf_value": (_raw(value=math.inf), {"non_finite"}),
    "huge_value": (_raw(value=1e300), {"out_of_range"}),
    "value_as_string": (_raw(value="0.5"), {"bad_field"}),
    "action_out_of_range": (_raw(action=4), {"out_of_range"}),
    "action_as_bool": (_raw(action=True), {"bad_field"}),
    "missing_field": (_raw(action=...), {"bad_field"}),
    "sender_out_of_fleet": (_raw(s=2), {"out_of_range"}),
    "negative_seq": (_raw(q=-5), {"out_of_range"}),
    "unhashable_key": (b"\x81\x91\x01\x01", {"malformed"}),
    "deep_nesting": (b"\x91" * 3000 + b"\x01", {"malformed", "not_a_map"}),
}


@pytest.mark.parametrize("name", list(BAD))
def test_rejections_are_named(name: str) -> None:
    data, reasons = BAD[name]
    with pytest.raises(m.Rejected) as info:
        m.decode(data, m.ValueMsg, shape=SHAPE, agents=2)
    assert info.value.reason in reasons
    assert info.value.reason in m.REASONS


def test_fuzz_never_raises_anything_but_rejected() -> None:
    rng = np.random.default_rng(1)
    seeds = [m.encode(x) for x in GOOD]
    for i in range(3000):
        data = bytearray(seeds[i % len(seeds)])
        for _ in range(int(rng.integers(1, 4))):
            data[int(rng.integers(0, len(data)))] = int(rng.integers(0, 256))
        try:
            m.decode(bytes(data), shape=SHAPE, agents=2)
        except m.Rejected:
            pass


def test_rejection_counters() -> None:
    r = m.Rejections()
    for reason in ("malformed", "malformed", "off_grid"):
        r.count(reason)
    assert r.snapshot() == {"malformed": 2, "off_grid": 1}
    assert r.total == 3


def test_seen_window_drops_duplicates_and_forgets_old() -> None:
    w = m.SeenWindow(size=3)
    assert w.check_and_add(0, 1) and w.check_and_add(1, 1)
    assert not w.check_and_add(0, 1)
    for q in (2, 3, 4):
        assert w.check_and_add(0, q)
    assert w.check_and_add(0, 1)  # forgotten: the window is bounded


def test_keys_are_under_the_fleet_and_never_mix() -> None:
    a, b = m.all_keys("alpha", 3), m.all_keys("beta", 3)
    assert all(k.startswith("dynafleet/alpha/") for k in a)
    assert not set(a) & set(b)
    assert m.key_step("f") == "dynafleet/f/central/step/*"
    assert m.key_value("f", 2) == "dynafleet/f/coop/value/2"
    assert m.agent_of_key(m.key_value("f", 12)) == 12
    assert m.agent_of_key(m.key_status("f")) is None
    assert m.agent_of_key("dynafleet/f/coop/value/99999999") is None


@pytest.mark.parametrize("fleet", ["", "a/b", "x*", "a" * 65, "sp ace"])
def test_bad_fleet_names(fleet: str) -> None:
    with pytest.raises(ValueError, match="fleet name"):
        m.key_step(fleet)


def test_bad_agent_id_in_key() -> None:
    with pytest.raises(ValueError, match="agent id"):
        m.key_value("f", -1)
