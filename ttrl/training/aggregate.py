"""From a sweep directory to a results table: the one place that reads run folders.

A run folder is what ``experiments/train.py`` (or ``experiments/reproduce.py``) writes for
one Hydra job: ``.hydra/config.yaml`` (seed, agent), ``.hydra/hydra.yaml`` (the experiment
chosen) and the results JSON ``eval_*.json``. :func:`read_result` is the only function that
knows the JSON's keys. :func:`aggregate` groups the runs of a sweep by row (the experiment
of ``+experiment@_global_=<row>``), takes the mean over seeds of each run's hit rate, return
rate and mean landing distance with a 95 % Student-t interval across seeds, and sets the
paper's numbers beside them; :func:`write_tables` writes ``<name>.md`` and ``<name>.csv``.
The table's rows, the paper's numbers and the targets come from the experiment config's
``table`` node (``conf/experiment/table3.yaml``).

    python experiments/aggregate.py multirun/table3/<date>             # table3.md / .csv
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
import operator
import re
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import OmegaConf

from ttrl.config import conf_dir
from ttrl.training.stats import t_interval

METRICS = ("hit", "return", "distance")  # percent, percent, cm: a table's default columns
# Every metric a table may list (its ``metrics`` key): Table IV adds the longest rally.
ALL_METRICS = (*METRICS, "rally")
UNITS = {"hit": "%", "return": "%", "distance": "cm", "rally": "balls"}
HEADERS = {
    "hit": "hit %",
    "return": "return %",
    "distance": "distance [cm]",
    "rally": "longest rally",
}
# The range a metric can take: a Student-t interval over few seeds can reach past it (e.g. a
# return rate of 13 and 36 % gives [-125, 174]); the interval is clipped to it.
RANGES = {
    "hit": (0.0, 100.0),
    "return": (0.0, 100.0),
    "distance": (0.0, math.inf),
    "rally": (0.0, math.inf),
}
ERROR_FILE = "error.txt"  # written by experiments/reproduce.py when a run fails
TIMING_FILE = "timing.json"  # {"wall_s", "code"} of a run / {"wall_s"} of the sweep
_OPS: dict[str, Callable[[float, float], bool]] = {
    "<=": operator.le,
    ">=": operator.ge,
    "<": operator.lt,
    ">": operator.gt,
}


@dataclass(frozen=True)
class RunResult:
    """One run of a sweep: its row, seed and evaluation (percent and cm; NaN if absent).

    ``error`` is None for a run with a results JSON, else why there is none."""

    path: Path
    row: str
    seed: int
    episodes: int = 0
    hit: float = math.nan
    ret: float = math.nan
    distance: float = math.nan
    eval_seed: int | None = None
    rally: float = math.nan  # longest run of consecutive returns in the evaluation order
    wall_s: float = math.nan
    code: str = "unknown"  # the commit of the ttrl that ran it (code_version)
    error: str | None = None

    def metric(self, name: str) -> float:
        return {
            "hit": self.hit,
            "return": self.ret,
            "distance": self.distance,
            "rally": self.rally,
        }[name]


@dataclass(frozen=True)
class Stat:
    """Mean over seeds with its 95 % Student-t interval (NaN with fewer than 2 values),
    clipped to the metric's range ``bounds``."""

    mean: float
    lo: float
    hi: float
    n: int

    @classmethod
    def of(
        cls, values: Sequence[float], bounds: tuple[float, float] = (-math.inf, math.inf)
    ) -> Stat:
        v = np.asarray([x for x in values if math.isfinite(x)], dtype=float)
        if v.size == 0:
            return cls(math.nan, math.nan, math.nan, 0)
        lo, hi = t_interval(v)
        if math.isfinite(lo):
            lo, hi = max(lo, bounds[0]), min(hi, bounds[1])
        return cls(float(v.mean()), lo, hi, int(v.size))

    def text(self, digits: int = 1) -> str:
        if not math.isfinite(self.mean):
            return "n/a"
        if not math.isfinite(self.lo):
            return f"{self.mean:.{digits}f}"
        return f"{self.mean:.{digits}f} [{self.lo:.{digits}f}, {self.hi:.{digits}f}]"


@dataclass
class RowSummary:
    """A table row: the runs of one experiment over seeds."""

    row: str
    label: str
    episodes: str
    paper: dict[str, float]
    runs: list[RunResult]
    stats: dict[str, Stat] = field(default_factory=dict)

    @property
    def seeds(self) -> list[int]:
        return [r.seed for r in self.runs]


@dataclass(frozen=True)
class Target:
    """A claim on the table's means, e.g. ``model_based.return >= 71.8``."""

    expr: str
    lhs: float
    rhs: float
    met: bool | None  # None: a side is missing (row not run or no value)


@dataclass
class Table:
    name: str
    title: str
    source: str
    rows: list[RowSummary]
    targets: list[Target]
    failed: list[RunResult]
    extra: list[RunResult]  # runs of rows the table does not list
    wall_s: float = math.nan
    metrics: tuple[str, ...] = METRICS  # the columns (spec ``metrics``)


# ---------------------------------------------------------------------- reading run folders
def read_result(run_dir: str | Path) -> RunResult:
    """The row, seed and evaluation of one run folder (the only reader of the results JSON).

    Reads ``eval_*.json`` (keys ``episodes``, ``hit_rate``, ``return_rate``,
    ``distance_mean`` [m], ``longest_rally``, ``meta.eval_seed``), ``.hydra/config.yaml`` (``seed``,
    ``agent.name``, ``train.episodes``) and ``.hydra/hydra.yaml`` (the experiment chosen).
    A run without results gets ``error`` (from ``error.txt`` if the run wrote one).
    """
    run_dir = Path(run_dir)
    hydra_dir = run_dir / ".hydra"
    cfg = OmegaConf.load(hydra_dir / "config.yaml")
    seed = int(cfg.get("seed", 0))
    row = _row_name(run_dir, cfg)
    timing_file = run_dir / TIMING_FILE
    timing = json.loads(timing_file.read_text()) if timing_file.is_file() else {}
    wall = float(timing.get("wall_s", math.nan))
    code = str(timing.get("code", "unknown"))
    files = sorted(run_dir.glob("eval_*.json"))
    if not files:
        err = run_dir / ERROR_FILE
        reason = err.read_text().strip() if err.is_file() else "no results JSON (not finished?)"
        return RunResult(run_dir, row, seed, wall_s=wall, code=code, error=reason)
    if len(files) > 1:
        raise ValueError(f"{run_dir}: several results files {[f.name for f in files]}")
    res = json.loads(files[0].read_text())

    def num(key: str, scale: float) -> float:
        v = res.get(key)
        return math.nan if v is None else scale * float(v)

    return RunResult(
        path=run_dir,
        row=row,
        seed=seed,
        episodes=int(res["episodes"]),
        hit=num("hit_rate", 100.0),
        ret=num("return_rate", 100.0),
        distance=num("distance_mean", 100.0),
        rally=num("longest_rally", 1.0),
        eval_seed=(res.get("meta") or {}).get("eval_seed"),
        wall_s=wall,
        code=code,
    )


def code_version() -> str:
    """The git commit of the imported ``ttrl`` (``+dirty`` with uncommitted changes to tracked
    files; ``unknown`` outside a git checkout): what a run really executed, whatever the
    working directory it was started from."""
    import subprocess

    root = Path(__file__).resolve().parents[2]

    def git(*args: str) -> str:
        cmd = ["git", "-C", str(root), *args]
        return subprocess.run(
            cmd, capture_output=True, text=True, timeout=20, check=True
        ).stdout.strip()

    try:
        head = git("rev-parse", "--short=12", "HEAD")
        dirty = git("status", "--porcelain", "--untracked-files=no")
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return f"{head}+dirty" if dirty else head


VALIDATION_FILE = "validation.json"  # ttrl.training.trainer's learning curve of a run


def read_curve(run_dir: str | Path) -> dict[str, np.ndarray] | None:
    """A run's learning curve (``validation.json``): ``episodes`` and the validation ``hit``,
    ``return`` [%] and ``distance`` [cm] (NaN where no ball was returned); None without one."""
    path = Path(run_dir) / VALIDATION_FILE
    if not path.is_file():
        return None
    points = json.loads(path.read_text())["points"]

    def col(key: str, scale: float) -> np.ndarray:
        return np.array([math.nan if q[key] is None else scale * q[key] for q in points])

    return {
        "episodes": np.array([int(q["episodes"]) for q in points]),
        "hit": col("hit_rate", 100.0),
        "return": col("return_rate", 100.0),
        "distance": col("distance_mean", 100.0),
    }


def _row_name(run_dir: Path, cfg: Any) -> str:
    """The experiment a run belongs to: ``+experiment@_global_=<row>`` (a table sweep),
    else ``+experiment=<row>``, else ``<agent>_<train.episodes>``."""
    hydra_file = run_dir / ".hydra" / "hydra.yaml"
    if hydra_file.is_file():
        choices = OmegaConf.load(hydra_file).hydra.runtime.choices
        for key in ("experiment@_global_", "experiment"):
            if choices.get(key):
                return str(choices[key])
    agent = cfg.get("agent", {}).get("name", "agent")
    return f"{agent}_{cfg.get('train', {}).get('episodes', '?')}"


def find_runs(sweep_dir: str | Path) -> list[RunResult]:
    """Every run folder (one with ``.hydra/config.yaml``) below ``sweep_dir``."""
    sweep_dir = Path(sweep_dir)
    if not sweep_dir.is_dir():
        raise FileNotFoundError(f"sweep directory not found: {sweep_dir}")
    dirs = sorted(p.parent.parent for p in sweep_dir.rglob(".hydra/config.yaml"))
    return [read_result(d) for d in dirs]


# ---------------------------------------------------------------------- the table
def experiment_node(name: str, key: str) -> dict[str, Any] | None:
    """Node ``key`` (``table`` or ``curves``) of experiment ``name`` as composed by Hydra
    (``+experiment=<name>``, its defaults included); None if it has none."""
    from ttrl.training.store import compose

    if not (conf_dir() / "experiment" / f"{name}.yaml").is_file():
        raise FileNotFoundError(f"no experiment config conf/experiment/{name}.yaml")
    return node(compose("config", [f"+experiment={name}"]), key)


def table_spec(name: str) -> dict[str, Any]:
    """The ``table`` node of ``conf/experiment/<name>.yaml`` (rows, paper numbers, targets)."""
    spec = experiment_node(name, "table")
    if spec is None:
        raise ValueError(f"experiment {name} has no 'table' node")
    return spec


def aggregate(
    runs: Sequence[RunResult], spec: Mapping[str, Any], wall_s: float = math.nan
) -> Table:
    """Group ``runs`` into the rows of ``spec`` (a ``table`` node) with per-row statistics
    over seeds and the targets checked on the means."""
    rows: list[RowSummary] = []
    spec_rows: Mapping[str, Any] = spec.get("rows") or {}
    metrics = tuple(spec.get("metrics") or METRICS)
    bad = [m for m in metrics if m not in ALL_METRICS]
    if bad:
        raise ValueError(f"table metrics: unknown {bad}; known: {list(ALL_METRICS)}")
    ok = [r for r in runs if r.error is None]
    for key, info in spec_rows.items():
        mine = sorted((r for r in ok if r.row == key), key=lambda r: r.seed)
        seeds = [r.seed for r in mine]
        if len(set(seeds)) != len(seeds):
            raise ValueError(f"row {key}: several runs of one seed ({seeds}); one sweep per table")
        summary = RowSummary(
            row=key,
            label=str(info.get("label", key)),
            episodes=str(info.get("episodes", "")),
            paper={k: float(v) for k, v in (info.get("paper") or {}).items()},
            runs=mine,
        )
        summary.stats = {m: Stat.of([r.metric(m) for r in mine], RANGES[m]) for m in metrics}
        rows.append(summary)
    means = {r.row: {m: r.stats[m].mean for m in metrics} for r in rows}
    targets = [check_target(t, means) for t in spec.get("targets") or []]
    return Table(
        name=str(spec.get("name", "table")),
        title=str(spec.get("title", "")),
        source=str(spec.get("source", "")),
        rows=rows,
        targets=targets,
        failed=[r for r in runs if r.error is not None],
        extra=[r for r in ok if r.row not in spec_rows],
        wall_s=wall_s,
        metrics=metrics,
    )


_TARGET = re.compile(r"^\s*(\S+)\s*(<=|>=|<|>)\s*(\S+)\s*$")


def check_target(expr: str, means: Mapping[str, Mapping[str, float]]) -> Target:
    """Evaluate ``"<row>.<metric> <op> <row>.<metric> | <number>"`` on the row means."""
    m = _TARGET.match(expr)
    if m is None:
        raise ValueError(f"target {expr!r}: expected '<row>.<metric> <op> <value>'")

    def side(text: str) -> float:
        try:
            return float(text)
        except ValueError:
            pass
        row, _, metric = text.rpartition(".")
        if metric not in ALL_METRICS or not row:
            raise ValueError(f"target {expr!r}: {text!r} is not <row>.<{'|'.join(ALL_METRICS)}>")
        return means.get(row, {}).get(metric, math.nan)

    lhs, rhs = side(m.group(1)), side(m.group(3))
    met = _OPS[m.group(2)](lhs, rhs) if math.isfinite(lhs) and math.isfinite(rhs) else None
    return Target(expr.strip(), lhs, rhs, met)


# ---------------------------------------------------------------------- writing
def _num(x: float, digits: int = 2) -> str:
    return "" if not math.isfinite(x) else f"{x:.{digits}f}"


def write_tables(table: Table, out_dir: str | Path) -> tuple[Path, Path]:
    """Write ``<name>.md`` (summary, per-seed values, targets) and ``<name>.csv`` (one line
    per row: means, interval bounds, per-seed values, paper numbers)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    md, csv_path = out_dir / f"{table.name}.md", out_dir / f"{table.name}.csv"
    md.write_text(markdown(table))
    with csv_path.open("w", newline="") as f:
        w = csv.writer(f)
        head = ["row", "label", "train_episodes", "n_seeds", "seeds"]
        for m in table.metrics:
            head += [f"{m}_mean", f"{m}_ci95_lo", f"{m}_ci95_hi", f"{m}_per_seed"]
        head += [f"paper_{m}" for m in table.metrics]
        w.writerow(head)
        for r in table.rows:
            line: list[Any] = [r.row, r.label, r.episodes, len(r.runs), ";".join(map(str, r.seeds))]
            for m in table.metrics:
                s = r.stats[m]
                line += [
                    _num(s.mean, 3),
                    _num(s.lo, 3),
                    _num(s.hi, 3),
                    ";".join(_num(x.metric(m), 3) for x in r.runs),
                ]
            line += [_num(r.paper.get(m, math.nan), 1) for m in table.metrics]
            w.writerow(line)
    return md, csv_path


def _eval_seeds(table: Table) -> str:
    seeds = sorted({str(x.eval_seed) for r in table.rows for x in r.runs})
    return ", ".join(seeds) or "n/a"


_SHORT = {"hit": "hit", "return": "return", "distance": "cm", "rally": "rally"}


def _per_seed(x: RunResult, metric: str) -> str:
    v = x.metric(metric)
    if metric == "distance":
        return _num(v, 1) or "n/a"
    return _num(v, 0 if metric == "rally" else 1)


def markdown(table: Table) -> str:
    """The table as Markdown: summary with the paper beside it, per-seed values, targets."""
    ms = table.metrics
    out = [f"# {table.title or table.name}", ""]
    if table.source:
        out += [f"Paper numbers: {table.source}.", ""]
    out += [
        "Mean over seeds [95 % Student-t interval across seeds]; every run is evaluated on "
        "the same evaluation balls (the evaluation stream of eval seed "
        f"{_eval_seeds(table)}, never used in training; balls per run in the per-seed "
        "table), target at the centre. Distance: mean landing distance to the target of "
        "returned balls.",
        "",
        "| agent | training episodes | seeds | "
        + " | ".join(HEADERS[m] for m in ms)
        + f" | paper {' / '.join(_SHORT[m] for m in ms)} |",
        "|---|---|---|" + "---|" * (len(ms) + 1),
    ]
    for r in table.rows:
        paper = (
            " / ".join(f"{r.paper[m]:g}" if m in r.paper else "?" for m in ms)
            if r.paper
            else "not in the paper"
        )
        cells = " | ".join(r.stats[m].text() for m in ms)
        out.append(f"| {r.label} | {r.episodes} | {len(r.runs)} | {cells} | {paper} |")
    units = " / ".join("distance cm" if m == "distance" else HEADERS[m] for m in ms)
    out += ["", f"Per seed ({units}; evaluation balls; wall time):", ""]
    out += [
        "| row | seed | " + " | ".join(HEADERS[m] for m in ms) + " | eval balls | wall [s] | code |"
    ]
    out += ["|---|---|" + "---|" * (len(ms) + 3)]
    for r in table.rows:
        for x in r.runs:
            cells = " | ".join(_per_seed(x, m) for m in ms)
            out.append(
                f"| {r.row} | {x.seed} | {cells} | {x.episodes} | {_num(x.wall_s, 0)} | {x.code} |"
            )
    if table.targets:
        out += ["", "Targets (on the means above):", ""]
        out += ["| target | left | right | met |", "|---|---|---|---|"]
        for t in table.targets:
            met = "n/a (missing row)" if t.met is None else ("yes" if t.met else "**no**")
            out.append(f"| `{t.expr}` | {_num(t.lhs, 1)} | {_num(t.rhs, 1)} | {met} |")
    if table.failed:
        out += ["", "Runs without results:", ""]
        out += [f"- {x.row} seed {x.seed} ({x.path.name}): {x.error}" for x in table.failed]
    if table.extra:
        out += ["", f"Runs not in the table: {', '.join(sorted({x.row for x in table.extra}))}"]
    codes = sorted({x.code for r in table.rows for x in r.runs})
    if len(codes) == 1:
        out += ["", f"Code: ttrl at commit `{codes[0]}` (every run)."]
    elif codes:
        listed = ", ".join(f"`{c}`" for c in codes)
        out += ["", f"**Runs from different code**: {listed} (per run in the per-seed table)."]
    if math.isfinite(table.wall_s):
        out += ["", f"Wall time of the sweep: {table.wall_s:.0f} s ({table.wall_s / 60:.1f} min)."]
    return "\n".join(out) + "\n"


def aggregate_sweep(
    sweep_dir: str | Path,
    spec: Mapping[str, Any],
    out_dir: str | Path | None = None,
    wall_s: float = math.nan,
    curves: Mapping[str, Any] | None = None,
    sigma_bins: Mapping[str, Any] | None = None,
) -> Table:
    """Read every run of ``sweep_dir``, aggregate and write the tables (into ``sweep_dir``
    unless ``out_dir``); with ``curves`` (a ``curves`` node) also the learning curves, with
    ``sigma_bins`` (a ``sigma_bins`` node) the rates against sigma (Fig. 6)."""
    timing = Path(sweep_dir) / TIMING_FILE
    if not math.isfinite(wall_s) and timing.is_file():
        wall_s = float(json.loads(timing.read_text())["wall_s"])
    runs = find_runs(sweep_dir)
    table = aggregate(runs, spec, wall_s=wall_s)
    out = Path(out_dir or sweep_dir)
    if spec.get("rows"):
        md, csv_path = write_tables(table, out)
        print(md.read_text())
        print(f"tables: {md} {csv_path}")
    if curves:
        written = write_curves(runs, curves, out)
        print(f"curves: {' '.join(map(str, written))}" if written else "curves: no run has one")
    if sigma_bins:
        bins = write_sigma_bins(runs, sigma_bins, out)
        print(f"sigma bins: {' '.join(map(str, bins))}" if bins else "sigma bins: no run has balls")
    return table


# ---------------------------------------------------------------------- learning curves
def curve_stats(
    runs: Sequence[RunResult], spec: Mapping[str, Any]
) -> dict[str, dict[str, np.ndarray]]:
    """Per row of ``spec["rows"]``: ``episodes`` and, per metric, ``<m>_mean``, ``<m>_lo``,
    ``<m>_hi`` (95 % Student-t across seeds) and ``<m>_n`` at the episodes every seed of the
    row validated at."""
    out: dict[str, dict[str, np.ndarray]] = {}
    for row in spec.get("rows") or {}:
        curves = [c for r in runs if r.row == row and (c := read_curve(r.path)) is not None]
        if not curves:
            continue
        common = sorted(set.intersection(*(set(c["episodes"].tolist()) for c in curves)))
        res: dict[str, np.ndarray] = {"episodes": np.array(common, dtype=int)}
        for m in METRICS:
            at = [dict(zip(c["episodes"].tolist(), c[m].tolist(), strict=True)) for c in curves]
            st = [Stat.of([a[e] for a in at], RANGES[m]) for e in common]
            res[f"{m}_mean"] = np.array([x.mean for x in st])
            res[f"{m}_lo"] = np.array([x.lo for x in st])
            res[f"{m}_hi"] = np.array([x.hi for x in st])
            res[f"{m}_n"] = np.array([x.n for x in st])
        out[row] = res
    return out


@contextlib.contextmanager
def _figure(
    path: Path, title: str, ncols: int, figsize: tuple[float, float], **subplots: Any
) -> Iterator[Any]:
    """A row of ``ncols`` matplotlib axes (headless Agg backend) for the block to draw on,
    then titled ``title`` and saved to ``path`` (120 dpi) and closed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, ncols, figsize=figsize, **subplots)
    try:
        yield axes
        fig.suptitle(title, fontsize=10)
        fig.tight_layout()
        fig.savefig(path, dpi=120)
    finally:
        plt.close(fig)


def write_curves(
    runs: Sequence[RunResult], spec: Mapping[str, Any], out_dir: str | Path
) -> tuple[Path, Path] | None:
    """``<name>.png`` (hit rate, return rate, distance against training episodes; mean line,
    95 % band across seeds) and ``<name>.csv``; None if no run of the rows has a curve."""
    stats_ = curve_stats(runs, spec)
    if not stats_:
        return None
    name = str(spec.get("name", "curves"))
    labels: Mapping[str, str] = spec.get("rows") or {}
    png, csv_path = Path(out_dir) / f"{name}.png", Path(out_dir) / f"{name}.csv"
    titles = {"hit": "hit rate [%]", "return": "return rate [%]", "distance": "distance [cm]"}
    with _figure(png, str(spec.get("title", name)), 3, (13, 3.8)) as axes:
        for row, c in stats_.items():
            n = int(c["hit_n"].max())
            for ax, m in zip(axes, METRICS, strict=True):
                label = f"{labels[row]} ({n} seeds)"
                (line,) = ax.plot(c["episodes"], c[f"{m}_mean"], label=label)
                ax.fill_between(
                    c["episodes"], c[f"{m}_lo"], c[f"{m}_hi"], color=line.get_color(), alpha=0.25
                )
        for ax, m in zip(axes, METRICS, strict=True):
            ax.set_xlabel("training episodes [balls]")
            ax.set_ylabel(titles[m])
            ax.grid(alpha=0.3)
            if m != "distance":
                ax.set_ylim(0, 100)
        axes[0].legend()
    with csv_path.open("w", newline="") as f:
        w = csv.writer(f)
        cols = [f"{m}_{k}" for m in METRICS for k in ("mean", "lo", "hi", "n")]
        w.writerow(["row", "episodes", *cols])
        for row, c in stats_.items():
            for i, e in enumerate(c["episodes"]):
                vals = [c[k][i] for k in cols]
                w.writerow(
                    [
                        row,
                        int(e),
                        *(
                            v if k.endswith("_n") else _num(v, 3)
                            for k, v in zip(cols, vals, strict=True)
                        ),
                    ]
                )
    return png, csv_path


# ---------------------------------------------------------------------- rates against sigma
def read_episodes(run_dir: str | Path) -> dict[str, np.ndarray] | None:
    """A run's evaluation balls in play order (``eval_*.episodes.csv``, written by
    ``ttrl.training.evaluation.write_episodes``): one array per column; None without one."""
    files = sorted(Path(run_dir).glob("eval_*.episodes.csv"))
    if not files:
        return None
    if len(files) > 1:
        raise ValueError(f"{run_dir}: several per-ball files {[f.name for f in files]}")
    with files[0].open() as f:
        rows = list(csv.reader(f))
    head, body = rows[0], rows[1:]
    return {k: np.array([float(r[i]) for r in body]) for i, k in enumerate(head)}


@dataclass(frozen=True)
class SigmaBin:
    """The balls of one row whose plan's sigma is in ``[lo, hi)``: counts, rates [%] and
    their 95 % Wilson intervals."""

    lo: float
    hi: float
    balls: int
    hits: int
    returns: int

    def rate(self, what: str) -> tuple[float, float, float]:
        """``(rate, ci_lo, ci_hi)`` in percent of ``hit`` or ``return``; NaN when empty."""
        from ttrl.training.stats import wilson_interval

        k = self.hits if what == "hit" else self.returns
        if self.balls == 0:
            return math.nan, math.nan, math.nan
        lo, hi = wilson_interval(k, self.balls)
        return 100.0 * k / self.balls, 100.0 * lo, 100.0 * hi


def sigma_bins(runs: Sequence[RunResult], spec: Mapping[str, Any]) -> dict[str, list[SigmaBin]]:
    """Per row of ``spec["rows"]``: the feasible evaluation balls of all its runs (every
    seed and setting pooled) binned by sigma at ``spec["edges"]`` (an infeasible plan has
    no sigma: left out)."""
    edges = np.asarray(spec["edges"], dtype=float)
    if edges.ndim != 1 or edges.size < 2 or not bool((np.diff(edges) > 0).all()):
        raise ValueError(f"sigma_bins.edges: expected increasing numbers, got {spec['edges']}")
    out: dict[str, list[SigmaBin]] = {}
    for row in spec.get("rows") or {}:
        balls = [b for r in runs if r.row == row and (b := read_episodes(r.path)) is not None]
        if not balls:
            continue
        cat = {
            k: np.concatenate([b[k] for b in balls])
            for k in ("sigma", "hit", "returned", "feasible")
        }
        ok = cat["feasible"] > 0
        sig, hit, ret = cat["sigma"][ok], cat["hit"][ok] > 0, cat["returned"][ok] > 0
        bins = []
        for lo, hi in zip(edges[:-1], edges[1:], strict=True):
            m = (sig >= lo) & (sig < hi)
            bins.append(
                SigmaBin(float(lo), float(hi), int(m.sum()), int(hit[m].sum()), int(ret[m].sum()))
            )
        out[row] = bins
    return out


def write_sigma_bins(
    runs: Sequence[RunResult], spec: Mapping[str, Any], out_dir: str | Path
) -> tuple[Path, Path] | None:
    """``<name>.png`` (hit and return rate [%] against sigma, one line per row, 95 % Wilson
    bands; bins with fewer than ``min_balls`` balls drawn hollow) and ``<name>.csv``; None
    if no run of the rows has per-ball results."""
    stats_ = sigma_bins(runs, spec)
    if not stats_:
        return None
    name = str(spec.get("name", "sigma_bins"))
    labels: Mapping[str, str] = spec.get("rows") or {}
    least = int(spec.get("min_balls", 0))
    png, csv_path = Path(out_dir) / f"{name}.png", Path(out_dir) / f"{name}.csv"
    with _figure(png, str(spec.get("title", name)), 2, (11, 3.8), sharey=True) as axes:
        for row, bins in stats_.items():
            mid = np.array(
                [(b.lo + min(b.hi, b.lo + 0.5)) / 2 if b.hi - b.lo > 1e-3 else b.lo for b in bins]
            )
            full = np.array([b.balls >= least for b in bins])
            for ax, what in zip(axes, ("hit", "return"), strict=True):
                r = np.array([b.rate(what) for b in bins])
                (line,) = ax.plot(mid, r[:, 0], "-", label=labels[row])
                ax.fill_between(mid, r[:, 1], r[:, 2], color=line.get_color(), alpha=0.2)
                ax.plot(mid[full], r[full, 0], "o", color=line.get_color())
                ax.plot(mid[~full], r[~full, 0], "o", mfc="none", color=line.get_color())
        for ax, what in zip(axes, ("hit", "return"), strict=True):
            ax.set_xlabel("time-scaling factor sigma of the plan [-]")
            ax.set_ylabel(f"{what} rate [%]")
            ax.set_ylim(0, 100)
            ax.grid(alpha=0.3)
        axes[0].legend(title=f"hollow: < {least} balls" if least else None)
    with csv_path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(
            [
                "row",
                "sigma_lo",
                "sigma_hi",
                "balls",
                "hit_rate",
                "hit_ci95_lo",
                "hit_ci95_hi",
                "return_rate",
                "return_ci95_lo",
                "return_ci95_hi",
            ]
        )
        for row, bins in stats_.items():
            for b in bins:
                w.writerow(
                    [
                        row,
                        _num(b.lo, 6),
                        _num(b.hi, 6),
                        b.balls,
                        *(_num(v, 2) for v in b.rate("hit")),
                        *(_num(v, 2) for v in b.rate("return")),
                    ]
                )
    return png, csv_path


# ---------------------------------------------------------------------- Hydra callback
try:
    from hydra.experimental.callback import Callback
except ImportError:  # pragma: no cover - hydra-core is a dependency
    Callback = object  # type: ignore[assignment,misc]


class TableCallback(Callback):  # type: ignore[misc]
    """Hydra callback (``hydra.callbacks``): times the sweep and each job, and aggregates
    the sweep directory into the experiment's ``table`` once every job has finished."""

    last: Table | None = None  # the table of the latest sweep (experiments/reproduce.py)

    def __init__(self) -> None:
        self._t0 = math.nan
        self._job_t0 = math.nan

    def on_multirun_start(self, config: Any, **kwargs: Any) -> None:
        self._t0 = time.time()

    def on_job_start(self, config: Any, **kwargs: Any) -> None:
        self._job_t0 = time.time()

    def on_job_end(self, config: Any, job_return: Any, **kwargs: Any) -> None:
        out = Path(config.hydra.runtime.output_dir)
        if out.is_dir() and math.isfinite(self._job_t0):
            wall = time.time() - self._job_t0
            (out / TIMING_FILE).write_text(json.dumps({"wall_s": wall, "code": code_version()}))

    def on_multirun_end(self, config: Any, **kwargs: Any) -> None:
        sweep = Path(config.hydra.sweep.dir)
        if math.isfinite(self._t0):
            wall = time.time() - self._t0
            (sweep / TIMING_FILE).write_text(json.dumps({"wall_s": wall}))
        TableCallback.last = aggregate_sweep(
            sweep,
            node(config, "table") or {"name": "runs"},
            curves=node(config, "curves"),
            sigma_bins=node(config, "sigma_bins"),
        )


def node(config: Any, key: str) -> dict[str, Any] | None:
    """``config[key]`` (a ``table`` or ``curves`` node) as a plain dict; None if absent."""
    value = config.get(key)
    if value is None:
        return None
    spec = OmegaConf.to_container(value, resolve=True)
    assert isinstance(spec, dict)
    return spec
