"""Nothing on the wire raises anything but InvalidInput from a decoder: arbitrary JSON, every
known field holding arbitrary JSON, numbers of 300 to 4,300+ digits and 1e400 in every field,
arbitrary bytes."""

from __future__ import annotations

import json

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from craneassist.bridge import schema
from craneassist.errors import InvalidInput

DECODERS = {
    "command": schema.decode_command,
    "state": schema.decode_state,
    "mode": schema.decode_mode,
    "estop": schema.decode_estop,
    "camera": schema.decode_camera,
    "terrain": schema.decode_terrain,
}
FIELDS = {
    "command": ["v_tip", "rotate", "grip", "stamp", "deadman", "source", "limited", "ref"],
    "state": [
        "stamp",
        "q",
        "qdot",
        "tip",
        "grapple_yaw",
        "grip_opening",
        "load",
        "mode",
        "estop",
        "obs",
        "info",
        "grapple",
        "grapple_vel",
    ],
    "info": list(schema.INFO_FIELDS),
    "estop": ["reset"],
}
GOOD = {
    "command": {
        "v_tip": [0.1, 0.2, 0.3],
        "rotate": 0.0,
        "grip": 0.0,
        "stamp": 1.0,
        "deadman": True,
        "source": "agent",
        "limited": False,
        "ref": 0.5,
    },
    "state": {
        "stamp": 1.0,
        "q": [0, 0, 0, 0],
        "qdot": [0, 0, 0, 0],
        "tip": [1, 2, 3],
        "grapple_yaw": 0.0,
        "grip_opening": 1.0,
        "load": 0.0,
        "mode": "auto",
        "estop": False,
        "obs": [0.0] * 16,
        "grapple": [1, 2, 2.3],
        "grapple_vel": [0.0, 0.1, 0.0],
        "info": {
            "target": [0, 0, 0, 0],
            "n_grasped": 0,
            "episode": 1,
            "head_contact": False,
            "grapple_yaw": 0.0,
        },
    },
}

json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=20),
    lambda children: (
        st.lists(children, max_size=5) | st.dictionaries(st.text(max_size=8), children, max_size=5)
    ),
    max_leaves=20,
)


def decode(kind: str, payload: bytes) -> None:
    """The decoder either returns or raises InvalidInput; anything else fails the test."""
    try:
        DECODERS[kind](payload)
    except InvalidInput:
        pass


def dumps(obj) -> bytes:
    return json.dumps(
        obj
    ).encode()  # NaN and Infinity as JSON5-style literals, which must be refused


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(sorted(DECODERS)), json_values)
def test_arbitrary_json_raises_only_invalid_input(kind, value):
    decode(kind, dumps(value))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(["command", "state"]), st.data())
def test_every_known_field_holding_arbitrary_json_raises_only_invalid_input(kind, data):
    msg = dict(GOOD[kind])
    for name in data.draw(st.lists(st.sampled_from(FIELDS[kind]), min_size=1, max_size=3)):
        msg[name] = data.draw(json_values)
    if kind == "state" and data.draw(st.booleans()):
        msg["info"] = {data.draw(st.sampled_from(FIELDS["info"])): data.draw(json_values)}
    decode(kind, dumps(msg))


def big_numbers():
    """Number literals of 300 to 4,301 digits, as ints, negative, with fractions and
    exponents, and overflowing floats: text, since Python will not print the largest ones."""
    digits = st.integers(300, 4301).map(lambda n: "9" * n)
    return st.one_of(
        digits,
        digits.map(lambda d: "-" + d),
        digits.map(lambda d: d + ".5"),
        digits.map(lambda d: "1e" + d[:6]),
        st.sampled_from(["1e400", "-1e400", "123456789e999"]),
    )


def long_small_numbers():
    """Long literals of small values (0.999..., 1e-400): valid numbers, possibly in range."""
    digits = st.integers(300, 4301).map(lambda n: "9" * n)
    return st.one_of(
        digits.map(lambda d: "0." + d),
        digits.map(lambda d: "-0." + d + "e-3"),
        st.sampled_from(["1e-400", "-1e-400", "0e999999"]),
    )


def with_field(msg: dict, path: list, literal: str) -> bytes:
    """``msg`` as JSON text with the value at ``path`` replaced by the literal number text."""
    marker = "__BIG__"
    obj = json.loads(json.dumps(msg))
    node = obj
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = marker
    return json.dumps(obj).replace(f'"{marker}"', literal).encode()


def paths(msg: dict, prefix=()):
    for k, v in msg.items():
        yield [*prefix, k]
        if isinstance(v, list):
            for i in range(min(len(v), 4)):
                yield [*prefix, k, i]
        elif isinstance(v, dict):
            yield from paths(v, (*prefix, k))


ALL_PATHS = [("command", p) for p in paths(GOOD["command"])] + [
    ("state", p) for p in paths(GOOD["state"])
]


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(ALL_PATHS), big_numbers())
def test_huge_numbers_in_every_field_raise_only_invalid_input(where, literal):
    kind, path = where
    payload = with_field(GOOD[kind], path, literal)
    if len(payload) <= schema.DEFAULT_LIMITS.max_json_bytes:
        with pytest.raises(InvalidInput):
            DECODERS[kind](payload)  # no field accepts such a number: too big, inf or too long
    else:
        decode(kind, payload)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(ALL_PATHS), long_small_numbers())
def test_long_literals_of_small_numbers_decode_or_raise_invalid_input(where, literal):
    kind, path = where
    decode(kind, with_field(GOOD[kind], path, literal))


@pytest.mark.parametrize("where", ALL_PATHS, ids=lambda w: f"{w[0]}:{'/'.join(map(str, w[1]))}")
@pytest.mark.parametrize(
    "literal", ["9" * 300, "-" + "9" * 4000, "9" * 4301, "1e400", "9" * 400 + ".5"]
)
def test_each_field_refuses_each_kind_of_huge_number(where, literal):
    kind, path = where
    with pytest.raises(InvalidInput):
        DECODERS[kind](with_field(GOOD[kind], path, literal))


@pytest.mark.parametrize("literal", ["9" * 300, "1e400", "-1e400", "9" * 4301])
def test_mode_and_estop_refuse_huge_numbers(literal):
    for kind in ("mode", "estop"):
        with pytest.raises(InvalidInput):
            DECODERS[kind](literal.encode())
    with pytest.raises(InvalidInput):
        schema.decode_estop(f'{{"reset": {literal}}}'.encode())


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(sorted(DECODERS)), st.binary(max_size=40_000))
def test_arbitrary_bytes_raise_only_invalid_input(kind, payload):
    decode(kind, payload)


def test_good_messages_still_decode():
    assert schema.decode_command(dumps(GOOD["command"])).source == "agent"
    st_ = schema.decode_state(dumps(GOOD["state"]))
    assert st_.info["episode"] == 1 and st_.tip.tolist() == [1, 2, 3]
    assert st_.grapple.tolist() == [1, 2, 2.3] and st_.grapple_vel.tolist() == [0.0, 0.1, 0.0]


def test_the_fuzzers_payloads_raise_nothing_but_invalid_input_and_some_are_good():
    """The payloads ``craneassist bench bridge --fuzz`` sends: the decoders refuse most, accept
    some (good messages, some with extra fields), and raise nothing but InvalidInput."""
    from craneassist.bridge.fuzz import DECODERS, Fuzzer, refused

    fz = Fuzzer(7)
    for key in DECODERS:
        bad = sum(refused(key, fz.payload(key)) for _ in range(2000))
        assert 300 < bad < 1990, key  # both kinds, for every key


def test_live_nodes_survive_fuzzed_payloads_and_count_every_refused_one(tmp_path):
    """A mixer (whole-crane fence), a sim, an agent and an operator over loopback get fuzzed
    payloads on every key they decode: each counts exactly the ones its decoder refuses, and
    all of them stay alive and keep working."""
    pytest.importorskip("zenoh")
    pytest.importorskip("pybullet")
    from craneassist.benchmarks.bridge import ZONES
    from craneassist.bridge.fuzz import run_fuzz

    zones = tmp_path / "zones.toml"
    zones.write_text(ZONES)
    rep = run_fuzz(1800, seed=3, zones=zones, timeout=60)
    assert rep.every_drop_counted, "\n".join(rep.table())
    assert all(rep.alive.values()) and all(rep.working.values()), (rep.alive, rep.working)
    assert sum(rep.sent.values()) == 1800 and all(v == 200 for v in rep.sent.values())
