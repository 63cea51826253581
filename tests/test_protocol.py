"""The teleop protocol: parsing of client frames, the published schema against real messages, and
the protocol page's hand-written section (docs/protocol.md) against the models."""

import importlib
import json
import re
import subprocess
import sys
from pathlib import Path

import httpx
import jsonschema
import pydantic
import pytest
from teleop_client import DEADMAN, Pad, operator_pad

from app.wire import teleop as protocol
from app.wire.teleop import ErrorCode, Gamepad, ProtocolError

PROTOCOL_PAGE = (Path(__file__).parents[1] / "docs" / "protocol.md").read_text()
HAND_WRITTEN = PROTOCOL_PAGE[PROTOCOL_PAGE.index("## Teleop websocket"):
                             PROTOCOL_PAGE.index("## Generated from the code")]


def test_buttons_in_every_browser_format_and_axes_clamped():
    msg = protocol.parse_message(json.dumps({
        "type": "gamepad", "seq": 3, "axes": [2.0, -0.5, 1],
        "buttons": [{"pressed": True, "value": 1.0}, {"value": 0.7}, 0.2, True,
                    {"pressed": False, "touched": True}, 1]}))
    assert isinstance(msg, Gamepad)
    s = msg.sample()
    assert s.axes == (1.0, -0.5, 1.0)
    assert s.pressed == (True, True, False, True, False, True)
    assert s.axis(7) == 0.0 and not s.button(30)


@pytest.mark.parametrize("msg, code, where", [
    ({"type": "gamepad", "seq": -1, "axes": [], "buttons": []}, "bad_sample", "seq"),
    ({"type": "gamepad", "seq": True, "axes": [], "buttons": []}, "bad_sample", "seq"),
    ({"type": "gamepad", "seq": 1, "axes": "x", "buttons": []}, "bad_sample", "axes"),
    ({"type": "gamepad", "seq": 1, "axes": [0] * 40, "buttons": []}, "bad_sample", "axes"),
    ({"type": "gamepad", "seq": 1, "axes": [], "buttons": ["on"]}, "bad_sample", "buttons.0"),
    ({"type": "gamepad", "seq": 1, "axes": [], "buttons": [], "pad": 3}, "bad_sample", "pad"),
    ({"type": "gamepad", "seq": 1, "axes": [], "buttons": [], "t": "now"}, "bad_sample", "t"),
    ({"type": "command", "action": "fly"}, "bad_command", "action"),
    ({"type": "command", "action": "take", "token": "x" * 300}, "bad_command", "token"),
    ({"type": "command", "action": "mode", "value": "fast"}, "bad_command", "mode needs a value"),
    ({"type": "command", "action": "speed", "value": "rate"}, "bad_command", "speed needs a value"),
    ({"type": "command", "action": "speed"}, "bad_command", "one of ['slow', 'normal', 'fast']"),
    ({"type": "ping", "t": "soon"}, "bad_message", "t"),
    ({"kind": "gamepad"}, "bad_message", ""),
])
def test_bad_frames_name_the_code_and_the_field(msg, code, where):
    with pytest.raises(ProtocolError) as err:
        protocol.parse_message(json.dumps(msg))
    assert err.value.code == code
    assert where in str(err.value)


@pytest.mark.parametrize("name", ["", "   ", "x" * (protocol.MAX_NAME + 1), "Ada\nLovelace",
                                  "tab\there", "bell\x07", "rtl\u202eoverride", 7, None])
def test_a_bad_display_name_gets_its_own_code_never_a_crash(name):
    hello = {"type": "hello", "role": "observer", "name": name}
    if name is None:  # null is "no name"
        assert protocol.parse_hello(json.dumps(hello)).name is None
        return
    with pytest.raises(ProtocolError) as err:
        protocol.parse_hello(json.dumps(hello))
    assert err.value.code == ErrorCode.bad_name and "name" in str(err.value)
    with pytest.raises(ProtocolError) as err:
        protocol.parse_message(json.dumps({"type": "command", "action": "take", "name": name}))
    assert err.value.code == ErrorCode.bad_name


def test_a_display_name_is_trimmed_and_may_be_any_printable_text():
    for sent, kept in [("  Ada  ", "Ada"), ("Zoë Ōkubo-李", "Zoë Ōkubo-李"),
                       ("x" * protocol.MAX_NAME, "x" * protocol.MAX_NAME)]:
        assert protocol.parse_hello(json.dumps(
            {"type": "hello", "role": "operator", "token": "t", "name": sent})).name == kept
    take = protocol.parse_message(json.dumps({"type": "command", "action": "take", "name": "Ada"}))
    assert take.name == "Ada"
    with pytest.raises(ProtocolError) as err:  # only take names its sender
        protocol.parse_message(json.dumps({"type": "command", "action": "home", "name": "Ada"}))
    assert err.value.code == ErrorCode.bad_command and "only take" in str(err.value)


def test_nan_is_not_json():
    with pytest.raises(ProtocolError) as err:
        protocol.parse_message('{"type": "gamepad", "seq": 1, "axes": [NaN], "buttons": []}')
    assert err.value.code in (ErrorCode.bad_json, ErrorCode.bad_sample)


def _documents(server) -> tuple[dict, dict]:
    get = lambda path: httpx.get(server.url + path, timeout=10)  # noqa: E731
    client, answer = get("/schema/teleop/client.json"), get("/schema/teleop/server.json")
    assert answer.headers["content-type"] == "application/schema+json"
    both = get("/schema/teleop").json()
    assert both == {"client_to_server": client.json(), "server_to_client": answer.json()}
    return client.json(), answer.json()


def _seen_messages(server) -> list[dict]:
    """Real server messages of every type: welcomes, states, a pong, an error."""
    pad = operator_pad(server)
    try:
        seen = [pad.first, pad.sample((0.4, 0, 0, 0), (DEADMAN,))]
        pad.ws.send(json.dumps({"type": "ping", "t": 5}))
        seen.append(pad.recv_until(lambda m: m["type"] == "pong"))
        pad.ws.send("not json")
        seen.append(pad.recv_until(lambda m: m["type"] == "error"))
        observer = Pad(server, role="observer")
        seen.append(observer.first)
        observer.close()
    finally:
        pad.close()
    return seen


def test_real_messages_validate_against_the_published_schema(server):
    client_doc, server_doc = _documents(server)
    for doc in (client_doc, server_doc):
        assert doc["$schema"] == "https://json-schema.org/draft/2020-12/schema"
        assert doc["discriminator"]["propertyName"] == "type" and doc["oneOf"]
        jsonschema.Draft202012Validator.check_schema(doc)
    answers = jsonschema.Draft202012Validator(server_doc)
    client = jsonschema.Draft202012Validator(client_doc)
    seen = _seen_messages(server)
    assert {m["type"] for m in seen} == {"welcome", "state", "pong", "error"}
    for message in seen:
        answers.validate(message)
    state = next(m for m in seen if m["type"] == "state")
    # off the protocol: no type, a status or an error code nobody defined
    assert not answers.is_valid({k: v for k, v in state.items() if k != "type"})
    assert not answers.is_valid({**state, "status": "flying"})
    assert not answers.is_valid({"type": "error", "code": "nope", "message": "x"})
    sample = {"type": "gamepad", "seq": 1, "axes": [0.1], "buttons": [{"pressed": True}, 0.3]}
    client.validate(sample)
    client.validate({"type": "command", "action": "mode", "value": "absolute"})
    assert not client.is_valid({"type": "command", "action": "fly"})
    assert not client.is_valid({k: v for k, v in sample.items() if k != "type"})


def test_types_generated_from_the_schema_parse_the_real_messages(server, tmp_path):
    """datamodel-codegen, a third-party generator, turns the server document into pydantic
    models; those parse every real message, and refuse one off the protocol."""
    _, server_doc = _documents(server)
    (tmp_path / "server.json").write_text(json.dumps(server_doc))
    done = subprocess.run([str(Path(sys.executable).parent / "datamodel-codegen"),
                           "--input", str(tmp_path / "server.json"), "--input-file-type",
                           "jsonschema", "--output", str(tmp_path / "teleop_types.py"),
                           "--output-model-type", "pydantic_v2.BaseModel"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    sys.path.insert(0, str(tmp_path))
    try:
        types = importlib.import_module("teleop_types")
    finally:
        sys.path.remove(str(tmp_path))
    root = next(v for v in vars(types).values() if isinstance(v, type)
                and issubclass(v, pydantic.RootModel) and v.__module__ == "teleop_types")
    seen = _seen_messages(server)
    parsed = [root.model_validate(m).root for m in seen]
    assert [type(p).__name__ for p in parsed] == \
        [{"welcome": "Welcome", "state": "StateMessage", "pong": "Pong",
          "error": "ErrorMessage"}[m["type"]] for m in seen]
    state = next(m for m in seen if m["type"] == "state")
    with pytest.raises(pydantic.ValidationError):
        root.model_validate({**state, "status": "flying"})


def _page_fields(item: str) -> set[str]:
    """The quoted field names in an item of the protocol page's websocket section."""
    text = HAND_WRITTEN[HAND_WRITTEN.index(item):]
    text = text[:text.index("\n4.") if item.startswith("3.") else text.index("\n2.")]
    return set(re.findall(r'"([a-z_]+)"', text))


def test_the_protocol_page_lists_exactly_the_state_and_welcome_fields_and_the_error_codes():
    assert _page_fields("3. Everyone receives") - {"type", "state"} == \
        set(protocol.StateMessage.model_fields) - {"type"}
    welcome = set(protocol.Welcome.model_fields) - {"type"}
    assert welcome <= _page_fields("1. `{\"type\": \"hello\"")
    section = HAND_WRITTEN[HAND_WRITTEN.index("4. Error codes"):]
    assert set(re.findall(r"`([a-z_]+)`", section)) == {c.value for c in ErrorCode}
