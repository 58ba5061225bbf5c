"""Robot messages: typed, versioned, signed, and every reason a robot drops one."""

import math

import pytest

pytest.importorskip("msgspec")

from polyformation.errors import InputError  # noqa: E402
from polyformation.runtime import wire  # noqa: E402

KEY = b"0123456789abcdef0123"


def state(**kw):
    base = dict(swarm="s", sender=2, step=10, q=(1.0, 2.0), v_succ=(0.5, 0.0))
    return wire.Instant(**{**base, **kw})


def test_every_message_type_round_trips_with_and_without_a_key():
    msgs = [state(), wire.Join(swarm="s", sender=9, step=4, side="succ", q=(0.0, 0.0)),
            wire.Report(swarm="s", sender=1, step=3, kind="final", value=2, t=1.5),
            wire.Control(swarm="s", kind="switch", step=65)]
    for m in msgs:
        assert wire.decode(wire.encode(m, None), None) == m
        assert wire.decode(wire.encode(m, KEY), KEY) == m


def test_hmac_rejects_no_key_a_wrong_key_and_a_changed_byte():
    m = state()
    assert wire.decode(wire.encode(m, None), KEY) == "hmac"
    assert wire.decode(wire.encode(m, b"another key 12345"), KEY) == "hmac"
    signed = bytearray(wire.encode(m, KEY))
    signed[3] ^= 1
    assert wire.decode(bytes(signed), KEY) == "hmac"
    assert wire.decode(b"", KEY) == "hmac"


@pytest.mark.parametrize("payload", [b"", b"\x00", b"garbage", b"\x93\x01\x02\x03",
                                     wire.encode(state(), None)[:-3]])
def test_what_does_not_decode_is_named_so(payload):
    assert wire.decode(payload, None) == "decode"


@pytest.mark.parametrize("msg,reason", [
    (state(schema=2), "schema"),
    (state(swarm="other"), "swarm"),
    (state(sender=7), "sender"),
    (state(q=(math.nan, 0.0)), "nonfinite"),
    (state(v_pred=(math.inf, 0.0)), "nonfinite"),
    (state(sent=math.nan), "nonfinite"),
    (state(step=10 + wire.STEP_WINDOW + 1), "step"),
    (state(step=10 - wire.STEP_WINDOW - 1), "step"),
    (state(), None),
    (state(q=(1e308, 1e308), v_succ=(1e308, 0.0)), None),  # huge but finite
])
def test_check_names_the_first_reason_to_drop(msg, reason):
    assert wire.check(msg, "s", {2}, 10) == reason


def test_a_key_file_must_hold_a_real_key(tmp_path):
    short = tmp_path / "short"
    short.write_bytes(b"abc\n")
    with pytest.raises(InputError, match="at least 16 bytes"):
        wire.read_key(short)
    with pytest.raises(InputError, match="--key"):
        wire.read_key(tmp_path / "missing")
    good = tmp_path / "key"
    good.write_bytes(KEY + b"\n")
    assert wire.read_key(good) == KEY


def test_the_former_name_of_a_robots_message_still_works_with_a_notice():
    with pytest.warns(FutureWarning, match="runtime.wire.State is now runtime.wire.Instant"):
        assert wire.State is wire.Instant
