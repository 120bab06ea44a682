"""Policy sets to and from dicts; stale sets refused with messages naming what differs."""

from __future__ import annotations

import copy
import json
from typing import Any

import numpy as np
import pytest

from maps.loader import parse_map, to_yaml_dict
from maps.model import Map
from policies.belief.params import FusionParams
from policies.mixtures.gaussian import GaussianMixture
from policies.planning.policy_store import PolicySet, StalePolicyError
from policies.planning.room_graph_pomdp import UpperParams
from policies.planning.room_pomdp import RoomPOMDPParams
from policies.planning.solve_map import solve_policies


@pytest.fixture(scope="module")
def policy_set(map_a: Map) -> PolicySet:
    ps, _ = solve_policies(map_a, seed=5, n_beliefs=8, max_iterations=2, upper_n_beliefs=20,
                           upper_max_iterations=30)
    return ps


@pytest.fixture()
def stored(policy_set: PolicySet) -> dict[str, Any]:
    # Through JSON text, as a file would store it.
    return json.loads(json.dumps(policy_set.to_dict()))


def test_round_trip_keeps_every_number_and_decision(map_a: Map, policy_set: PolicySet,
                                                    stored: dict[str, Any]) -> None:
    back = PolicySet.from_dict(stored, map_a)
    np.testing.assert_array_equal(back.upper_policy.alphas, policy_set.upper_policy.alphas)
    np.testing.assert_array_equal(back.upper_policy.actions, policy_set.upper_policy.actions)
    assert list(back.room_policies) == list(map_a.room_names())
    for room, pol in policy_set.room_policies.items():
        got = back.room_policies[room]
        assert [a.action for a in got.alphas] == [a.action for a in pol.alphas]
        for x, y in zip(got.alphas, pol.alphas, strict=True):
            # JSON writes floats with repr: exact round trip.
            np.testing.assert_array_equal(x.mixture.weights, y.mixture.weights)
            np.testing.assert_array_equal(x.mixture.covs, y.mixture.covs)
    assert back.info == policy_set.info
    belief = GaussianMixture(np.log([0.6, 0.4]), np.array([[3.0, -1.5], [-2.0, 1.8]]),
                             np.array([0.3 * np.eye(2), 0.3 * np.eye(2)]))
    pose = (3.0, -1.0, 0.0)
    assert back.hierarchy(map_a).decide(belief, pose) == policy_set.hierarchy(map_a).decide(
        belief, pose)


def _moved_fern(world: Map) -> Map:
    data = to_yaml_dict(world)
    fern = next(o for o in data["objects"] if o["name"] == "fern")
    fern["centroid"] = [fern["centroid"][0] + 0.1, fern["centroid"][1]]
    return parse_map(data, "moved fern")


def test_stale_map_digest_is_refused(map_a: Map, stored: dict[str, Any]) -> None:
    moved = _moved_fern(map_a)
    assert moved.digest != map_a.digest
    with pytest.raises(StalePolicyError, match=r"map digest differs .*the map changed"):
        PolicySet.from_dict(stored, moved)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"upper_params": UpperParams(p_stay=0.7)},
         r"upper parameter upper.p_stay differs \(file 0.93, now 0.7\)"),
        ({"room_params": RoomPOMDPParams(step_m=0.6)},
         r"room/fusion parameter room.step_m differs \(file 0.5, now 0.6\)"),
        ({"fusion_params": FusionParams(human_error=0.2)},
         r"parameter fusion.human_error differs \(file 0.15, now 0.2\)"),
    ],
)
def test_stale_parameters_are_named(map_a: Map, stored: dict[str, Any], kwargs: dict[str, Any],
                                    message: str) -> None:
    with pytest.raises(StalePolicyError, match=message):
        PolicySet.from_dict(stored, map_a, **kwargs)


def test_missing_rooms_are_all_listed(map_a: Map, stored: dict[str, Any]) -> None:
    d = copy.deepcopy(stored)
    del d["rooms"]["kitchen"]
    d["rooms"]["attic"] = d["rooms"]["study"]
    with pytest.raises(StalePolicyError) as err:
        PolicySet.from_dict(d, map_a)
    msg = str(err.value)
    assert "no policy for room(s) ['kitchen']" in msg
    assert "policies for room(s) ['attic'] that map 'mapA' lacks" in msg
    assert "re-solve it (cnr solve)" in msg


def test_a_room_policy_edited_inside_the_set_is_refused(map_a: Map,
                                                        stored: dict[str, Any]) -> None:
    d = copy.deepcopy(stored)
    d["rooms"]["study"]["params"]["room.discount"] = 0.5
    with pytest.raises(StalePolicyError, match=r"parameter room\.discount differs"):
        PolicySet.from_dict(d, map_a)


def test_not_a_policy_set(map_a: Map, stored: dict[str, Any]) -> None:
    with pytest.raises(StalePolicyError, match="not a cnr policy set: format 'cnr-room-policy/1'"):
        PolicySet.from_dict(stored["rooms"]["study"], map_a)


def test_hierarchy_refuses_another_map(map_a: Map, policy_set: PolicySet) -> None:
    with pytest.raises(StalePolicyError, match="used on map 'mapA'"):
        policy_set.hierarchy(_moved_fern(map_a))
