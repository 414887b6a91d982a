"""The config mechanism changes no value: every config a user composes (each experiment row,
agent, env, train and entry point config) and every object a run builds from it (env, agent,
TD3 and train settings, the arm) equal what commit 2986575 composed and built, the commit
of the frozen Table III sweep (written by ``python tests/config/_composed.py``).

Keys added since (a new setting whose default keeps the old behaviour) are allowed; a
changed or removed value is not, except where a value became what it named: the agent's
``world_model: identified`` is the composed conf/world_model/identified.yaml now (Hydra
selects it instead of library code reading it by name). The hybrid agents' ``world_model``
(identified, like the model-based agent's) is such an added key: before it they predicted
their hitting point with the simulator's own ball.

Values changed on purpose since that commit are listed in ``CHANGED`` (path in a case ->
the new value, in every case that has the path) and ``CHANGED_IN`` (case -> path -> value, in
that case only); every other value must still equal the snapshot.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest
from _composed import _cases, built, composed

from ttrl.training.store import load_config

SNAPSHOT = json.loads((Path(__file__).parent / "composed_2986575.json").read_text())

# The arm's rest pose, chosen on training balls by experiments/rest_pose.py (the earlier one:
# [0, 0, 45, 0, 45, 0] deg); written out here, not read from the code under test.
_REST_DEG = [0.0, 10.0, 45.0, 0.0, 35.0, 0.0]
CHANGED: dict[tuple[str, ...], Any] = {
    ("composed", "robot", "home_deg"): _REST_DEG,
    ("built", "arm", "home"): [math.radians(v) for v in _REST_DEG],
}
# Hybrid RL 300's pull to the box centre, re-chosen on validation balls at the rest pose
# above (actor_reg 10: 73.2 % vs 3: 67.7 %, RESULTS.md); the snapshot's value was 3.0.
# Table III's targets: the ten, then (session 6) the Hybrid ones again on the rows
# with Dyna (hybrid_rl_dyna_300/1500, beyond the paper's TD3).
_TARGETS = [
    "model_based_no_safety.hit < model_based.hit",
    "model_based_no_safety.return < model_based.return",
    "model_based.return >= 71.8",
    "hybrid_rl_300.return >= 80.4",
    "hybrid_rl_1500.return >= 93.6",
    "hybrid_rl_1500.distance <= 20",
    "pure_rl_4k.return >= 83.4",
    "pure_rl_8k.return >= 93.1",
    "hybrid_rl_300.return > pure_rl_4k.return",
    "hybrid_rl_1500.return > pure_rl_8k.return",
    "hybrid_rl_dyna_300.return >= 80.4",
    "hybrid_rl_dyna_1500.return >= 93.6",
    "hybrid_rl_dyna_1500.distance <= 20",
    "hybrid_rl_dyna_300.return > pure_rl_4k.return",
    "hybrid_rl_dyna_1500.return > pure_rl_8k.return",
]
CHANGED_IN: dict[str, dict[tuple[str, ...], Any]] = {
    "experiment=hybrid_rl_300": {
        ("composed", "agent", "td3", "actor_reg"): 10.0,
        ("built", "td3", "actor_reg"): 10.0,
    },
    "experiment=table3": {("composed", "table", "targets"): _TARGETS},
    # Pure RL 8k keeps its real balls and their hindsight copies (td3.relabel_targets, an
    # added key, session 7: 8,000 x ~3 transitions); the snapshot's buffer held 20,000.
    "experiment=pure_rl_8k": {
        ("composed", "agent", "td3", "buffer_size"): 50000,
        ("built", "td3", "buffer_size"): 50000,
    },
}


def _with_changes(case: dict[str, Any], name: str = "") -> dict[str, Any]:
    """The snapshot case ``name`` with the ``CHANGED`` values in place where it has the path,
    then its own ``CHANGED_IN`` values."""
    out = json.loads(json.dumps(case))
    for path, value in {**CHANGED, **CHANGED_IN.get(name, {})}.items():
        node = out
        for key in path[:-1]:
            node = node.get(key) if isinstance(node, dict) else None
        if isinstance(node, dict) and path[-1] in node:
            node[path[-1]] = value
    return out


def _named_to_composed(cfg: Any) -> Any:
    """``cfg`` with each ``world_model: <name>`` replaced by the world model it names."""
    if isinstance(cfg, dict):
        return {
            k: load_config("world_model", v)
            if k == "world_model" and isinstance(v, str)
            else _named_to_composed(v)
            for k, v in cfg.items()
        }
    return [_named_to_composed(v) for v in cfg] if isinstance(cfg, list) else cfg


def _differences(want: Any, got: Any, path: str = "") -> list[str]:
    """Where ``got`` differs from ``want`` (keys only in ``got`` allowed)."""
    if isinstance(want, dict):
        if not isinstance(got, dict):
            return [f"{path}: {got!r} is not a mapping"]
        out = []
        for k, v in want.items():
            if k not in got:
                out.append(f"{path}.{k}: missing")
            else:
                out += _differences(v, got[k], f"{path}.{k}")
        return out
    if isinstance(want, list):
        if not isinstance(got, list | tuple) or len(got) != len(want):
            return [f"{path}: {got!r} != {want!r}"]
        pairs = enumerate(zip(want, got, strict=True))
        return [d for i, (a, b) in pairs for d in _differences(a, b, f"{path}[{i}]")]
    number = int | float
    if isinstance(want, number) and isinstance(got, number) and bool not in (type(want), type(got)):
        # 5 and 5.0 are one value (a typed schema field turns an int into a float); a value
        # computed from the arm (the rest pose's rpy) may differ in its last bit or two
        same = math.isclose(want, got, rel_tol=1e-12, abs_tol=1e-12) or (
            math.isnan(want) and math.isnan(got)
        )
        return [] if same else [f"{path}: {got!r} != {want!r}"]
    return [] if type(got) is type(want) and got == want else [f"{path}: {got!r} != {want!r}"]


def test_the_comparison_sees_a_change() -> None:
    want = {"a": {"b": [1.0, 2.0]}, "c": "x"}
    assert _differences(want, {"a": {"b": [1.0, 2.0]}, "c": "x", "new": 1}) == []
    assert _differences(want, {"a": {"b": [1.0, 2.5]}, "c": "x"}) == [".a.b[1]: 2.5 != 2.0"]
    assert _differences(want, {"a": {"b": [1.0, 2.0]}}) == [".c: missing"]
    assert _differences({"t": True}, {"t": 1}) == [".t: 1 != True"]
    assert _differences({"n": 5}, {"n": 5.0}) == []
    assert _differences({"x": 0.1}, {"x": 0.1 + 1e-9}) == [".x: 0.100000001 != 0.1"]


def test_every_snapshot_case_is_still_composed() -> None:
    assert set(SNAPSHOT) <= set(_cases())
    assert set(CHANGED_IN) <= set(SNAPSHOT)


@pytest.mark.parametrize("case", sorted(SNAPSHOT))
def test_composed_and_built_configs_are_unchanged(case: str) -> None:
    name, overrides = _cases()[case]
    cfg = composed(name, overrides)
    got = {"composed": cfg, "built": json.loads(json.dumps(built(cfg)))}
    diff = _differences(_named_to_composed(_with_changes(SNAPSHOT[case], case)), got)
    assert not diff, diff[:20]
