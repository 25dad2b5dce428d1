"""wire.py's fast path for valid messages decides every payload exactly as jsonschema does."""
import json

import jsonschema
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from codesign_ros.schemas import load_schema
from codesign_ros.wire import WireError, _fast, decode_json, encode_json

SCHEMAS = ("best", "evaluation", "generation_report", "heartbeat", "job", "newborn",
           "population", "result_meta", "sim_reply", "sim_request", "sim_step")

RUN_ID, TOKEN = "0123456789abcdef" * 2, "0123456789abcdef." + "ab" * 16
HEARTBEAT = {"schema": "codesign_ros/heartbeat/2", "worker": "w1", "job_id": "0-3",
             "state": "training", "run_id": RUN_ID, "lease_token": TOKEN, "update": 2,
             "eval_return": 1.5}
ROBOT = {"id": 3, "parent": None, "body": "1,2,3", "born": 0, "fitness": 0.5,
         "initial_return": 0.1}
POPULATION = {"schema": "codesign_ros/population/1", "task": "Thrower-v0", "method": "mlp",
              "generation": 1, "robots_trained": 4, "budget": 10, "finished": False,
              "robots": [ROBOT, {**ROBOT, "id": 4, "parent": 3, "fitness": None}]}


def slow_valid(schema: str, payload) -> bool:
    return jsonschema.validators.validator_for(load_schema(schema))(
        load_schema(schema)).is_valid(payload)


@pytest.mark.parametrize("schema", SCHEMAS)
def test_every_schema_has_a_fast_path(schema):
    assert _fast(schema) is not None


def test_valid_messages_take_the_fast_path():
    assert _fast("heartbeat")(HEARTBEAT) and slow_valid("heartbeat", HEARTBEAT)
    assert _fast("population")(POPULATION) and slow_valid("population", POPULATION)
    assert decode_json("heartbeat", json.dumps(HEARTBEAT)) == HEARTBEAT


json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-3, 2**40) | st.floats(allow_nan=True) |
    st.text(max_size=40) | st.sampled_from(["training", "released", RUN_ID, TOKEN, RUN_ID + "\n",
                                            "codesign_ros/heartbeat/2", "", "x" * 129]),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=8), inner,
                                                                max_size=3),
    max_leaves=8)


def mutated(base: dict):
    """``base`` with some keys dropped, changed or added."""
    keys = sorted(base)
    return st.tuples(st.sets(st.sampled_from(keys)),
                     st.dictionaries(st.sampled_from(keys + ["extra"]), json_values, max_size=3)
                     ).map(lambda t: {**{k: v for k, v in base.items() if k not in t[0]},
                                      **t[1]})


@settings(max_examples=400, deadline=None, database=None)
@given(mutated(HEARTBEAT) | json_values)
def test_the_fast_path_never_accepts_what_jsonschema_refuses_heartbeat(payload):
    if _fast("heartbeat")(payload):
        assert slow_valid("heartbeat", payload), payload


@settings(max_examples=200, deadline=None, database=None)
@given(mutated(POPULATION), mutated(ROBOT))
def test_the_fast_path_never_accepts_what_jsonschema_refuses_population(payload, robot):
    payload = {**payload, "robots": [robot, ROBOT]} if "robots" in payload else payload
    if _fast("population")(payload):
        assert slow_valid("population", payload), payload


@settings(max_examples=200, deadline=None, database=None)
@given(mutated(HEARTBEAT))
def test_accept_and_refuse_as_jsonschema_with_its_message(payload):
    text = json.dumps(payload)
    try:
        decode_json("heartbeat", text)
        ok = True
    except WireError as exc:
        ok = False
        assert "schema violation" in str(exc) or "not JSON" in str(exc)
    assert ok == slow_valid("heartbeat", json.loads(text))
    if not ok:
        with pytest.raises(WireError, match="refusing to send an invalid heartbeat"):
            encode_json("heartbeat", payload)
