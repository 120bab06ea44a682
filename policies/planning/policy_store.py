"""A map's full set of policies (upper PBVI + one VB-POMDP per room) as one plain dict.

The dict carries what the policies were solved for: map digest, the upper, room and fusion
parameters. :meth:`PolicySet.from_dict` compares each against the live values and raises
:class:`StalePolicyError` naming every difference, so a policy solved for another map or other
parameters is refused rather than silently used. No file I/O here: ``server.policy_file``
writes and reads the files, and keys them by a digest of the solver's code.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from maps.model import Map
from policies.belief.params import FusionParams
from policies.planning.cop_room_pomdp import CopUpperParams, build_cop_pomdp
from policies.planning.hierarchy import HierarchicalPolicy, HierarchyParams
from policies.planning.pbvi import AlphaPolicy
from policies.planning.room_graph_pomdp import UpperParams, build_upper_pomdp
from policies.planning.room_policy import RoomPolicy, StalePolicyError
from policies.planning.room_pomdp import RoomPOMDPParams, params_record

__all__ = ["FORMAT", "PolicySet", "StalePolicyError", "cop_record", "upper_record"]

FORMAT = "cnr-policy-set/1"


def _canonical(value: Any) -> Any:
    """JSON round trip, so stored and live records compare equal (tuples become lists)."""
    return json.loads(json.dumps(value))


def upper_record(params: UpperParams) -> dict[str, Any]:
    """Flat record of the upper parameters, keys prefixed ``upper.``."""
    return _canonical({f"upper.{k}": v for k, v in asdict(params).items()})


def cop_record(params: CopUpperParams) -> dict[str, Any]:
    """Flat record of the cop-aware upper parameters, keys prefixed ``cop.``."""
    return _canonical({f"cop.{k}": v for k, v in asdict(params).items()})


def _diff(what: str, stored: Mapping[str, Any], live: Mapping[str, Any]) -> list[str]:
    out = []
    for key in sorted(set(stored) | set(live)):
        a, b = stored.get(key, "<missing>"), live.get(key, "<missing>")
        if a != b:
            out.append(f"{what} parameter {key} differs (file {a!r}, now {b!r})")
    return out


@dataclass(frozen=True, slots=True)
class PolicySet:
    """Everything the hierarchy needs for one map, with what it was solved for."""

    map_name: str
    map_digest: str
    upper_params: UpperParams
    room_params: RoomPOMDPParams
    fusion_params: FusionParams
    upper_policy: AlphaPolicy
    room_policies: Mapping[str, RoomPolicy]
    info: dict[str, Any] = field(default_factory=dict)
    # The cop-aware upper policy (policies.planning.cop_room_pomdp) and what it was solved
    # for; None in sets solved before it existed (then only HierarchyParams(upper="rooms")).
    cop_params: CopUpperParams | None = None
    cop_policy: AlphaPolicy | None = None

    def hierarchy(self, world: Map, params: HierarchyParams | None = None) -> HierarchicalPolicy:
        """The hierarchical policy of this set on ``world`` (the upper models are rebuilt from
        the stored parameters: they are cheap and deterministic)."""
        if world.digest != self.map_digest:
            raise StalePolicyError(f"policy set for map digest {self.map_digest[:12]} used on "
                                   f"map {world.name!r} (digest {world.digest[:12]})")
        cop_model = None
        if params is not None and params.upper == "cop":
            if self.cop_policy is None or self.cop_params is None:
                raise StalePolicyError(f"policy set for map {world.name!r} has no cop-aware "
                                       "upper policy (HierarchyParams(upper='cop')); re-solve "
                                       "it (cnr solve)")
            cop_model = build_cop_pomdp(world, self.cop_params)
        return HierarchicalPolicy(world, build_upper_pomdp(world, self.upper_params),
                                  self.upper_policy, self.room_policies, params,
                                  cop_model=cop_model,
                                  cop_policy=self.cop_policy if cop_model else None,
                                  cop_params=self.cop_params)

    def sizes(self) -> dict[str, dict[str, Any]]:
        """Per room: alphas and mixands per alpha (min, mean, max)."""
        out = {}
        for name, p in self.room_policies.items():
            m = p.mixands_per_alpha()
            out[name] = {"alphas": p.n_alphas,
                         "mixands_per_alpha": [min(m), float(np.mean(m)), max(m)]}
        return out

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (rooms in the order given)."""
        return {
            "format": FORMAT,
            "map_name": self.map_name,
            "map_digest": self.map_digest,
            "params": {"upper": upper_record(self.upper_params),
                       "room": _canonical(params_record(self.room_params, self.fusion_params))},
            "upper": {"alphas": self.upper_policy.alphas.tolist(),
                      "actions": self.upper_policy.actions.tolist(),
                      "n_actions": self.upper_policy.n_actions},
            "rooms": {name: p.to_dict() for name, p in self.room_policies.items()},
            "info": _canonical(self.info),
            **({} if self.cop_policy is None or self.cop_params is None else {
                "cop_upper": {"params": cop_record(self.cop_params),
                              "alphas": self.cop_policy.alphas.tolist(),
                              "actions": self.cop_policy.actions.tolist(),
                              "n_actions": self.cop_policy.n_actions}}),
        }

    @staticmethod
    def from_dict(
        d: Mapping[str, Any],
        world: Map,
        upper_params: UpperParams | None = None,
        room_params: RoomPOMDPParams | None = None,
        fusion_params: FusionParams | None = None,
        cop_params: CopUpperParams | None = None,
    ) -> PolicySet:
        """Load a set for ``world`` and the live parameters (defaults when None); raise
        :class:`StalePolicyError` naming every difference (map digest, parameter, missing or
        extra rooms). A set without the cop-aware upper policy (``"cop_upper"``, solved
        before it existed) loads with ``cop_policy=None``."""
        up = upper_params or UpperParams()
        rp = room_params or RoomPOMDPParams()
        fp = fusion_params or FusionParams()
        if not isinstance(d, Mapping) or d.get("format") != FORMAT:
            got = d.get("format") if isinstance(d, Mapping) else type(d).__name__
            raise StalePolicyError(f"not a cnr policy set: format {got!r}, expected {FORMAT!r}")
        problems: list[str] = []
        if d["map_digest"] != world.digest:
            problems.append(f"map digest differs (file {d['map_digest'][:12]} for map "
                            f"{d['map_name']!r}, map {world.name!r} is {world.digest[:12]}): "
                            "the map changed since the policies were solved")
        room_rec = _canonical(params_record(rp, fp))
        problems += _diff("upper", d["params"]["upper"], upper_record(up))
        problems += _diff("room/fusion", d["params"]["room"], room_rec)
        cp = cop_params or CopUpperParams()
        cop = d.get("cop_upper")
        if cop is not None:
            problems += _diff("cop upper", cop["params"], cop_record(cp))
        rooms = d["rooms"]
        missing = [r for r in world.room_names() if r not in rooms]
        extra = sorted(set(rooms) - set(world.room_names()))
        if missing:
            problems.append(f"no policy for room(s) {missing}")
        if extra:
            problems.append(f"policies for room(s) {extra} that map {world.name!r} lacks")
        if problems:
            raise StalePolicyError(f"stale policy set for map {world.name!r}; re-solve it "
                                   "(cnr solve): " + "; ".join(problems))
        room_policies = {
            name: RoomPolicy.from_dict(rooms[name], world.digest, room_rec)
            for name in world.room_names()
        }
        u = d["upper"]
        upper = AlphaPolicy(np.asarray(u["alphas"], float), np.asarray(u["actions"], np.int64),
                            int(u["n_actions"]))
        n = len(world.room_names())
        if upper.alphas.shape[1] != n or upper.n_actions != n * n:
            raise StalePolicyError(f"upper policy has shape {upper.alphas.shape} and "
                                   f"{upper.n_actions} actions; map {world.name!r} has {n} rooms")
        cop_policy = None
        if cop is not None:
            cop_policy = AlphaPolicy(np.asarray(cop["alphas"], float),
                                     np.asarray(cop["actions"], np.int64), int(cop["n_actions"]))
            if cop_policy.alphas.shape[1] != n * n + 1 or cop_policy.n_actions != n * n:
                raise StalePolicyError(f"cop upper policy has shape {cop_policy.alphas.shape} "
                                       f"and {cop_policy.n_actions} actions; map {world.name!r} "
                                       f"has {n} rooms")
        return PolicySet(str(d["map_name"]), str(d["map_digest"]), up, rp, fp, upper,
                         room_policies, dict(d.get("info", {})),
                         cp if cop is not None else None, cop_policy)
