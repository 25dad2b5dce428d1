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


# per key, values on both sides of its schema's edge (a bool is no integer, 1.0 is one, a
# pattern's "$" takes no newline, ...): a payload with one or two of them is valid about as
# often as not, so the fast path is tried where it could go wrong
TEXT = ["x", "x" * 128, "", "x" * 129, 1, None]
COUNT = [0, 2**40, 1.0, -0.0, -1, True, 1.5, "1"]
NUMBER_OR_NULL = [None, -0.0, 1.5, 2**40, float("nan"), float("inf"), True, "1"]
EDGES = {
    "schema": ["codesign_ros/heartbeat/2", "codesign_ros/population/1", "codesign_ros/x/1"],
    "worker": TEXT, "job_id": TEXT, "task": TEXT, "method": TEXT, "body": TEXT,
    "state": ["training", "released", "Training", None],
    "run_id": [RUN_ID, RUN_ID.upper(), RUN_ID + "\n", RUN_ID[:-1]],
    "lease_token": [TOKEN, TOKEN + "\n", TOKEN.replace(".", "")],
    "update": COUNT, "generation": COUNT, "robots_trained": COUNT, "id": COUNT, "born": COUNT,
    "budget": [1, 0, 2**40, 1.0, True], "finished": [True, False, 0, None],
    "parent": [None, 0, 3, -1, True, 1.5], "fitness": NUMBER_OR_NULL,
    "initial_return": NUMBER_OR_NULL, "eval_return": NUMBER_OR_NULL,
    "robots": [[], [ROBOT], [ROBOT, {}], {}],
}


def near(base: dict):
    """``base`` with at most one key dropped and up to two set to values at their edges."""
    keys = sorted(base)
    changes = st.lists(st.sampled_from(keys).flatmap(
        lambda k: st.tuples(st.just(k), st.sampled_from(EDGES[k]))), max_size=2)
    return st.tuples(st.sets(st.sampled_from(keys), max_size=1), changes).map(
        lambda t: {**{k: v for k, v in base.items() if k not in t[0]}, **dict(t[1])})


def _fast_agrees(schema: str, strategy, examples: int, at_least: int) -> None:
    """Check on ``examples`` drawn payloads that the fast path accepts only what jsonschema does,
    and that at least ``at_least`` of them took the fast path, so that the check checked."""
    taken = []

    @settings(max_examples=examples, deadline=None, database=None)
    @given(strategy)
    def check(payload):
        fast = _fast(schema)(payload)
        if fast:
            assert slow_valid(schema, payload), payload
        taken.append(bool(fast))

    check()
    assert sum(taken) >= at_least, (f"only {sum(taken)} of {len(taken)} {schema} payloads took "
                                    "the fast path: the check above tested nothing")


def test_the_fast_path_never_accepts_what_jsonschema_refuses_heartbeat():
    # a check that tried the fast path on fewer than 1 in 20 of its payloads tested little
    # (about 1 in 8 take it: 47 of 400 when the floor was set)
    _fast_agrees("heartbeat", near(HEARTBEAT) | mutated(HEARTBEAT) | json_values, 400, 20)


def test_the_fast_path_never_accepts_what_jsonschema_refuses_population():
    robots = st.tuples(near(POPULATION) | mutated(POPULATION), near(ROBOT) | mutated(ROBOT)).map(
        lambda t: {**t[0], "robots": [t[1], ROBOT]} if "robots" in t[0] else t[0])
    _fast_agrees("population", robots, 300, 15)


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
