"""The aggregation of sweep folders into Table III (against hand-computed statistics), and
the ball streams that keep evaluation balls out of training."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from ttrl.training.aggregate import (
    ERROR_FILE,
    aggregate,
    aggregate_sweep,
    check_target,
    find_runs,
    read_result,
    table_spec,
)
from ttrl.training.evaluation import STREAMS, batch_seed


def _run_folder(
    root: Path,
    name: str,
    row: str,
    seed: int,
    hit: float | None,
    ret: float | None,
    dist: float | None,
    episodes: int = 1000,
) -> Path:
    """A run folder as Hydra + run_training write it (rates in [0, 1], distance in m)."""
    d = root / name
    (d / ".hydra").mkdir(parents=True)
    (d / ".hydra" / "config.yaml").write_text(
        f"seed: {seed}\nagent:\n  name: {row.split('_')[0]}\ntrain:\n  episodes: 300\n"
    )
    (d / ".hydra" / "hydra.yaml").write_text(
        f"hydra:\n  runtime:\n    choices:\n      experiment: table3\n"
        f"      experiment@_global_: {row}\n"
    )
    if hit is not None:
        res = {
            "episodes": episodes,
            "hits": round(hit * episodes),
            "hit_rate": hit,
            "return_rate": ret,
            "distance_mean": dist,
            "meta": {"eval_seed": 2024},
        }
        (d / "eval_torch_1000ep_seed2024.json").write_text(json.dumps(res))
    return d


SPEC = {
    "name": "table3",
    "title": "t",
    "source": "paper",
    "rows": {
        "a": {
            "label": "A",
            "episodes": "N.A.",
            "paper": {"hit": 85.8, "return": 71.8, "distance": 24},
        },
        "b": {
            "label": "B",
            "episodes": "300",
            "paper": {"hit": 96.9, "return": 80.4, "distance": 33},
        },
        "c": {
            "label": "C",
            "episodes": "1,500",
            "paper": {"hit": 98.4, "return": 93.6, "distance": 20},
        },
    },
    "targets": ["a.return >= 71.8", "b.hit > a.hit", "b.distance <= 20", "c.return > a.return"],
}


def _hand_t(values: list[float]) -> tuple[float, float, float]:
    """Mean and 95 % Student-t interval by scipy, independent of the code under test."""
    v = np.asarray(values)
    lo, hi = stats.t.interval(0.95, len(v) - 1, loc=v.mean(), scale=stats.sem(v))
    return float(v.mean()), float(lo), float(hi)


def test_aggregate_against_hand_computed_t_intervals(tmp_path: Path) -> None:
    a = [(0.80, 0.70, 0.25), (0.84, 0.73, 0.22), (0.79, 0.66, 0.30)]
    b = [(0.95, 0.81, 0.31), (0.97, 0.86, 0.35), (0.90, 0.75, None), (0.99, 0.90, 0.18)]
    for i, (h, r, d) in enumerate(a):
        _run_folder(tmp_path, f"a_seed{i}", "a", i, h, r, d)
    for i, (h, r, d) in enumerate(b):
        _run_folder(tmp_path, f"b_seed{i}", "b", i, h, r, d)
    _run_folder(tmp_path, "b_seed9", "b", 9, None, None, None)  # failed run
    (tmp_path / "b_seed9" / ERROR_FILE).write_text("RuntimeError: boom\n")
    _run_folder(tmp_path, "zz_seed0", "zz", 0, 0.5, 0.5, 0.1)  # not a table row
    table = aggregate_sweep(tmp_path, SPEC)
    rows = {r.row: r for r in table.rows}
    assert rows["a"].seeds == [0, 1, 2] and rows["b"].seeds == [0, 1, 2, 3]
    for key, runs in (("a", a), ("b", b)):
        for m, col in (("hit", 0), ("return", 1), ("distance", 2)):
            vals = [100 * x[col] for x in runs if x[col] is not None]
            mean, lo, hi = _hand_t(vals)
            if m != "distance":  # a rate's interval is clipped to [0, 100]
                lo, hi = max(lo, 0.0), min(hi, 100.0)
            s = rows[key].stats[m]
            assert s.n == len(vals)
            assert s.mean == pytest.approx(mean, rel=1e-12)
            assert (s.lo, s.hi) == pytest.approx((lo, hi), rel=1e-12)
    # Hand numbers for row a's return: mean 69.667, t(0.975, 2) = 4.302653.
    sd = float(np.std([70.0, 73.0, 66.0], ddof=1))
    assert rows["a"].stats["return"].hi == pytest.approx(69.6667 + 4.302653 * sd / 3**0.5, 1e-4)
    assert rows["c"].stats["hit"].n == 0 and math.isnan(rows["c"].stats["hit"].mean)
    assert [(f.row, f.seed, f.error) for f in table.failed] == [("b", 9, "RuntimeError: boom")]
    assert [x.row for x in table.extra] == ["zz"]
    met = {t.expr: t.met for t in table.targets}
    assert met == {
        "a.return >= 71.8": False,  # 69.7
        "b.hit > a.hit": True,
        "b.distance <= 20": False,  # 28.0
        "c.return > a.return": None,  # row c has no runs
    }
    # The CSV holds the same numbers, the per-seed values and the paper's.
    with (tmp_path / "table3.csv").open() as f:
        lines = {r["row"]: r for r in csv.DictReader(f)}
    assert float(lines["b"]["return_mean"]) == pytest.approx(np.mean([81, 86, 75, 90]), abs=1e-3)
    assert lines["b"]["distance_per_seed"] == "31.000;35.000;;18.000"
    assert lines["a"]["paper_return"] == "71.8" and lines["c"]["n_seeds"] == "0"
    md = (tmp_path / "table3.md").read_text()
    assert "| A | N.A. | 3 |" in md and "85.8 / 71.8 / 24" in md
    assert "b seed 9" in md and "boom" in md and "**no**" in md


def test_intervals_are_clipped_to_the_metrics_range(tmp_path: Path) -> None:
    # Two seeds: t(0.975, 1) = 12.706 makes the raw interval of the return [-124.6, 173.9].
    for i, (h, r, d) in enumerate([(0.658, 0.364, 0.377), (0.691, 0.129, 0.404)]):
        _run_folder(tmp_path, f"a_seed{i}", "a", i, h, r, d)
    s = {r.row: r for r in aggregate_sweep(tmp_path, SPEC).rows}["a"].stats
    mean, lo, hi = _hand_t([36.4, 12.9])
    assert lo < 0 < 100 < hi  # the unclipped hand interval leaves [0, 100]
    assert s["return"].mean == pytest.approx(mean) and (s["return"].lo, s["return"].hi) == (0, 100)
    mean, lo, hi = _hand_t([65.8, 69.1])  # inside [0, 100]: unchanged
    assert (s["hit"].lo, s["hit"].hi) == pytest.approx((lo, hi))
    assert s["distance"].lo >= 0.0


def test_read_result_and_targets_errors(tmp_path: Path) -> None:
    d = _run_folder(tmp_path, "r", "hybrid_rl_300", 3, 0.5, 0.25, 0.2, episodes=20)
    r = read_result(d)
    assert (r.row, r.seed, r.episodes, r.hit, r.ret, r.distance, r.eval_seed) == (
        "hybrid_rl_300",
        3,
        20,
        50.0,
        25.0,
        pytest.approx(20.0),
        2024,
    )
    (d / "eval_pybullet_20ep_seed2024.json").write_text("{}")
    with pytest.raises(ValueError, match="several results"):
        read_result(d)
    with pytest.raises(FileNotFoundError, match="sweep directory"):
        find_runs(tmp_path / "missing")
    with pytest.raises(ValueError, match="target"):
        check_target("a.return ~ 3", {})
    with pytest.raises(ValueError, match="metric|not"):
        check_target("a.speed > 3", {})
    assert check_target("a.hit <= 50", {"a": {"hit": 50.0}}).met is True
    # Two runs of one seed in one row: two sweeps mixed up, refused.
    runs = [read_result(_run_folder(tmp_path, f"x{i}", "a", 0, 0.5, 0.5, 0.1)) for i in range(2)]
    with pytest.raises(ValueError, match="several runs of one seed"):
        aggregate(runs, SPEC)


def test_table3_spec_lists_the_papers_numbers() -> None:
    spec = table_spec("table3")
    paper = {  # rows beyond the paper (hybrid_rl_mb_*) have no paper numbers
        k: tuple(v["paper"][m] for m in ("hit", "return", "distance"))
        for k, v in spec["rows"].items()
        if "paper" in v
    }
    assert paper == {  # Table III of the paper
        "model_based": (85.8, 71.8, 24),
        "model_based_no_safety": (52.9, 45.5, 21),
        "pure_rl_4k": (90.8, 83.4, 27),
        "pure_rl_8k": (98.4, 93.1, 27),
        "hybrid_rl_300": (96.9, 80.4, 33),
        "hybrid_rl_1500": (98.4, 93.6, 20),
    }
    for t in spec["targets"]:
        check_target(t, {})  # every target parses
    # every row's label is whole (an unquoted comma in a YAML flow mapping cuts it short)
    for row, v in spec["rows"].items():
        label = v["label"]
        assert label.count("(") == label.count(")"), row
        assert set(v) <= {"label", "episodes", "paper"}, row
    assert spec["rows"]["hybrid_rl_mb_dyna_1500"]["label"] == "Hybrid RL (model-based prior, Dyna)"


# ---------------------------------------------------------------------- ball streams
def test_torch_generator_keeps_only_32_bits() -> None:
    """Why the stream lives in the low bits: seeds equal mod 2**32 draw the same numbers."""
    g = torch.Generator()
    draws = [torch.rand(4, generator=g.manual_seed(s)) for s in (12345, 12345 + 2**32 * 7)]
    assert torch.equal(*draws)


@settings(max_examples=300, deadline=None)
@given(
    st.integers(0, 2**63 - 1),
    st.integers(0, 10**6),
    st.integers(0, 2**63 - 1),
    st.integers(0, 10**6),
)
def test_streams_never_share_a_generator_seed(s1: int, k1: int, s2: int, k2: int) -> None:
    """Any training batch of any run vs any evaluation or validation batch: the 32 bits that
    torch's generator keeps differ (the stream code in the lowest two)."""
    seen = {}
    for stream in STREAMS:
        for s, k in ((s1, k1), (s2, k2)):
            v = batch_seed(s, k, stream)
            assert 0 <= v < 2**62
            seen.setdefault(stream, set()).add(v % 2**32)
    assert not seen["train"] & seen["eval"]
    assert not seen["train"] & seen["validation"]
    assert not seen["eval"] & seen["validation"]


def test_training_with_the_eval_seed_never_sees_evaluation_balls() -> None:
    """Launched balls: a run trained with seed = eval_seed = 2024 (the old derivation gave it
    exactly the evaluation balls), and the table's seeds 0-4, against the evaluation balls."""
    from ttrl.envs import TableTennisEnv

    env = TableTennisEnv(batch_size=50)

    def launches(seed: int, index: int, stream: str) -> torch.Tensor:
        env.set_seed(batch_seed(seed, index, stream))
        td = env.reset()
        return torch.cat([td["ball_pos"], td["ball_vel"]], -1)

    evaluation = torch.cat([launches(2024, i, "eval") for i in range(2)])
    assert torch.equal(evaluation[:50], launches(2024, 0, "eval"))  # deterministic
    for seed in (2024, 0, 1, 2, 3, 4):
        train = torch.cat([launches(seed, k, "train") for k in range(2)])
        # No training ball equals any evaluation ball (all 6 numbers; pairwise).
        same = (train[:, None, :] == evaluation[None, :, :]).all(-1)
        assert not same.any(), seed
    with pytest.raises(ValueError, match="stream"):
        batch_seed(0, 0, "test")


def test_learning_curves_against_hand_computed_bands(tmp_path: Path) -> None:
    from ttrl.training.aggregate import curve_stats, write_curves

    curves = {  # seed -> (episodes, hit, return, distance) as trainer.py writes them
        0: ([100, 200, 300], [0.5, 0.6, 0.7], [0.2, 0.3, 0.5], [0.4, 0.3, 0.2]),
        1: ([100, 200, 300], [0.4, 0.7, 0.9], [0.1, 0.4, 0.6], [None, 0.35, 0.25]),
        2: ([100, 200], [0.45, 0.65], [0.15, 0.35], [0.5, 0.32]),  # a shorter run
    }
    for seed, (eps, hit, ret, dist) in curves.items():
        d = _run_folder(tmp_path, f"h_seed{seed}", "hybrid_rl_1500", seed, 0.9, 0.8, 0.2)
        points = [
            {"episodes": e, "hit_rate": h, "return_rate": r, "distance_mean": x}
            for e, h, r, x in zip(eps, hit, ret, dist, strict=True)
        ]
        (d / "validation.json").write_text(json.dumps({"points": points}))
    _run_folder(tmp_path, "p_seed0", "pure_rl_8k", 0, 0.5, 0.4, 0.3)  # no curve
    runs = find_runs(tmp_path)
    spec = {"name": "fig4", "rows": {"hybrid_rl_1500": "Hybrid RL", "pure_rl_8k": "Pure RL"}}
    st = curve_stats(runs, spec)
    assert list(st) == ["hybrid_rl_1500"]  # the row without curves is left out
    c = st["hybrid_rl_1500"]
    assert c["episodes"].tolist() == [100, 200]  # where every seed has a point
    mean, lo, hi = _hand_t([60.0, 70.0, 65.0])
    assert c["hit_mean"][1] == pytest.approx(mean)
    assert (c["hit_lo"][1], c["hit_hi"][1]) == pytest.approx((lo, hi))
    mean, lo, hi = _hand_t([40.0, 50.0])  # seed 1 returned no ball at 100
    assert c["distance_n"][0] == 2 and c["distance_mean"][0] == pytest.approx(mean)
    assert c["distance_hi"][0] == pytest.approx(hi)
    png, csv_path = write_curves(runs, spec, tmp_path)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with csv_path.open() as f:
        lines = list(csv.DictReader(f))
    assert [(r["row"], r["episodes"]) for r in lines] == [
        ("hybrid_rl_1500", "100"),
        ("hybrid_rl_1500", "200"),
    ]
    assert float(lines[0]["return_mean"]) == pytest.approx(15.0)


def test_runs_record_and_table_flags_the_code_they_ran(tmp_path: Path) -> None:
    import subprocess

    from ttrl.training.aggregate import code_version

    root = Path(__file__).resolve().parents[2]
    head = subprocess.run(
        ["git", "-C", str(root), "rev-parse", "--short=12", "HEAD"],
        capture_output=True,
        text=True,
    ).stdout.strip()
    assert code_version().split("+")[0] == (head or "unknown")
    for i, code in enumerate(["aaa", "aaa", "bbb"]):
        d = _run_folder(tmp_path / "mixed", f"a_seed{i}", "a", i, 0.8, 0.7, 0.2)
        (d / "timing.json").write_text(json.dumps({"wall_s": 5.0, "code": code}))
    table = aggregate_sweep(tmp_path / "mixed", SPEC)
    assert [x.code for x in table.rows[0].runs] == ["aaa", "aaa", "bbb"]
    assert (
        "**Runs from different code**: `aaa`, `bbb`"
        in (tmp_path / "mixed" / "table3.md").read_text()
    )
    d = _run_folder(tmp_path / "one", "a_seed0", "a", 0, 0.8, 0.7, 0.2)
    (d / "timing.json").write_text(json.dumps({"wall_s": 5.0, "code": "ccc"}))
    aggregate_sweep(tmp_path / "one", SPEC)
    assert "Code: ttrl at commit `ccc` (every run)." in (tmp_path / "one" / "table3.md").read_text()
